"""What keeps a run folder whole.

- One writer: an exclusive flock on RUN_DIR/.lock, held for the writer's life. The kernel releases it when the
  process dies, so a kill -9 leaves no stale lock. scripts/run_one.sh takes the same lock before it starts a run and
  hands it down (the open file, named by LOCK_FD_ENV), so that the run it starts holds it too.
- Atomic outputs: every file is written to a temporary file with a name of its own (the writer's pid and a random
  suffix), flushed to disk, then renamed over the old one; a reader sees the old file or the new one, never a part.

Imports only the standard library, so that the scripts/ tools use it without torch."""

import contextlib
import fcntl
import glob
import os
import secrets
import sys
import time

LOCK_FILE = ".lock"
LOCK_FD_ENV = "RUN_LOCK_FD"  # run_one.sh: the file descriptor on which it holds the run folder's .lock
BUSY = 75  # the exit status of a process refused for a folder another holds (EX_TEMPFAIL; run_one.sh: busy)


def holder(folder):
    """The pid written into folder/.lock by the process that holds it ('?' if none is written yet)."""
    try:
        with open(os.path.join(folder, LOCK_FILE)) as f:
            return f.read().strip() or "?"
    except OSError:
        return "?"


def lock_run_folder(folder):
    """Take folder/.lock before anything in folder is written or cleared, and return its open file (keep it: closing
    it releases the lock). If another process holds it, print one line naming the folder and that process's pid and
    exit with status BUSY, the folder untouched."""
    path = os.path.join(folder, LOCK_FILE)
    f = None
    inherited = os.environ.get(LOCK_FD_ENV)
    if inherited and inherited.isdigit():
        try:
            if os.path.samestat(os.fstat(int(inherited)), os.stat(path)):
                f = os.fdopen(int(inherited), "a+", closefd=False)  # the description that holds run_one.sh's lock
        except OSError:
            f = None
    if f is None:
        f = open(path, "a+")
    deadline = time.monotonic() + 1.0  # sweep_state.py's probe holds a shared lock for an instant: wait it out
    while True:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() < deadline:
                time.sleep(0.05)
                continue
        f.close()
        print(f"error: run folder {folder} is in use by process {holder(folder)} (it holds {path}); nothing was "
              "changed", file=sys.stderr)  # fmt: skip
        raise SystemExit(BUSY) from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def temporary_name(path):
    """A temporary file's name beside path, unique to this writer: PATH.PID.RANDOM.tmp."""
    return f"{path}.{os.getpid()}.{secrets.token_hex(3)}.tmp"


@contextlib.contextmanager
def atomic_write(path, mode="w", **open_kwargs):
    """with atomic_write(path) as f: ... writes path whole or not at all: a temporary file, fsync, os.replace.
    On an exception the temporary file is removed and path is left as it was."""
    tmp = temporary_name(path)
    try:
        with open(tmp, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def remove_stale_temporaries(folder):
    """Temporary files left in folder by a writer that was killed while writing (call it holding the folder's lock:
    then no other writer's file is in progress)."""
    for path in glob.glob(os.path.join(glob.escape(folder), "*.tmp")):
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)
