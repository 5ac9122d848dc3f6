"""Argument checks, seeding, and the run folder every script writes (config.json, metrics.csv,
TensorBoard, result.json, checkpoint), kept readable when a run crashes or is interrupted."""

import csv
import dataclasses
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time
from importlib import metadata

import numpy as np
import torch

from common.envs import parse_env_id

PACKAGES = ("torch", "gymnasium", "dm-control", "mujoco", "numpy", "tyro")


def require(ok, message):
    """Exit with `error: message` (status 1) unless ok: for argument checks before anything starts."""
    if not ok:
        raise SystemExit(f"error: {message}")


def check_common_args(args):
    """Checks of the skeleton's arguments, shared by every script. Builds no env."""
    require(args.num_envs >= 1, f"--num-envs must be >= 1, got {args.num_envs}")
    require(args.num_iterations >= 1, f"--num-iterations must be >= 1, got {args.num_iterations}")
    require(args.learning_rate > 0, f"--learning-rate must be > 0, got {args.learning_rate}")
    require(args.value_learning_rate > 0, f"--value-learning-rate must be > 0, got {args.value_learning_rate}")
    require(args.lr_warmup_iterations >= 0, f"--lr-warmup-iterations must be >= 0, got {args.lr_warmup_iterations}")
    require(0 < args.gamma <= 1, f"--gamma must be in (0, 1], got {args.gamma}")
    require(0 <= args.gae_lambda <= 1, f"--gae-lambda must be in [0, 1], got {args.gae_lambda}")
    require(0 < args.clip_coef < 1, f"--clip-coef must be in (0, 1), got {args.clip_coef}")
    require(args.max_grad_norm >= 0, f"--max-grad-norm must be >= 0 (0: off), got {args.max_grad_norm}")
    require(
        args.value_max_grad_norm >= 0, f"--value-max-grad-norm must be >= 0 (0: off), got {args.value_max_grad_norm}"
    )
    require(args.adam_eps > 0, f"--adam-eps must be > 0, got {args.adam_eps}")
    require(args.eval_episodes >= 0, f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    require(args.threads >= 1, f"--threads must be >= 1, got {args.threads}")
    for name in ("policy_hidden_sizes", "value_hidden_sizes"):
        sizes = getattr(args, name)
        require(all(h >= 1 for h in sizes), f"--{name.replace('_', '-')} must be positive, got {sizes}")
    try:
        parse_env_id(args.env_id)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None


def seed_everything(seed, threads, deterministic):
    """Seed numpy and torch; fix torch's thread count (results are bit-identical only at equal counts)."""
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(deterministic)


def warmup_lr(base_lr, iteration, warmup_iterations):
    """Linear warm-up over the first `warmup_iterations` iterations (1-based), then constant."""
    return base_lr * min(1.0, iteration / warmup_iterations) if warmup_iterations > 0 else base_lr


def grad_step(optimizer, loss, max_grad_norm):
    """One optimiser step on `loss`, with the gradient norm clipped when max_grad_norm > 0.
    Returns the gradient's norm before clipping (a float), so that callers can log how often the clip binds."""
    optimizer.zero_grad()
    loss.backward()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm if max_grad_norm > 0 else float("inf"))
    optimizer.step()
    return norm.item()


def clip_stats(grad_norms, max_grad_norm):
    """Log columns from the policy steps' pre-clipping gradient norms: their median, and the fraction of
    steps whose gradient the clip shortened (0 when clipping is off or no step was taken)."""
    if not grad_norms:
        return {"grad_norm": float("nan"), "grad_clip_frac": 0.0}
    clipped = [n > max_grad_norm for n in grad_norms] if max_grad_norm > 0 else [False]
    return {"grad_norm": float(np.median(grad_norms)), "grad_clip_frac": float(np.mean(clipped))}


def check_finite(name, value):
    """Raise FloatingPointError if a loss is NaN or infinite; returns it as a float."""
    value = float(value.detach() if isinstance(value, torch.Tensor) else value)
    if not math.isfinite(value):
        raise FloatingPointError(f"{name} is {value}")
    return value


def _write_json(path, obj):
    """Atomic: write a temporary file, then rename it over `path`."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _interrupt(signum, frame):
    """SIGTERM (kill, timeout, a SLURM time limit) and SIGINT end a run as Ctrl-C does: a readable, incomplete
    folder. The first disarms both, so that a second (on a SLURM time limit the script gets SIGTERM, then the
    SIGINT that run_one.sh forwards) cannot interrupt the writing of result.json."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _ignore)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _ignore(signum, frame):
    """A further interrupt while the first is handled: the run is already stopping."""


def _git_commit(folder):
    try:
        out = subprocess.run(["git", "-C", folder, "rev-parse", "HEAD"], capture_output=True, text=True)
        dirty = subprocess.run(["git", "-C", folder, "status", "--porcelain"], capture_output=True, text=True)
        return (out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")) if out.returncode == 0 else None
    except OSError:
        return None


class RunLogger:
    """The run folder OUTPUT_DIR/RUN_NAME: config.json at once, one metrics.csv row (flushed) and
    TensorBoard scalars per iteration, result.json (atomic) at the end, also after a crash or Ctrl-C
    (then `completed: false` and the error). Use as a context manager around the training loop."""

    def __init__(self, args, script_file, extra_config=None):
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.algo = os.path.splitext(os.path.basename(script_file))[0]
        self.env_name = parse_env_id(args.env_id)[1].replace("/", "_")
        self.run_name = args.run_name or f"{self.env_name}__{self.algo}__{args.seed}__{int(time.time())}"
        self.dir = os.path.join(args.output_dir, self.run_name)
        os.makedirs(self.dir, exist_ok=True)
        self.args, self.rows, self.iteration, self.env_steps = args, [], 0, 0
        self.start, self.result, self.eval_return = time.time(), None, None
        config = {
            "algo": self.algo,
            "args": dataclasses.asdict(args),
            **(extra_config or {}),
            "command": sys.argv,
            "versions": {"python": platform.python_version(), **{p: metadata.version(p) for p in PACKAGES}},
            "git_commit": _git_commit(os.path.dirname(os.path.abspath(script_file))),
            "torch_threads": torch.get_num_threads(),
        }
        _write_json(os.path.join(self.dir, "config.json"), config)
        if os.path.exists(os.path.join(self.dir, "result.json")):
            os.remove(os.path.join(self.dir, "result.json"))  # a stale result must not outlive a rerun
        self._csv_file = open(os.path.join(self.dir, "metrics.csv"), "w", newline="")
        self._csv = None
        self.tb = SummaryWriter(self.dir)
        self.tb.add_text("config", f"```\n{json.dumps(config, indent=2)}\n```")
        self.wandb = None
        if args.track:
            import wandb

            self.wandb = wandb.init(project=args.wandb_project, name=self.run_name, config=config, dir=self.dir)
        # SIGINT too: a process started with `&` from a script inherits SIGINT ignored, and Ctrl-C must still stop it
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _interrupt)
        quiet = args.quiet or not sys.stdout.isatty()
        self.bar = tqdm(total=args.num_iterations, disable=quiet, desc=self.run_name, dynamic_ncols=True)

    def iterations(self, num_iterations):
        """1, 2, ..., num_iterations, remembered for error messages."""
        for self.iteration in range(1, num_iterations + 1):
            yield self.iteration

    def log(self, row):
        """One iteration's metrics: a metrics.csv row (columns fixed by the first row), TensorBoard."""
        if self._csv is None:
            self._csv = csv.DictWriter(self._csv_file, fieldnames=list(row))
            self._csv.writeheader()
        self._csv.writerow(row)
        self._csv_file.flush()
        self.rows.append(row)
        self.env_steps = row["global_step"]
        for key, value in row.items():
            if key not in ("iteration", "global_step"):
                self.tb.add_scalar(key, value, row["global_step"])
        if self.wandb is not None:
            self.wandb.log(row)
        self.bar.set_postfix(ret=f"{row['return_mean']:.1f}", K=row["policy_steps"], refresh=False)
        self.bar.update(1)

    def save_checkpoint(self, state):
        """torch.save to model.pt atomically; returns the path."""
        path = os.path.join(self.dir, "model.pt")
        torch.save(state, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)
        return path

    def write_json(self, name, obj):
        _write_json(os.path.join(self.dir, name), obj)

    def finish(self, completed, error=None):
        """result.json: final_score = mean return_mean over the last 15% of the logged iterations."""
        tail = self.rows[-max(1, math.ceil(0.15 * len(self.rows))) :]
        self.result = {
            "algo": self.algo,
            "env_id": self.args.env_id,
            "seed": self.args.seed,
            "final_score": float(np.mean([r["return_mean"] for r in tail])) if tail else None,
            "completed": completed,
            "iterations": len(self.rows),
            "env_steps": int(self.env_steps),
            "wall_time_s": time.time() - self.start,
            "eval_return_mean": self.eval_return,
            "error": error,
        }
        self.write_json("result.json", self.result)

    def close(self):
        self.bar.close()
        self.tb.close()
        self._csv_file.close()
        if self.wandb is not None:
            self.wandb.finish()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            if self.result is None:
                self.finish(completed=True)
            self.close()
            return False
        where = f"at iteration {self.iteration}"
        if issubclass(exc_type, KeyboardInterrupt):
            message = f"interrupted {where}" + (f" ({exc})" if str(exc) else "")
        else:
            message = f"{exc_type.__name__} {where}: {exc}"
        self.finish(completed=False, error=message)
        self.close()
        print(f"error: {message}; run folder {self.dir} (result.json says completed: false)", file=sys.stderr)
        if issubclass(exc_type, KeyboardInterrupt):
            raise SystemExit(130)
        if issubclass(exc_type, FloatingPointError):
            raise SystemExit(1)
        return False


def save_and_evaluate(run, args, agent, obs_rms):
    """--save-model: model.pt with policy, value and observation statistics. --eval-episodes N: load it
    back (torch.load(..., weights_only=True)) and evaluate the deterministic mean action with frozen
    statistics, writing eval.json into the run folder (and the mean into result.json)."""
    from common.rollout import evaluate

    if not (args.save_model or args.eval_episodes > 0):
        return
    path = run.save_checkpoint({"agent": agent.state_dict(), "obs_rms": obs_rms.state_dict()})
    if args.eval_episodes > 0:
        checkpoint = torch.load(path, weights_only=True)
        agent.load_state_dict(checkpoint["agent"])
        obs_rms.load_state_dict(checkpoint["obs_rms"])
        returns = evaluate(args.env_id, agent.policy, obs_rms, args.eval_episodes, seed=args.seed + 1_000_000)
        summary = {"episodes": len(returns), "return_mean": float(np.mean(returns)),
                   "return_std": float(np.std(returns)), "returns": returns, "checkpoint": path}  # fmt: skip
        run.write_json("eval.json", summary)
        run.eval_return = summary["return_mean"]
