"""How far --bf16 moves a saved policy's log-probs from fp32: one batch of 16 episodes of its own sampled
actions (seed 123), each row's log-prob computed in fp32 and through the fast path's bf16 forward, and the ratio
r = exp(logp_bf16 - logp_fp32). An update that evaluates pi_theta in bf16 sees this rounding as noise in its
ratios. Usage: python results/table2/bf16_ratio_noise.py RUN_DIR... (run folders with model.pt)."""

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import common  # noqa: E402
from common.evaluation import load_agent  # noqa: E402
from common.fast import fast_forward  # noqa: E402

torch.set_num_threads(1)


def logp(mean, std, act):
    return torch.distributions.Normal(mean, std).log_prob(act).sum(-1)


for run_dir in sys.argv[1:]:
    agent, obs_rms, config = load_agent(run_dir)
    env_id = config["args"]["env_id"]
    envs = common.make_vec_env(env_id, 16)
    obs, _ = envs.reset(seed=123)
    rng = np.random.default_rng(0)
    rows, acts = [], []
    for _ in range(1000):  # one episode of each env (DMC: 1000 steps)
        o = torch.as_tensor(obs_rms.normalize(obs), dtype=torch.float32)
        mean, std = agent.policy(o)
        a = (mean + std * torch.as_tensor(rng.standard_normal(mean.shape), dtype=torch.float32)).numpy()
        rows.append(o)
        acts.append(torch.as_tensor(a))
        obs, *_ = envs.step(np.clip(a, -1, 1))
    o, a = torch.cat(rows), torch.cat(acts)  # (16000, obs_dim), (16000, act_dim)
    m32, s32 = agent.policy(o)
    m16, s16 = fast_forward(agent.policy, bf16=True, compile_=False)(o)
    d = (logp(m16, s16, a) - logp(m32, s32, a)).double()  # log-ratio bf16 / fp32
    r = d.exp()
    rel = ((m16 - m32).abs() / m32.abs().clamp(min=1e-3)).median()
    print(
        f"{os.path.basename(run_dir.rstrip('/'))}: policy std {s32[0].mean():.3f} (min {s32[0].min():.3f}); "
        f"mean |action mean| {m32.abs().mean():.3f}; relative error of the mean {rel:.2e} (median); "
        f"log-ratio std {d.std():.4f}, |r - 1| mean {(r - 1).abs().mean():.4f}, p99 "
        f"{(r - 1).abs().quantile(0.99):.4f}, share |r - 1| > 0.2: {((r - 1).abs() > 0.2).double().mean():.4f}"
    )
