"""Where a cartpole-balance policy loses its reward: the factors of dm_control's reward, step by step.

    python results/cartpole_falls.py RUN_DIR [--episodes 4]

RUN_DIR is a cartpole-balance run folder with model.pt (a run trained with --eval-episodes N or --save-model).
Runs the episodes of its --eval-episodes evaluation (the mean action, statistics frozen, episode k reset with
seed + 1,000,000 + k, so the returns are eval.json's) and splits each step's reward into the four factors of
dm_control's Balance task (suite/cartpole.py, _get_reward): upright (1 + cos(pole angle)) / 2, centered
(1 + tolerance(cart position, margin 2)) / 2, small_control (4 + tolerance(action, margin 1, quadratic)) / 5 and
small_velocity (1 + tolerance(pole angular velocity, margin 5)) / 2. It prints their means, and per episode how
often the pole fell below horizontal and the cart reached the end of its rail (the slider's range is +-1.8).
"""

import argparse
import os
import sys

import numpy as np
import torch
from dm_control.utils import rewards

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import common  # noqa: E402
from common.envs import make_env  # noqa: E402
from common.run import EVAL_SEED_OFFSET  # noqa: E402

RAIL_END = 1.75  # "at the end of the rail": within 0.05 of the slider's limit of 1.8


def rising_edges(flags):
    """How many times a boolean series turns True (counting a True start)."""
    return int(flags[0]) + int((flags[1:] & ~flags[:-1]).sum())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="a cartpole-balance run folder with config.json and model.pt")
    parser.add_argument("--episodes", type=int, default=4, help="episodes of the evaluation to replay (default: 4)")
    opts = parser.parse_args()
    agent, obs_rms, config = common.load_agent(opts.run_dir, torch.load(f"{opts.run_dir}/model.pt", weights_only=True))
    if config["args"]["env_id"] != "cartpole-balance":
        raise SystemExit(f"error: {opts.run_dir} is a run on {config['args']['env_id']}, not cartpole-balance")
    obs_rms.frozen = True
    env = make_env("cartpole-balance")
    physics = env.unwrapped._env.physics
    names = ["reward", "upright", "centered", "small_control", "small_velocity"]
    per_step = []  # per episode: (1000, 5) rewards and factors, and (1000,) cart positions
    for k in range(opts.episodes):
        raw, _ = env.reset(seed=config["args"]["seed"] + EVAL_SEED_OFFSET + k)
        rows, carts, done = [], [], False
        while not done:
            with torch.no_grad():
                mean, _ = agent.policy(torch.from_numpy(obs_rms.normalize(raw[None].astype(np.float64))))  # (1, 1)
            action = np.clip(mean[0].numpy(), -1.0, 1.0)
            raw, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            cart, angular_vel = float(physics.cart_position()), float(physics.angular_vel()[0])
            upright = (float(physics.pole_angle_cosine()[0]) + 1) / 2
            centered = (1 + rewards.tolerance(cart, margin=2)) / 2
            small_control = (4 + rewards.tolerance(action[0], margin=1, value_at_margin=0, sigmoid="quadratic")) / 5
            small_velocity = (1 + rewards.tolerance(angular_vel, margin=5)) / 2
            rows.append((reward, upright, centered, small_control, small_velocity))
            carts.append(cart)
        rows = np.array(rows)
        np.testing.assert_allclose(rows[:, 0], rows[:, 1:].prod(axis=1), atol=1e-6)  # the factors are the reward
        per_step.append((rows, np.array(carts)))

    all_rows = np.concatenate([rows for rows, _ in per_step])
    print(f"{opts.episodes} episodes of the mean action, {len(all_rows)} steps: mean per step")
    for i, name in enumerate(names):
        print(f"  {name:15s} {all_rows[:, i].mean():.4f}")
    cos = 2 * all_rows[:, 1] - 1
    print(f"  pole within 8 degrees of upright (cos > 0.99) in {(cos > 0.99).mean():.1%} of steps, below horizontal")
    print(f"  in {(cos < 0).mean():.1%}; |cart position| {np.abs(np.concatenate([c for _, c in per_step])).mean():.2f}")
    for k, (rows, carts) in enumerate(per_step):
        below, at_end = 2 * rows[:, 1] - 1 < 0, np.abs(carts) > RAIL_END
        first_end = int(np.argmax(at_end)) + 1 if at_end.any() else None
        first_fall = int(np.argmax(below)) + 1 if below.any() else None
        print(
            f"episode {k}: return {rows[:, 0].sum():.1f}; the cart reached the end of the rail {rising_edges(at_end)}"
            f" times (first at step {first_end}), the pole fell below horizontal {rising_edges(below)} times"
            f" (first at step {first_fall})"
        )


if __name__ == "__main__":
    main()
