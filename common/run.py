"""Argument checks, seeding, and the run folder every script writes (config.json, metrics.csv,
TensorBoard, result.json, model.pt, checkpoint.pt), kept readable when a run crashes or is interrupted,
and resumable from its checkpoint bit for bit."""

import contextlib
import copy
import csv
import dataclasses
import glob
import json
import math
import os
import platform
import random
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from importlib import metadata

import numpy as np
import threadpoolctl
import torch

from common.checks import OUTPUTS
from common.envs import (
    get_env_rng_states,
    parse_env_id,
    plain_random_state,
    random_state_from_plain,
    set_env_rng_states,
)
from common.files import atomic_write, lock_run_folder, remove_stale_temporaries, temporary_name

# The state entries a value fit changes (the skeleton's names): with --overlap-value they are captured when it is done.
FIT_STATE = ("agent", "value_optimizer")
PACKAGES = ("torch", "gymnasium", "dm-control", "mujoco", "numpy", "tyro")


def seed_everything(seed, threads, deterministic):
    """Seed numpy and torch; fix the thread count of torch and of numpy's BLAS (the acting policy's matmuls, which
    round differently on 1 and 2 BLAS threads at 16 rows), whatever OMP_NUM_THREADS says: results are
    bit-identical only at equal counts."""
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    threadpoolctl.threadpool_limits(threads, user_api="blas")
    torch.use_deterministic_algorithms(deterministic)


def video_due(iteration):
    """--capture-video records env 0's episode of iterations 1, 2, 9, 28, 65, ... (episode e = iteration - 1 a
    cube below 1000, then every 1000th), as CleanRL's RecordVideo default (capped cubic schedule)."""
    e = iteration - 1
    return round(e ** (1 / 3)) ** 3 == e if e < 1000 else e % 1000 == 0


def _write_json(path, obj):
    """Atomic (common.files.atomic_write): a reader sees the old file or the new one."""
    with atomic_write(path) as f:
        json.dump(obj, f, indent=2)


_SIGNAL = {"depth": 0, "signum": None}  # _signals_deferred()'s nesting depth; the signal received, until acted on


def _interrupt(signum, frame):
    """SIGTERM (kill, timeout, a SLURM time limit) and SIGINT end a run as Ctrl-C does: a readable, incomplete
    folder. The first disarms both, so that a second (on a SLURM time limit the script gets SIGTERM, then the
    SIGINT that run_one.sh forwards) cannot interrupt the writing of result.json. Inside _signals_deferred()
    the stop waits for the end of the block. The signal is kept until the run stops: see _stop_if_signalled()."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _ignore)
    _SIGNAL["signum"] = signum
    if not _SIGNAL["depth"]:
        raise KeyboardInterrupt(signal.Signals(signum).name)


def _stop_if_signalled():
    """Raise the KeyboardInterrupt of a signal received and not yet acted on. The handler's own raise can be lost:
    C code that calls back into Python and then clears the error drops it. Indexing a NumPy string array dropped
    about half of those that came during it (numpy 2.4), and dm_control does that in every cartpole observation.
    The disarmed handler would not fire again and the run would go on to its end, so the signal is checked again
    at the end of every _signals_deferred() block (each iteration's log()) and when the run exits."""
    if _SIGNAL["signum"] is not None:
        raise KeyboardInterrupt(signal.Signals(_SIGNAL["signum"]).name)


@contextlib.contextmanager
def _signals_deferred():
    """A SIGTERM or SIGINT inside the block stops the run at its end: a metrics.csv row and the snapshot of its
    iteration (what the checkpoint at the stop saves) change together, so the checkpoint is of the last row."""
    _SIGNAL["depth"] += 1
    try:
        yield
    finally:
        _SIGNAL["depth"] -= 1
    if _SIGNAL["depth"] == 0:
        _stop_if_signalled()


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
    "old_approx_kl": "losses/old_approx_kl",
    "entropy": "losses/entropy",
}
PROGRESS_EVERY_S = 5.0  # without a terminal: at most one progress line per this many seconds


class ValueFit:
    """One iteration's value fit, `fn()` -> the value loss after it: run at once, or (background, --overlap-value)
    in a thread while the next batch is collected. Put it in the row as "value_loss": run.log completes the row
    when it is done (run.wait_value_fit(), before the next GAE, or at the end of the loop). Its numbers are the
    same either way: the same operations at the same thread count, and nothing else touches the value network
    or its optimiser until the wait."""

    def __init__(self, fn, background=False):
        self.background, self.loss, self.error, self.thread = background, None, None, None
        self.start = time.perf_counter()
        if background:
            self.thread = threading.Thread(target=self._run, args=(fn,), name="value-fit", daemon=True)
            self.thread.start()
        else:
            self._run(fn)

    def _run(self, fn):
        try:
            with torch.enable_grad():  # grad mode is per thread; be explicit
                self.loss = fn()
        except Exception as e:  # re-raised in the main thread by result(); a Ctrl-C (main thread only) stops at once
            self.error = e
        self.seconds = time.perf_counter() - self.start

    def result(self):
        """(value loss, seconds the iteration spent on the fit: all of it when run at once, the wait in a thread)."""
        waited = time.perf_counter()
        if self.thread is not None:
            self.thread.join()
        waited = time.perf_counter() - waited
        if self.error is not None:
            raise self.error
        return self.loss, waited if self.background else self.seconds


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
    iteration at most every PROGRESS_EVERY_S seconds (always the first and the last), and the final score.

    Checkpoints: `state` names the objects whose state_dict() a resumed run needs (networks, optimisers, the
    observation statistics) and `envs` the vector env. After each logged iteration their state, the RNGs of
    torch, numpy, Python and of every env, and the rows so far are copied in memory; the copy is written to
    checkpoint.pt (atomically) every --checkpoint-every iterations and when a SIGTERM or SIGINT stops the run.
    --resume loads it back into `state` and `envs`, and the run continues as if it had never stopped: the
    same rows, result and TensorBoard scalars (timing apart). A completed run deletes its checkpoint."""

    def __init__(self, args, script_file, state=None, envs=None, extra_config=None):
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.algo = os.path.splitext(os.path.basename(script_file))[0]
        if args.exp_name is None:  # CleanRL's default: the script's name (config.json records it)
            args.exp_name = self.algo
        self.env_name = parse_env_id(args.env_id)[1].replace("/", "_")
        self.args, self.state, self.envs = args, state or {}, envs
        self.rows, self.iteration, self.env_steps, self.elapsed_before = [], 0, 0, 0.0
        self.start, self.result, self.eval_return, self.snapshot, self.written = time.time(), None, None, None, 0
        self.pending = None  # --overlap-value: (row, its env steps, its partial snapshot, the ValueFit) until done
        if args.run_name is None:
            os.makedirs(args.output_dir, exist_ok=True)
            while True:  # a new name until the folder is new: two runs never share a default-named folder
                self.run_name = self.default_run_name(args)
                self.dir = os.path.join(args.output_dir, self.run_name)
                try:
                    os.mkdir(self.dir)  # exclusive, also between processes
                    break
                except FileExistsError:
                    continue
        else:
            self.run_name, self.dir = args.run_name, os.path.join(args.output_dir, args.run_name)
            os.makedirs(self.dir, exist_ok=True)
        self.lock = lock_run_folder(self.dir)  # before anything is written or cleared; held until close()
        remove_stale_temporaries(self.dir)  # a killed writer's: no other writer is in the folder now
        self.checkpoint_path = os.path.join(self.dir, "checkpoint.pt")
        if args.overwrite:
            self.clear()
        checkpoint = self.load_checkpoint() if args.resume else None
        config = {
            "algo": self.algo,
            "args": dataclasses.asdict(args),
            **(extra_config or {}),
            "command": sys.argv,
            "versions": {"python": platform.python_version(), **{p: metadata.version(p) for p in PACKAGES}},
            "git_commit": _git_commit(os.path.dirname(os.path.abspath(script_file))),
            "torch_threads": torch.get_num_threads(),
        }
        if checkpoint is not None:  # the first attempt's config stays; each resume is added to it
            first = config
            if os.path.exists(os.path.join(self.dir, "config.json")):
                with open(os.path.join(self.dir, "config.json")) as f:
                    first = json.load(f)
            resumes = [*first.get("resumes", []), {"at_iteration": self.iteration, **config}]
            config = {**first, "resumes": resumes}
        _write_json(os.path.join(self.dir, "config.json"), config)
        if os.path.exists(os.path.join(self.dir, "result.json")):
            os.remove(os.path.join(self.dir, "result.json"))  # a stale result must not outlive a rerun
        self._csv = None
        if checkpoint is not None:  # metrics.csv as it was at the checkpoint: rows logged after it are done again
            with atomic_write(os.path.join(self.dir, "metrics.csv"), newline="") as f:
                self._write_rows(f, self.rows)
        self._csv_file = open(os.path.join(self.dir, "metrics.csv"), "a" if checkpoint is not None else "w", newline="")
        if self.rows:
            self._csv = csv.DictWriter(self._csv_file, fieldnames=list(self.rows[0]))
        # purge_step: TensorBoard drops the earlier attempt's scalars from the checkpoint's step on
        self.tb = SummaryWriter(self.dir, purge_step=self.env_steps + 1 if checkpoint is not None else None)
        if checkpoint is None:
            self.tb.add_text("config", f"```\n{json.dumps(config, indent=2)}\n```")
        self.wandb = None
        if args.track:
            import wandb

            resume = {"id": checkpoint["wandb_id"], "resume": "allow"} if checkpoint and checkpoint["wandb_id"] else {}
            self.wandb = wandb.init(
                project=args.wandb_project_name, entity=args.wandb_entity, name=self.run_name, config=config,
                dir=self.dir, **resume,
            )  # fmt: skip
            self.wandb.define_metric("global_step")
            self.wandb.define_metric("*", step_metric="global_step")  # x-axis: env steps, as TensorBoard
        # SIGINT too: a process started with `&` from a script inherits SIGINT ignored, and Ctrl-C must still stop it;
        # and unblocked: a blocked signal mask is inherited too, and would hold either signal back until the run ended
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _interrupt)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGINT})
        tty = sys.stdout.isatty()
        self.lines, self.last_line = not args.quiet and not tty, -math.inf  # progress lines, not a bar
        self.by_steps = args.total_timesteps > 0  # which budget ends the run
        self.total = args.total_timesteps if self.by_steps else args.num_iterations
        self.done_before = self.env_steps if self.by_steps else self.iteration
        self.bar = tqdm(total=self.total, initial=self.done_before, disable=args.quiet or not tty, desc=self.run_name,
                        dynamic_ncols=True)  # fmt: skip
        resumed = f", resumed at iteration {self.iteration}" if checkpoint is not None else ""
        self._print(f"run folder {os.path.abspath(self.dir)}: {self.algo} on {args.env_id}, seed {args.seed}, "
                    f"{self.total} {'env steps' if self.by_steps else 'iterations'}{resumed}")  # fmt: skip

    def clear(self):
        """--overwrite: remove every file a script writes into the run folder (the sweeps' own files stay)."""
        for pattern in OUTPUTS:
            for path in glob.glob(os.path.join(glob.escape(self.dir), pattern)):
                shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)

    def capture(self, skip=()):
        """Everything a resumed run needs, as of the iteration just logged (copies: training goes on); the state
        entries named in `skip` are left out (a value fit in progress: filled in when it is done)."""
        return {
            "algo": self.algo,
            "args": dataclasses.asdict(self.args),
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "rows": list(self.rows),
            "wall_time_s": self.elapsed_before + time.time() - self.start,
            "state": {name: copy.deepcopy(obj.state_dict()) for name, obj in self.state.items() if name not in skip},
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": plain_random_state(np.random.get_state()),
                "python": random.getstate(),
            },  # fmt: skip
            "envs": get_env_rng_states(self.envs) if self.envs is not None else None,
            "wandb_id": getattr(self.wandb, "id", None),
        }

    def write_checkpoint(self):
        """The latest snapshot to checkpoint.pt: a temporary file, fsync, rename (a kill while writing leaves the
        previous checkpoint), then checkpoint.json (what sweep_status shows)."""
        if self.snapshot is None or self.snapshot["iteration"] == self.written:
            return
        with atomic_write(self.checkpoint_path, "wb") as f:
            torch.save(self.snapshot, f)
        self.written = self.snapshot["iteration"]
        info = {"iteration": self.written, "global_step": self.snapshot["env_steps"], "time": time.time()}
        self.write_json("checkpoint.json", {**info, "num_iterations": self.args.num_iterations})

    def load_checkpoint(self):
        """--resume: checkpoint.pt back into the state objects, the RNGs, the envs and this logger."""
        checkpoint = torch.load(self.checkpoint_path, weights_only=True)
        if checkpoint["algo"] != self.algo:
            raise SystemExit(f"error: --resume: the checkpoint is from {checkpoint['algo']}.py, not {self.algo}.py")
        for name, obj in self.state.items():
            try:
                obj.load_state_dict(checkpoint["state"][name])
            except (ValueError, RuntimeError, KeyError) as e:  # e.g. another network size than the flags say
                raise SystemExit(f"error: --resume: the checkpoint's {name} does not fit this run: {e}") from None
        torch.set_rng_state(checkpoint["rng"]["torch"])
        np.random.set_state(random_state_from_plain(checkpoint["rng"]["numpy"]))
        random.setstate(checkpoint["rng"]["python"])
        if self.envs is not None:
            set_env_rng_states(self.envs, checkpoint["envs"])
        self.rows, self.iteration, self.env_steps = checkpoint["rows"], checkpoint["iteration"], checkpoint["env_steps"]
        self.elapsed_before, self.snapshot, self.written = checkpoint["wall_time_s"], checkpoint, self.iteration
        return checkpoint

    @staticmethod
    def _write_rows(f, rows):
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)

    def default_run_name(self, args):
        """A run folder's name when --run-name is not given (kept here, in one place): CleanRL's, with a random
        suffix after the unix time, so that runs started in the same second (a shell loop with &) differ."""
        return f"{self.env_name}__{args.exp_name}__{args.seed}__{int(time.time())}_{secrets.token_hex(3)}"

    def _print(self, line):
        if self.lines:
            print(line, flush=True)

    def iterations(self, num_iterations):
        """1, 2, ..., num_iterations, remembered for error messages; with --total-timesteps, until the first
        logged batch that reaches it instead."""
        while (self.env_steps < self.total) if self.by_steps else (self.iteration < num_iterations):
            self.iteration += 1
            yield self.iteration
        self.wait_value_fit()  # the last row

    def log(self, row):
        """One iteration's metrics: a metrics.csv row (columns fixed by the first row), TensorBoard.

        row["value_loss"] may be a ValueFit: the row is completed with its loss, update_s grows by the fit's
        time and sps is recomputed. Run at once, it is written now; in a background thread (--overlap-value), at
        wait_value_fit(). The snapshot of the iteration is still taken now (RNGs, envs, observation statistics:
        before the next rollout moves them), the networks and optimisers (FIT_STATE) once the fit is done."""
        self.wait_value_fit()
        with _signals_deferred():  # the counters, the row and its snapshot change together
            steps = row["global_step"] - self.env_steps  # this batch's env steps
            self.iteration, self.env_steps = row["iteration"], row["global_step"]
            fit = row.get("value_loss")
            if isinstance(fit, ValueFit) and fit.background:
                self.pending = (row, steps, self.capture(skip=FIT_STATE), fit)
            else:
                self._write_row(row, steps, None)  # the fit is done: no wait inside the block

    def wait_value_fit(self):
        """--overlap-value: wait for the value fit of the row logged last, then write that row (else nothing)."""
        if self.pending is not None:
            pending, self.pending = self.pending, None
            self._write_row(*pending[:3])

    def _write_row(self, row, steps, snapshot):
        fit = row.get("value_loss")
        if isinstance(fit, ValueFit):
            now, self.iteration = self.iteration, row["iteration"]  # an error in the fit names its iteration
            row["value_loss"], seconds = fit.result()
            self.iteration = now
            row["update_s"] += seconds
            row["sps"] = steps / (row["rollout_s"] + row["update_s"])
        with _signals_deferred():  # a row is on disk only with the snapshot of its iteration
            if self._csv is None:
                self._csv = csv.DictWriter(self._csv_file, fieldnames=list(row))
                self._csv.writeheader()
            self._csv.writerow(row)
            self._csv_file.flush()
            self.rows.append(row)
            scalars = {tb_tag(k): v for k, v in row.items() if k not in ("iteration", "global_step")}
            for tag, value in scalars.items():
                self.tb.add_scalar(tag, value, row["global_step"])
            if self.wandb is not None:
                self.wandb.log({**scalars, "global_step": row["global_step"], "iteration": row["iteration"]})
            self.bar.set_postfix(ret=f"{row['return_mean']:.1f}", K=row["policy_steps"], refresh=False)
            self.bar.update(row["global_step"] - self.bar.n if self.by_steps else 1)
            if snapshot is None:
                snapshot = self.capture()
            else:  # the fit's networks and optimiser now; the rest (RNGs, envs, statistics) as of the row's iteration
                snapshot["rows"] = list(self.rows)
                fitted = {n: copy.deepcopy(self.state[n].state_dict()) for n in FIT_STATE if n in self.state}
                snapshot["state"].update(fitted)
            self.snapshot = snapshot
            if self.args.checkpoint_every and row["iteration"] % self.args.checkpoint_every == 0:
                self.write_checkpoint()
        self._progress_line(row)

    def _progress_line(self, row):
        now, elapsed = time.time(), time.time() - self.start  # elapsed in this attempt
        done = row["global_step"] if self.by_steps else row["iteration"]
        last = done >= self.total
        if not self.lines or not (row["iteration"] == 1 or last or now - self.last_line >= PROGRESS_EVERY_S):
            return
        self.last_line = now
        # a budget in env steps: the steps are counted against it, not the iterations (which it does not fix)
        where = (f"iter {row['iteration']}  step {row['global_step']}/{self.total}" if self.by_steps
                 else f"iter {row['iteration']}/{self.total}  step {row['global_step']}")  # fmt: skip
        self._print(
            f"{where}  return {row['return_mean']:.1f}  "
            f"K {row['policy_steps']}  KL {row['kl_traj']:.3g}  SPS {row['sps']:.0f}  "
            f"elapsed {_hms(self.elapsed_before + elapsed)}  "
            f"ETA {_hms(elapsed * (self.total - done) / max(done - self.done_before, 1))}"
        )

    def save_video(self, frames, fps, iteration):
        """--capture-video: frames of env 0's training episode to videos/iteration_NNNN.mp4; returns the path."""
        from common.rollout import _video_writer

        os.makedirs(os.path.join(self.dir, "videos"), exist_ok=True)
        path = os.path.join(self.dir, "videos", f"iteration_{iteration:04d}.mp4")
        tmp = f"{temporary_name(path)}.mp4"  # imageio picks the format by the extension
        with _video_writer(tmp, fps) as writer:
            for frame in frames:
                writer.append_data(frame)
        os.replace(tmp, path)
        return path

    def save_checkpoint(self, state):
        """torch.save to model.pt atomically; returns the path."""
        path = os.path.join(self.dir, "model.pt")
        with atomic_write(path, "wb") as f:
            torch.save(state, f)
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
            "wall_time_s": self.elapsed_before + time.time() - self.start,
            "eval_return_mean": self.eval_return,
            "error": error,
        }
        self.write_json("result.json", self.result)
        if completed:
            for path in (self.checkpoint_path, os.path.join(self.dir, "checkpoint.json")):
                if os.path.exists(path):
                    os.remove(path)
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
        self.lock.close()  # the folder's lock (run_one.sh's, when it handed it down, stays its own)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        signum, _SIGNAL["signum"] = _SIGNAL["signum"], None  # acted on here: nothing below raises it again
        if exc_type is None and signum is not None:  # its raise was lost after the last check: stop as it would have
            exc_type, exc = KeyboardInterrupt, KeyboardInterrupt(signal.Signals(signum).name)
        if self.pending is not None:  # a row whose value fit was in progress: complete it as without --overlap-value
            try:
                self.wait_value_fit()
            except Exception:  # the fit failed too; the error being handled is the one reported
                if exc_type is None:
                    raise
        if exc_type is None:
            if self.result is None:
                self.finish(completed=True)
            self.close()
            return False
        where = f"at iteration {self.iteration}"
        if issubclass(exc_type, KeyboardInterrupt):
            self.write_checkpoint()  # the last completed iteration: --resume continues from it
            message = f"interrupted {where}" + (f" ({exc})" if str(exc) else "")
        else:
            message = f"{exc_type.__name__} {where}: {exc}"
        self.finish(completed=False, error=message)
        self.close()
        print(f"error: {message}; run folder {self.dir} (result.json says completed: false)", file=sys.stderr)
        if issubclass(exc_type, KeyboardInterrupt):
            raise SystemExit(130)
        if issubclass(exc_type, (FloatingPointError, OSError)):  # a NaN, a full disk: the line above says it all
            raise SystemExit(1)
        return False
