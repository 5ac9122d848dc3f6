"""What the sweep scripts share in Python (standard library only: it runs beside any training, with any python): the
grid of a sweep (rows of algo, env, seed, run name), the one spelling of run names, the state of the run folders.

A run folder OUTPUT_DIR/{env}__{algo}__{seed} written through scripts/run_one.sh holds run.log (every attempt's
output), .lock (held while an attempt runs), exit_code (written when an attempt ends) and what the algorithm script
writes (config.json, metrics.csv, result.json, checkpoint.pt and checkpoint.json while unfinished, ...). Its state:

  completed  result.json says completed: true
  running    an attempt holds .lock
  resumable  not completed, and checkpoint.pt is there: the next attempt continues from it (--resume)
  failed     anything else that exists: result.json says completed: false (crash, NaN, Ctrl-C), or the
             script exited non-zero before writing one (a bad argument), or the attempt was killed
  missing    no run folder (never started, or still queued on SLURM)
"""

import argparse
import ast
import fcntl
import inspect
import json
import os
import re
import shutil
import signal
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRID_FILE = "sweep_runs.tsv"
STATES = ("completed", "running", "resumable", "failed", "missing")


def fail(message):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def paper_tasks():
    """common.PAPER_TASKS, read from the source without importing torch, gymnasium or dm_control."""
    with open(os.path.join(ROOT, "common", "envs.py")) as f:
        for node in ast.parse(f.read()).body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "PAPER_TASKS" for t in node.targets):
                return list(ast.literal_eval(node.value))
    fail("PAPER_TASKS not found in common/envs.py")


def parse_seeds(text):
    """`10` -> 1..10 (the scripts' default seed is 1), `0-9` -> 0..9, `1 4 7` or `1,4,7` -> those; else ValueError."""
    text = text.strip()
    if m := re.fullmatch(r"(\d+)\s*-\s*(\d+)", text):
        if int(m[2]) < int(m[1]):
            raise ValueError(f"{text!r}: empty range (the range is inclusive: 0-9 means ten seeds)")
        return list(range(int(m[1]), int(m[2]) + 1))
    items = [s for s in re.split(r"[\s,]+", text) if s]
    if not items or not all(s.isdigit() for s in items) or text.isdigit() and int(text) < 1:
        raise ValueError(f'{text!r}: expected a count >= 1 (10), an inclusive range (0-9) or a list ("1 2 3" or 1,2,3)')
    if len(set(items)) != len(items):
        raise ValueError(f"{text!r}: a seed is repeated")
    return list(range(1, int(text) + 1)) if text.isdigit() else [int(s) for s in items]


def env_name(env_id):
    """The env part of a run name, as common.folder spells it (common.parse_env_id(env_id)[1] with / as _), without
    importing dm_control: `dm_control/x-y-v0` -> `x-y`, `Hopper-v5` -> `Hopper-v5`."""
    if env_id.startswith("dm_control/"):
        env_id = env_id[len("dm_control/") :].removesuffix("-v0")
    return env_id.replace("/", "_")


def run_name(algo, env_id, seed):
    """The run folder's name in a sweep (and a tune.py trial): {env}__{algo}__{seed}."""
    return f"{env_name(env_id)}__{algo}__{seed}"


def parse_run_name(name):
    """(algo, env, seed) of a folder named {env}__{algo}__{seed}, or None for any other name."""
    parts = name.split("__")
    if len(parts) == 3 and all(parts) and parts[2].isdigit():
        return parts[1], parts[0], int(parts[2])


def grid(algos, envs, seeds):
    """The rows (algo, env, seed, run name) of a sweep. Every bad value fails here, once, before any run starts."""
    algos, envs = [a.removesuffix(".py") for a in algos.replace(",", " ").split()], envs.replace(",", " ").split()
    for flag, given, example in [("--algos", algos, '"ppo_trajkl spo"'), ("--envs", envs, "cheetah-run, or paper"),
                                 ("--seeds", seeds.strip(), "10")]:  # fmt: skip
        if not given:
            fail(f"{flag} is required (e.g. {flag} {example})")
    known = sorted({f[:-3] for f in os.listdir(ROOT) if f.endswith(".py")} - {"setup", "conftest"})
    for algo in algos:
        if algo not in known:
            fail(f"unknown algorithm script {algo!r} (no {algo}.py in {ROOT}); available: {' '.join(known)}")
    paper = paper_tasks()
    if "paper" in envs and envs != ["paper"]:
        fail("--envs paper stands for the paper's 13 tasks and cannot be mixed with other ids")
    envs = paper if envs == ["paper"] else envs
    for env_id in envs:
        if not re.fullmatch(r"[A-Za-z0-9._/-]+", env_id):  # plain words, for the SLURM batch script
            fail(f"--envs: {env_id!r} is not an env id (letters, digits and ._/- only)")
        if env_name(env_id) not in paper:  # resolved by common.envs, which imports dm_control: a few seconds
            sys.path.insert(0, ROOT)
            from common.envs import parse_env_id

            try:
                parse_env_id(env_id)
            except ValueError as e:
                fail(str(e))
    try:
        rows = [(a, e, s, run_name(a, e, s)) for a in algos for e in envs for s in parse_seeds(seeds)]
    except ValueError as e:
        fail(f"--seeds {e}")
    if len({r[3] for r in rows}) != len(rows):
        fail("two entries of the grid map to the same run name (an algo or env given twice?)")
    return rows


def read_grid(lines):
    return [(algo, env, int(seed), name) for algo, env, seed, name in (ln.rstrip("\n").split("\t") for ln in lines)]


def format_grid(rows):
    return "".join(f"{a}\t{e}\t{s}\t{n}\n" for a, e, s, n in rows)


def check_run_args(tool, args):
    """Exit 2 naming each argument for the runs that the sweep sets itself, in any spelling tyro accepts (--env-id,
    --env_id, --env-id=X): passed on, it would silently override the sweep's own value."""
    own, mode = tool == "run_one.sh", "nothing: it passes --resume on a checkpoint, --overwrite to redo a failed run"
    use = {"--seed": "the SEED argument" if own else "--seeds", "--env-id": "the ENV argument" if own else "--envs",
           "--output-dir": "the OUTPUT_DIR argument" if own else "--output-dir (before --)",
           "--run-name": "nothing: run names are {env}__{algo}__{seed} (one output folder per variant)",
           **dict.fromkeys(("--resume", "--overwrite", "--no-resume", "--no-overwrite"), mode)}  # fmt: skip
    refused = [(a, f) for a in args if a.startswith("--") and (f := a.split("=")[0].replace("_", "-")) in use]
    for arg, flag in refused:
        print(f"error: {arg!r} in the arguments for the runs: {tool} sets {flag} itself; use {use[flag]}",
              file=sys.stderr)  # fmt: skip
    if refused:
        raise SystemExit(2)


def read_json_object(path):
    """(dict, None) for a JSON object, (None, None) for no such file, else (None, why it is not one). Never raises."""
    name = os.path.basename(path)
    try:
        with open(path, "rb") as f:
            value = json.loads(f.read())
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, f"unreadable {name} ({e.strerror or e})"
    except ValueError as e:  # JSONDecodeError, or bytes that are not UTF-8
        return None, f"{name} is not valid JSON ({e})"
    if not isinstance(value, dict):
        return None, f"{name} is not a JSON object (it holds {type(value).__name__} {str(value)[:40]!r})"
    return value, None


def last_error_line(log_path):
    """The last attempt's most telling line in run.log: the last naming an error, else the last (not run_one.sh's)."""
    try:
        with open(log_path, errors="replace") as f:
            _, marker, attempt = f.read().rpartition("=== run_one ")
    except OSError as e:
        return f"no readable run.log ({e.strerror or e})"
    lines = [ln.strip(" \t│┃|╭╮╰╯─━") for ln in attempt.splitlines()[1 if marker else 0 :]]
    lines = [ln for ln in lines if re.search(r"[^\W_]", ln) and not ln.startswith("=== run_one")]
    errors = [ln for ln in lines if re.search(r"error|Unrecognized|Traceback|Killed|Terminated", ln, re.IGNORECASE)]
    return (errors or lines or ["empty log"])[-1]


def stop_reason(run_dir, result, problem):
    """Why an attempt that is not running did not complete."""
    try:
        with open(os.path.join(run_dir, "exit_code"), errors="replace") as f:
            code = f.read().strip()
    except OSError:  # none, or unreadable: as if the attempt had been killed before writing it
        code = None
    if code and code.isdigit() and 128 < int(code) < 128 + 65 and code != "130":  # killed by signal N: 128 + N
        name = next((s.name for s in signal.Signals if s == int(code) - 128), f"signal {int(code) - 128}")
        return f"killed ({name}{'; out of memory?' if name == 'SIGKILL' else ''})"  # any result.json is older
    if problem or result is not None:
        return problem or str(result.get("error") or "result.json says completed: false")
    if config_problem := read_json_object(os.path.join(run_dir, "config.json"))[1]:
        return config_problem
    log = last_error_line(os.path.join(run_dir, "run.log"))
    return {None: f"killed: no result.json and no exit status ({log})", "130": "killed (SIGINT)",
            "0": "exited 0 without writing result.json"}.get(code, f"exit {code}: {log}")  # fmt: skip


def run_state(run_dir, locked=None):
    """(state, detail) of a run folder; locked: an attempt holds .lock (None: probe it; False from run_one.sh)."""
    if not os.path.isdir(run_dir):
        return "missing", "not started"
    result, problem = read_json_object(os.path.join(run_dir, "result.json"))
    if result is not None and result.get("completed") is True:
        score = result.get("final_score")
        return "completed", f"final_score {score:.2f}" if isinstance(score, (int, float)) else "completed"
    if locked is None:  # an attempt holds LOCK_EX; this probe's LOCK_SH, released at once, would wait it out
        try:
            with open(os.path.join(run_dir, ".lock")) as f:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except FileNotFoundError:
            pass
        except BlockingIOError:
            return "running", "an attempt holds .lock"
    reason = stop_reason(run_dir, result, problem)
    if not os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        return "failed", reason
    info, info_problem = read_json_object(os.path.join(run_dir, "checkpoint.json"))
    if info and isinstance(info.get("iteration"), int) and isinstance(info.get("num_iterations"), int):
        return "resumable", f"resumable at iteration {info['iteration']}/{info['num_iterations']}; stopped: {reason}"
    return "resumable", f"resumable ({info_problem or 'checkpoint.json names no iteration'}); stopped: {reason}"


def cmd_grid(a):
    """print the rows of a sweep's grid; exit 2 on a bad value, or on an argument for the runs the sweep sets"""
    check_run_args(a.tool, a.run_args)
    sys.stdout.write(format_grid(grid(a.algos or "", a.envs or "", a.seeds or "")))


def cmd_name(a):
    """print the run name {env}__{algo}__{seed}; exit 2 on an argument for the run that run_one.sh sets itself"""
    check_run_args("run_one.sh", a.run_args)
    if not a.seed.isdigit():
        fail(f"SEED must be a non-negative integer, got {a.seed!r}")
    print(run_name(a.algo.removesuffix(".py"), a.env, int(a.seed)))


def cmd_check(a):
    """print a run folder's state and its detail, tab-separated; exit 0 iff completed"""
    state, detail = run_state(a.run_dir, locked=False if a.held else None)
    print(f"{state}\t{detail}")
    raise SystemExit(0 if state == "completed" else 1)


def cmd_pending(a):
    """print the grid's rows (stdin) neither completed nor running, after a line: their number, a note on the rest;
    with --record, first add the rows to OUTPUT_DIR/sweep_runs.tsv, so that the status knows which runs are missing"""
    rows = read_grid(sys.stdin)
    if a.record:
        os.makedirs(a.output_dir, exist_ok=True)
        with open(os.path.join(a.output_dir, GRID_FILE), "a+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)  # sweeps into one folder may record at once: one at a time, each row once
            f.seek(0)
            seen = {r[3] for r in read_grid(f)}
            f.write(format_grid(r for r in rows if r[3] not in seen))
    states = [run_state(os.path.join(a.output_dir, r[3]))[0] for r in rows]
    todo = [r for r, s in zip(rows, states) if s not in ("completed", "running")]
    note = f"{len(rows)} runs, {states.count('completed')} already completed"
    note += f", {states.count('running')} running elsewhere (not started again)" if "running" in states else ""
    sys.stdout.write(f"{len(todo)}\t{note}\n" + format_grid(todo))


def cmd_report(a):
    """The state of every run of a sweep (sweep.sh's, sweep_slurm.sh's or reproduce.sh's), from its run folders.
    The grid: the one the launchers recorded in OUTPUT_DIR/sweep_runs.tsv, else the run folders found.
    Re-running the launcher runs what is not completed. Exit status: 0 all completed, 1 if not, 2 on bad arguments."""
    if not os.path.isdir(a.output_dir):
        fail(f"no such folder: {a.output_dir}")
    recorded, source = os.path.join(a.output_dir, GRID_FILE), "the sweep's grid"
    if a.grid:
        rows = read_grid(sys.stdin)
    elif os.path.exists(recorded):
        with open(recorded) as f:
            fcntl.flock(f, fcntl.LOCK_SH)  # not while a launcher adds to it
            rows, source = read_grid(f), GRID_FILE
    else:  # no grid known: the folders named like runs, none of which can be missing
        rows = [(*parse_run_name(n), n) for n in sorted(os.listdir(a.output_dir)) if parse_run_name(n)]
        rows, source = [r for r in rows if os.path.isdir(os.path.join(a.output_dir, r[3]))], "the run folders found"
        source += " (no grid known: none counts as missing)"
    if not rows:
        fail(f"{a.output_dir} holds no run folder of a sweep ({{env}}__{{algo}}__{{seed}}) and no {GRID_FILE}: "
             "is it the sweep's --output-dir?")  # fmt: skip
    by_state = {state: [] for state in STATES}
    for *_, name in rows:
        state, detail = run_state(os.path.join(a.output_dir, name))
        by_state[state].append((name, detail, os.path.join(a.output_dir, name, "run.log")))
    print(f"{a.output_dir}: {len(rows)} runs ({source}): " + ", ".join(f"{len(v)} {k}" for k, v in by_state.items()))
    for state in ("failed", "resumable", "running", "missing", "completed"):
        entries = by_state[state]
        shown = entries if state == "failed" else [] if state == "completed" else entries[:20]  # completed: counted
        if shown:
            print(f"{state}:")
        for name, detail, log in shown:
            more = {"running": f"  log: {log}", "completed": f"  ({detail})", "missing": ""}
            print(f"  {name}" + more.get(state, f"  log: {log}\n      {detail}"))
        if shown and len(shown) < len(entries):
            print(f"  ... and {len(entries) - len(shown)} more")
    raise SystemExit(0 if len(by_state["completed"]) == len(rows) else 1)


def cmd_collect(a):
    """copy the small files of a sweep's run folders into a results folder that can be committed, then its tables

    Copies config.json, result.json, metrics.csv and eval.json of every run folder below RUNS_DIR (a folder holding
    config.json) to RESULTS_DIR/runs/<run folder name>/ (not completed: as it stands, or with --in-progress to DIR),
    refreshing older copies. Then makes the tables and figures from the copies alone: scripts/aggregate.py
    RESULTS_DIR/runs --out RESULTS_DIR/analysis (needs pip install -e ".[analysis]"; no completed copy: exit 0)."""
    src, copies = os.path.realpath(a.runs_dir), os.path.realpath(os.path.join(a.results_dir, "runs"))
    wip = os.path.realpath(a.in_progress) if a.in_progress else None
    if a.in_progress == "" or not os.path.isdir(src):
        fail("--in-progress needs a folder" if a.in_progress == "" else f"RUNS_DIR {a.runs_dir!r} is not a folder")
    if any(src == out or src.startswith(out + os.sep) for out in (copies, wip) if out):
        fail(f"RUNS_DIR {a.runs_dir!r} is where the copies go: collect from the sweep's own folder")
    runs = []
    for folder, subfolders, files in os.walk(src):  # not into the copies, nor into tables
        subfolders[:] = [f for f in subfolders if f != "analysis" and os.path.join(folder, f) not in (copies, wip)]
        runs += [folder] if "config.json" in files else []
    names = [os.path.basename(run) for run in runs]
    if not runs:
        fail(f"no run folder (a folder holding config.json) in {a.runs_dir}")
    if twins := sorted({n for n in names if names.count(n) > 1}):
        fail(f"run folders of the same name below {a.runs_dir} would overwrite each other's copies: {', '.join(twins)}"
             " (collect each sub-folder into a results folder of its own)")  # fmt: skip
    small, done = ["config.json", "result.json", "metrics.csv", "eval.json"], 0
    carry = ["checkpoint.pt", "checkpoint.json", "run.log"]
    for run, name in sorted(zip(runs, names)):
        completed, dest, files = run_state(run)[0] == "completed", os.path.join(copies, name), small
        if wip and not completed:  # nothing unfinished among the results
            shutil.rmtree(dest, ignore_errors=True)
            dest, files = os.path.join(wip, name), small + carry
        elif wip:
            shutil.rmtree(os.path.join(wip, name), ignore_errors=True)
        os.makedirs(dest, exist_ok=True)
        for f in small + carry:
            if f in files and os.path.isfile(os.path.join(run, f)):
                shutil.copy2(os.path.join(run, f), os.path.join(dest, f))
            elif os.path.isfile(os.path.join(dest, f)):
                os.remove(os.path.join(dest, f))
        done += completed
    carried = f", {len(runs) - done} unfinished to {a.in_progress}" if wip else ""
    print(f"copied {len(runs)} run folder(s) from {a.runs_dir} ({done} completed{carried})", flush=True)
    copied = os.listdir(copies) if os.path.isdir(copies) else []  # all may have gone to --in-progress
    if not any(run_state(os.path.join(copies, n))[0] == "completed" for n in copied):
        print(f"no run in {copies} is completed yet: no tables made")
        return
    os.execv(sys.executable, [sys.executable, os.path.join(ROOT, "scripts", "aggregate.py"), copies, "--out",
                              os.path.join(a.results_dir, "analysis")])  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    commands = {cmd_grid: [], cmd_name: ["algo", "env", "seed"], cmd_check: ["run_dir"],
                cmd_pending: ["output_dir"], cmd_report: ["output_dir"],
                cmd_collect: ["runs_dir", "results_dir"]}  # fmt: skip
    for func, positional in commands.items():  # each subcommand's help is its function's docstring
        doc = inspect.cleandoc(func.__doc__)
        p = sub.add_parser(func.__name__[4:], help=doc.split("\n")[0], description=doc,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
        p.set_defaults(func=func)
        for name in positional:
            p.add_argument(name, metavar=name.upper())
        if func is cmd_grid:
            p.add_argument("--algos", help='algorithm scripts, without .py, e.g. "ppo_trajkl spo"')
            p.add_argument("--envs", help="env ids, or `paper` for the 13 tasks of Table 2")
            p.add_argument("--seeds", help='a count (10 = seeds 1..10), an inclusive range (0-9) or a list ("1 2 3")')
        if func in (cmd_grid, cmd_name):
            p.add_argument("run_args", nargs="*", metavar="RUN_ARGS", help="the arguments for the runs, after --")
    sub.choices["grid"].add_argument("--tool", default="sweep.sh", help="the launcher, as an error names it")
    sub.choices["check"].add_argument("--held", action="store_true", help="run_one.sh holds the lock: do not probe it")
    sub.choices["pending"].add_argument("--record", action="store_true", help="record the grid first")
    report = sub.choices["report"]
    report.prog, report.epilog = "scripts/sweep_status.sh", "The states:" + __doc__.split("Its state:")[1]
    report.add_argument("--grid", help="`-`: the grid's rows from stdin, as the launchers pass them")
    collect = sub.choices["collect"]
    collect.prog = "scripts/collect_results.sh"
    wip = "a run not completed goes to DIR/<run folder name>/, with checkpoint.pt, checkpoint.json and run.log: a "
    wip += "sweep re-run with DIR (copied anywhere) as its --output-dir resumes it; a later collection that finds it "
    collect.add_argument("--in-progress", metavar="DIR", help=wip + "completed moves it")
    args = parser.parse_args()
    if getattr(args, "output_dir", None):
        args.output_dir = os.path.abspath(args.output_dir)
    args.func(args)


if __name__ == "__main__":
    main()
