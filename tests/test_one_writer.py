"""One writer per run folder (common/lock.py): while a run holds its folder's .lock, a second process started on
that folder, with --resume or --overwrite, by hand or through scripts/run_one.sh, stops at once with one line
naming the folder and the holder's pid, exit status 75, and changes nothing; the first run ends as if alone. A
kill -9 leaves no stale lock."""

import os
import signal
import subprocess
import sys
import time

from conftest import ROOT, TIMING_COLUMNS, read_json, read_metrics, run_script
from test_resume import popen, rows_logged

# cartpole-balance, 2 envs: long enough (40 iterations) to be running while the second process starts
LONG = ["--env-id", "cartpole-balance", "--num-envs", "2", "--num-iterations", "40", "--checkpoint-every", "1",
        "--quiet"]  # fmt: skip


def start_holder(runs_dir, name="dual", seed=7):
    """A run that holds runs_dir/name, once it has logged a row and written a checkpoint."""
    proc = popen("ppo_baseline.py", *LONG, "--seed", seed, "--output-dir", runs_dir, "--run-name", name)
    deadline = time.time() + 300
    while not (rows_logged(runs_dir / name) >= 1 and (runs_dir / name / "checkpoint.pt").exists()):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    return proc


def snapshot(folder):
    """The files of the folder and config.json's bytes: what a second writer would change first (metrics.csv and the
    checkpoint move on as the holder runs)."""
    return sorted(p.name for p in folder.iterdir() if not p.name.endswith(".tmp")), (
        folder / "config.json"
    ).read_bytes()


def test_a_second_resume_or_overwrite_on_a_running_folder_is_refused(runs_dir):
    folder = runs_dir / "dual"
    holder = start_holder(runs_dir)
    try:
        before = snapshot(folder)
        for flag, seed in (("--resume", 7), ("--overwrite", 8)):
            proc = run_script("ppo_baseline.py", *LONG, "--seed", seed, "--output-dir", runs_dir, "--run-name", "dual",
                              flag, check=False)  # fmt: skip
            assert proc.returncode == 75, proc.stderr
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and str(folder) in lines[0] and f"process {holder.pid}" in lines[0], lines
            assert snapshot(folder) == before and holder.poll() is None
    finally:
        holder.communicate(timeout=600)
    assert holder.returncode == 0
    result, config = read_json(folder / "result.json"), read_json(folder / "config.json")
    assert result["completed"] and result["seed"] == 7 and config["args"]["seed"] == 7 and "resumes" not in config
    assert len(read_metrics(folder)) == 40 and len(list(folder.glob("events.out.tfevents.*"))) == 1
    run_script("ppo_baseline.py", *LONG, "--seed", 7, "--output-dir", runs_dir, "--run-name", "alone")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]  # noqa: E731
    assert strip(read_metrics(folder)) == strip(read_metrics(runs_dir / "alone"))  # as if it had been alone


def test_run_one_reports_busy_for_a_folder_held_outside_the_sweep(runs_dir):
    holder = start_holder(runs_dir, name="cartpole-balance__ppo_baseline__7")
    try:
        proc = subprocess.run(["bash", str(ROOT / "scripts" / "run_one.sh"), "ppo_baseline", "cartpole-balance", "7",
                               str(runs_dir), "--num-envs", "2", "--num-iterations", "40"],
                              capture_output=True, text=True, timeout=300,
                              env={**os.environ, "PYTHON": sys.executable})  # fmt: skip
        assert proc.returncode == 75 and proc.stdout.startswith("busy cartpole-balance__ppo_baseline__7"), proc.stdout
        assert holder.poll() is None
    finally:
        holder.communicate(timeout=600)
    assert (
        holder.returncode == 0
        and read_json(runs_dir / "cartpole-balance__ppo_baseline__7" / "result.json")["completed"]
    )


def test_kill_9_leaves_no_stale_lock(runs_dir):
    holder = start_holder(runs_dir)
    holder.send_signal(signal.SIGKILL)
    holder.communicate(timeout=60)
    short = ["--env-id", "cartpole-balance", "--num-envs", "2", "--num-iterations", "2", "--quiet"]
    proc = run_script("ppo_baseline.py", *short, "--seed", 7, "--output-dir", runs_dir, "--run-name", "dual",
                      "--overwrite", check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
