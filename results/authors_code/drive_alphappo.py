"""Run the authors' AlphaPPO (rbouftini/adappo at 527d3cc) on cheetah-run as their run.py does, with Table 5's
values (13 epochs, alpha 2.5, beta 0.45, lr 1e-4, max grad norm 0.1), for one seed, printing each iteration's mean
training return, then the final score (mean of the last 15% of iterations, as ours).

From a checkout of that commit, with gymnasium, shimmy, dm_control and pygame installed, and a folder STUB holding
an empty wandb.py (run.py imports wandb):

    PYTHONPATH=STUB:. python drive_alphappo.py 400 1 > alphappo_cheetah-run_seed1.log
"""

import sys

import gymnasium as gym
import numpy as np
import shimmy
import torch
from algo import alphappo
from run import make_wrapped_env

gym.register_envs(shimmy)
iters, seed = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(1)
envs = gym.vector.SyncVectorEnv([make_wrapped_env("dm_control/cheetah-run-v0") for _ in range(16)])
envs.reset(seed=[seed + i for i in range(16)])  # as run.py
torch.manual_seed(seed)
agent, policy, value = alphappo.create_agent(envs, 13, 2.5, 0.45, 1e-4, 0.1)
rewards = agent.train(episodes=iters, num_envs=16)
last = rewards[-max(1, round(0.15 * iters)) :]
print(f"final score (mean of the last 15% of iterations): {np.mean(last):.2f}", flush=True)
