"""scripts/tune.py: the objective's arithmetic, tiny real studies (complete, resume, a failing trial),
stale-trial recovery, and several processes sharing one storage."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
import tune  # noqa: E402

try:
    import optuna
    from optuna.trial import TrialState
except ImportError:  # the arithmetic tests still run
    optuna = None
needs_optuna = pytest.mark.skipif(optuna is None, reason="optuna is in the `tune` extra: pip install -e .[tune]")

TUNE = ROOT / "scripts" / "tune.py"
TINY = ["--tasks", "InvertedPendulum-v5", "--seeds", "1", "--num-iterations", "2", "--num-envs", "2"]


def run_tune(*args, check=True):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(TUNE), *map(str, args)], cwd=ROOT, capture_output=True, text=True, env=env, timeout=600
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"tune.py {args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def load(storage, name):
    return optuna.load_study(study_name=name, storage=tune.open_storage(str(storage)))


def expected_score(run_dir, num_iterations, low, high):
    """The objective written out again: mean return over the last 20% of iterations, normalised, clipped."""
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        returns = [float(r["return_mean"]) for r in csv.DictReader(f)]
    tail = returns[-max(1, math.ceil(num_iterations / 5)) :]
    return min(1.0, max(0.0, (sum(tail) / len(tail) - low) / (high - low)))


# ---------------------------------------------------------------------------------------------------------
# The objective's arithmetic
# ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n, k", [(400, 80), (100, 20), (10, 2), (6, 2), (5, 1), (2, 1), (1, 1)])
def test_last_20_percent(n, k):
    assert tune.tail_count(n) == k


def test_tail_mean_reads_return_mean(tmp_path):
    rows = [{"iteration": i + 1, "return_mean": r, "other": 0} for i, r in enumerate([1, 2, 3, 4, 5, 6, 7, 8, 9, 10])]
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["iteration", "return_mean", "other"])
        writer.writeheader()
        writer.writerows(rows)
    assert tune.tail_mean(tmp_path / "metrics.csv", 10) == 9.5  # iterations 9 and 10
    with pytest.raises(tune.RunFailed, match="11"):
        tune.tail_mean(tmp_path / "metrics.csv", 11)  # a run that stopped early is not scored


def test_score_normalises_the_mean_over_seeds_then_clips_then_averages_tasks():
    bounds = {"Hopper-v5": (0.0, 3000.0), "Swimmer-v5": (0.0, 500.0), "Walker2d-v5": (0.0, 4000.0)}
    score, per_task = tune.trial_score(
        {"Hopper-v5": [-600.0, 2400.0], "Swimmer-v5": [600.0, 700.0], "Walker2d-v5": [-10.0, -20.0]}, bounds
    )
    assert per_task["Hopper-v5"] == pytest.approx(0.3)  # mean 900 / 3000 (clipping each seed would give 0.4)
    assert per_task["Swimmer-v5"] == 1.0 and per_task["Walker2d-v5"] == 0.0
    assert score == pytest.approx(1.3 / 3)


def test_flags_and_best_command():
    params = {"learning_rate": 8e-4, "update_epochs": 11.0, "max_grad_norm": 1.5, "clip_coef": 0.45}
    assert tune.param_flags("spo", params) == [
        "--learning-rate", "0.0008", "--update-epochs", "11", "--max-grad-norm", "1.5", "--clip-coef", "0.45",
    ]  # fmt: skip
    assert tune.param_flags("spo", params, "tied")[-2:] == ["--value-learning-rate", "0.0008"]
    assert tune.best_command("spo", params, "fixed", ["--policy-hidden-sizes", "256", "256"]) == (
        "python spo.py --learning-rate 0.0008 --update-epochs 11 --max-grad-norm 1.5 --clip-coef 0.45"
        " --policy-hidden-sizes 256 256"
    )


# ---------------------------------------------------------------------------------------------------------
# Tiny real studies: one task, one seed, two iterations of two episodes
# ---------------------------------------------------------------------------------------------------------
@needs_optuna
def test_study_completes_resumes_and_keeps_its_objective(tmp_path):
    storage = tmp_path / "study"
    proc = run_tune("--algo", "ppo_baseline", "--trials", 2, "--storage", storage, "--sampler-seed", 0, *TINY)
    study = load(storage, "ppo_baseline")
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    for t in trials:  # each trial's runs are ordinary run folders, and its value is the objective of them
        run_dir = storage / "ppo_baseline" / f"trial_{t.number:04d}" / "InvertedPendulum-v5__ppo_baseline__1"
        assert json.loads((run_dir / "result.json").read_text())["completed"] is True
        config = json.loads((run_dir / "config.json").read_text())
        assert config["args"]["update_epochs"] == int(t.params["update_epochs"])  # the trial's values were run
        for name in ("learning_rate", "max_grad_norm"):
            assert config["args"][name] == t.params[name], name  # passed on as repr(float): exactly
        assert t.value == pytest.approx(expected_score(run_dir, 2, 0.0, 1000.0))
        for name in ("learning_rate", "update_epochs", "max_grad_norm"):
            assert name in t.params
    assert "| trial | state | score |" in proc.stdout and "python ppo_baseline.py --learning-rate" in proc.stdout
    assert trials[0].params != trials[1].params

    # Re-running with a larger budget continues the same study; the first two trials stay as they were.
    run_tune("--algo", "ppo_baseline", "--trials", 3, "--storage", storage, "--sampler-seed", 0, *TINY)
    again = load(storage, "ppo_baseline").get_trials()
    assert [t.state for t in again] == [TrialState.COMPLETE] * 3
    assert [(t.params, t.value) for t in again[:2]] == [(t.params, t.value) for t in trials]
    assert again[2].params not in [t.params for t in trials]  # the sampler did not replay its first draws

    # The same budget again: nothing to do, no new trial.
    run_tune("--algo", "ppo_baseline", "--trials", 3, "--storage", storage, *TINY)
    assert len(load(storage, "ppo_baseline").get_trials()) == 3

    # A worker with another objective (other seeds) is refused before it runs anything.
    bad = run_tune("--algo", "ppo_baseline", "--trials", 4, "--storage", storage, *TINY, "--seeds", "2", check=False)
    assert bad.returncode != 0 and "seeds" in bad.stderr
    assert len(load(storage, "ppo_baseline").get_trials()) == 3

    report = run_tune("--algo", "ppo_baseline", "--storage", storage, "--report").stdout
    assert report.count("| COMPLETE |") == 3 and "best: trial" in report


@needs_optuna
def test_a_failed_run_fails_its_trial_and_the_study_goes_on(tmp_path):
    storage = tmp_path / "study"
    # Trial 0 is enqueued with a learning rate that turns the policy loss into NaN at once (a real crash of
    # the script: result.json says completed: false); trial 1, enqueued with Table 5's values, completes.
    nan_params = "learning_rate=1e6,update_epochs=4"
    table_5 = "learning_rate=8e-4,update_epochs=11,max_grad_norm=1.5,clip_coef=0.45"
    args = ["--algo", "spo", "--trials", 2, "--storage", storage, "--enqueue", nan_params, "--enqueue", table_5]
    args += TINY
    if not (ROOT / "spo.py").exists():
        pytest.skip("spo.py does not exist yet")
    proc = run_tune(*args, "--", "--lr-warmup-iterations", 0)
    trials = load(storage, "spo").get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE], proc.stdout
    assert trials[1].params == {"learning_rate": 8e-4, "update_epochs": 11, "max_grad_norm": 1.5, "clip_coef": 0.45}
    assert trials[0].params["learning_rate"] == 1e6
    assert "nan" in trials[0].user_attrs["fail_reason"]
    run_dir = storage / "spo" / "trial_0000" / "InvertedPendulum-v5__spo__1"
    assert json.loads((run_dir / "result.json").read_text())["completed"] is False
    assert "| FAIL |" in proc.stdout and "best: trial 1" in proc.stdout
    # The failed trial counts towards the budget and is not enqueued again by the same command.
    run_tune(*args, "--", "--lr-warmup-iterations", 0)
    assert len(load(storage, "spo").get_trials()) == 2


# ---------------------------------------------------------------------------------------------------------
# Workers that die, and workers that share a storage
# ---------------------------------------------------------------------------------------------------------
@needs_optuna
def test_a_stale_trial_is_failed_once_and_queued_again(tmp_path):
    storage = tune.open_storage(str(tmp_path / "study"))
    study = optuna.create_study(study_name="s", storage=storage, direction="maximize")
    dead = study.ask(tune.distributions("spo"))  # a worker that was killed: RUNNING, no heartbeat since
    dead.set_user_attr("run_group", "trial_0000")
    alive = study.ask(tune.distributions("spo"))
    study._storage.set_trial_system_attr(alive._trial_id, tune.HEARTBEAT_KEY, 1e18)  # beating (in the future)
    tune.reclaim_stale(study, stale_after=0.0)
    tune.reclaim_stale(study, stale_after=0.0)  # a second worker looking at the same moment changes nothing
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.RUNNING, TrialState.WAITING]
    assert trials[2].user_attrs == {"run_group": "trial_0000", "retry_of": 0}  # same run folders: no run redone
    assert tune.counted_trials(study) == 1  # the running one; the requeued failure does not use up the budget
    again = study.ask(tune.distributions("spo"))
    assert again.number == 2 and again.params == trials[0].params


WORKER = textwrap.dedent(
    """
    import sys, optuna
    sys.path.insert(0, sys.argv[3])
    import tune
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name="s", storage=tune.open_storage(sys.argv[1]), load_if_exists=True,
                                sampler=optuna.samplers.RandomSampler())
    for _ in range(int(sys.argv[2])):
        trial = study.ask(tune.distributions("spo"))
        study.tell(trial, trial.params["learning_rate"])
    """
)


@needs_optuna
@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_storage_shared_by_concurrent_processes(tmp_path, kind):
    """Three processes asking and telling at once: no trial lost, none numbered twice, all complete."""
    spec = str(tmp_path / "journal") if kind == "journal" else f"sqlite:///{tmp_path / 'study.db'}"
    workers, per_worker = 3, 8
    procs = [
        subprocess.Popen([sys.executable, "-c", WORKER, spec, str(per_worker), str(ROOT / "scripts")], cwd=tmp_path)
        for _ in range(workers)
    ]
    assert [p.wait(timeout=300) for p in procs] == [0] * workers
    trials = load(spec, "s").get_trials()
    assert len(trials) == workers * per_worker
    assert sorted(t.number for t in trials) == list(range(workers * per_worker))
    assert all(t.state == TrialState.COMPLETE and t.value == t.params["learning_rate"] for t in trials)


@needs_optuna
def test_sigterm_stops_the_runs_and_requeues_the_trial(tmp_path):
    """SIGTERM to tune.py (a SLURM time limit) while a trial's run trains: the run's folder says completed: false,
    the trial is failed with the reason, and a waiting trial holds its parameters and its run folders."""
    storage = tmp_path / "study"
    cmd = [sys.executable, str(TUNE), "--algo", "ppo_baseline", "--trials", "1", "--storage", str(storage),
           "--sampler-seed", "0", *TINY[:-4], "--num-iterations", "100000", "--num-envs", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    run_dir = storage / "ppo_baseline" / "trial_0000" / "InvertedPendulum-v5__ppo_baseline__1"
    try:
        deadline = time.time() + 180
        while not ((run_dir / "metrics.csv").exists() and (run_dir / "metrics.csv").read_text().count("\n") >= 2):
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0 and "interrupted; failed, and its parameters queued again" in stdout, stdout + stderr
    result = json.loads((run_dir / "result.json").read_text())
    assert result["completed"] is False and result["error"].startswith("interrupted"), result
    trials = load(storage, "ppo_baseline").get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.WAITING], trials
    assert trials[0].user_attrs["requeued"] == "interrupted (Ctrl-C or SIGTERM)"
    assert trials[1].user_attrs["run_group"] == "trial_0000"  # the same run folders: resumed, not redone
    again = load(storage, "ppo_baseline").ask(tune.distributions("ppo_baseline"))
    assert again.number == 1 and again.params == trials[0].params


def test_a_dm_control_spelling_finds_its_run_folder(tmp_path):
    """Issue 11, defect 4: `dm_control/cartpole-balance-v0` runs into cartpole-balance__..., and tune.py looks
    there (it looked for dm_control_cartpole-balance-v0__... and failed with "exit status 0")."""
    value = tune.run_one("ppo_baseline", "dm_control/cartpole-balance-v0", 1, str(tmp_path),
                         ["--num-envs", "2", "--num-iterations", "1"])  # fmt: skip
    assert (tmp_path / "cartpole-balance__ppo_baseline__1" / "result.json").exists() and math.isfinite(value)
