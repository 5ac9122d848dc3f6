"""State of the runs of a sweep, read from the run folders themselves (used by the sweep scripts).

Standard library only: it runs before (and beside) any training, with whatever `python` is on PATH.

A run folder OUTPUT_DIR/{env}__{algo}__{seed} written through scripts/run_one.sh holds run.log (every
attempt's stdout and stderr), .lock (held while an attempt runs), exit_code (written when an attempt
ends) and what the algorithm script writes (config.json, metrics.csv, result.json, ...). Its state:

  completed  result.json says completed: true
  running    an attempt holds .lock
  failed     anything else that exists: result.json says completed: false (crash, NaN, Ctrl-C), or the
             script exited non-zero before writing one (a bad argument), or the attempt was killed
  missing    no run folder (never started, or still queued on SLURM)

Subcommands (see --help): grid, check, pending, record, report.
"""

import argparse
import ast
import errno
import fcntl
import json
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRID_FILE = "sweep_runs.tsv"  # every (algo, env, seed, name) a launcher was asked for in this folder
NOT_ALGORITHMS = {"setup", "conftest"}  # *.py at the root that are not algorithm scripts


def fail(message):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


# ---------------------------------------------------------------------------------------------------------
# The grid: (algo, env, seed) triples and their run names
# ---------------------------------------------------------------------------------------------------------
def paper_tasks(root=ROOT):
    """common.PAPER_TASKS, read from the source without importing torch, gymnasium or dm_control."""
    with open(os.path.join(root, "common", "envs.py")) as f:
        tree = ast.parse(f.read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "PAPER_TASKS" for t in node.targets):
            return list(ast.literal_eval(node.value))
    fail("PAPER_TASKS not found in common/envs.py")


def algorithm_scripts(root=ROOT):
    names = (f[:-3] for f in os.listdir(root) if f.endswith(".py") and not f.startswith(("_", "test")))
    return sorted(n for n in names if n not in NOT_ALGORITHMS)


def parse_seeds(text):
    """`10` -> 1..10 (the scripts' default seed is 1); `0-9` -> 0..9; `1 4 7` or `1,4,7` -> those seeds."""
    text = text.strip()
    if re.fullmatch(r"\d+", text):
        count = int(text)
        if count < 1:
            fail(f"--seeds {text!r}: a count of seeds must be >= 1")
        return list(range(1, count + 1))
    if m := re.fullmatch(r"(\d+)\s*-\s*(\d+)", text):
        first, last = int(m[1]), int(m[2])
        if last < first:
            fail(f"--seeds {text!r}: empty range (the range is inclusive: 0-9 means ten seeds)")
        return list(range(first, last + 1))
    items = [s for s in re.split(r"[\s,]+", text) if s]
    if not items or not all(re.fullmatch(r"\d+", s) for s in items):
        fail(f'--seeds {text!r}: expected a count (10), an inclusive range (0-9) or a list ("1 2 3" or 1,2,3)')
    seeds = [int(s) for s in items]
    if len(set(seeds)) != len(seeds):
        fail(f"--seeds {text!r}: a seed is repeated")
    return seeds


def env_name(env_id):
    """The env part of a run name, as common.run.RunLogger spells it: `dm_control/x-y-v0` -> `x-y`."""
    if env_id.startswith("dm_control/"):
        env_id = env_id[len("dm_control/") :].removesuffix("-v0")
    return env_id.replace("/", "_")


def run_name(algo, env_id, seed):
    return f"{env_name(env_id)}__{algo}__{seed}"


def check_envs(envs, root):
    """Unknown env ids fail here, once, rather than in every run. The paper's tasks need no check; any other
    id is resolved by common.envs.parse_env_id (which imports gymnasium and dm_control: a few seconds)."""
    known = set(paper_tasks(root))
    others = [e for e in envs if env_name(e) not in known]
    if not others:
        return
    sys.path.insert(0, root)
    from common.envs import parse_env_id

    for env_id in others:
        try:
            parse_env_id(env_id)
        except ValueError as e:
            fail(str(e))


def grid(algos, envs, seeds, root=ROOT, check=True):
    algos = [a.removesuffix(".py") for a in algos.replace(",", " ").split()]
    envs = envs.replace(",", " ").split()
    for env_id in envs:
        if not re.fullmatch(r"[A-Za-z0-9._/-]+", env_id):
            fail(f"--envs: {env_id!r} is not an env id (letters, digits and ._/- only)")
    if not algos:
        fail("--algos is empty")
    if not envs:
        fail("--envs is empty")
    known = algorithm_scripts(root)
    for algo in algos:
        if algo not in known:
            fail(f"unknown algorithm script {algo!r} (no {algo}.py in {root}); available: {' '.join(known)}")
    if envs == ["paper"]:
        envs = paper_tasks(root)
    elif "paper" in envs:
        fail("--envs paper stands for the paper's 13 tasks and cannot be mixed with other ids")
    if check:
        check_envs(envs, root)
    rows = [(a, e, s, run_name(a, e, s)) for a in algos for e in envs for s in parse_seeds(seeds)]
    names = [r[3] for r in rows]
    if len(set(names)) != len(names):
        fail("two entries of the grid map to the same run name (an algo or env given twice?)")
    return rows


def read_grid(lines):
    rows = []
    for line in lines:
        if line.strip():
            algo, env, seed, name = line.rstrip("\n").split("\t")
            rows.append((algo, env, int(seed), name))
    return rows


def format_grid(rows):
    return "".join(f"{a}\t{e}\t{s}\t{n}\n" for a, e, s, n in rows)


# ---------------------------------------------------------------------------------------------------------
# The state of one run folder
# ---------------------------------------------------------------------------------------------------------
def is_locked(run_dir):
    """True while an attempt (run_one.sh, or the python it started) holds the folder's .lock."""
    try:
        fd = os.open(os.path.join(run_dir, ".lock"), os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # run_one.sh holds LOCK_EX; waits out this probe
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return True
        raise
    finally:
        os.close(fd)


def last_error_line(log_path):
    """The most telling line of the last attempt in run.log: the last one that names an error."""
    try:
        with open(log_path, errors="replace") as f:
            text = f.read()
    except FileNotFoundError:
        return "no run.log"
    attempt = text.rsplit("=== run_one ", 1)[-1].splitlines()[1:] if "=== run_one " in text else text.splitlines()
    lines = [ln.strip(" \t│┃|╭╮╰╯─━") for ln in attempt]
    lines = [ln for ln in lines if ln and not re.fullmatch(r"[\W_]+", ln)]
    for ln in reversed(lines):
        if re.search(r"error|Unrecognized|Traceback|Killed|Terminated", ln, re.IGNORECASE):
            return ln
    return lines[-1] if lines else "empty log"


def run_state(run_dir):
    """(state, detail) of one run folder; state in completed, running, failed, missing."""
    if not os.path.isdir(run_dir):
        return "missing", "not started"
    result = None
    try:
        with open(os.path.join(run_dir, "result.json")) as f:
            result = json.load(f)
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as e:  # result.json is written atomically, so this should never happen
        result = {"completed": False, "error": f"unreadable result.json ({e})"}
    if isinstance(result, dict) and result.get("completed") is True:
        score = result.get("final_score")
        return "completed", f"final_score {score:.2f}" if isinstance(score, (int, float)) else "completed"
    if is_locked(run_dir):
        return "running", "an attempt holds .lock"
    log = os.path.join(run_dir, "run.log")
    if isinstance(result, dict):
        return "failed", str(result.get("error") or "result.json says completed: false")
    try:
        with open(os.path.join(run_dir, "exit_code")) as f:
            code = f.read().strip()
    except FileNotFoundError:
        return "failed", f"killed: no result.json and no exit status ({last_error_line(log)})"
    if code == "0":
        return "failed", "exited 0 without writing result.json"
    return "failed", f"exit {code}: {last_error_line(log)}"


# ---------------------------------------------------------------------------------------------------------
# Subcommands
# ---------------------------------------------------------------------------------------------------------
def cmd_grid(args):
    sys.stdout.write(format_grid(grid(args.algos, args.envs, args.seeds, args.root, check=not args.no_env_check)))


def cmd_check(args):
    state, detail = run_state(args.run_dir)
    print(f"{state}\t{detail}")
    raise SystemExit(0 if state == "completed" else 1)


def cmd_pending(args):
    """Grid rows (stdin) whose run is neither completed nor running: what a launcher should start."""
    rows = read_grid(sys.stdin)
    states = [run_state(os.path.join(args.output_dir, r[3]))[0] for r in rows]
    sys.stdout.write(format_grid(r for r, s in zip(rows, states) if s not in ("completed", "running")))
    counts = {s: states.count(s) for s in ("completed", "running")}
    print(f"{len(rows)}\t{counts['completed']}\t{counts['running']}", file=sys.stderr)


def cmd_record(args):
    """Add the grid rows (stdin) to OUTPUT_DIR/sweep_runs.tsv, so that sweep_status.sh knows what is missing."""
    path = os.path.join(args.output_dir, GRID_FILE)
    old = read_grid(open(path)) if os.path.exists(path) else []
    seen = {r[3] for r in old}
    new = [r for r in read_grid(sys.stdin) if r[3] not in seen]
    if new:
        with open(f"{path}.tmp", "w") as f:
            f.write(format_grid(old + new))
        os.replace(f"{path}.tmp", path)


def discover(output_dir):
    """Run folders in OUTPUT_DIR (when no grid is known): folders named {env}__{algo}__{seed}."""
    rows = []
    for name in sorted(os.listdir(output_dir)) if os.path.isdir(output_dir) else []:
        parts = name.split("__")
        if len(parts) == 3 and parts[2].isdigit() and os.path.isdir(os.path.join(output_dir, name)):
            rows.append((parts[1], parts[0], int(parts[2]), name))
    return rows


def cmd_report(args):
    """Completed / running / failed / missing runs, every failed one with its reason and log path.
    Exit status 0 when every run is completed, 1 otherwise."""
    if args.grid == "-":
        rows, source = read_grid(sys.stdin), "the sweep's grid"
    elif os.path.exists(os.path.join(args.output_dir, GRID_FILE)):
        rows, source = read_grid(open(os.path.join(args.output_dir, GRID_FILE))), GRID_FILE
    else:
        rows, source = discover(args.output_dir), "the run folders found (no grid known: none counts as missing)"
    by_state = {"completed": [], "running": [], "failed": [], "missing": []}
    for row in rows:
        run_dir = os.path.join(args.output_dir, row[3])
        state, detail = run_state(run_dir)
        by_state[state].append((row[3], detail, os.path.join(run_dir, "run.log")))
    counts = ", ".join(f"{len(v)} {k}" for k, v in by_state.items())
    print(f"{args.output_dir}: {len(rows)} runs ({source}): {counts}")
    limit = None if args.all else 20
    for state in ("failed", "running", "missing", "completed"):
        entries = by_state[state]
        if not entries or (state == "completed" and not args.all):
            continue
        print(f"{state}:")
        for name, detail, log in entries[:limit] if state != "failed" else entries:
            if state == "failed":
                print(f"  {name}  log: {log}\n      {detail}")
            elif state == "running":
                print(f"  {name}  log: {log}")
            else:
                print(f"  {name}" + (f"  ({detail})" if state == "completed" else ""))
        if limit is not None and state != "failed" and len(entries) > limit:
            print(f"  ... and {len(entries) - limit} more (--all lists them)")
    raise SystemExit(0 if len(by_state["completed"]) == len(rows) else 1)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("grid", help="print the (algo, env, seed, run name) rows of a sweep, tab-separated")
    p.add_argument("--algos", required=True, help='algorithm scripts without .py, e.g. "ppo_trajkl spo"')
    p.add_argument("--envs", required=True, help="env ids, or `paper` for the 13 tasks of Table 2")
    p.add_argument("--seeds", required=True, help='a count (10: 1..10), a range (0-9) or a list ("1 2 3")')
    p.add_argument("--root", default=ROOT, help="folder of the algorithm scripts")
    p.add_argument("--no-env-check", action="store_true", help="do not check that the env ids exist")
    p.set_defaults(func=cmd_grid)
    p = sub.add_parser("check", help="print a run folder's state; exit 0 iff completed")
    p.add_argument("run_dir", help="one run folder")
    p.set_defaults(func=cmd_check)
    for name, func in (("pending", cmd_pending), ("record", cmd_record)):
        p = sub.add_parser(name, help=func.__doc__.split("\n")[0])
        p.add_argument("output_dir", help="the sweep folder")
        p.set_defaults(func=func)
    p = sub.add_parser("report", help="status report of a sweep folder")
    p.add_argument("output_dir", help="the sweep folder")
    p.add_argument("--grid", help="`-`: read the grid rows from stdin (default: OUTPUT_DIR/sweep_runs.tsv)")
    p.add_argument("--all", action="store_true", help="list every run, not only the first 20 of each state")
    p.set_defaults(func=cmd_report)
    args = parser.parse_args()
    if getattr(args, "output_dir", None):
        args.output_dir = os.path.abspath(args.output_dir)
    args.func(args)


if __name__ == "__main__":
    main()
