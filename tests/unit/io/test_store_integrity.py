"""Checked stores end to end: manifests at checkpoints and at the end, `remnant verify`, refusals, --force.

One reference run and one run 'killed' mid-way (an exception no observer hears about, as a
SIGKILL) of the small resume array; every damaged case works on a copy of the killed store.
"""

import json
import os
import shutil

import pytest
from click.testing import CliRunner

from remnant.cli import cli
from remnant.io.integrity import StoreDamagedError, verify_run_store
from remnant.io.record import ZarrRecorder
from remnant.mirror.arrayfile import load_array
from remnant.shaping import resume_run, shape
from resume_helpers import ARRAY_TOML, SEED, TARGET, assert_same_store, pointer, root_attrs


class Killed(BaseException):
    pass


class KilledRecorder(ZarrRecorder):
    def fail(self, reason):
        pass

    def close(self):
        pass


def _run(spec, path, rec_cls=ZarrRecorder, kill_after=None, **kw):
    calls = []

    def progress(run, block):
        calls.append(1)
        if len(calls) == kill_after:
            raise Killed

    rec = rec_cls(str(path), overwrite=True, chunk_slots=8, shard_slots=32, **kw)
    return shape(spec, TARGET, seed=SEED, observer=rec, chunk=8, snapshot_every=40,
                 progress=progress if kill_after else None)


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    root = tmp_path_factory.mktemp("array")
    (root / "array.toml").write_text(ARRAY_TOML)
    return load_array(root / "array.toml")


@pytest.fixture(scope="module")
def stores(spec, tmp_path_factory):
    root = tmp_path_factory.mktemp("integrity")
    ref, killed = root / "ref.zarr", root / "killed.zarr"
    _run(spec, ref, checkpoint_every=0)  # the same store; no checkpoints, a faster test
    with pytest.raises(Killed):  # checkpoints every 64 slots (8 chunks): the last at slot 193
        _run(spec, killed, KilledRecorder, kill_after=26, checkpoint_every=64)  # of ~35 chunks: short resumes
    return str(ref), str(killed)


def _copy(src, tmp_path, name="s.zarr"):
    dst = str(tmp_path / name)
    shutil.copytree(src, dst)
    return dst


def _chunk(store, array):
    folder = os.path.join(store, array, "c")
    for d, _, files in sorted(os.walk(folder)):
        if files:
            return os.path.join(d, sorted(files)[0])
    raise AssertionError(f"{array} has no chunk file")


def _damage(path, how):
    b = bytearray(open(path, "rb").read())
    if how == "delete":
        os.remove(path)
        return
    if how == "truncate":
        b = b[: len(b) // 2]
    else:
        b[len(b) // 2] ^= 0x04
    open(path, "wb").write(bytes(b))


def test_complete_store_keeps_a_manifest_and_verifies(stores):
    ref, killed = stores
    a = root_attrs(ref)
    assert a["status"] == "complete" and set(a["manifest"]) == {"arrays", "digest"}
    assert "driver_error" in a["manifest"]["arrays"] and "engine_state/depth" in a["manifest"]["arrays"]
    assert verify_run_store(ref) == [] and verify_run_store(killed) == []
    ck = root_attrs(killed)  # the killed run's checkpoint records its own chunks and the store's
    meta = json.load(open(os.path.join(killed, pointer(killed)["group"], "zarr.json")))["attributes"]
    assert set(meta["manifest"]) == {"group", "store"} and ck["status"] == "running"
    r = CliRunner().invoke(cli, ["verify", ref])
    assert r.exit_code == 0 and "intact" in r.output, r.output


@pytest.mark.parametrize("array,how", [("driver_error", "delete"), ("driver_error", "truncate"), ("rms_error", "flip")])
def test_damaged_complete_store_is_named_by_verify_and_inspect(stores, tmp_path, array, how):
    store = _copy(stores[0], tmp_path)
    _damage(_chunk(store, array), how)
    damage = verify_run_store(store)
    assert [d.array for d in damage] == [array], damage
    r = CliRunner().invoke(cli, ["verify", store])
    assert r.exit_code == 2 and f"damaged: {array}: " in r.output, r.output
    r = CliRunner().invoke(cli, ["inspect", store])
    assert r.exit_code == 2 and array in r.output and "Traceback" not in r.output, r.output
    r = CliRunner().invoke(cli, ["resume", store, "--force"])
    assert r.exit_code == 2 and "no checkpoint" in r.output, r.output


@pytest.mark.parametrize("array,how", [("engine/depth", "delete"), ("scheduler/w_next", "truncate"),
                                       ("engine/stack", "flip")])
def test_resume_refuses_a_damaged_checkpoint_naming_the_array(stores, tmp_path, array, how):
    store = _copy(stores[1], tmp_path)
    group = pointer(store)["group"]
    _damage(_chunk(store, f"{group}/{array}"), how)
    with pytest.raises(StoreDamagedError, match=f"{group}/{array}"):
        resume_run(store)
    r = CliRunner().invoke(cli, ["resume", store])
    assert r.exit_code == 2 and f"{group}/{array}" in r.output and "--force" in r.output, r.output
    assert root_attrs(store)["status"] == "running"  # nothing was written


def test_resume_refuses_lost_committed_rows(stores, tmp_path):
    store = _copy(stores[1], tmp_path)
    os.remove(_chunk(store, "driver_error"))  # a shard of rows the checkpoint had committed
    r = CliRunner().invoke(cli, ["resume", store, "--force"])
    assert r.exit_code == 2 and "driver_error: 1 chunk file(s) lost" in r.output, r.output


def test_force_resumes_from_the_previous_checkpoint_and_ends_equal(stores, tmp_path):
    ref, killed = stores
    store = _copy(killed, tmp_path)
    ptr = pointer(store)
    _damage(_chunk(store, f"{ptr['group']}/engine/depth"), "delete")
    r = CliRunner().invoke(cli, ["resume", store, "--force", "--quiet"])
    assert r.exit_code == 0, r.output
    assert root_attrs(store)["resumes"][-1]["slot"] < ptr["slot"]  # the previous checkpoint
    assert assert_same_store(ref, store) > 40


def test_store_marked_complete_by_hand_is_recovered_with_force(stores, tmp_path):
    ref, killed = stores
    store = _copy(killed, tmp_path)
    doc = json.load(open(os.path.join(store, "zarr.json")))
    doc["attributes"]["status"] = "complete"
    json.dump(doc, open(os.path.join(store, "zarr.json"), "w"))
    r = CliRunner().invoke(cli, ["resume", store])
    assert r.exit_code == 2 and "--force" in r.output, r.output
    result = resume_run(store, force=True)
    assert result is not None and root_attrs(store)["status"] == "complete"
    assert_same_store(ref, store)


def _killed_after_12_chunks(spec, path, clock):
    """A run with wall-time checkpoints every 0.05 s whose chunks each advance the fake clock 0.02 s."""
    calls = []

    def tick(run, block):
        calls.append(1)
        clock[0] += 0.02
        if len(calls) == 12:
            raise Killed

    with pytest.raises(Killed):
        shape(spec, TARGET, seed=SEED, observer=KilledRecorder(path, checkpoint_seconds=0.05), chunk=8,
              snapshot_every=40, progress=tick)


def test_wall_time_checkpoints_let_a_resume_continue_mid_run(spec, tmp_path, monkeypatch):
    """With the default chunking one shard holds the whole run: only wall-time checkpoints come mid-run.

    The recorder's clock is a fake one that every chunk advances by 0.02 s: a checkpoint every 0.05 s
    is then due after every third chunk, whatever the machine's load.
    """
    import types

    from remnant.io import record

    ref, path = str(tmp_path / "ref.zarr"), str(tmp_path / "k.zarr")
    shape(spec, TARGET, seed=SEED, observer=ZarrRecorder(ref), chunk=8, snapshot_every=40)
    clock = [0.0]
    monkeypatch.setattr(record, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    _killed_after_12_chunks(spec, path, clock)
    monkeypatch.undo()
    ck = pointer(path)
    assert root_attrs(path)["checkpointing"] == {"every": None, "seconds": 0.05}
    # slot 1, then after chunks 4, 7 and 10 (a chunk's checkpoint is offered before its tick)
    assert ck["seq"] == 4
    assert ck["slot"] == 8 * 10 + 1  # mid-run, with the buffered rows of a partial shard inside
    result = resume_run(path, checkpoint_seconds=None)  # (no more checkpoints: a shorter test)
    assert result is not None and root_attrs(path)["resumes"][0]["slot"] == ck["slot"]
    assert_same_store(ref, path)


def test_wall_time_checkpoints_wait_at_least_four_times_their_own_cost(spec, tmp_path, monkeypatch):
    """A checkpoint that takes 0.1 s (fake clock) pushes the next wall-time one back to 0.4 s, not 0.05 s."""
    import types

    from remnant.io import record

    path = str(tmp_path / "k.zarr")
    clock, inside = [0.0], [False]

    def monotonic():
        t = clock[0]
        if inside[0]:  # every clock read inside a checkpoint write moves on 0.1 s
            clock[0] += 0.1
        return t

    write = record.ZarrRecorder._write_checkpoint

    def slow_write(self, ck, slot):
        inside[0] = True
        try:
            write(self, ck, slot)
        finally:
            inside[0] = False

    monkeypatch.setattr(record, "time", types.SimpleNamespace(monotonic=monotonic))
    monkeypatch.setattr(record.ZarrRecorder, "_write_checkpoint", slow_write)
    _killed_after_12_chunks(spec, path, clock)
    monkeypatch.undo()
    # the checkpoint at slot 1 cost 0.1 s, so 12 chunks of 0.02 s never reach the 0.4 s wait
    # (without the rule: seq 4, as in the test above)
    assert pointer(path)["seq"] == 1


def _edit(store, fn):
    p = os.path.join(store, "zarr.json")
    doc = json.load(open(p))
    fn(doc["attributes"])
    json.dump(doc, open(p, "w"))


@pytest.mark.parametrize("edit,named", [
    (lambda a: a.update(array_toml=a["array_toml"].replace("neighbour = 0.08", "neighbour = 0.09")),
     "array text [crosstalk]"),
    (lambda a: a.update(tau_s=0.002), "tau_s"),
    (lambda a: a.update(array_toml=a["array_toml"].replace("tau_s = 0.001", "tau_s = 0.002")), "array text [pulse]"),
    (lambda a: a["scenario"].update(seed=8), "scenario.seed"),
    (lambda a: a.update(seed=8), "seed"),
    (lambda a: a["scenario"].update(tol_nm=2.0), "scenario.tol_nm"),
    (lambda a: a["scenario"].update(policy="worst-first"), "scenario.policy"),
    (lambda a: a["scenario"].update(noise_nm=0.5), "scenario.noise_nm"),
])
def test_resume_refuses_an_edited_scenario_or_array_text(stores, tmp_path, edit, named):
    store = _copy(stores[1], tmp_path)
    _edit(store, edit)
    r = CliRunner().invoke(cli, ["resume", store])
    assert r.exit_code == 2 and f"its {named} changed" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1


def test_resume_warns_when_another_version_wrote_the_store(stores, tmp_path):
    store = _copy(stores[1], tmp_path)
    _edit(store, lambda a: a["versions"].update(remnant="0.0.1"))
    with pytest.warns(UserWarning, match="written by remnant 0.0.1"):
        ZarrRecorder.resume_from(store)


def _list_everything(store):
    import warnings

    import xarray as xr
    import zarr

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "Object at checkpoint_a is not recognized ..." would raise
        g = zarr.open_group(store, mode="r", use_consolidated=False)
        members = dict(g.members(max_depth=None))
        xr.open_datatree(store, engine="zarr", consolidated=False)
    return members


PER_CHECKPOINT = 5 + 5 + 9 + 9  # arrays of a checkpoint: engine, trace engine, scheduler, pending (about)


def test_checkpoint_groups_are_zarr_groups_even_when_killed_mid_checkpoint(spec, stores, tmp_path, monkeypatch):
    members = _list_everything(stores[1])
    assert {"checkpoint", "checkpoint_a", "checkpoint_b", "checkpoint_a/engine/depth"} <= set(members)
    path = str(tmp_path / "k.zarr")
    calls = []
    real = ZarrRecorder._ck_array

    def dying(self, *a, **kw):  # killed while the 3rd checkpoint is half built
        calls.append(1)
        if len(calls) == 2 * PER_CHECKPOINT + 5:
            raise Killed
        return real(self, *a, **kw)

    monkeypatch.setattr(KilledRecorder, "_ck_array", dying)
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder)
    monkeypatch.undo()
    assert os.path.isdir(path + ".ckpt") and pointer(path)["seq"] >= 1  # the half-built one is beside the store
    _list_everything(path)
    assert verify_run_store(path) == []
    assert ZarrRecorder.resume_from(path).resume_state["meta"]["seq"] == pointer(path)["seq"]


def test_ctrl_c_during_store_creation_leaves_whole_attributes_and_status_failed(tmp_path, monkeypatch):
    (tmp_path / "array.toml").write_text(ARRAY_TOML)
    store = str(tmp_path / "s.zarr")
    real, calls = ZarrRecorder._array, []

    def interrupted(self, *a, **kw):  # Ctrl-C while the arrays of the new store are being created
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real(self, *a, **kw)

    monkeypatch.setattr(ZarrRecorder, "_array", interrupted)
    r = CliRunner().invoke(cli, ["run", str(tmp_path / "array.toml"), "--target", TARGET, "--out", store, "--quiet"])
    monkeypatch.undo()
    assert r.exit_code == 130 and "marked failed" in r.output, r.output
    a = root_attrs(store)
    assert a["status"] == "failed" and a["reason"] == "interrupted (SIGINT)", a
    from remnant.io.reader import RunStore

    assert set(RunStore.REQUIRED) <= set(a) and "provenance" in a
    r = CliRunner().invoke(cli, ["inspect", store])
    assert r.exit_code == 0 and "failed" in r.output, r.output


def test_inspect_no_read_checks_the_manifest_only(stores, tmp_path):
    store = _copy(stores[0], tmp_path)
    _damage(_chunk(store, "rms_error"), "flip")  # found only by reading back
    assert CliRunner().invoke(cli, ["inspect", store, "--no-read"]).exit_code == 0
    os.remove(_chunk(store, "driver_error"))  # found by the manifest
    r = CliRunner().invoke(cli, ["inspect", store, "--no-read"])
    assert r.exit_code == 2 and "driver_error: 1 chunk file(s) lost" in r.output, r.output


def test_a_store_being_written_is_not_verified_under_its_writer(stores, tmp_path):
    """A live writer (another process holding the lock) changes the files under a check: inspect says it
    did not verify, verify refuses; once the writer is gone (killed: a stale lock file), both check."""
    import signal
    import subprocess
    import sys

    store = _copy(stores[1], tmp_path)
    code = ("import sys, time\nfrom remnant.io.lock import StoreLock\n"
            "lk = StoreLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, store], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = CliRunner().invoke(cli, ["inspect", store])
        assert r.exit_code == 0 and f"no: being written by pid {holder.pid}" in r.output, r.output
        r = CliRunner().invoke(cli, ["verify", store])
        assert r.exit_code == 2 and "is being written by pid" in r.output, r.output
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert os.path.exists(store + ".lock")  # stale
    r = CliRunner().invoke(cli, ["verify", store])
    assert r.exit_code == 0 and "intact" in r.output, r.output
