"""Two interrupts in a row, as on a SLURM time limit: SLURM sends SIGTERM to every process of the step (the script
and run_one.sh), and run_one.sh then forwards a SIGINT to the script. The second interrupt can land while the first
is being handled; result.json must still be written, with completed: false."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT, read_json, read_metrics

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHON": sys.executable}
RUN = ["--env-id", "InvertedPendulum-v5", "--num-envs", "2", "--num-iterations", "100000"]


def wait_for_rows(run_dir, proc, rows=2, timeout=120):
    deadline = time.time() + timeout
    while not ((run_dir / "metrics.csv").exists() and len(read_metrics(run_dir)) >= rows):
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)


def children(pid):
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


@pytest.mark.parametrize("gap", [0.0, 0.0, 0.001])
def test_sigterm_then_sigint_to_the_script_still_writes_result_json(tmp_path, gap):
    """Both signals straight to the script, `gap` seconds apart (0: back to back, the second usually lands while the
    first's KeyboardInterrupt is being handled: before the fix result.json was lost in about half of the runs)."""
    cmd = [
        sys.executable,
        str(ROOT / "ppo_trajkl.py"),
        *RUN,
        "--quiet",
        "--output-dir",
        str(tmp_path),
        "--run-name",
        "r",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        wait_for_rows(tmp_path / "r", proc)
        proc.send_signal(signal.SIGTERM)
        time.sleep(gap)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (tmp_path / "r" / "result.json").exists(), stderr
    result = read_json(tmp_path / "r" / "result.json")
    assert result["completed"] is False and result["error"].startswith("interrupted at iteration"), result
    assert proc.returncode == 130, stderr
    assert result["iterations"] == len(read_metrics(tmp_path / "r"))


@pytest.mark.parametrize("trial", range(1))
def test_slurm_time_limit_through_run_one(tmp_path, trial):
    """SIGTERM to run_one.sh and to its python at once (what SLURM does to a step); run_one.sh's trap forwards a
    SIGINT. The run folder says completed: false, exit_code 130, and run_one.sh reports the run as not done."""
    out, name = tmp_path / "sweep", "InvertedPendulum-v5__ppo_trajkl__1"
    cmd = [str(ROOT / "scripts" / "run_one.sh"), "ppo_trajkl", "InvertedPendulum-v5", "1", str(out),
           "--num-envs", "2", "--num-iterations", "100000"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        wait_for_rows(out / name, proc)
        (python,) = children(proc.pid)
        os.kill(python, signal.SIGTERM)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    run_dir = out / name
    assert (run_dir / "result.json").exists(), (stdout, stderr, (run_dir / "run.log").read_text()[-2000:])
    result = json.loads((run_dir / "result.json").read_text())
    assert result["completed"] is False and result["error"].startswith("interrupted at iteration"), result
    assert (run_dir / "exit_code").read_text().strip() == "130"
    assert proc.returncode == 1 and f"FAILED {name}" in stdout, stdout
    with pytest.raises(ProcessLookupError):
        os.kill(python, 0)  # no python left behind


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_the_run_folder_is_set_up_still_writes_result_json(tmp_path, monkeypatch, sig):
    """A SIGTERM or SIGINT that lands inside RunLogger() (metrics.csv is there: a sweep's Ctrl-C can come now) stops
    the run at its first iteration, inside the training loop's `with`, so result.json says completed: false. Raised
    in the constructor, it skipped __exit__ and left no result.json (a sweep test's Ctrl-C hit that once)."""
    import common.run
    import ppo_baseline
    from common import signals

    real_progress = common.run.Progress

    def progress_hit_by_a_signal(*a, **kw):  # the last step of the setup, after metrics.csv is created
        assert (tmp_path / "r" / "metrics.csv").exists()
        signal.raise_signal(sig)  # the handler runs at once: before the fix, a KeyboardInterrupt out of RunLogger()
        return real_progress(*a, **kw)

    monkeypatch.setattr(common.run, "Progress", progress_hit_by_a_signal)
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    args = ppo_baseline.Args(env_id="cartpole-balance", output_dir=str(tmp_path), run_name="r", quiet=True)
    trained = []
    try:
        with pytest.raises(SystemExit) as stop:
            with common.RunLogger(args, ppo_baseline.__file__) as run:
                for iteration in run.iterations(3):
                    trained.append(iteration)
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
        signals.take()
    assert stop.value.code == 130 and trained == []
    result = read_json(tmp_path / "r" / "result.json")
    assert result["completed"] is False and result["iterations"] == 0, result
    assert result["error"] == f"interrupted at iteration 0 ({signal.Signals(sig).name})", result


def test_a_signal_then_a_failed_setup_leaves_no_stop_behind(tmp_path, monkeypatch):
    """A signal recorded while the run folder is set up, then an error in the setup (a bad checkpoint, say): the
    error leaves RunLogger(); the next RunLogger in the process (pytest's, a notebook's) runs to its end instead of
    stopping at once on the earlier run's signal."""
    import common.run
    import ppo_baseline
    from common import signals

    def write_config_hit_by_a_signal_then_failing(*a, **kw):
        signal.raise_signal(signal.SIGTERM)
        raise ValueError("no such checkpoint")

    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        with monkeypatch.context() as m:
            m.setattr(common.run, "write_config", write_config_hit_by_a_signal_then_failing)
            args = ppo_baseline.Args(env_id="cartpole-balance", output_dir=str(tmp_path), run_name="a", quiet=True)
            with pytest.raises(ValueError, match="no such checkpoint"):
                common.RunLogger(args, ppo_baseline.__file__)
        args = ppo_baseline.Args(env_id="cartpole-balance", output_dir=str(tmp_path), run_name="b", quiet=True)
        with common.RunLogger(args, ppo_baseline.__file__) as run:
            for iteration in run.iterations(2):
                run.log({"iteration": iteration, "global_step": 2000 * iteration, "return_mean": 1.0,
                         "policy_steps": 3, "kl_traj": 0.5, "sps": 1000.0})  # fmt: skip
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
        signals.take()
    assert read_json(tmp_path / "b" / "result.json")["completed"] is True
