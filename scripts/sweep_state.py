"""State of the runs of a sweep, read from the run folders themselves (used by the sweep scripts).

Standard library only: it runs before (and beside) any training, with whatever `python` is on PATH.

It is also the one place that spells run names ({env}__{algo}__{seed}, the env part as the algorithm
scripts spell their folder), parses seed lists and reads a run folder's JSON files: tune.py and
aggregate.py import it, run_one.sh asks it (`name`, `next`, `extra-args`).

A run folder OUTPUT_DIR/{env}__{algo}__{seed} written through scripts/run_one.sh holds run.log (every
attempt's stdout and stderr), .lock (held while an attempt runs), exit_code (written when an attempt
ends) and what the algorithm script writes (config.json, metrics.csv, result.json, checkpoint.pt and
checkpoint.json while unfinished, ...). Its state:

  completed  result.json says completed: true
  running    an attempt holds .lock
  resumable  not completed, and checkpoint.pt is there: the next attempt continues from it (--resume)
  failed     anything else that exists: result.json says completed: false (crash, NaN, Ctrl-C), or the
             script exited non-zero before writing one (a bad argument), or the attempt was killed
  missing    no run folder (never started, or still queued on SLURM)

Subcommands (see --help): grid, check, pending, record, report, name, next, extra-args.
"""

import argparse
import ast
import errno
import fcntl
import json
import os
import re
import signal
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRID_FILE = "sweep_runs.tsv"  # every (algo, env, seed, name) a launcher was asked for in this folder
NOT_ALGORITHMS = {"setup", "conftest"}  # *.py at the root that are not algorithm scripts
SWEEP_FILES = {"run.log", ".lock", "exit_code", "exit_code.tmp"}  # run_one.sh's own files in a run folder
STATES = ("completed", "running", "resumable", "failed", "missing")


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
    """`10` -> 1..10 (the scripts' default seed is 1); `0-9` -> 0..9; `1 4 7` or `1,4,7` -> those seeds.
    Raises ValueError naming what is wrong (sweeps, tune.py and reproduce_lib.sh all parse seeds here)."""
    text = text.strip()
    if re.fullmatch(r"\d+", text):
        count = int(text)
        if count < 1:
            raise ValueError(f"{text!r}: a count of seeds must be >= 1")
        return list(range(1, count + 1))
    if m := re.fullmatch(r"(\d+)\s*-\s*(\d+)", text):
        first, last = int(m[1]), int(m[2])
        if last < first:
            raise ValueError(f"{text!r}: empty range (the range is inclusive: 0-9 means ten seeds)")
        return list(range(first, last + 1))
    items = [s for s in re.split(r"[\s,]+", text) if s]
    if not items or not all(re.fullmatch(r"\d+", s) for s in items):
        raise ValueError(f'{text!r}: expected a count (10), an inclusive range (0-9) or a list ("1 2 3" or 1,2,3)')
    seeds = [int(s) for s in items]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{text!r}: a seed is repeated")
    return seeds


def env_name(env_id):
    """The env part of a run name, as common.run.RunLogger spells it (common.parse_env_id(env_id)[1] with / as
    _), without importing dm_control: `dm_control/x-y-v0` -> `x-y`, `Hopper-v5` -> `Hopper-v5`."""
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
    return None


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
    try:
        seed_list = parse_seeds(seeds)
    except ValueError as e:
        fail(f"--seeds {e}")
    rows = [(a, e, s, run_name(a, e, s)) for a in algos for e in envs for s in seed_list]
    names = [r[3] for r in rows]
    if len(set(names)) != len(names):
        fail("two entries of the grid map to the same run name (an algo or env given twice?)")
    return rows


def read_grid(lines, source="the grid"):
    rows = []
    for number, line in enumerate(lines, start=1):
        if line.strip():
            fields = line.rstrip("\n").split("\t")
            if len(fields) != 4 or not fields[2].isdigit():
                fail(f"{source}, line {number}: expected algo, env, seed and run name separated by tabs: {line!r}")
            algo, env, seed, name = fields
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
    """The most telling line of the last attempt in run.log: the last one that names an error (run_one.sh's
    own `=== run_one` lines do not count: their exit status says less than the reason for it)."""
    try:
        with open(log_path, errors="replace") as f:
            text = f.read()
    except FileNotFoundError:
        return "no run.log"
    except OSError as e:
        return f"unreadable run.log ({e})"
    attempt = text.rsplit("=== run_one ", 1)[-1].splitlines()[1:] if "=== run_one " in text else text.splitlines()
    lines = [ln.strip(" \t│┃|╭╮╰╯─━") for ln in attempt]
    lines = [ln for ln in lines if ln and not re.fullmatch(r"[\W_]+", ln) and not ln.startswith("=== run_one")]
    for ln in reversed(lines):
        if re.search(r"error|Unrecognized|Traceback|Killed|Terminated", ln, re.IGNORECASE):
            return ln
    return lines[-1] if lines else "empty log"


def read_json_object(path):
    """(dict, None) when path holds a JSON object; (None, None) when there is no such file; else (None, why):
    unreadable, not valid JSON, or valid JSON but not an object. Never raises."""
    name = os.path.basename(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, f"unreadable {name} ({e.strerror or e})"
    try:
        value = json.loads(data)
    except ValueError as e:  # JSONDecodeError, or bytes that are not UTF-8
        return None, f"{name} is not valid JSON ({e})"
    if not isinstance(value, dict):
        return None, f"{name} is not a JSON object (it holds {type(value).__name__} {str(value)[:40]!r})"
    return value, None


def signal_reason(code):
    """`killed (SIGKILL; out of memory?)` for an exit status 128 + N (a process killed by signal N), else None."""
    if not code.isdigit() or not 128 < int(code) < 128 + 65:
        return None
    number = int(code) - 128
    try:
        name = signal.Signals(number).name
    except ValueError:
        name = f"signal {number}"
    return f"killed ({name}; out of memory?)" if number == signal.SIGKILL else f"killed ({name})"


def checkpoint_note(run_dir):
    """`resumable at iteration I/N` from checkpoint.json, or None when the folder has no checkpoint.pt."""
    if not os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        return None
    info, problem = read_json_object(os.path.join(run_dir, "checkpoint.json"))
    if info is None:
        return f"resumable ({problem or 'no checkpoint.json'})"
    iteration, total = info.get("iteration"), info.get("num_iterations")
    if isinstance(iteration, int) and isinstance(total, int):
        return f"resumable at iteration {iteration}/{total}"
    return "resumable (checkpoint.json names no iteration)"


def stop_reason(run_dir, result, problem):
    """Why an attempt that is not running did not complete."""
    log = os.path.join(run_dir, "run.log")
    try:
        with open(os.path.join(run_dir, "exit_code")) as f:
            code = f.read().strip()
    except FileNotFoundError:
        code = None
    killed = signal_reason(code) if code is not None else None
    if killed and code != "130":  # python could not write result.json: any there is an earlier attempt's
        return killed
    if problem:
        return problem
    if result is not None:
        return str(result.get("error") or "result.json says completed: false")
    _, config_problem = read_json_object(os.path.join(run_dir, "config.json"))
    if config_problem:
        return config_problem
    if code is None:
        return f"killed: no result.json and no exit status ({last_error_line(log)})"
    if killed:
        return killed
    if code == "0":
        return "exited 0 without writing result.json"
    return f"exit {code}: {last_error_line(log)}"


def run_state(run_dir, locked=None):
    """(state, detail) of one run folder; state in STATES. locked: whether an attempt holds .lock (None: probe
    it; run_one.sh, which holds it itself, passes False)."""
    if not os.path.isdir(run_dir):
        return "missing", "not started"
    result, problem = read_json_object(os.path.join(run_dir, "result.json"))
    if result is not None and result.get("completed") is True:
        score = result.get("final_score")
        detail = f"final_score {score:.2f}" if isinstance(score, (int, float)) else "completed"
        _, config_problem = read_json_object(os.path.join(run_dir, "config.json"))
        return "completed", f"{detail}; {config_problem}" if config_problem else detail
    if is_locked(run_dir) if locked is None else locked:
        return "running", "an attempt holds .lock"
    reason = stop_reason(run_dir, result, problem)
    note = checkpoint_note(run_dir)
    if note:
        return "resumable", f"{note}; stopped: {reason}"
    return "failed", reason


def next_attempt(run_dir):
    """(what run_one.sh does next, detail): skip (completed), resume (a checkpoint), overwrite (an unfinished
    attempt's files are there, the script refuses such a folder without --overwrite) or new. Asked by
    run_one.sh once it holds the folder's lock."""
    state, detail = run_state(run_dir, locked=False)
    if state == "completed":
        return "skip", detail
    if state == "resumable":
        return "resume", detail
    if os.path.isdir(run_dir) and set(os.listdir(run_dir)) - SWEEP_FILES:
        return "overwrite", detail
    return "new", detail


# ---------------------------------------------------------------------------------------------------------
# Extra arguments of a sweep: those that would override what the sweep sets itself are refused
# ---------------------------------------------------------------------------------------------------------
SWEEP_SET = {  # flag -> (run_one.sh's way to set it, the launchers' way)
    "--seed": ("the SEED argument", "--seeds"),
    "--env-id": ("the ENV argument", "--envs"),
    "--output-dir": ("the OUTPUT_DIR argument", "--output-dir (before --)"),
    "--run-name": (
        "nothing: run names are {env}__{algo}__{seed}",
        "nothing: run names are {env}__{algo}__{seed}; give each variant its own --output-dir",
    ),
}
for _flag in ("--resume", "--overwrite", "--no-resume", "--no-overwrite"):
    SWEEP_SET[_flag] = ("nothing: it passes --resume when the run has a checkpoint, --overwrite to redo an "
                        "unfinished run without one",) * 2  # fmt: skip


def refused_extra_args(tool, args):
    """Messages for the extra args a sweep sets itself, in any spelling tyro accepts (--env-id, --env_id,
    --env-id=X): passed on, they would silently override the sweep's own (issue 11, defect 3)."""
    messages = []
    for arg in args:
        if not arg.startswith("--") or arg == "--":
            continue
        flag = arg.split("=", 1)[0].replace("_", "-")
        if flag in SWEEP_SET:
            use = SWEEP_SET[flag][0 if tool == "run_one.sh" else 1]
            messages.append(f"{arg!r} in the arguments for the runs: {tool} sets {flag} itself; use {use}")
    return messages


# ---------------------------------------------------------------------------------------------------------
# Subcommands
# ---------------------------------------------------------------------------------------------------------
def cmd_grid(args):
    sys.stdout.write(format_grid(grid(args.algos, args.envs, args.seeds, args.root, check=not args.no_env_check)))


def cmd_check(args):
    state, detail = run_state(args.run_dir)
    print(f"{state}\t{detail}")
    raise SystemExit(0 if state == "completed" else 1)


def cmd_next(args):
    action, detail = next_attempt(args.run_dir)
    print(f"{action}\t{detail}")


def cmd_name(args):
    if not re.fullmatch(r"\d+", args.seed):
        fail(f"SEED must be a non-negative integer, got {args.seed!r}")
    print(run_name(args.algo.removesuffix(".py"), args.env, int(args.seed)))


def cmd_seeds(args):
    try:
        print("\n".join(map(str, parse_seeds(args.seeds))))
    except ValueError as e:
        fail(f"--seeds {e}")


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
    rows = read_grid(sys.stdin)
    # Sweeps into one folder may record at the same time: the read-modify-write is under an exclusive lock,
    # and each writer has its own temporary file, renamed over the grid file (readers never see half).
    with open(f"{path}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = read_grid(open(path), path) if os.path.exists(path) else []
        seen = {r[3] for r in old}
        new = [r for r in rows if r[3] not in seen]
        if not new:
            return
        fd, tmp = tempfile.mkstemp(dir=args.output_dir, prefix=f".{GRID_FILE}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(format_grid(old + new))
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would hide the grid from the other users of a cluster
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise


def discover(output_dir):
    """Run folders in OUTPUT_DIR (when no grid is known): folders named {env}__{algo}__{seed}."""
    rows = []
    for name in sorted(os.listdir(output_dir)) if os.path.isdir(output_dir) else []:
        parsed = parse_run_name(name)
        if parsed and os.path.isdir(os.path.join(output_dir, name)):
            rows.append((*parsed, name))
    return rows


def cmd_report(args):
    """Completed / running / resumable / failed / missing runs, every failed one with its reason and log path.
    Exit status 0 when every run is completed, 1 otherwise, 2 when DIR holds no run of a sweep."""
    grid_path = os.path.join(args.output_dir, GRID_FILE)
    if args.grid == "-":
        rows, source = read_grid(sys.stdin), "the sweep's grid"
    elif os.path.exists(grid_path):
        rows, source = read_grid(open(grid_path), grid_path), GRID_FILE
    else:
        rows, source = discover(args.output_dir), "the run folders found (no grid known: none counts as missing)"
    if not rows:
        fail(f"{args.output_dir} holds no run folder of a sweep ({{env}}__{{algo}}__{{seed}}) and no {GRID_FILE}: "
             "is it the sweep's --output-dir?")  # fmt: skip
    by_state = {state: [] for state in STATES}
    for row in rows:
        run_dir = os.path.join(args.output_dir, row[3])
        state, detail = run_state(run_dir)
        by_state[state].append((row[3], detail, os.path.join(run_dir, "run.log")))
    counts = ", ".join(f"{len(v)} {k}" for k, v in by_state.items())
    print(f"{args.output_dir}: {len(rows)} runs ({source}): {counts}")
    limit = None if args.all else 20
    for state in ("failed", "resumable", "running", "missing", "completed"):
        entries = by_state[state]
        if not entries or (state == "completed" and not args.all):
            continue
        print(f"{state}:")
        for name, detail, log in entries[:limit] if state != "failed" else entries:
            if state in ("failed", "resumable"):
                print(f"  {name}  log: {log}\n      {detail}")
            elif state == "running":
                print(f"  {name}  log: {log}")
            else:
                print(f"  {name}" + (f"  ({detail})" if state == "completed" else ""))
        if limit is not None and state != "failed" and len(entries) > limit:
            print(f"  ... and {len(entries) - limit} more (--all lists them)")
    raise SystemExit(0 if len(by_state["completed"]) == len(rows) else 1)


def cmd_extra_args(argv):
    """`extra-args TOOL ARGS...`: exit 2 naming every argument a sweep sets itself (not argparse: ARGS are
    another program's flags)."""
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: sweep_state.py extra-args TOOL [ARGS...]\n\nExit 2, naming them, if ARGS (for the runs of a "
              "sweep) hold a flag the sweep sets itself.\n\n  -h, --help  this text")  # fmt: skip
        raise SystemExit(0 if argv else 2)
    messages = refused_extra_args(argv[0], argv[1:])
    for message in messages:
        print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2 if messages else 0)


def main():
    if sys.argv[1:2] == ["extra-args"]:
        cmd_extra_args(sys.argv[2:])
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
    p = sub.add_parser("next", help="what run_one.sh does with a run folder: skip, resume, overwrite or new")
    p.add_argument("run_dir", help="one run folder")
    p.set_defaults(func=cmd_next)
    p = sub.add_parser("name", help="the run name {env}__{algo}__{seed} of one run")
    p.add_argument("algo", help="algorithm script, without .py")
    p.add_argument("env", help="env id, in any spelling the scripts accept")
    p.add_argument("seed", help="a non-negative integer")
    p.set_defaults(func=cmd_name)
    p = sub.add_parser("seeds", help="the seeds of a --seeds value, one a line")
    p.add_argument("seeds", help='a count (10: 1..10), a range (0-9) or a list ("1 2 3")')
    p.set_defaults(func=cmd_seeds)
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
