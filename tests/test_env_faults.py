"""NaN or inf from the environment is caught at the step that produced it: the run stops with one line naming the
env, its step and whether the reward or the observation was not finite, before the value reaches the observation
normaliser or the batch; the last checkpoint stays the last good one and the run resumes from it."""

import math

import pytest
import torch
from conftest import read_json, read_metrics
from test_resume import popen

# The env's step returns NaN (or inf) as its reward or in its observation at step 5 of env 1's second episode (its
# third reset: main seeds the envs with one)
FAULTY_ENV = """
import runpy, sys
import numpy as np
import common.envs
what, value = sys.argv[1], float(sys.argv[2])
sys.argv = sys.argv[3:]
real_step, real_reset = common.envs.DMCEnv.step, common.envs.DMCEnv.reset
def reset(self, **kw):
    self.count = getattr(self, "count", 0) + 1
    self.t = 0
    return real_reset(self, **kw)
def step(self, action):
    obs, reward, term, trunc, info = real_step(self, action)
    self.t += 1
    if self.count == 3 and self.t == 5 and getattr(self, "index", None) == 1:
        if what == "reward":
            reward = value
        else:
            obs = obs.copy()
            obs[2] = value
    return obs, reward, term, trunc, info
common.envs.DMCEnv.step, common.envs.DMCEnv.reset = step, reset
real_make = common.envs.make_vec_env
def make_vec_env(*a, **k):
    envs = real_make(*a, **k)
    for i, env in enumerate(envs.envs):
        env.unwrapped.index = i
    return envs
common.make_vec_env = make_vec_env
runpy.run_path(sys.argv[0], run_name="__main__")
"""


@pytest.mark.parametrize("what,value", [("reward", math.nan), ("observation", math.nan), ("observation", math.inf)])
def test_a_non_finite_env_output_stops_the_run_at_its_step(runs_dir, what, value):
    argv = ["--env-id", "cartpole-balance", "--num-envs", "2", "--num-iterations", "3", "--checkpoint-every", "1",
            "--quiet", "--output-dir", runs_dir, "--run-name", "r"]  # fmt: skip
    proc = popen("ppo_baseline.py", *argv, wrapper=("-c", FAULTY_ENV, what, str(value)))
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 1, stderr
    lines = [line for line in stderr.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert f"env 1 (cartpole-balance) returned a non-finite {what} ({value})" in lines[0]
    assert "at step 5 of its episode" in lines[0] and "at iteration 2" in lines[0]  # during the second batch
    folder = runs_dir / "r"
    result = read_json(folder / "result.json")
    assert result["completed"] is False and f"non-finite {what}" in result["error"]
    assert len(read_metrics(folder)) == 1  # the first batch's row; nothing of the second
    saved = torch.load(folder / "checkpoint.pt", weights_only=True)
    assert saved["iteration"] == 1  # the last good checkpoint
    stats = saved["state"]["obs_rms"]
    assert all(torch.isfinite(v).all() for v in stats.values() if isinstance(v, torch.Tensor))  # not in the normaliser
