"""A small sweep (6 tiny runs, 2 at a time) under random kill -9s: of a training process, of a run_one.sh and of
the sweep itself, at random moments, three times; then the sweep is re-run until it says done. Every run ends
complete, and each metrics.csv equals that of the same sweep run without faults, timing columns apart."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import ROOT, TIMING_COLUMNS, read_json, read_metrics

ENV = {**os.environ, "PYTHON": sys.executable, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
RUN = ["--num-envs", "2", "--num-iterations", "6", "--checkpoint-every", "2"]
NAMES = [f"cartpole-balance__ppo_baseline__{seed}" for seed in range(1, 7)]


def sweep(out):
    cmd = [str(ROOT / "scripts" / "sweep.sh"), "--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "6",
           "--jobs", "2", "--output-dir", str(out), "--", *RUN]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip


def pids(*needles):
    """Processes whose command line holds every needle."""
    found = []
    for pid in map(int, filter(str.isdigit, os.listdir("/proc"))):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmdline = f.read().replace(b"\0", b" ")
        except OSError:
            continue
        if all(n.encode() in cmdline for n in needles):
            found.append(pid)
    return found


def strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_random_kill_9s_then_reruns_complete_every_run_as_without_faults(tmp_path):
    clean = sweep(tmp_path / "clean")
    assert clean.wait(timeout=1200) == 0, clean.communicate()[0]
    rng, out, tried = random.Random(2026), tmp_path / "faulty", []
    for victim in ("python", "run_one", "sweep"):
        proc = sweep(out)
        time.sleep(rng.uniform(1.0, 8.0))
        if victim == "sweep":
            targets = [proc.pid]  # the sweep itself; its runs go on as orphans, which the reruns wait out
        elif victim == "python":
            targets = pids("ppo_baseline.py", str(out))
        else:
            targets = pids("run_one.sh", str(out))
        if targets:
            os.kill(rng.choice(targets), signal.SIGKILL)
        tried.append((victim, bool(targets)))
        proc.communicate(timeout=1200)
    for _ in range(30):  # until the sweep says every run is completed (orphans of the killed sweep may hold some)
        proc = sweep(out)
        output = proc.communicate(timeout=1200)[0]
        if proc.returncode == 0:
            break
        time.sleep(2)
    assert proc.returncode == 0, (tried, output)
    assert any(hit for _, hit in tried), tried  # at least one kill found its target
    for name in NAMES:
        assert read_json(out / name / "result.json")["completed"] is True, name
        assert strip(read_metrics(out / name)) == strip(read_metrics(tmp_path / "clean" / name)), name
