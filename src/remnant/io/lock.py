"""One writer per run store: an OS-level lock held by ``run`` and ``resume`` for the whole run.

The lock is ``fcntl.flock`` on a file *beside* the store, ``RUN.zarr.lock``: beside, not inside,
so that neither zarr (which would list it as an unknown node) nor ``--overwrite`` (which empties
the store folder) can touch it while it is held. The holder writes its pid, host, start time and
command into the file; a second writer is refused with :class:`StoreLockedError`, which names
that holder.

A lock left by a process that was killed (SIGKILL, a crash, a lost node of a batch job) is not
held by anyone: the kernel drops an ``flock`` when its process ends. So a stale lock file is
detected by the lock being free while the file still names a holder, and it is taken over
(:attr:`StoreLock.stale` then holds what that file said). On release the holder removes the
file; an acquirer that raced with that removal notices it locked a file that is no longer at the
path (its inode differs) and tries again.

What is and is not promised: ``flock`` is advisory (it binds only processes that take it, that
is, remnant's own writers) and local. On NFS it is emulated with POSIX locks by Linux clients
and is only as good as the server's lock manager; on some network filesystems it locks nothing
across hosts. See the README's "Crash safety" section.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
from datetime import UTC, datetime

__all__ = ["StoreLock", "StoreLockedError", "lock_path"]


class StoreLockedError(BlockingIOError):
    """Another live process holds the store's lock.

    Attributes
    ----------
    path : str
        The store.
    holder : dict
        What the lock file says of its holder: ``pid``, ``host``, ``started_at``, ``command``
        (any may be missing if the holder had not written it yet).
    """

    def __init__(self, path: str, holder: dict):
        self.path = path
        self.holder = holder
        who = ", ".join(f"{k} {holder[k]}" for k in ("pid", "host", "started_at") if k in holder) or "unknown"
        super().__init__(errno.EWOULDBLOCK,
                         f"run store {path} is in use by another remnant process ({who}); wait for it to end "
                         f"or stop it, or write to another --out")


def lock_path(store_path) -> str:
    """The lock file of a store: ``RUN.zarr.lock`` beside ``RUN.zarr``."""
    return os.path.abspath(os.fspath(store_path)).rstrip(os.sep) + ".lock"


def _read_holder(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 65536)
        obj = json.loads(raw.decode("utf-8")) if raw.strip() else {}
        return obj if isinstance(obj, dict) else {}
    except (OSError, ValueError):
        return {}


def active_writer(store_path) -> dict | None:
    """The holder ``{"pid", "host", "started_at", "command"}`` of a store's lock while it is alive, else None.

    Reads the lock file only (it never takes the lock, so it cannot make a starting run fail):
    a holder on this host whose process is gone is a stale lock, and None. A holder on another
    host is taken as alive.
    """
    try:
        fd = os.open(lock_path(store_path), os.O_RDONLY)
    except OSError:
        return None
    try:
        obj = _read_holder(fd)
    finally:
        os.close(fd)
    if "pid" not in obj:
        return None
    if obj.get("host") == socket.gethostname():
        try:
            os.kill(int(obj["pid"]), 0)
        except ProcessLookupError:
            return None
        except (PermissionError, ValueError, TypeError, OverflowError):
            pass
        if int(obj.get("pid", -1)) == os.getpid():
            return None  # this process writes it (a test, a notebook): its own reads are consistent
    return obj


class StoreLock:
    """An exclusive, non-blocking lock on a run store, held for the whole run.

    Parameters
    ----------
    store_path : str or os.PathLike
        The run store (``RUN.zarr``); it need not exist yet.

    Examples
    --------
    >>> with StoreLock("run.zarr"):            # doctest: +SKIP
    ...     ...                                # create, write, finish the store

    Raises
    ------
    StoreLockedError
        From :meth:`acquire` when another live process holds the lock.
    OSError
        When the lock file cannot be created (no such folder, not writable).
    """

    def __init__(self, store_path):
        self.store_path = os.fspath(store_path)
        self.path = lock_path(store_path)
        self._fd: int | None = None
        #: what a stale lock file (its holder gone) said, when one was taken over; else None
        self.stale: dict | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> StoreLock:
        """Take the lock, or raise :class:`StoreLockedError` naming its live holder."""
        if self._fd is not None:
            return self
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                raise StoreLockedError(self.store_path, holder) from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the file was removed by its last holder after we opened it: try again
        previous = _read_holder(fd)
        self.stale = previous or None
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
              "command": " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv))[:500]}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode("utf-8"), 0)
        self._fd = fd
        self.holder = me
        return self

    def release(self) -> None:
        """Remove the lock file and drop the lock (a no-op when not held)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                os.unlink(self.path)
        except OSError:
            pass
        finally:
            os.close(fd)  # closing drops the flock

    def __enter__(self) -> StoreLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self):  # a forgotten lock must not outlive its object in a long session
        try:
            self.release()
        except Exception:
            pass
