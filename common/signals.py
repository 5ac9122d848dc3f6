"""SIGTERM and SIGINT end a run as Ctrl-C does: a KeyboardInterrupt, after which the run folder is readable and
incomplete (common.run.RunLogger.__exit__) and its checkpoint is of the last logged iteration."""

import contextlib
import signal

_SIGNAL = {"depth": 0, "signum": None, "held": False}  # open holds; the signal, until acted on; hold() on


def arm():
    """Install the handler for SIGTERM (kill, timeout, a SLURM time limit) and SIGINT. SIGINT too: a process started
    with `&` from a script inherits SIGINT ignored, and Ctrl-C must still stop it; and unblocked: a blocked signal
    mask is inherited too, and would hold either signal back until the run ended."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _interrupt)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGINT})


def _interrupt(signum, frame):
    """The first signal disarms both, so that a second (on a SLURM time limit the script gets SIGTERM, then the
    SIGINT that run_one.sh forwards) cannot interrupt the writing of result.json. Under hold() or deferred() the stop
    waits for their end. The signal is kept until the run stops: see stop_if_signalled()."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _ignore)
    _SIGNAL["signum"] = signum
    if not _SIGNAL["depth"]:
        raise KeyboardInterrupt(signal.Signals(signum).name)


def _ignore(signum, frame):
    """A further interrupt while the first is handled: the run is already stopping."""


def stop_if_signalled():
    """Raise the KeyboardInterrupt of a signal received and not yet acted on. The handler's own raise can be lost:
    C code that calls back into Python and then clears the error drops it. Indexing a NumPy string array dropped
    about half of those that came during it (numpy 2.4), and dm_control does that in every cartpole observation.
    The disarmed handler would not fire again and the run would go on to its end, so the signal is checked again
    at each iteration's start and log() (the end of its deferred() block), and when the run exits."""
    if _SIGNAL["signum"] is not None:
        raise KeyboardInterrupt(signal.Signals(_SIGNAL["signum"]).name)


def take():
    """The signal received and not yet acted on (or None), now acted on: nothing raises it again."""
    signum, _SIGNAL["signum"] = _SIGNAL["signum"], None
    return signum


def hold(on=True):
    """hold(): from now on a SIGTERM or SIGINT is only recorded, until hold(False) (each idempotent). RunLogger holds
    them from before it arms the handler until its training loop: raised in its constructor, one would skip __exit__
    and the run would end without result.json."""
    if _SIGNAL["held"] != on:
        _SIGNAL["held"], _SIGNAL["depth"] = on, _SIGNAL["depth"] + (1 if on else -1)


@contextlib.contextmanager
def deferred():
    """A SIGTERM or SIGINT inside the block stops the run at its end: a metrics.csv row and the snapshot of its
    iteration (what the checkpoint at the stop saves) change together, so the checkpoint is of the last row."""
    _SIGNAL["depth"] += 1
    try:
        yield
    finally:
        _SIGNAL["depth"] -= 1
    if _SIGNAL["depth"] == 0:
        stop_if_signalled()
