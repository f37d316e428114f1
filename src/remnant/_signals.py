"""SIGTERM and SIGINT as one interruption, for every command that writes a store or a recording.

A batch scheduler stops a job with SIGTERM; a person with Ctrl-C (SIGINT). Both must end a run
the same way: the store is marked ``failed`` with the reason, the resume hint is printed, and the
command exits with :data:`EXIT_INTERRUPTED`. Python turns SIGINT into :class:`KeyboardInterrupt`
but leaves SIGTERM to kill the process on the spot (no ``finally`` runs, the store stays
``running``). :func:`interruptible` installs a SIGTERM handler that raises :class:`Interrupted`,
a :class:`KeyboardInterrupt` subclass, so every ``except KeyboardInterrupt`` and every observer's
``__exit__`` treats both signals alike.

A second signal during the clean-up is not swallowed: it raises again, so a stuck clean-up can
still be cut short.

An interrupt can land inside an asynchronous write (zarr's): the coroutine it cut short is collected
unawaited later, and Python's RuntimeWarning about it says nothing a user can act on, so from the
first interrupt on that one warning is ignored (:func:`ignore_cut_writes`, :data:`CUT_SHORT`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import warnings

__all__ = ["CUT_SHORT", "EXIT_INTERRUPTED", "Interrupted", "ignore_cut_writes", "interruptible", "signal_name"]

#: the exit status of any command ended by SIGINT or SIGTERM (128 + SIGINT, the shell's convention)
EXIT_INTERRUPTED = 130


class Interrupted(KeyboardInterrupt):
    """The process was asked to stop (SIGTERM or SIGINT).

    Attributes
    ----------
    signum : int
        The signal that arrived.
    """

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        super().__init__(signal_name(signum))


def signal_name(signum: int) -> str:
    """``"SIGTERM"``, ``"SIGINT"``, ... for a signal number."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


#: The warning of a write an interrupt cut short: its coroutine, collected unawaited (seen in CI, 2026-12-22,
#: as a second line after the one "Interrupted" line).
CUT_SHORT = r"coroutine .* was never awaited"


def ignore_cut_writes() -> None:
    """Ignore the RuntimeWarning of writes an interrupt cut short (:data:`CUT_SHORT`), and no other warning."""
    warnings.filterwarnings("ignore", message=CUT_SHORT, category=RuntimeWarning)


def _raise(signum, frame):
    ignore_cut_writes()  # before any clean-up runs: the cut write's coroutine may be collected during it
    raise Interrupted(signum)


@contextlib.contextmanager
def interruptible():
    """Within the block, SIGTERM and SIGINT raise :class:`Interrupted`.

    Only the main thread can install handlers; elsewhere (a Dask worker thread, a test runner's
    thread) the block runs with the handlers it has.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    for s in old:
        signal.signal(s, _raise)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
