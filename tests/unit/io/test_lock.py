"""One writer per store: a real second process holds the lock, is refused, is killed, is taken over."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from remnant.io.lock import StoreLock, StoreLockedError, lock_path

HOLDER = textwrap.dedent("""
    import sys, time
    from remnant.io.lock import StoreLock
    lock = StoreLock(sys.argv[1]).acquire()
    print("held", flush=True)
    sys.stdin.readline()          # hold until told (or killed)
    lock.release()
    print("released", flush=True)
""")


def _holder(store):
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), "..", "..", "..", "src")
    env["PYTHONPATH"] = os.path.abspath(src) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(store)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, env=env)
    assert p.stdout.readline().strip() == "held"
    return p


def test_lock_file_sits_beside_the_store(tmp_path):
    assert lock_path(tmp_path / "run.zarr") == str(tmp_path / "run.zarr.lock")
    assert lock_path(str(tmp_path / "run.zarr") + "/") == str(tmp_path / "run.zarr.lock")


def test_second_process_is_refused_and_named(tmp_path):
    store = tmp_path / "run.zarr"
    p = _holder(store)
    try:
        with pytest.raises(StoreLockedError) as info:
            StoreLock(store).acquire()
        assert info.value.holder["pid"] == p.pid
        msg = str(info.value)
        assert f"pid {p.pid}" in msg and "host" in msg and "started_at" in msg and str(store) in msg
        assert isinstance(info.value, OSError)  # the CLI maps OSError to one line and exit 2
    finally:
        p.stdin.write("\n")
        p.stdin.flush()
        assert p.stdout.readline().strip() == "released"
        p.wait(timeout=30)
    assert not os.path.exists(lock_path(store))  # a clean holder leaves nothing behind
    with StoreLock(store) as lock:  # free again
        assert lock.held and lock.stale is None


def test_stale_lock_of_a_killed_process_is_taken_over(tmp_path):
    store = tmp_path / "run.zarr"
    p = _holder(store)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    assert os.path.exists(lock_path(store))  # the killed holder could not clean up
    lock = StoreLock(store).acquire()
    try:
        assert lock.stale is not None and lock.stale["pid"] == p.pid
        with open(lock_path(store)) as f:
            assert json.load(f)["pid"] == os.getpid()
    finally:
        lock.release()


def test_lock_is_exclusive_within_one_process_too(tmp_path):
    a = StoreLock(tmp_path / "s.zarr").acquire()
    try:
        with pytest.raises(StoreLockedError):
            StoreLock(tmp_path / "s.zarr").acquire()
    finally:
        a.release()
    assert not a.held
    a.release()  # idempotent


def test_missing_folder_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        StoreLock(tmp_path / "no" / "such" / "run.zarr").acquire()
