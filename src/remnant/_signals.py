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
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["EXIT_INTERRUPTED", "Interrupted", "interruptible", "signal_name"]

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


def _raise(signum, frame):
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
