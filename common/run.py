"""Argument checks, seeding, and the run folder every script writes (config.json, metrics.csv,
TensorBoard, result.json, checkpoint), kept readable when a run crashes or is interrupted."""

import csv
import dataclasses
import importlib.util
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
    require(args.total_timesteps >= 0, f"--total-timesteps must be >= 0 (0: off), got {args.total_timesteps}")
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
    if args.capture_video:
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            require(False, '--capture-video needs imageio-ffmpeg: pip install -e ".[video]"')
    require(args.threads >= 1, f"--threads must be >= 1, got {args.threads}")
    for name in ("policy_hidden_sizes", "value_hidden_sizes"):
        sizes = getattr(args, name)
        require(all(h >= 1 for h in sizes), f"--{name.replace('_', '-')} must be positive, got {sizes}")
    require(not args.track or importlib.util.find_spec("wandb"), '--track needs wandb: pip install -e ".[wandb]"')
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


def video_due(iteration):
    """--capture-video records env 0's episode of iterations 1, 2, 9, 28, 65, ... (episode e = iteration - 1 a
    cube below 1000, then every 1000th), as CleanRL's RecordVideo default (capped cubic schedule)."""
    e = iteration - 1
    return round(e ** (1 / 3)) ** 3 == e if e < 1000 else e % 1000 == 0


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


# TensorBoard tags: CleanRL's for the figures it has (its dashboards and openrlbenchmark read these), and
# `algo/<column>` for every other metrics.csv column, the same tag in every script so that curves overlay.
TB_TAGS = {
    "return_mean": "charts/episodic_return",
    "episode_length": "charts/episodic_length",
    "sps": "charts/SPS",
    "learning_rate": "charts/learning_rate",
    "policy_loss": "losses/policy_loss",
    "value_loss": "losses/value_loss",
    "explained_variance": "losses/explained_variance",
    "clip_frac": "losses/clipfrac",
    "kl_state": "losses/approx_kl",
}
PROGRESS_EVERY_S = 5.0  # without a terminal: at most one progress line per this many seconds


def tb_tag(column):
    return TB_TAGS.get(column, f"algo/{column}")


def _hms(seconds):
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class RunLogger:
    """The run folder OUTPUT_DIR/RUN_NAME: config.json at once, one metrics.csv row (flushed) and
    TensorBoard scalars per iteration, result.json (atomic) at the end, also after a crash or Ctrl-C
    (then `completed: false` and the error). Use as a context manager around the training loop.
    Progress: a tqdm bar in a terminal; otherwise (a file, nohup, SLURM, sweeps) the run folder, a line per
    iteration at most every PROGRESS_EVERY_S seconds (always the first and the last), and the final score."""

    def __init__(self, args, script_file, extra_config=None):
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.algo = os.path.splitext(os.path.basename(script_file))[0]
        self.env_name = parse_env_id(args.env_id)[1].replace("/", "_")
        self.run_name = args.run_name or self.default_run_name(args)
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

            self.wandb = wandb.init(
                project=args.wandb_project, entity=args.wandb_entity, name=self.run_name, config=config, dir=self.dir
            )
            self.wandb.define_metric("global_step")
            self.wandb.define_metric("*", step_metric="global_step")  # x-axis: env steps, as TensorBoard
        # SIGINT too: a process started with `&` from a script inherits SIGINT ignored, and Ctrl-C must still stop it
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _interrupt)
        tty = sys.stdout.isatty()
        self.lines, self.last_line = not args.quiet and not tty, -math.inf  # progress lines, not a bar
        self.by_steps = args.total_timesteps > 0  # which budget ends the run
        self.total = args.total_timesteps if self.by_steps else args.num_iterations
        self.bar = tqdm(total=self.total, disable=args.quiet or not tty, desc=self.run_name, dynamic_ncols=True)
        self._print(f"run folder {os.path.abspath(self.dir)}: {self.algo} on {args.env_id}, seed {args.seed}, "
                    f"{self.total} {'env steps' if self.by_steps else 'iterations'}")  # fmt: skip

    def default_run_name(self, args):
        """The run folder's name when --run-name is not given (kept here, in one place)."""
        return f"{self.env_name}__{args.exp_name}__{args.seed}__{int(time.time())}"

    def _print(self, line):
        if self.lines:
            print(line, flush=True)

    def iterations(self, num_iterations):
        """1, 2, ..., num_iterations, remembered for error messages; with --total-timesteps, until the first
        logged batch that reaches it instead."""
        self.iteration = 0
        while (self.env_steps < self.total) if self.by_steps else (self.iteration < num_iterations):
            self.iteration += 1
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
        scalars = {tb_tag(k): v for k, v in row.items() if k not in ("iteration", "global_step")}
        for tag, value in scalars.items():
            self.tb.add_scalar(tag, value, row["global_step"])
        if self.wandb is not None:
            self.wandb.log({**scalars, "global_step": row["global_step"], "iteration": row["iteration"]})
        self.bar.set_postfix(ret=f"{row['return_mean']:.1f}", K=row["policy_steps"], refresh=False)
        self.bar.update(row["global_step"] - self.bar.n if self.by_steps else 1)
        self._progress_line(row)

    def _progress_line(self, row):
        now, elapsed = time.time(), time.time() - self.start
        done = row["global_step"] if self.by_steps else row["iteration"]
        last = done >= self.total
        if not self.lines or not (row["iteration"] == 1 or last or now - self.last_line >= PROGRESS_EVERY_S):
            return
        self.last_line = now
        total = f"{self.total} steps" if self.by_steps else f"{self.total}"
        self._print(
            f"iter {row['iteration']}/{total}  step {row['global_step']}  return {row['return_mean']:.1f}  "
            f"K {row['policy_steps']}  KL {row['kl_traj']:.3g}  SPS {row['sps']:.0f}  "
            f"elapsed {_hms(elapsed)}  ETA {_hms(elapsed * (self.total - done) / done)}"
        )

    def save_video(self, frames, fps, iteration):
        """--capture-video: frames of env 0's training episode to videos/iteration_NNNN.mp4; returns the path."""
        from common.rollout import _video_writer

        os.makedirs(os.path.join(self.dir, "videos"), exist_ok=True)
        path = os.path.join(self.dir, "videos", f"iteration_{iteration:04d}.mp4")
        with _video_writer(f"{path}.tmp.mp4", fps) as writer:
            for frame in frames:
                writer.append_data(frame)
        os.replace(f"{path}.tmp.mp4", path)
        return path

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
            "budget": f"--total-timesteps {self.total}" if self.by_steps else f"--num-iterations {self.total}",
            "iterations": len(self.rows),
            "env_steps": int(self.env_steps),
            "wall_time_s": time.time() - self.start,
            "eval_return_mean": self.eval_return,
            "error": error,
        }
        self.write_json("result.json", self.result)
        if completed:
            score = "none" if self.result["final_score"] is None else f"{self.result['final_score']:.2f}"
            evaluation = "" if self.eval_return is None else f", evaluation {self.eval_return:.2f} (eval.json)"
            self._print(f"done: final score {score} (mean return, last 15% of {len(self.rows)} iterations)"
                        f"{evaluation}; {os.path.abspath(os.path.join(self.dir, 'result.json'))}")  # fmt: skip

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


EVAL_SEED_OFFSET = 1_000_000  # evaluation episode k of a run with --seed s is reset with s + offset + k


def eval_summary(returns, seed, checkpoint, **extra):
    """eval.json's content: the returns, the seeds of their episodes and the checkpoint's absolute path."""
    return {"episodes": len(returns), "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "returns": returns, "seeds": [seed + k for k in range(len(returns))],
            "checkpoint": os.path.abspath(checkpoint), **extra}  # fmt: skip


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
        seed = args.seed + EVAL_SEED_OFFSET
        returns, _ = evaluate(args.env_id, agent.policy, obs_rms, args.eval_episodes, seed=seed)
        summary = eval_summary(returns, seed, path)
        run.write_json("eval.json", summary)
        run.eval_return = summary["return_mean"]


def load_agent(run_dir):
    """(agent, obs_rms, config) of a run folder: the script's own Agent (its module imported by config.json's
    "algo" from the repository root) with model.pt's weights, and the observation statistics of model.pt,
    frozen. The agent is in eval mode without gradients: for evaluation, videos, analysis."""
    import importlib

    from common.envs import RunningMeanStd

    with open(os.path.join(run_dir, "config.json")) as f:
        config = json.load(f)
    path = os.path.join(run_dir, "model.pt")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no checkpoint (train with --save-model or --eval-episodes N)")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if root not in sys.path:
        sys.path.insert(0, root)
    module = importlib.import_module(config["algo"])
    checkpoint = torch.load(path, weights_only=True)
    obs_dim, act_dim = checkpoint["obs_rms"]["mean"].shape[0], checkpoint["agent"]["actor_logstd"].shape[0]
    a = config["args"]
    agent = module.Agent(obs_dim, act_dim, tuple(a["policy_hidden_sizes"]), tuple(a["value_hidden_sizes"]))
    agent.load_state_dict(checkpoint["agent"])
    agent.eval().requires_grad_(False)
    obs_rms = RunningMeanStd((obs_dim,))
    obs_rms.load_state_dict(checkpoint["obs_rms"])
    obs_rms.frozen = True
    return agent, obs_rms, config
