"""Crash safety: SIGKILL a run (and a resume) at random moments, `remnant resume`, compare stores.

Every run goes in a subprocess. The kill points are random; the seed is printed on failure
(set REMNANT_TEST_SEED to replay one).
"""

import os
import random
import shutil
import signal
import subprocess
import sys
import time

import pytest

from resume_helpers import TARGET, assert_same_store, cli, driver, pointer, root_attrs, wait_for, write_inputs

DELAY = 0.02  # seconds of sleep after every chunk of 8 slots: a run lasts about 2 s
RNG_SEED = int(os.environ.get("REMNANT_TEST_SEED", time.time_ns() % 100000))


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The folder with the array and driver, and an uninterrupted reference store (timed)."""
    folder = str(tmp_path_factory.mktemp("resume"))
    write_inputs(folder)
    ref = os.path.join(folder, "ref.zarr")
    p = driver(folder, "run", ref, DELAY)
    assert wait_for(lambda: pointer(ref) is not None, p), p.communicate()
    t0 = time.monotonic()
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert root_attrs(ref)["status"] == "complete" and pointer(ref) is None
    return folder, ref, time.monotonic() - t0


def _kill_at(proc, seconds):
    time.sleep(seconds)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)


def test_sigkill_at_random_moments_then_resume_equals_uninterrupted(work):
    folder, ref, duration = work
    rng = random.Random(RNG_SEED)
    where = f"(REMNANT_TEST_SEED={RNG_SEED}, run lasts {duration:.2f} s after its first checkpoint)"
    fractions = sorted(rng.uniform(0.05, 0.9) for _ in range(3))
    for k, frac in enumerate(fractions):
        store = os.path.join(folder, f"killed{k}.zarr")
        for attempt in range(5):  # a loaded machine may finish a run early: kill sooner
            p = driver(folder, "run", store, DELAY)
            assert wait_for(lambda store=store: pointer(store) is not None, p), (p.communicate(), where)
            _kill_at(p, frac * duration / 2 ** attempt)
            if root_attrs(store)["status"] != "complete":
                break
        else:
            pytest.fail(f"the run always ended before the kill {where}")
        status = root_attrs(store)["status"]
        assert status in ("running", "failed"), (status, where)
        ck = pointer(store)
        # no pointer: killed inside finish, after its checkpoints were dropped and before the status was
        # set (every final array is written; the resume below must only finalize it: "the run had ended")
        assert ck is None or ck["group"] in ("checkpoint_a", "checkpoint_b"), where
        if k == 2 and ck is not None:
            # kill the resume too, once it has re-opened the store, then resume again
            p = driver(folder, "resume", store, DELAY)
            reopened = wait_for(lambda store=store: root_attrs(store).get("resumes"), p, step=0.005)
            assert reopened, (p.communicate(), where)
            _kill_at(p, rng.uniform(0.0, 0.6) * duration)
            assert root_attrs(store)["status"] in ("running", "failed", "complete"), where
            if root_attrs(store)["status"] == "complete":
                assert_same_store(ref, store)
                continue
        r = cli(folder, "resume", store)
        assert r.returncode == 0, (r.stdout, r.stderr, where)
        # (a resume killed inside finish, after its checkpoints went, is only finalized by the next)
        assert ("resumed" in r.stdout and "converged" in r.stdout) or "the run had ended" in r.stdout, where
        assert ck is not None or "the run had ended" in r.stdout, (r.stdout, where)
        assert root_attrs(store)["status"] == "complete"
        assert len(root_attrs(store)["resumes"]) >= 1
        assert assert_same_store(ref, store) > 40, where


def test_resume_errors_are_one_line(work, tmp_path):
    folder, ref, _ = work
    r = cli(folder, "resume", ref)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "Error:" in r.stderr and "complete" in r.stderr
    for bad in (str(tmp_path / "missing.zarr"), str(tmp_path)):
        r = cli(folder, "resume", bad)
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Error:" in r.stderr, r.stderr
    f = tmp_path / "file.zarr"
    f.write_text("not a store")
    r = cli(folder, "resume", str(f))
    assert r.returncode == 2 and "Error:" in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_marks_failed_and_prints_resume_hint(work, sig):
    """SIGINT or SIGTERM to `remnant run`: store failed with the reason, one hint line, exit 130, then resume
    completes it."""
    folder, _, _ = work
    args = ["run", "array.toml", "--target", TARGET, "--seed", "7", "--noise", "3", "--quiet"]
    ref = os.path.join(folder, f"cli-ref-{int(sig)}.zarr")
    r = cli(folder, *args, "--out", ref)
    assert r.returncode == 1, r.stderr  # noise 3 nm > tol: it ends without converging
    store = os.path.join(folder, f"cli-int-{int(sig)}.zarr")
    for delay in (0.05, 0.0, 0.0):
        if os.path.exists(store):
            shutil.rmtree(store)
        p = subprocess.Popen([sys.executable, "-m", "remnant.cli", *args, "--out", store], cwd=folder,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert wait_for(lambda: pointer(store) is not None, p, step=0.002)
        time.sleep(delay)
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)
        if root_attrs(store)["status"] != "complete":
            break
    else:
        pytest.skip("the run always ended before SIGINT arrived")
    a = root_attrs(store)
    assert p.returncode == 130, (p.returncode, err)
    assert a["status"] == "failed" and f"interrupted ({signal.Signals(sig).name})" in a["reason"], a.get("reason")
    assert f"remnant resume {store}" in err and err.strip().count("\n") == 0, err
    r = cli(folder, "resume", store, "--quiet")
    assert r.returncode == 1, r.stderr  # the same unconverged end as the reference
    assert_same_store(ref, store)


def test_a_second_writer_is_refused_and_the_store_survives(work):
    """`remnant run --overwrite` on a store another process holds: exit 2 naming the holder; nothing emptied."""
    from remnant.io.lock import StoreLock

    folder, ref, _ = work
    code = ("import sys, time\nfrom remnant.io.lock import StoreLock\n"
            "lock = StoreLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, ref], cwd=folder, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = sorted(os.listdir(ref))
        for cmd in (["run", "array.toml", "--target", TARGET, "--quiet", "--overwrite", "--out", ref],
                    ["resume", ref]):
            r = cli(folder, *cmd)
            assert r.returncode == 2, (cmd, r.stdout, r.stderr)
            assert f"pid {holder.pid}" in r.stderr and "in use by another remnant process" in r.stderr, r.stderr
            assert r.stderr.strip().count("\n") == 0, r.stderr
        assert sorted(os.listdir(ref)) == before and root_attrs(ref)["status"] == "complete"
    finally:
        holder.kill()
        holder.wait()
    with StoreLock(ref) as lock:  # the killed holder's lock is stale: taken over
        assert lock.stale is not None and lock.stale["pid"] == holder.pid
