"""Speed of ppo_trajkl.py against a bare loop of random actions through the same vector env.

    python scripts/benchmark.py --env-id cheetah-run --num-envs 16 --iterations 5

Measures in one process: (a) the bare loop, N complete episodes of random actions (repeated, median;
clip(N(0, 1)) actions as the initial policy's, and uniform ones for reference);
(b) ppo_trajkl.py's rollout phase and (c) its update phase, from the rollout_s / update_s columns of a real
run at the paper's defaults (extra ppo_trajkl flags after `--`). Prints steps per second and the ratios.
Targets: rollout >= 85% of the bare loop's steps per second; rollout + update <= 2x the bare loop's time.
"""

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import tyro  # noqa: E402

import common  # noqa: E402
import ppo_trajkl  # noqa: E402


def bare_loop(envs, seed, gaussian=True):
    """Seconds and env steps for one episode per env of random actions: by default clip(N(0, 1)), the
    distribution of the initial policy (mean ~0, std 1), so that both loops pay for the same physics;
    uniform actions in the box are ~10% cheaper to simulate on cheetah-run (fewer saturated actuators)."""
    rng = np.random.default_rng(seed)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    shape = (envs.num_envs, *envs.single_action_space.shape)
    start, steps = time.perf_counter(), 0
    envs.reset()
    alive = np.ones(envs.num_envs, dtype=bool)
    while alive.any():
        action = np.clip(rng.standard_normal(shape), low, high) if gaussian else rng.uniform(low, high, shape)
        _, _, term, trunc, _ = envs.step(action.astype(np.float32))
        steps += int(alive.sum())
        alive &= ~(term | trunc)
    return time.perf_counter() - start, steps


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="cheetah-run", help="task of both loops (default: cheetah-run)")
    parser.add_argument("--num-envs", type=int, default=16, help="N, envs of both loops (default: 16)")
    parser.add_argument("--iterations", type=int, default=5, help="ppo_trajkl iterations to time (default: 5)")
    parser.add_argument(
        "--bare-repeats", type=int, default=3, help="bare-loop batches before and after the run, each (default: 3)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the ppo_trajkl run (default: 1)")
    opts, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]

    envs = common.make_vec_env(opts.env_id, opts.num_envs)
    envs.reset(seed=0)
    bare = [bare_loop(envs, k) for k in range(opts.bare_repeats)]
    uniform = [bare_loop(envs, k, gaussian=False)[0] for k in range(opts.bare_repeats)]
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["--env-id", opts.env_id, "--num-envs", str(opts.num_envs), "--num-iterations", str(opts.iterations)]
        argv += ["--threads", str(opts.threads), "--output-dir", tmp, "--run-name", "bench", "--quiet", *extra]
        args = tyro.cli(ppo_trajkl.Args, args=argv)
        ppo_trajkl.main(args)
        with open(Path(tmp) / "bench" / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    bare += [bare_loop(envs, 100 + k) for k in range(opts.bare_repeats)]  # before and after: drift shows

    bare_s = statistics.median(t for t, _ in bare)
    steps = bare[0][1]
    rollout_s = statistics.median(float(r["rollout_s"]) for r in rows)
    update_s = statistics.median(float(r["update_s"]) for r in rows)
    policy_steps = statistics.median(int(r["policy_steps"]) for r in rows)
    print(f"{opts.env_id}, N={opts.num_envs}, {steps} env steps per batch, torch threads {opts.threads}")
    flags = f"--num-envs {opts.num_envs} {' '.join(extra)}".strip()  # the rest at ppo_trajkl's defaults
    print(f"ppo_trajkl {flags} (other flags at their defaults); median K = {policy_steps}")
    print(f"(a) bare loop          {bare_s:7.3f} s  {steps / bare_s:9.0f} steps/s  (median of {len(bare)})")
    uniform_s = statistics.median(uniform)
    print(f"    (uniform actions)  {uniform_s:7.3f} s  {steps / uniform_s:9.0f} steps/s  (median of {len(uniform)})")
    print(f"(b) rollout            {rollout_s:7.3f} s  {steps / rollout_s:9.0f} steps/s  (median of {len(rows)})")
    print(f"(c) update             {update_s:7.3f} s")
    print(f"    iteration (b + c)  {rollout_s + update_s:7.3f} s  {steps / (rollout_s + update_s):9.0f} steps/s")
    print(f"rollout speed / bare speed  = {bare_s / rollout_s:.2f}  (target >= 0.85)")
    print(f"iteration time / bare time  = {(rollout_s + update_s) / bare_s:.2f}  (target <= 2.0)")


if __name__ == "__main__":
    main()
