"""The run folder OUTPUT_DIR/RUN_NAME that every script writes: config.json at once, a metrics.csv row and
TensorBoard scalars per iteration (common.metrics), result.json at the end, also after a crash or Ctrl-C
(common.signals), checkpoint.pt to resume from bit for bit (common.checkpoint), model.pt and videos."""

import math
import os
import signal
import sys
import time

import numpy as np
import threadpoolctl
import torch

from common import signals
from common.checkpoint import load_checkpoint, save_checkpoint, take_snapshot
from common.files import atomic_write, lock_run_folder, remove_stale_temporaries, temporary_name
from common.folder import clear_outputs, make_run_folder, write_config, write_json
from common.metrics import MetricWriters
from common.progress import Progress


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


class RunLogger:
    """The run folder, as a context manager around the training loop: `run.iterations()` counts, `run.log(row)`
    writes each iteration's row; leaving the block writes result.json (`completed: false` and the error after a
    crash or Ctrl-C) and model.pt, eval.json if asked.

    Checkpoints: `state` names the objects whose state_dict() a resumed run needs (networks, optimisers, the
    observation statistics) and `envs` the vector env. After each logged iteration their state, the RNGs of
    torch, numpy, Python and of every env, and the rows so far are copied in memory (the snapshot); it is
    written to checkpoint.pt every --checkpoint-every iterations and when a SIGTERM or SIGINT stops the run.
    --resume loads it back into `state` and `envs`, and the run continues as if it had never stopped: the
    same rows, result and TensorBoard scalars (timing apart). A completed run deletes its checkpoint."""

    def __init__(self, args, script_file, state=None, envs=None, extra_config=None):
        self.algo = os.path.splitext(os.path.basename(script_file))[0]
        if args.exp_name is None:  # CleanRL's default: the script's name (config.json records it)
            args.exp_name = self.algo
        self.args, self.state, self.envs = args, state or {}, envs
        self.rows, self.iteration, self.env_steps, self.elapsed_before = [], 0, 0, 0.0
        self.start, self.result, self.eval_return, self.snapshot, self.saved_at = time.time(), None, None, None, 0
        self.run_name, self.dir = make_run_folder(args)
        self.lock = lock_run_folder(self.dir)  # before anything is written or cleared; held until close()
        remove_stale_temporaries(self.dir)  # a killed writer's: no other writer is in the folder now
        signals.take()  # one left by an earlier RunLogger of this process whose setup failed: not this run's
        signals.hold()  # a signal in the setup stops the run at its first iteration, inside the training loop's `with`
        signals.arm()
        self.checkpoint_path = os.path.join(self.dir, "checkpoint.pt")
        if args.overwrite:
            clear_outputs(self.dir)
        checkpoint = None
        if args.resume:
            checkpoint = load_checkpoint(self.checkpoint_path, self.algo, self.state, envs)
            self.rows, self.iteration, self.env_steps = (checkpoint[k] for k in ("rows", "iteration", "env_steps"))
            self.elapsed_before, self.snapshot, self.saved_at = checkpoint["wall_time_s"], checkpoint, self.iteration
        resumed_at = self.iteration if checkpoint is not None else None
        if "agent" in self.state:  # where the networks ran (--cuda)
            extra_config = {"device": str(next(self.state["agent"].parameters()).device), **(extra_config or {})}
        config = write_config(self.dir, self.algo, args, script_file, extra_config, resumed_at)
        if os.path.exists(os.path.join(self.dir, "result.json")):
            os.remove(os.path.join(self.dir, "result.json"))  # a stale result must not outlive a rerun
        track = dict(project=args.wandb_project_name, entity=args.wandb_entity, name=self.run_name)
        self.writers = MetricWriters(
            self.dir, config, rows=self.rows if checkpoint else None, global_step=self.env_steps,
            wandb_id=checkpoint["wandb_id"] if checkpoint else None, track=track if args.track else None,
        )  # fmt: skip
        self.by_steps = args.total_timesteps > 0  # which budget ends the run
        self.total = args.total_timesteps if self.by_steps else args.num_iterations
        done_before = self.env_steps if self.by_steps else self.iteration
        self.progress = Progress(args.quiet, self.run_name, self.total, self.by_steps, done_before, self.elapsed_before)
        resumed = f", resumed at iteration {self.iteration}" if checkpoint is not None else ""
        self.progress.say(f"run folder {os.path.abspath(self.dir)}: {self.algo} on {args.env_id}, seed {args.seed}, "
                          f"{self.total} {'env steps' if self.by_steps else 'iterations'}{resumed}")  # fmt: skip

    def take_snapshot(self):
        """What checkpoint.pt would hold now, as of the iteration just logged."""
        wall_time_s = self.elapsed_before + time.time() - self.start
        return take_snapshot(self.algo, self.args, self.iteration, self.env_steps, self.rows, wall_time_s,
                             self.state, self.envs, self.writers.wandb_id)  # fmt: skip

    def save_checkpoint(self):
        """The latest snapshot to checkpoint.pt, unless it is there already."""
        if self.snapshot is not None and self.snapshot["iteration"] != self.saved_at:
            save_checkpoint(self.checkpoint_path, self.snapshot, self.args.num_iterations)
            self.saved_at = self.snapshot["iteration"]

    def iterations(self, num_iterations):
        """1, 2, ..., num_iterations, remembered for error messages; with --total-timesteps, until the first
        logged batch that reaches it instead."""
        signals.hold(False)
        while (self.env_steps < self.total) if self.by_steps else (self.iteration < num_iterations):
            signals.stop_if_signalled()  # one received while the run was set up (or lost: stop_if_signalled)
            self.iteration += 1
            yield self.iteration

    def log(self, row):
        """One iteration's metrics: a metrics.csv row (columns fixed by the first row), TensorBoard, wandb, the
        progress line; then the snapshot of the iteration, written to checkpoint.pt every --checkpoint-every."""
        with signals.deferred():  # the counters, the row and its snapshot change together
            self.iteration, self.env_steps = row["iteration"], row["global_step"]
            self.writers.write(row)
            self.rows.append(row)
            self.snapshot = self.take_snapshot()
            if self.args.checkpoint_every and row["iteration"] % self.args.checkpoint_every == 0:
                self.save_checkpoint()
        self.progress.row(row)

    def save_video(self, frames, fps, iteration):
        """--capture-video: frames of env 0's training episode to videos/rl-video-episode-E.mp4, E = iteration - 1,
        CleanRL's name (gymnasium's RecordVideo counts episodes from 0); returns the path."""
        from common.rollout import _video_writer

        os.makedirs(os.path.join(self.dir, "videos"), exist_ok=True)
        path = os.path.join(self.dir, "videos", f"rl-video-episode-{iteration - 1}.mp4")
        tmp = f"{temporary_name(path)}.mp4"  # imageio picks the format by the extension
        with _video_writer(tmp, fps) as writer:
            for frame in frames:
                writer.append_data(frame)
        os.replace(tmp, path)
        return path

    def save_model(self, state):
        """--save-model: torch.save to model.pt atomically; returns the path."""
        path = os.path.join(self.dir, "model.pt")
        with atomic_write(path, "wb") as f:
            torch.save(state, f)
        return path

    def write_json(self, name, obj):
        write_json(os.path.join(self.dir, name), obj)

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
            self.progress.say(f"done: final score {score} (mean return, last 15% of {len(self.rows)} iterations)"
                        f"{evaluation}; {os.path.abspath(os.path.join(self.dir, 'result.json'))}")  # fmt: skip

    def close(self):
        self.progress.close()
        self.writers.close()
        self.lock.close()  # the folder's lock (run_one.sh's, when it handed it down, stays its own)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        signals.hold(False)  # a block without iterations()
        signum = signals.take()  # acted on here: nothing below raises it again
        if exc_type is None and signum is not None:  # its raise was lost after the last check: stop as it would have
            exc_type, exc = KeyboardInterrupt, KeyboardInterrupt(signal.Signals(signum).name)
        if exc_type is None:
            if self.result is None:
                self.finish(completed=True)
            self.close()
            return False
        where = f"at iteration {self.iteration}"
        if issubclass(exc_type, KeyboardInterrupt):
            self.save_checkpoint()  # the last completed iteration: --resume continues from it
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
