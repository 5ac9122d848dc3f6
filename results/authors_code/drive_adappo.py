"""Run the authors' trajectory-KL PPO (algo/adappo.py of rbouftini/adappo at 527d3cc) on one DMC task as their
run.py does (delta 10, clip epsilon 0.15, lr 3e-4; 16 envs seeded seed + i; one thread), counting K, the policy
optimiser's steps per batch, and writing one row per iteration to OUT/metrics.csv (iteration, return, K, seconds).

It checkpoints after every iteration (networks, optimisers, torch's RNG, each env's task RNG and observation
normaliser) and, started again with the same arguments, continues from the checkpoint, so a run can outlast a
session. Each iteration is one call of their `agent.train(episodes=1)`: their learning-rate schedule is constant
at these arguments (warmup 1, warmdown 0), so this is their training loop, one iteration at a time.

From a checkout of that commit, with gymnasium, shimmy, dm_control, packaging and pygame installed, and a
folder STUB holding an empty wandb.py (run.py imports wandb):

    MUJOCO_GL=egl PYTHONPATH=STUB:. python drive_adappo.py cheetah-run 400 1 OUT
"""

import csv
import os
import sys
import time

import gymnasium as gym
import numpy as np
import shimmy
import torch
from algo import adappo
from gymnasium.wrappers import NormalizeObservation
from run import make_wrapped_env

task, iters, seed, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
os.makedirs(out, exist_ok=True)
ckpt_path = os.path.join(out, "checkpoint.pt")
gym.register_envs(shimmy)
torch.set_num_threads(1)
envs = gym.vector.SyncVectorEnv([make_wrapped_env(f"dm_control/{task}-v0") for _ in range(16)])
envs.reset(seed=[seed + i for i in range(16)])  # as run.py
torch.manual_seed(seed)
agent, policy, value = adappo.create_agent(envs, 10, 0.15, 3e-4, 1.0)


def normaliser(env):  # the env's NormalizeObservation wrapper
    while not isinstance(env, NormalizeObservation):
        env = env.env
    return env


steps = [0]  # policy optimiser steps in this update
step = agent.optimizer_policy.step


def counted_step(*a, **kw):
    steps[0] += 1
    return step(*a, **kw)


agent.optimizer_policy.step = counted_step

rows = []
if os.path.exists(ckpt_path):
    ck = torch.load(ckpt_path, weights_only=False)
    rows = ck["rows"]
    policy.load_state_dict(ck["policy"])
    value.load_state_dict(ck["value"])
    agent.optimizer_policy.load_state_dict(ck["optimizer_policy"])
    agent.optimizer_value.load_state_dict(ck["optimizer_value"])
    torch.set_rng_state(ck["torch_rng"])
    for env, (rng, mean, var, count) in zip(envs.envs, ck["envs"]):
        env.unwrapped.np_random.set_state(rng)
        rms = normaliser(env).obs_rms
        rms.mean, rms.var, rms.count = mean, var, count
    print(f"resumed at iteration {len(rows)}", flush=True)

while len(rows) < iters:
    steps[0] = 0
    t0 = time.time()
    ret = agent.train(episodes=1, num_envs=16)[0]
    rows.append((len(rows) + 1, float(ret), steps[0], time.time() - t0))
    print(f"iteration {rows[-1][0]}: return {ret:.2f}, K {steps[0]}, {rows[-1][3]:.1f} s", flush=True)
    state = []
    for env in envs.envs:
        rms = normaliser(env).obs_rms
        state.append((env.unwrapped.np_random.get_state(), rms.mean, rms.var, rms.count))
    ck = {
        "rows": rows,
        "policy": policy.state_dict(),
        "value": value.state_dict(),
        "optimizer_policy": agent.optimizer_policy.state_dict(),
        "optimizer_value": agent.optimizer_value.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "envs": state,
    }
    torch.save(ck, ckpt_path + ".tmp")
    os.replace(ckpt_path + ".tmp", ckpt_path)
    with open(os.path.join(out, "metrics.csv.tmp"), "w", newline="") as f:
        csv.writer(f).writerows([("iteration", "return", "K", "seconds"), *rows])
    os.replace(os.path.join(out, "metrics.csv.tmp"), os.path.join(out, "metrics.csv"))

last = [r[1] for r in rows[-max(1, round(0.15 * iters)) :]]
print(f"final score (mean return of the last 15% of iterations): {np.mean(last):.2f}", flush=True)
print(f"mean K: {np.mean([r[2] for r in rows]):.1f}", flush=True)
