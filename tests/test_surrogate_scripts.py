"""espo.py, spo.py, rpo.py, alphappo.py as a user runs them: every output on a tiny budget, bad arguments,
a learning check each, the diff against ppo_baseline.py (size and where it may differ), and the header's
line references."""

import difflib
import importlib
import re
import sys

import pytest
import torch
from conftest import DOCUMENTED_COLUMNS, LEARNING_ARGS, ROOT, TINY, read_json, read_metrics, run_script

SCRIPTS = ["espo.py", "spo.py", "rpo.py", "alphappo.py"]
sys.path.insert(0, str(ROOT))
MAX_DIFF = {"espo.py": 50, "spo.py": 40, "alphappo.py": 65, "rpo.py": 65}  # with the authors' formulations as flags


@pytest.mark.parametrize("script", SCRIPTS)
def test_tiny_run_writes_every_output(script, runs_dir):
    run_script(script, *TINY, "--output-dir", runs_dir, "--run-name", "r", "--eval-episodes", "1")
    run = runs_dir / "r"
    rows = read_metrics(run)
    assert [r["iteration"] for r in rows] == ["1", "2"] and set(DOCUMENTED_COLUMNS) <= set(rows[0])
    assert int(rows[-1]["global_step"]) == 4000 and all(int(r["policy_steps"]) >= 1 for r in rows)
    result = read_json(run / "result.json")
    assert result["completed"] is True and result["algo"] == script[:-3] and result["env_steps"] == 4000
    config = read_json(run / "config.json")
    assert config["algo"] == script[:-3] and config["torch_threads"] == 1
    assert list(run.glob("events.out.tfevents.*"))
    checkpoint = torch.load(run / "model.pt", weights_only=True)
    assert {"agent", "obs_rms"} <= set(checkpoint)
    assert read_json(run / "eval.json")["episodes"] == 1


BAD_ARGS = [
    ("espo.py", {"delta": 0.0}, "--delta must be > 0"),
    ("spo.py", {"clip_coef": 0.0}, "--clip-coef must be in (0, 1)"),
    ("rpo.py", {"beta": -0.1}, "--beta must be >= 0"),
    ("rpo.py", {"clip_coef1": 1.0}, "--clip-coef1 must be in (0, 1)"),
    ("alphappo.py", {"beta": 1.5}, "--beta must be in [0, 1]"),
]


@pytest.mark.parametrize("script,fields,message", BAD_ARGS)
def test_bad_arguments_are_refused(script, fields, message):
    module = importlib.import_module(script[:-3])
    with pytest.raises(SystemExit, match=re.escape(f"error: {message}")):
        module.check_args(module.Args(**fields))
    module.check_args(module.Args())  # the defaults pass


def test_bad_argument_fails_before_anything_starts(runs_dir):
    proc = run_script("espo.py", "--output-dir", runs_dir, "--delta", "-1", check=False, timeout=120)
    assert proc.returncode == 1 and "error: --delta must be > 0, got -1.0" in proc.stderr, proc.stderr
    assert not runs_dir.exists()


# Measured with conftest.LEARNING_ARGS and 25 iterations at the current defaults, seeds 1, 2, 3: return_mean at
# iteration 1 was 7.5, 10.2, 5.9 (the initial, random policy); the mean of the last 3 iterations was espo 530, 79,
# 26; spo 151, 69, 95; rpo 87, 57, 945; alphappo 315, 149, 68. The floors keep 2x or more below the seeds tested
# (seed 1 for each, seed 2 too for AlphaPPO). rpo's seed 1 was 1000 on another machine, where spo's floor of 100
# and rpo's passed; here rpo's failed: a floor close to one machine's number is a test of that machine's rounding.
LEARNING_FLOOR = {"espo.py": 20, "spo.py": 40, "rpo.py": 40, "alphappo.py": 40}
LEARNING_RUNS = [(script, 1) for script in SCRIPTS] + [("alphappo.py", 2)]


@pytest.mark.slow
@pytest.mark.parametrize("script,seed", LEARNING_RUNS)
def test_learns_inverted_pendulum(script, seed, runs_dir):
    run_script(
        script, *LEARNING_ARGS, "--num-iterations", "25", "--seed", seed, "--quiet", "--output-dir", runs_dir,
        "--run-name", "r",
    )  # fmt: skip
    returns = [float(r["return_mean"]) for r in read_metrics(runs_dir / "r")]
    first, last = returns[0], sum(returns[-3:]) / 3
    assert first < 15, returns
    assert last > LEARNING_FLOOR[script] and last > 3 * first, returns


def baseline_regions(lines):
    """Line ranges [start, end) of ppo_baseline.py where a variant may differ: the header docstring, Args and
    check_args, the loss function, and the update block (from `# UPDATE NETWORK` to the value-step loop)."""

    def find(prefix, start=0):
        return next(i for i in range(start, len(lines)) if lines[i].strip().startswith(prefix))

    header_end = find('"""', 1) + 1
    args_start, loss_start, update = find("class Args"), find("def ppo_clip_loss"), find("# UPDATE NETWORK")
    return [
        (0, header_end),
        (args_start, find("def layer_init")),
        (loss_start, find("def main")),
        (update, find("for _ in range(value_steps):")),
    ]


@pytest.mark.parametrize("script", SCRIPTS)
def test_diff_against_ppo_baseline(script):
    base = (ROOT / "ppo_baseline.py").read_text().splitlines()
    variant = (ROOT / script).read_text().splitlines()
    changed = 0
    regions = baseline_regions(base)
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, base, variant, autojunk=False).get_opcodes():
        if tag == "equal":
            continue
        changed += (i2 - i1) + (j2 - j1)
        assert any(lo <= i1 and i2 <= hi for lo, hi in regions), f"{script} differs outside the algorithm: {tag} " + (
            f"baseline lines {i1 + 1}-{i2}: {base[i1:i2]} -> {variant[j1:j2]}"
        )
    assert changed <= MAX_DIFF[script], f"{script}: {changed} changed lines (at most {MAX_DIFF[script]})"


CITED = {
    "espo.py": ["def espo_loss(", "if deviation > args.delta"],
    "spo.py": ["def spo_loss("],
    "rpo.py": ["def rpo_loss("],
    "alphappo.py": ["def alphappo_loss("],
}


@pytest.mark.parametrize("script", SCRIPTS)
def test_header_cites_the_right_lines(script):
    text = (ROOT / script).read_text()
    lines = text.splitlines()
    header = text[: text.index('"""', 3)]
    cited = [int(n) for n in re.findall(r"line (\d+)", header)]
    assert len(cited) == len(CITED[script])
    for n, expected in zip(cited, CITED[script]):
        assert expected in lines[n - 1], f"{script} header cites line {n}: {lines[n - 1]!r}"
