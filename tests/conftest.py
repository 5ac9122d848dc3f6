"""Shared helpers: run a script as a user would (a subprocess from the repository root)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMING_COLUMNS = {"sps", "rollout_s", "update_s"}
DOCUMENTED_COLUMNS = [
    "iteration", "global_step", "return_mean", "return_min", "return_max", "policy_steps", "kl_traj", "kl_state",
    "clip_frac", "policy_loss", "value_loss", "explained_variance", "learning_rate", "sps", "rollout_s", "update_s",
]  # fmt: skip
ALGOS = ["ppo_trajkl", "ppo_baseline", "espo", "trpo", "tr_ppo_rb", "spo", "rpo", "alphappo", "spu"]  # the nine scripts
TINY = ["--env-id", "cartpole-balance", "--num-envs", "2", "--num-iterations", "2", "--quiet"]
# The learning checks: InvertedPendulum-v5 (one of the paper's tuning tasks; it terminates early while the pole falls,
# so it also exercises padded, masked trajectories), N = 8, no warm-up, the normaliser shared by the N envs. Per env
# (the authors' code, the default), each env's statistics come from its own few short episodes and learning at this
# budget is slow and erratic: ppo_trajkl, mean return over iterations 23-25, seeds 1-6: 42, 143, 51, 97, 48, 15 per
# env against 969 and 830 (seeds 1-2) shared. The default is shown learning at the paper's scale in results/.
# A run's numbers depend on the machine (a matmul's rounding does, and a run amplifies it like another seed), so
# each floor keeps a margin of 2x or more below the seeds measured; a random policy stays near 10.
LEARNING_ARGS = [
    "--env-id", "InvertedPendulum-v5", "--num-envs", "8", "--lr-warmup-iterations", "0", "--obs-norm", "shared",
]  # fmt: skip


def run_script(script, *args, check=True, timeout=600):
    """Run `python script args...` in the repository root; returns the CompletedProcess."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / script), *map(str, args)],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env,
    )  # fmt: skip
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} {args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def read_metrics(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def read_json(path):
    with open(path) as f:
        return json.load(f)


@pytest.fixture
def runs_dir(tmp_path):
    return tmp_path / "runs"
