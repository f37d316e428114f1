"""Checkpoints and resume, in process: a 'kill' is an exception no observer hears about.

A SIGKILL runs no handler, so the killed recorder below neither fails nor closes; the kill is
raised at chosen points (after a chunk, inside a checkpoint, between the checkpoint group and
its pointer, inside finish). The subprocess tests with real SIGKILLs are in
tests/smoke/test_resume_cli.py.
"""

import json
import os

import numpy as np
import pytest

from remnant.io import record
from remnant.io.record import ZarrRecorder, open_run, read_checkpoint_pointer
from remnant.mirror.arrayfile import load_array
from remnant.shaping import resume_run, shape
from resume_helpers import ARRAY_TOML, SEED, TARGET, assert_same_store, pointer, root_attrs


class Killed(BaseException):
    pass


class KilledRecorder(ZarrRecorder):
    """A recorder in a process that dies: no fail(), no close()."""

    def fail(self, reason):
        pass

    def close(self):
        pass


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    p = tmp_path_factory.mktemp("array") / "array.toml"
    p.write_text(ARRAY_TOML)
    return load_array(p)


def _run(spec, path, rec_cls=ZarrRecorder, progress=None, **kw):
    rec = rec_cls(str(path), overwrite=True, chunk_slots=8, shard_slots=32, **kw)
    return shape(spec, TARGET, seed=SEED, observer=rec, chunk=8, snapshot_every=40, progress=progress), rec


@pytest.fixture(scope="module")
def ref(spec, tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    result, rec = _run(spec, path)
    assert rec._ck_seq >= 5  # the initial checkpoint and one per shard flush
    return str(path), result


def _kill_after_chunks(n):
    calls = []

    def progress(run, block):
        calls.append(1)
        if len(calls) == n:
            raise Killed
    return progress


def test_resume_after_a_chunk_equals_uninterrupted(spec, ref, tmp_path):
    path = tmp_path / "k.zarr"
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder, progress=_kill_after_chunks(13))
    assert root_attrs(path)["status"] == "running"
    ck = read_checkpoint_pointer(path)
    assert ck["group"] in ("checkpoint_a", "checkpoint_b") and 1 < ck["slot"] <= 13 * 8 + 1
    assert open_run(path).describe()["checkpoint_slot"] == ck["slot"]
    result = resume_run(str(path))
    assert result.slots == ref[1].slots and result.converged == ref[1].converged
    assert np.array_equal(result.remnant, ref[1].remnant)
    assert_same_store(ref[0], path)
    assert root_attrs(path)["resumes"][0]["slot"] == ck["slot"]


def test_slot_data_beyond_the_checkpoint_is_cut(spec, ref, tmp_path, monkeypatch):
    """Killed after a shard flush, before its checkpoint: the store holds slots past the pointer."""
    path = tmp_path / "k.zarr"
    real = ZarrRecorder._write_checkpoint
    n = []

    def dying(self, ck, slot):
        n.append(1)
        if len(n) == 4:
            raise Killed
        return real(self, ck, slot)
    monkeypatch.setattr(KilledRecorder, "_write_checkpoint", dying, raising=False)
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder)
    monkeypatch.undo()
    st = open_run(path)
    assert st.n_slots > read_checkpoint_pointer(path)["slot"] - 1
    resume_run(str(path))
    assert_same_store(ref[0], path)


def test_pointer_switch_is_the_commit(spec, ref, tmp_path, monkeypatch):
    """Killed after the new checkpoint group is complete but before the pointer moved to it;
    and the group the pointer does not name is torn: the old checkpoint is used."""
    path = tmp_path / "k.zarr"
    real = record._write_pointer
    n = []

    def dying(p, obj):
        n.append(1)
        if len(n) == 5:
            raise Killed
        return real(p, obj)
    monkeypatch.setattr(record, "_write_pointer", dying)
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder)
    monkeypatch.undo()
    ck = read_checkpoint_pointer(path)
    assert ck["seq"] == 4
    other = "checkpoint_a" if ck["group"] == "checkpoint_b" else "checkpoint_b"
    assert json.loads((path / other / "zarr.json").read_text())["attributes"]["seq"] == 5
    (path / other / "scheduler" / "w_next" / "zarr.json").write_text("{torn")  # a half-written group
    resume_run(str(path))
    assert_same_store(ref[0], path)


def test_a_checkpoint_that_does_not_match_its_pointer_is_refused(spec, tmp_path):
    path = tmp_path / "k.zarr"
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder, progress=_kill_after_chunks(6))
    ck = pointer(path)
    meta_file = path / ck["group"] / "zarr.json"
    doc = json.loads(meta_file.read_text())
    doc["attributes"]["seq"] += 7
    meta_file.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="does not match its pointer"):
        resume_run(str(path))


@pytest.mark.parametrize("where", ["before-drop", "after-drop"])
def test_killed_inside_finish(spec, ref, tmp_path, monkeypatch, where):
    path = tmp_path / "k.zarr"
    if where == "before-drop":  # final arrays and engine_state written, checkpoints still there
        def dying(p, g):
            raise Killed
        monkeypatch.setattr(record, "_drop_checkpoints", dying)
    else:  # checkpoints gone, metadata not consolidated, status still running
        def dying(self, status, reason):
            raise Killed
        monkeypatch.setattr(KilledRecorder, "_end", dying, raising=False)
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder)
    monkeypatch.undo()
    assert root_attrs(path)["status"] == "running"
    assert (pointer(path) is not None) == (where == "before-drop")
    out = resume_run(str(path))
    assert (out is None) == (where == "after-drop")
    assert_same_store(ref[0], path)


def test_resume_refuses_complete_missing_and_uncheckpointed_stores(spec, ref, tmp_path):
    with pytest.raises(ValueError, match="complete"):
        resume_run(ref[0])
    with pytest.raises(FileNotFoundError):
        resume_run(str(tmp_path / "missing.zarr"))
    (tmp_path / "plain").mkdir()
    with pytest.raises(ValueError):
        resume_run(str(tmp_path / "plain"))
    path = tmp_path / "k.zarr"
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder, progress=_kill_after_chunks(6), checkpoint_every=0)
    assert pointer(path) is None and root_attrs(path)["checkpointing"] == {"every": 0, "seconds": None}
    with pytest.raises(ValueError, match="no checkpoint"):
        resume_run(str(path))


def test_checkpoint_every_slots_and_resume(spec, ref, tmp_path):
    path = tmp_path / "k.zarr"
    with pytest.raises(Killed):
        _run(spec, path, KilledRecorder, progress=_kill_after_chunks(20), checkpoint_every=24)
    ck = pointer(path)
    assert ck["seq"] == 1 + (20 * 8) // 24  # one at the start, then one each 24 slots (3 chunks)
    assert not os.path.exists(path / "engine_state")
    resume_run(str(path))
    assert_same_store(ref[0], path)


def test_failed_store_resumes(spec, ref, tmp_path):
    """An exception marks the store failed (metadata consolidated); resume still continues it."""
    path = tmp_path / "k.zarr"
    with pytest.raises(Killed):
        _run(spec, path, ZarrRecorder, progress=_kill_after_chunks(9))
    a = root_attrs(path)
    assert a["status"] == "failed" and "Killed" in a["reason"]
    resume_run(str(path))
    assert_same_store(ref[0], path)
