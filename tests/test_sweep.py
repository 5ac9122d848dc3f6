"""Seed sweeps on one machine: scripts/run_one.sh, sweep.sh, sweep_status.sh (and sweep_slurm.sh's dry run).

The runs are real but tiny (cartpole-balance, 2 envs, 1 iteration); the argument, dry-run and status
tests start no training at all (their run folders are written by hand).
"""

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, read_json

SCRIPTS = ROOT / "scripts"
TINY_RUN = ["--num-envs", "2", "--num-iterations", "1"]
ENV = {**os.environ, "PYTHON": sys.executable, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}


def sh(script, *args, check=None, timeout=300, env=None):
    """Run scripts/<script> args...; check=0 (or any status) asserts the exit status."""
    proc = subprocess.run([str(SCRIPTS / script), *map(str, args)], capture_output=True, text=True,
                          env={**ENV, **(env or {})}, cwd=ROOT, timeout=timeout)  # fmt: skip
    if check is not None:
        assert proc.returncode == check, f"{script} {args}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def sweep(out, algos, seeds, *extra, jobs=2, check=None):
    return sh("sweep.sh", "--algos", algos, "--envs", "cartpole-balance", "--seeds", seeds, "--jobs", jobs,
              "--output-dir", out, "--", *TINY_RUN, *extra, check=check)  # fmt: skip


def snapshot(run_dir):
    """Content and mtime of the files a finished run must keep untouched."""
    return {f: ((run_dir / f).read_bytes(), (run_dir / f).stat().st_mtime_ns) for f in ("result.json", "metrics.csv")}


def fake_run(out, name, result=None, exit_code=None, log=""):
    """A run folder written by hand (no training): result.json, exit_code and run.log as given."""
    run_dir = out / name
    run_dir.mkdir(parents=True)
    if result is not None:
        (run_dir / "result.json").write_text(json.dumps(result))
    if exit_code is not None:
        (run_dir / "exit_code").write_text(f"{exit_code}\n")
    (run_dir / "run.log").write_text(log)
    return run_dir


# ---------------------------------------------------------------------------------------------------------
# Real sweeps
# ---------------------------------------------------------------------------------------------------------
def test_sweep_completes_skips_and_reruns_only_what_is_missing(tmp_path):
    out = tmp_path / "sweep"
    names = [f"cartpole-balance__{a}__{s}" for a in ("ppo_baseline", "ppo_trajkl") for s in (1, 2)]
    first = sweep(out, "ppo_baseline ppo_trajkl", 2, check=0)
    assert "running 4, 2 at a time" in first.stdout
    for name in names:
        result = read_json(out / name / "result.json")
        assert result["completed"] is True and result["seed"] == int(name[-1]), name
        config = read_json(out / name / "config.json")
        assert config["args"]["threads"] == 1 and config["torch_threads"] == 1
        assert config["args"]["num_iterations"] == 1  # the extra arguments reached the run
        assert "exit status 0" in (out / name / "run.log").read_text()
    assert "4 completed, 0 running, 0 resumable, 0 failed, 0 missing" in first.stdout
    before = {name: snapshot(out / name) for name in names}

    again = sweep(out, "ppo_baseline ppo_trajkl", 2, check=0)
    assert "4 already completed: nothing to run" in again.stdout
    assert {name: snapshot(out / name) for name in names} == before

    (out / names[2] / "result.json").unlink()
    third = sweep(out, "ppo_baseline ppo_trajkl", 2, check=0)
    assert "3 already completed; running 1" in third.stdout
    assert f"done {names[2]}" in third.stdout and "done 1/1" in third.stdout
    assert sum(line.startswith("[") for line in third.stdout.splitlines()) == 1  # one run ended, no other
    assert read_json(out / names[2] / "result.json")["completed"] is True
    assert (out / names[2] / "run.log").read_text().count("=== run_one 20") == 2  # two attempts, one log
    assert " --overwrite" in (out / names[2] / "run.log").read_text().rsplit("=== run_one ", 1)[1]
    assert len(list((out / names[2]).glob("events.out.tfevents.*"))) == 1  # the stale curve was dropped
    for name in names[:2] + names[3:]:
        assert snapshot(out / name) == before[name]


def test_failed_run_is_named_with_its_log_and_fails_the_sweep(tmp_path):
    out = tmp_path / "sweep"
    # --kl-estimator is an argument of ppo_trajkl.py only: ppo_baseline.py exits with an error at once
    proc = sweep(out, "ppo_baseline ppo_trajkl", 1, "--kl-estimator", "k1", check=1)
    failed, ok = out / "cartpole-balance__ppo_baseline__1", out / "cartpole-balance__ppo_trajkl__1"
    assert read_json(ok / "result.json")["completed"] is True
    assert not (failed / "result.json").exists()
    assert "1 completed, 0 running, 0 resumable, 1 failed, 0 missing" in proc.stdout
    summary = proc.stdout.split("\nsummary:")[1]
    assert f"cartpole-balance__ppo_baseline__1  log: {failed}/run.log" in summary
    assert "exit 2: Unrecognized options: --kl-estimator" in summary  # the reason, from the log
    assert "kl-estimator" in (failed / "run.log").read_text()
    assert "ppo_trajkl__1  log" not in summary
    status = sh("sweep_status.sh", out, check=1)
    assert f"cartpole-balance__ppo_baseline__1  log: {failed}/run.log" in status.stdout


def test_killed_sweep_resumes_without_touching_finished_runs(tmp_path):
    out = tmp_path / "sweep"
    names = [f"cartpole-balance__ppo_baseline__{s}" for s in (1, 2)]
    # 30 iterations (~10 s): long enough that the second run is surely still training when Ctrl-C arrives
    cmd = [str(SCRIPTS / "sweep.sh"), "--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "2",
           "--jobs", "1", "--output-dir", str(out), "--", "--num-envs", "2", "--num-iterations", "30"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    try:
        deadline = time.time() + 240
        while not ((out / names[0] / "result.json").exists() and (out / names[1] / "metrics.csv").exists()):
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.2)
        finished = snapshot(out / names[0])
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    assert "interrupted" in stderr and "(interrupted)" in stdout
    assert not list(out.glob("*/.lock")) or not any(_locked(p) for p in out.glob("*/.lock")), (
        "a run still holds its lock after the sweep ended"
    )
    assert snapshot(out / names[0]) == finished
    interrupted = out / names[1] / "result.json"
    assert read_json(interrupted)["completed"] is False

    resumed = sh("sweep.sh", *cmd[1:], check=0)
    assert "1 already completed; running 1" in resumed.stdout and f"done {names[1]}" in resumed.stdout
    assert snapshot(out / names[0]) == finished
    for name in names:
        assert read_json(out / name / "result.json")["completed"] is True


def _locked(lock_path):
    with open(lock_path) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            return False
        except BlockingIOError:
            return True


# ---------------------------------------------------------------------------------------------------------
# No training: arguments, dry runs, status
# ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("script", ["run_one.sh", "sweep.sh", "sweep_slurm.sh", "sweep_status.sh"])
def test_help(script):
    proc = sh(script, "--help", check=0)
    assert proc.stdout.startswith("usage: scripts/" + script)


GRID = ["--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "2"]


@pytest.mark.parametrize("script", ["sweep.sh", "sweep_slurm.sh"])
@pytest.mark.parametrize(
    "args, message",
    [
        (["--algos", "no_such_algo", "--envs", "cartpole-balance", "--seeds", "2"], "unknown algorithm script"),
        ([*GRID, "-x"], "unknown flag '-x'"),  # (sweep_slurm.sh passes an unknown --option to sbatch)
        (["--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "two"], "--seeds 'two'"),
        (["--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "0"], "--seeds '0'"),
        (["--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "5-3"], "empty range"),
        (["--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "1,2,1"], "repeated"),
        (["--envs", "cartpole-balance", "--seeds", "2"], "--algos is required"),
        ([*GRID[:4]], "--seeds is required"),
        ([*GRID, "--output-dir"], "--output-dir needs a value"),
    ],
)
def test_bad_arguments_fail_at_once(tmp_path, script, args, message):
    proc = sh(script, "--dry-run", "--output-dir", tmp_path / "out", *args, check=2)
    assert message in proc.stderr
    assert "error" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_bad_launcher_specific_arguments(tmp_path):
    # an unknown env fails once, before any run (this check imports dm_control: a few seconds)
    env_check = sh("sweep.sh", "--algos", "ppo_baseline", "--envs", "no_such-task", "--seeds", "2", check=2)
    assert "'no_such-task' is neither a DMC task nor a registered Gymnasium id" in env_check.stderr
    assert "--jobs must be a positive integer" in sh("sweep.sh", *GRID, "--jobs", "0", check=2).stderr
    assert "--max-concurrent must be" in sh("sweep_slurm.sh", *GRID, "--max-concurrent", "x", check=2).stderr
    for ok in (["--time", "1:42", "--signal-seconds", "41"], ["--time", "1", "--signal-seconds", "0"],
               ["--time", "0"], ["--time", "1-0"], ["--time", "2-12:30:00"]):  # fmt: skip
        assert f'#SBATCH --time="{ok[1]}"' in sh("sweep_slurm.sh", *GRID, *ok, "--dry-run", check=0).stdout
    # any other option is sbatch's, written as given (sbatch checks it at submission), a default only if not given
    script = sh("sweep_slurm.sh", *GRID, "--qos", "x", "--exclusive", "--job-name=j", "--dry-run", check=0).stdout
    for line in ['#SBATCH --qos="x"', "#SBATCH --exclusive", '#SBATCH --job-name="j"', '#SBATCH --cpus-per-task="1"']:
        assert script.splitlines().count(line) == 1, line
    assert script.count("--job-name") == 1
    assert "unknown algorithm script" in sh("run_one.sh", "nope", "cartpole-balance", "1", tmp_path, check=2).stderr
    assert "SEED must be" in sh("run_one.sh", "ppo_baseline", "cartpole-balance", "x", tmp_path, check=2).stderr
    assert "expected ALGO ENV SEED OUTPUT_DIR" in sh("run_one.sh", "ppo_baseline", check=2).stderr


def test_dry_run_lists_the_runs_not_completed_and_runs_nothing(tmp_path):
    out = tmp_path / "sweep"
    fake_run(out, "cartpole-balance__ppo_trajkl__1", result={"completed": True, "final_score": 1.0})
    proc = sh("sweep.sh", "--algos", "ppo_baseline ppo_trajkl.py", "--envs", "cartpole-balance", "--seeds", "1,2",
              "--output-dir", out, "--dry-run", "--", "--num-iterations", "1", check=0)  # fmt: skip
    commands = [line for line in proc.stdout.splitlines() if not line.startswith("#")]
    assert commands == [
        f"{SCRIPTS}/run_one.sh ppo_baseline cartpole-balance {s} {out} --num-iterations 1" for s in (1, 2)
    ] + [f"{SCRIPTS}/run_one.sh ppo_trajkl cartpole-balance 2 {out} --num-iterations 1"]
    assert "4 runs, 1 already completed; 3 to run" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["cartpole-balance__ppo_trajkl__1"]  # nothing started

    paper = sh("sweep.sh", "--algos", "ppo_trajkl", "--envs", "paper", "--seeds", "10-11", "--dry-run", check=0)
    lines = [line.split()[2:4] for line in paper.stdout.splitlines() if not line.startswith("#")]
    assert len(lines) == 26 and ["dog-walk", "10"] in lines and ["walker-walk", "11"] in lines


def test_ctrl_c_stops_a_dry_run(tmp_path):
    """A dry run over a large grid, Ctrl-C'd as it prints: it stops and exits 130 (before the fix it printed
    every line and exited 0: the dry run went on past the trap)."""
    cmd = [str(SCRIPTS / "sweep.sh"), "--algos", "ppo_trajkl ppo_baseline", "--envs", "paper", "--seeds", "1-1000",
           "--output-dir", str(tmp_path / "sweep"), "--dry-run"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    assert proc.stdout.readline().startswith("# dry run: 26000 runs")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert stdout.count("run_one.sh") < 26000 and "interrupted" in stderr


def test_slurm_dry_run_prints_one_array_over_the_runs_left(tmp_path):
    out = tmp_path / "sweep"
    fake_run(out, "cartpole-balance__ppo_baseline__2", result={"completed": True})
    fake_run(out, "cartpole-balance__ppo_baseline__1", result={"completed": False, "error": "interrupted"})
    proc = sh("sweep_slurm.sh", "--algos", "ppo_baseline ppo_trajkl", "--envs", "cartpole-balance", "--seeds", "2",
              "--output-dir", out, "--partition", "cpu", "--time", "2:00:00", "--mem", "2G", "--cpus-per-task", "1",
              "--max-concurrent", "2", "--dry-run", "--", "--num-iterations", "1", check=0)  # fmt: skip
    script = proc.stdout
    for line in ["#SBATCH --array=0-2%2", '#SBATCH --partition="cpu"', '#SBATCH --time="2:00:00"',
                 '#SBATCH --mem="2G"', '#SBATCH --cpus-per-task="1"', f'#SBATCH --output="{out}/slurm/%A_%a.out"',
                 "#SBATCH --requeue", "#SBATCH --signal=B:USR1@120", f"export PYTHON={sys.executable}"]:  # fmt: skip
        assert line in script.splitlines(), line
    tasks = script.split("tasks=(\n")[1].split("\n)")[0].split("\n")
    assert [t.strip() for t in tasks] == [
        f'"{a} cartpole-balance {s} cartpole-balance__{a}__{s}"'
        for a, s in [("ppo_baseline", 1), ("ppo_trajkl", 1), ("ppo_trajkl", 2)]
    ]  # fmt: skip
    assert f'run_one=({SCRIPTS}/run_one.sh "$algo" "$env" "$seed" {out} --num-iterations 1)' in script
    assert not (out / "slurm").exists()  # a dry run writes nothing
    # the script is valid bash, and task 1 runs the second (algo, env, seed) through run_one.sh
    body = script.split("\n", 1)[1].replace('exec "${run_one[@]}"', 'echo "${run_one[@]:1}"')
    task = subprocess.run(["bash", "-c", body], env={**ENV, "SLURM_ARRAY_TASK_ID": "1"}, capture_output=True,
                          text=True, check=True)  # fmt: skip
    assert task.stdout.split() == ["ppo_trajkl", "cartpole-balance", "1", str(out), "--num-iterations", "1"]
    no_requeue = sh("sweep_slurm.sh", *GRID, "--signal-seconds", "0", "--dry-run", check=0).stdout
    assert "#SBATCH --signal" not in no_requeue and "#SBATCH --requeue" not in no_requeue


def test_status_reports_each_state_from_the_run_folders(tmp_path):
    out = tmp_path / "sweep"
    fake_run(out, "cartpole-balance__ppo_baseline__1", result={"completed": True, "final_score": 321.5})
    fake_run(out, "cartpole-balance__ppo_baseline__2", result={"completed": False, "error": "FloatingPointError x"})
    fake_run(
        out,
        "cartpole-balance__ppo_baseline__3",
        exit_code=1,
        log="=== run_one old\nTraceback\n=== run_one 2026\nerror: --clip-coef must be in (0, 1), got 2.0\n",
    )
    killed = fake_run(out, "cartpole-balance__ppo_baseline__4", log="=== run_one 2026 ...\n")
    running = fake_run(out, "cartpole-balance__ppo_baseline__5", log="=== run_one 2026 ...\n")
    grid = "".join(f"ppo_baseline\tcartpole-balance\t{s}\tcartpole-balance__ppo_baseline__{s}\n" for s in range(1, 7))
    (out / "sweep_runs.tsv").write_text(grid)  # as the launchers record it
    with open(running / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # as run_one.sh holds it during a run
        proc = sh("sweep_status.sh", out, check=1)
    text = proc.stdout
    assert "6 runs (sweep_runs.tsv): 1 completed, 1 running, 0 resumable, 3 failed, 1 missing" in text
    failed = text.split("failed:\n")[1].split("running:\n")[0]
    assert f"__2  log: {out}/cartpole-balance__ppo_baseline__2/run.log" in failed and "FloatingPointError x" in failed
    assert "exit 1: error: --clip-coef must be in (0, 1), got 2.0" in failed
    assert f"__4  log: {killed}/run.log" in failed and "killed" in failed
    assert "__5  log:" in text.split("running:\n")[1] and "__6" in text.split("missing:\n")[1]
    assert "__1" not in text  # completed runs are counted, not listed
    # the grid given on stdin, as the launchers pass it; once all completed, exit 0
    proc = subprocess.run([sys.executable, SCRIPTS / "sweep_state.py", "report", out, "--grid", "-"],
                          input=grid.splitlines(keepends=True)[0], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.startswith(f"{out}: 1 runs (the sweep's grid): 1 completed")
    # without a grid: the run folders found (none can be missing)
    (out / "sweep_runs.tsv").unlink()
    assert "5 runs (the run folders found" in sh("sweep_status.sh", out, check=1).stdout
    assert "no such folder" in sh("sweep_status.sh", tmp_path / "nope", check=2).stderr


def test_slurm_dry_run_of_the_paper_grid_splits_at_max_array_size():
    """Table 2: 8 algorithms x 13 tasks x 10 seeds = 1040 runs, over SLURM's default MaxArraySize (1001)."""
    proc = sh("sweep_slurm.sh", "--algos", "ppo_trajkl alphappo espo rpo spo spu trpo tr_ppo_rb", "--envs", "paper",
              "--seeds", "10", "--output-dir", "/nonexistent/table2", "--dry-run", check=0)  # fmt: skip
    assert "1040 runs, 0 already completed; 1040 to submit" in proc.stdout
    arrays = [line for line in proc.stdout.splitlines() if line.startswith("#SBATCH --array=")]
    assert arrays == ["#SBATCH --array=0-1000", "#SBATCH --array=0-38"]
    tasks = [line.strip() for line in proc.stdout.splitlines() if line.startswith('    "')]
    assert len(tasks) == len(set(tasks)) == 1040
    assert tasks[0] == '"ppo_trajkl ball_in_cup-catch 1 ball_in_cup-catch__ppo_trajkl__1"'
    assert tasks[-1] == '"tr_ppo_rb walker-walk 10 walker-walk__tr_ppo_rb__10"'
