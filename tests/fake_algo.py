"""A stand-in for an algorithm script in the sweep tests: the run-folder interface of issue 11 without any
training, standard library only, so that it starts in milliseconds and a sweep of it takes seconds.

- `--resume` continues from OUTPUT_DIR/RUN_NAME/checkpoint.pt (an error if there is none); `--overwrite`
  clears the folder's previous outputs (not run.log, .lock, exit_code); a folder holding a run
  (config.json, metrics.csv or checkpoint.pt) is refused without one of the two (exit 2).
- Each iteration sleeps --sleep seconds, appends a row to metrics.csv and prints `iter I/N`; every
  --checkpoint-every iterations it writes checkpoint.pt and checkpoint.json atomically.
- SIGTERM or SIGINT: checkpoint of the last completed iteration, result.json completed: false, exit 130.
- At the end: result.json completed: true (final_score = N), the checkpoint deleted.
The tests copy it into a scratch repository root beside a copy of scripts/ (see test_sweep_faults.py).
"""

import argparse
import json
import os
import signal
import sys
import time

SWEEP_FILES = {"run.log", ".lock", "exit_code"}


def write_json(path, value):
    with open(f"{path}.tmp", "w") as f:
        json.dump(value, f)
    os.replace(f"{path}.tmp", path)


def main():
    p = argparse.ArgumentParser()
    for flag in ("--env-id", "--output-dir", "--run-name"):
        p.add_argument(flag, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--num-iterations", type=int, default=5)
    p.add_argument("--sleep", type=float, default=0.0)
    p.add_argument("--checkpoint-every", type=int, default=1)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args()
    run_dir = os.path.join(a.output_dir, a.run_name)
    os.makedirs(run_dir, exist_ok=True)
    path = {f: os.path.join(run_dir, f) for f in ("config.json", "metrics.csv", "checkpoint.pt", "result.json")}
    start = 0
    if a.resume:
        if not os.path.exists(path["checkpoint.pt"]):
            sys.exit(f"error: --resume: no checkpoint.pt in {run_dir}")
        with open(path["checkpoint.pt"]) as f:
            start = json.load(f)["iteration"]
        with open(path["metrics.csv"]) as f:
            rows = f.readlines()[: start + 1]  # the header and the checkpointed iterations
        with open(path["metrics.csv"], "w") as f:
            f.writelines(rows)
    elif {"config.json", "metrics.csv", "checkpoint.pt"} & set(os.listdir(run_dir)) and not a.overwrite:
        print(f"error: {run_dir} already holds a run: --resume or --overwrite", file=sys.stderr)
        sys.exit(2)
    elif a.overwrite:
        for name in set(os.listdir(run_dir)) - SWEEP_FILES:
            os.remove(os.path.join(run_dir, name))
    write_json(path["config.json"], {"algo": "fake_algo", "args": vars(a)})
    with open(os.path.join(run_dir, "pid.tmp"), "w") as f:  # renamed whole: a test never reads it half-written
        f.write(str(os.getpid()))
    os.replace(os.path.join(run_dir, "pid.tmp"), os.path.join(run_dir, "pid"))

    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(1))

    def checkpoint(iteration):
        info = {"iteration": iteration, "global_step": iteration, "num_iterations": a.num_iterations, "time": 0.0}
        write_json(path["checkpoint.pt"], info)
        write_json(os.path.join(run_dir, "checkpoint.json"), info)

    done = start
    with open(path["metrics.csv"], "a") as metrics:
        if start == 0:
            metrics.write("iteration,return_mean\n")
        for i in range(start + 1, a.num_iterations + 1):
            time.sleep(a.sleep)
            if stop:
                break
            metrics.write(f"{i},{float(i)}\n")
            metrics.flush()
            print(f"iter {i}/{a.num_iterations}", flush=True)
            done = i
            if i % a.checkpoint_every == 0:
                checkpoint(i)
    if stop or done < a.num_iterations:
        checkpoint(done)
        write_json(path["result.json"], {"completed": False, "error": "interrupted", "iterations": done})
        sys.exit(130)
    write_json(path["result.json"], {"completed": True, "final_score": float(done), "iterations": done})
    for name in ("checkpoint.pt", "checkpoint.json"):
        os.remove(os.path.join(run_dir, name))


if __name__ == "__main__":
    main()
