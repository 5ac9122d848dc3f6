"""scripts/reproduce.sh EXPERIMENT --dry-run: every experiment of scripts/experiments.txt lists the runs the paper's
setting needs, passes the right arguments to each run, and fails early on bad arguments."""

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SIX = 6  # tasks of Figure 1 and of the scaling law (their envs in scripts/experiments.txt)
REPRODUCE = ROOT / "scripts" / "reproduce.sh"


def dry_run(experiment, *args, tmp_path, check=True):
    """`scripts/reproduce.sh EXPERIMENT --dry-run --output-dir TMP ARGS`; returns (stdout, run lines, stderr,
    returncode)."""
    proc = subprocess.run([str(REPRODUCE), experiment, "--dry-run", "--output-dir", str(tmp_path / "out"),
                           *map(str, args)], capture_output=True, text=True, timeout=300, cwd=ROOT)  # fmt: skip
    if check and proc.returncode != 0:
        raise AssertionError(f"{experiment} {args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    runs = [ln for ln in proc.stdout.splitlines() if ln.startswith(str(ROOT / "scripts" / "run_one.sh"))]
    return proc.stdout, runs, proc.stderr, proc.returncode


def total(stdout):
    m = re.search(r"^# total: (\d+) sweep\(s\), (\d+) runs", stdout, re.MULTILINE)
    assert m, stdout[-2000:]
    return int(m[1]), int(m[2])


@pytest.mark.parametrize(
    "experiment, sweeps, runs",
    [
        ("table2", 1, 8 * 13 * 10),  # 8 algorithms x 13 tasks x 10 seeds
        ("table1", 4, 4 * 13 * 10),  # 4 learning rates
        ("table3", 2, 2 * 13 * 10),  # fixed and adaptive value epochs
        ("figure1", 8, 4 * 2 * SIX * 10),  # 4 K x (with, without --target-kl)
    ],
)
def test_paper_scale_dry_run_lists_every_run(experiment, sweeps, runs, tmp_path):
    stdout, lines, _, _ = dry_run(experiment, tmp_path=tmp_path)
    assert total(stdout) == (sweeps, runs)
    assert len(lines) == runs
    assert len(set(lines)) == runs  # no run twice


def test_table2_runs_the_paper_algorithms_on_the_paper_tasks(tmp_path):
    stdout, lines, _, _ = dry_run("table2", "--seeds", "2", "--jobs", "3", tmp_path=tmp_path)
    assert "## sweep 1 of 1: 208 runs: " + str(ROOT / "scripts" / "sweep.sh") + " --jobs=3 --dry-run" in stdout
    algos = {ln.split()[1] for ln in lines}
    assert algos == {"ppo_trajkl", "alphappo", "espo", "rpo", "spo", "spu", "trpo", "tr_ppo_rb"}
    assert len({ln.split()[2] for ln in lines}) == 13 and {ln.split()[3] for ln in lines} == {"1", "2"}
    stdout, lines, _, _ = dry_run("table2", "--algos", "ppo_trajkl ppo_baseline", "--envs",
                                  "cartpole-balance", "--seeds", "0-2", tmp_path=tmp_path)  # fmt: skip
    assert len(lines) == 2 * 1 * 3
    assert "aggregate.py" in stdout.splitlines()[-1]


def test_table1_and_figure1_pass_each_config_to_its_own_folder(tmp_path):
    args = ["--lrs", "1e-5 3e-4", "--envs", "cartpole-balance", "--seeds", "3"]
    _, lines, _, _ = dry_run("table1", *args, "--", "--num-iterations", "20", "--num-envs", "2", tmp_path=tmp_path)
    assert len(lines) == 2 * 3
    out = tmp_path / "out"
    for lr in ("1e-5", "3e-4"):
        mine = [ln for ln in lines if f"{out}/lr_{lr} " in ln]
        assert len(mine) == 3
        # the experiment's args, then the user's, which win
        assert all(ln.endswith(f"--learning-rate {lr} --num-iterations 20 --num-envs 2")
                   for ln in mine)  # fmt: skip
    stdout, lines, _, _ = dry_run("figure1", "--ks", "2 8", "--envs", "walker-walk", "--seeds", "1",
                                  tmp_path=tmp_path)  # fmt: skip
    assert len(lines) == 2 * 2
    assert any(ln.endswith(f"{out}/K8 --update-epochs 8") for ln in lines)
    assert any(ln.endswith(f"{out}/K8_target_kl_0.05 --update-epochs 8 --target-kl 0.05") for ln in lines)
    assert "--group-by target_kl --plot-against update_epochs" in stdout.splitlines()[-1]


def test_scaling_law_grid(tmp_path):
    stdout, lines, _, _ = dry_run("scaling_law", "--eps", "0.05 0.3", "--deltas", "1 5 10", "--ns",
                                  "4 16", "--seeds", "2", tmp_path=tmp_path)  # fmt: skip
    assert total(stdout) == (2 * 3 * 2, 2 * 3 * 2 * SIX * 2)
    assert len(lines) == 2 * 3 * 2 * SIX * 2
    point = [ln for ln in lines if "/eps_0.3/N16_delta5 " in ln]
    assert len(point) == SIX * 2
    assert all(ln.endswith("--clip-coef 0.3 --num-envs 16 --delta 5") for ln in point)
    assert "scaling_law.py" in stdout.splitlines()[-1]


def test_scaling_law_paper_scale_count(tmp_path):
    stdout, lines, _, _ = dry_run("scaling_law", tmp_path=tmp_path)
    assert total(stdout) == (5 * 4, 5 * 4 * SIX * 10)  # 5 deltas x 4 N for eps 0.05
    assert len(lines) == 5 * 4 * SIX * 10


def test_slurm_dry_run_lists_the_array_tasks(tmp_path):
    stdout, _, _, _ = dry_run("table3", "--slurm", "--time", "1:00:00", "--mem=2G",
                              "--envs", "cartpole-balance cheetah-run", "--seeds", "3", tmp_path=tmp_path)  # fmt: skip
    assert total(stdout) == (2, 2 * 2 * 3)
    tasks = re.findall(r'^    "ppo_trajkl (\S+) (\d+) \S+__ppo_trajkl__\d+"$', stdout, re.MULTILINE)
    assert len(tasks) == 2 * 2 * 3
    assert stdout.count('#SBATCH --time="1:00:00"') == 2
    assert "--value-epochs 0" in stdout and "--value-epochs 10" in stdout


@pytest.mark.parametrize(
    "experiment, args, message",
    [
        ("table1", ["--lrs", "1e-4 fast"], "--lrs: 'fast' is not a number"),
        ("table2", ["--bogus"], "unknown flag '--bogus'"),
        ("table3", ["--jobs", "0"], "--jobs must be a positive integer"),
        ("figure1", ["--lrs", "4"], "unknown flag '--lrs'"),  # table1's, not figure1's (nor sweep.sh's)
        ("scaling_law", ["--", "--num-envs", "4"], "--num-envs in the run arguments would override the grid's --ns"),
        ("figure1", ["--", "--update_epochs=3"], "--update-epochs in the run arguments would override the grid's --ks"),
        ("figure1", ["--ks", "2 x"], "--ks must be a positive integer, got 'x'"),
        ("table1", ["--", "--seed", "3"], "reproduce.sh sets --seed itself; use --seeds"),
        ("nope", [], "the first argument names the experiment, one of: table2 table1 table3 figure1 scaling_law"),
        ("table2", ["--seeds", "a-b"], "--seeds 'a-b'"),
    ],
)
def test_bad_arguments_fail_before_anything_runs(experiment, args, message, tmp_path):
    _, lines, stderr, code = dry_run(experiment, *args, tmp_path=tmp_path, check=False)
    assert code == 2 and message in stderr and not lines
    assert not os.path.exists(tmp_path / "out")


def test_help_names_the_paper_scale_cost():
    everything = subprocess.run([str(REPRODUCE), "--help"], capture_output=True, text=True, timeout=60).stdout
    for experiment in ("table1", "table2", "table3", "figure1", "scaling_law"):
        proc = subprocess.run([str(REPRODUCE), experiment, "--help"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and "--dry-run" in proc.stdout and "--num-iterations" in proc.stdout
        assert proc.stdout.count("Paper scale") == 1 and f"\n{experiment}:\n" in proc.stdout  # its own, only
        assert proc.stdout.split(f"\n{experiment}:\n")[1].split("\n\n")[0] in everything
