"""Evaluate a saved policy from its run folder, and optionally film it.

    python scripts/evaluate.py runs/cheetah-run__ppo_trajkl__1__1700000000 --episodes 10
    python scripts/evaluate.py RUN_DIR --episodes 2 --video       # + RUN_DIR/videos/eval_seed*.mp4
    python scripts/evaluate.py RUN_DIR --episodes 16 --sample     # the actions of training, sampled

Rebuilds the run's agent with common.load_agent (config.json and model.pt: train with --save-model or
--eval-episodes N; without model.pt, checkpoint.pt: a run stopped or still running, at its last checkpointed
iteration), runs --episodes episodes of the deterministic mean action (--sample: actions drawn from the
policy's Gaussian, as the training returns are) with the observation statistics frozen, and writes
RUN_DIR/eval.json: the returns, the seeds of the episodes (episode k is reset with --seed + k; the default
seed gives the episodes of the training script's own --eval-episodes, so the same returns), the actions
("mean" or "sampled") and the checkpoint's absolute path (and its iteration, for checkpoint.pt). --video
(pip install -e ".[video]") renders every episode with the env's render() (EGL for DMC tasks, 240x240 at the
control rate) into RUN_DIR/videos/.
"""

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import common  # noqa: E402
from common.evaluation import EVAL_SEED_OFFSET, eval_summary, policy_file  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="a run folder with config.json and model.pt (or checkpoint.pt)")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes (default: 10)")
    parser.add_argument(
        "--seed", type=int, default=None, help="seed of the first episode (default: the run's seed + 1000000)"
    )
    parser.add_argument("--video", action="store_true", help="also write each episode to RUN_DIR/videos/*.mp4")
    parser.add_argument(
        "--sample", action="store_true", help="sample the actions from the policy's Gaussian (default: its mean)"
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="cut every episode after this many steps (default: none)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the run's eval.json if it has one")
    opts = parser.parse_args()
    common.require(opts.episodes >= 1, f"--episodes must be >= 1, got {opts.episodes}")
    common.require(opts.max_steps is None or opts.max_steps >= 1, f"--max-steps must be >= 1, got {opts.max_steps}")
    path = os.path.join(opts.run_dir, "eval.json")
    common.require(
        opts.overwrite or not os.path.exists(path),
        f"{path} exists (result.json's eval_return_mean is its mean): --overwrite replaces it",
    )
    try:
        policy_path = policy_file(opts.run_dir)
    except FileNotFoundError as e:
        raise SystemExit(f"error: {e}") from None
    try:
        saved = torch.load(policy_path, weights_only=True)  # once: a running run may replace its checkpoint.pt
        agent, obs_rms, config = common.load_agent(opts.run_dir, saved)
    except FileNotFoundError as e:
        raise SystemExit(f"error: {e}") from None
    except Exception as e:  # truncated, bit-flipped or foreign: one line, as the scripts' --resume says it
        raise SystemExit(f"error: {policy_path} is not a readable policy file ({type(e).__name__})") from None
    source = {"iteration": saved["iteration"]} if "state" in saved else {}  # checkpoint.pt: which iteration
    seed = config["args"]["seed"] + EVAL_SEED_OFFSET if opts.seed is None else opts.seed
    video_dir = os.path.join(opts.run_dir, "videos") if opts.video else None
    returns, videos = common.evaluate(
        config["args"]["env_id"], agent.policy, obs_rms, opts.episodes, seed, opts.max_steps, video_dir, opts.sample
    )
    actions = "sampled" if opts.sample else "mean"
    extra = dict(max_steps=opts.max_steps, videos=videos, actions=actions, **source)
    summary = eval_summary(returns, seed, policy_path, **extra)
    with common.files.atomic_write(path) as f:
        json.dump(summary, f, indent=2)
    seeds = f"seeds {seed}..{seed + len(returns) - 1}"
    at = f" of iteration {source['iteration']} (checkpoint.pt)" if source else ""
    print(f"{config['algo']}{at} on {config['args']['env_id']}, {actions} actions: return {summary['return_mean']:.2f} "
          f"+- {summary['return_std']:.2f} over {len(returns)} episode(s) ({seeds})")  # fmt: skip
    for video in videos:
        print(f"video: {video}")
    print(f"wrote {os.path.abspath(path)}")


if __name__ == "__main__":
    main()
