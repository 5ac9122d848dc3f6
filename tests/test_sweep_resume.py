"""A sweep whose run is killed mid-way (kill -9 of its python, as the OOM killer does) and re-run resumes the run
from its checkpoint instead of starting it again: the iterations run in total, counted in the TensorBoard event
files of both attempts, are those of the first attempt plus the rest after the checkpoint. A sweep stopped on one
machine and carried to another by collect_results.sh --in-progress finishes there."""

import glob
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import ROOT, TIMING_COLUMNS, read_json, read_metrics, run_script

ENV = {**os.environ, "PYTHON": sys.executable, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
ITERATIONS, EVERY = 12, 2  # killed after 3 rows: 9 iterations of slack on a loaded machine
RUN = ["--num-envs", "2", "--num-iterations", ITERATIONS, "--checkpoint-every", EVERY]
NAME = "cartpole-balance__ppo_baseline__1"


def sweep(out):
    cmd = [str(ROOT / "scripts" / "sweep.sh"), "--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "1",
           "--jobs", "1", "--output-dir", str(out), "--", *map(str, RUN)]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def iterations_run(folder):
    """Iterations logged over every attempt: one charts/episodic_return event each, in the raw event files."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    count = 0
    for path in glob.glob(str(folder / "events.out.tfevents.*")):
        for event in EventFileLoader(path).Load():
            count += sum(v.tag == "charts/episodic_return" for v in event.summary.value)
    return count


def python_of(folder):
    """The pid of the run's python process: the one whose command line has the run's script, output folder and
    run name. The name alone is not enough: other tests (the SLURM requeue) run the same name beside this one."""
    for pid in map(int, filter(str.isdigit, os.listdir("/proc"))):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmdline = f.read().split(b"\0")
        except OSError:
            continue
        mine = folder.name.encode() in cmdline and str(folder.parent).encode() in cmdline
        if mine and any(a.endswith(b"ppo_baseline.py") for a in cmdline):
            return pid
    raise AssertionError(f"no python process for {folder}")


def test_a_killed_run_is_resumed_by_the_next_sweep(tmp_path):
    out, folder = tmp_path / "sweep", tmp_path / "sweep" / NAME
    proc = sweep(out)
    deadline = time.time() + 300
    while not ((folder / "checkpoint.json").exists() and len(read_metrics(folder)) > EVERY):
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)
    os.kill(python_of(folder), signal.SIGKILL)
    first_output = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0 and "FAILED" in first_output
    killed_at, checkpoint = len(read_metrics(folder)), read_json(folder / "checkpoint.json")["iteration"]

    proc = sweep(out)
    output = proc.communicate(timeout=600)[0]
    assert proc.returncode == 0, output
    assert read_json(folder / "result.json")["completed"] is True and len(read_metrics(folder)) == ITERATIONS
    assert iterations_run(folder) == killed_at + ITERATIONS - checkpoint < killed_at + ITERATIONS, output
    assert_uninterrupted(folder, tmp_path)


def assert_uninterrupted(folder, tmp_path):
    """The run in `folder` is the same run uninterrupted, bit for bit (timing apart)."""
    run_script("ppo_baseline.py", "--env-id", "cartpole-balance", "--seed", "1", *RUN, "--quiet", "--threads", "1",
               "--output-dir", tmp_path / "full", "--run-name", "full")  # fmt: skip
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]  # noqa: E731
    assert strip(read_metrics(folder)) == strip(read_metrics(tmp_path / "full" / "full"))


def collect(runs, results, wip):
    cmd = ["bash", str(ROOT / "scripts" / "collect_results.sh"), "--in-progress", str(wip), str(runs), str(results)]
    proc = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_a_sweep_stopped_here_and_carried_by_collect_results_finishes_in_another_folder(tmp_path):
    out, results, wip = tmp_path / "here", tmp_path / "results", tmp_path / "in_progress"
    proc = sweep(out)
    deadline = time.time() + 300
    while not ((out / NAME / "checkpoint.json").exists() and len(read_metrics(out / NAME)) > EVERY):
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.terminate()  # the sweep stops its run, which checkpoints its last iteration
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    stopped_at = read_json(out / NAME / "checkpoint.json")["iteration"]
    assert "no tables made" in collect(out, results, wip)
    carried = wip / NAME
    assert {p.name for p in carried.iterdir()} == {"config.json", "result.json", "metrics.csv", "checkpoint.pt",
                                                   "checkpoint.json", "run.log"}  # fmt: skip
    shutil.rmtree(out)  # nothing is left on the first machine

    there = tmp_path / "there"
    shutil.copytree(wip, there)
    proc = sweep(there)
    output = proc.communicate(timeout=600)[0]
    assert proc.returncode == 0, output
    assert f"resumed at iteration {stopped_at}" in (there / NAME / "run.log").read_text()
    assert read_json(there / NAME / "result.json")["completed"] is True
    assert_uninterrupted(there / NAME, tmp_path)
    collect(there, results, wip)  # the completed run leaves in_progress for the results, and the tables are made
    assert not carried.exists() and not (results / "runs" / NAME / "checkpoint.pt").exists()
    assert sorted(p.name for p in (results / "runs" / NAME).iterdir()) == ["config.json", "metrics.csv", "result.json"]
    assert "| cartpole-balance |" in (results / "analysis" / "table.md").read_text()
