"""The Zarr run store: round trip, xarray, status lifecycle, chunk-buffered writes, overwrite, state."""

import json
import os
import warnings

import numpy as np
import pytest
import xarray as xr
import zarr

from remnant.io.observers import Broadcast
from remnant.io.record import ZarrRecorder, open_run, read_controller_state, read_engine_state
from synthetic_run import play, synthetic_run


@pytest.fixture(scope="module")
def run():
    return synthetic_run()


@pytest.fixture
def store_path(tmp_path):
    return str(tmp_path / "run.zarr")


def _complete_store(path, run, **kw):
    play(ZarrRecorder(path, **kw), run)
    return open_run(path)


def _all_arrays(group, prefix=""):
    for name, arr in group.arrays():
        yield prefix + name, arr
    for name, sub in group.groups():
        yield from _all_arrays(sub, prefix + name + "/")


def test_round_trip(run, store_path):
    st = _complete_store(store_path, run, shard_slots=64, chunk_slots=16)
    assert st.status == "complete" and st.reason == ""
    assert (st.channels, st.drivers, st.n_slots, st.n_snapshots) == (30, 3, 300, len(run.snapshots))
    assert st.array_name == "synthetic-30" and st.array_toml == run.info.array_toml
    assert st.scenario == run.info.scenario and st.seed == 0
    assert st.versions["remnant"] == "0.1.0" and "zarr" in st.versions
    got = st.slot_arrays()
    np.testing.assert_array_equal(got["slot"], run.all_slots["slot"])
    np.testing.assert_array_equal(got["pulsed_channel"], run.all_slots["channel"])
    for name in ("w", "measured", "true", "error"):
        np.testing.assert_array_equal(got["driver_" + name], run.all_slots[name], err_msg=name)
    for name in ("rms_error", "max_abs_error", "converged"):
        np.testing.assert_array_equal(got[name], run.all_slots[name], err_msg=name)
    info = st.run_info()
    for f in ("positions_mm", "driver_of", "segment_of", "target_remnant", "reachable", "pixel_x_mm",
              "pixel_y_mm", "aperture_mask", "target_surface", "traced_channels"):
        np.testing.assert_array_equal(getattr(info, f), getattr(run.info, f), err_msg=f)
    snaps = list(st.snapshots())
    assert [s.slot for s in snaps] == [s.slot for s in run.snapshots]
    for a, b in zip(snaps, run.snapshots, strict=True):
        np.testing.assert_array_equal(a.remnant, b.remnant)
        np.testing.assert_array_equal(a.surface, b.surface)
    tr = st.traces()
    np.testing.assert_array_equal(tr.u, run.traces.u)
    np.testing.assert_array_equal(tr.y, run.traces.y)
    summ = st.run_summary()
    assert summ.scalars() == run.summary.scalars()
    np.testing.assert_array_equal(summ.final_remnant, run.summary.final_remnant)
    np.testing.assert_array_equal(summ.converged_flag, run.summary.converged_flag)
    np.testing.assert_array_equal(summ.pulse_count, run.summary.pulse_count)


def test_every_array_has_dimension_names_and_xarray_opens_it(run, store_path):
    _complete_store(store_path, run)
    g = zarr.open_group(store_path, mode="r")
    for name, arr in _all_arrays(g):
        dims = arr.metadata.dimension_names
        assert dims is not None and len(dims) == arr.ndim and all(dims), name
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # consolidated metadata is there: no fallback warning
        ds = xr.open_zarr(store_path)
    assert ds["driver_w"].dims == ("slot", "driver") and ds["pulsed_channel"].dims == ("slot", "driver")
    assert ds["rms_error"].dims == ("slot",)
    assert ds["surface"].dims == ("snapshot", "y", "x") and ds["remnant"].dims == ("snapshot", "channel")
    assert ds["trace_u"].dims == ("trace_channel", "time")
    assert ds["target_remnant"].dims == ("channel",) and ds["aperture_mask"].dims == ("y", "x")
    assert ds.sizes["slot"] == 300 and ds.sizes["channel"] == 30
    np.testing.assert_array_equal(ds["slot"].values, run.all_slots["slot"])
    np.testing.assert_array_equal(ds["rms_error"].sel(slot=299).values, run.all_slots["rms_error"][-1])
    assert ds.attrs["status"] == "complete" and ds["driver_w"].attrs["units"] == "V"
    for name, arr in _all_arrays(g):  # units ("1" if dimensionless) and a CF long_name everywhere
        assert arr.attrs.get("units") and arr.attrs.get("long_name"), (name, dict(arr.attrs))
    assert ds["snapshot"].dims == ("snapshot",) and "snapshot" in ds.coords
    tree = xr.open_datatree(store_path, engine="zarr")
    assert tree["engine_state"]["stack"].dims == ("channel", "stack_slot")
    assert set(tree["controller_state"].data_vars) == {"w_next", "w_prev", "g_prev"}


def test_consolidated_metadata_is_current(run, store_path):
    _complete_store(store_path, run, shard_slots=64, chunk_slots=16)
    root = json.load(open(os.path.join(store_path, "zarr.json")))
    assert root["attributes"]["status"] == "complete"
    meta = root["consolidated_metadata"]["metadata"]
    assert meta["driver_w"]["shape"] == [300, 3] and meta["remnant"]["shape"][0] == len(run.snapshots)
    assert "engine_state/stack" in meta
    ds = xr.open_zarr(store_path, consolidated=True)
    assert ds.sizes["slot"] == 300


def test_chunk_buffered_writes(run, store_path):
    small = synthetic_run(slots=250, block=5, first_slot=1000)
    rec = ZarrRecorder(store_path, shard_slots=64, chunk_slots=16)
    rec.start(small.info)
    for b in small.blocks[:21]:  # 105 slots: one whole shard is on disk, 41 wait in memory
        rec.slots(b)
    live = open_run(store_path)
    assert live.status == "running" and live.n_slots == 64
    np.testing.assert_array_equal(live.array("slot"), np.arange(1000, 1064))
    for b in small.blocks[21:]:
        rec.slots(b)
    rec.finish(small.summary)
    rec.close()
    st = open_run(store_path)
    assert st.n_slots == 250
    for name, field in (("slot", "slot"), ("pulsed_channel", "channel"), ("driver_w", "w"), ("driver_error", "error"),
                        ("converged", "converged")):
        np.testing.assert_array_equal(st.array(name), small.all_slots[field], err_msg=name)
    arr = st.group["driver_w"]
    assert arr.chunks == (16, 3) and arr.shards == (64, 3) and arr.metadata.dimension_names == ("slot", "driver")
    assert st.attrs["chunking"] == {"chunk_slots": 16, "shard_slots": 64, "channel_chunk": 30}


def test_default_chunking_and_channel_chunk(run, store_path):
    st = _complete_store(store_path, run, channel_chunk=8)
    w = st.group["driver_w"]
    assert w.shards is not None and w.shards[0] % w.chunks[0] == 0 and w.shards[1] == 3
    assert st.group["target_remnant"].chunks == (8,)
    assert st.group["remnant"].chunks == (1, 8)
    assert st.group["engine_state/stack"].chunks == (8, 8)
    codecs = str(w.metadata.codecs)
    assert "zstd" in codecs


def test_blocks_must_be_consecutive(run, store_path):
    rec = ZarrRecorder(store_path)
    rec.start(run.info)
    rec.slots(run.blocks[0])
    with pytest.raises(ValueError, match="consecutive"):
        rec.slots(run.blocks[2])


def test_unfinished_store_reads_running(run, store_path):
    play(ZarrRecorder(store_path, shard_slots=64, chunk_slots=16), run, finish=False, close=True)
    st = open_run(store_path)
    assert st.status == "running" and st.summary is None and st.run_summary() is None
    assert st.n_slots == 300  # close() wrote the buffered tail
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not consolidated, and to_xarray knows it
        ds = st.to_xarray()
    assert ds.attrs["status"] == "running" and ds.sizes["slot"] == 300
    with pytest.raises(ValueError, match="no final engine state"):
        read_engine_state(store_path)


def test_run_that_dies_reads_failed(run, store_path):
    with pytest.raises(RuntimeError, match="boom"):
        with Broadcast([ZarrRecorder(store_path, shard_slots=64, chunk_slots=16)]) as obs:
            obs.start(run.info)
            for b in run.blocks[:4]:
                obs.slots(b)
            raise RuntimeError("boom")
    st = open_run(store_path)
    assert st.status == "failed" and "boom" in st.reason
    assert st.n_slots == sum(len(b) for b in run.blocks[:4])


def test_fail_and_failed_summary(run, tmp_path):
    p1 = str(tmp_path / "a.zarr")
    rec = ZarrRecorder(p1)
    rec.start(run.info)
    rec.slots(run.blocks[0])
    rec.fail("engine blew up")
    rec.close()
    assert (open_run(p1).status, open_run(p1).reason) == ("failed", "engine blew up")
    p2 = str(tmp_path / "b.zarr")
    failed = synthetic_run(status="failed")
    play(ZarrRecorder(p2), failed)
    st = open_run(p2)
    assert st.status == "failed" and st.reason == "max_pulses reached"
    assert st.summary["status"] == "failed"


def test_complete_is_written_last(run, store_path, monkeypatch):
    rec = ZarrRecorder(store_path)
    play(rec, run, finish=False, close=False)

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(zarr, "consolidate_metadata", broken)
    with pytest.raises(OSError):
        rec.finish(run.summary)
    assert open_run(store_path).status == "running"  # never 'complete' before everything is written


def test_overwrite_refusal_and_bad_paths(run, tmp_path, monkeypatch):
    path = str(tmp_path / "run.zarr")
    play(ZarrRecorder(path), run)
    with pytest.raises(FileExistsError) as ei:
        ZarrRecorder(path)
    msg = str(ei.value)
    assert "--overwrite" in msg and "\n" not in msg
    play(ZarrRecorder(path, overwrite=True), synthetic_run(slots=50))
    assert open_run(path).n_slots == 50
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("precious")
    with pytest.raises(ValueError, match="not a Zarr store"):
        ZarrRecorder(str(other), overwrite=True)
    with pytest.raises(ValueError, match="does not exist"):
        ZarrRecorder(str(tmp_path / "missing" / "run.zarr"))
    monkeypatch.setattr("remnant.io.record.os.access", lambda *a: False)
    with pytest.raises(PermissionError, match="not writable"):
        ZarrRecorder(str(tmp_path / "new.zarr"))
    with pytest.raises(ValueError, match="multiple"):
        ZarrRecorder(str(tmp_path / "x.zarr"), shard_slots=100, chunk_slots=16)


def test_open_run_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        open_run(tmp_path / "nope.zarr")
    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w").attrs["x"] = 1
    with pytest.raises(ValueError, match="not a remnant run store"):
        open_run(tmp_path / "plain.zarr")
    zarr.open_group(str(tmp_path / "old.zarr"), mode="w").attrs.update({"format": "remnant-run",
                                                                      "format_version": 1})
    with pytest.raises(ValueError, match="format version 1; this remnant reads version 2"):
        open_run(tmp_path / "old.zarr")


def test_engine_state_read_back_equal(run, store_path):
    _complete_store(store_path, run)
    state = read_engine_state(store_path)
    assert list(state) == ["stack", "psum", "depth", "last", "drops"]
    for k, v in run.summary.engine_state.items():
        np.testing.assert_array_equal(state[k], v, err_msg=k)
        assert state[k].dtype == np.asarray(v).dtype, k
    ctl = read_controller_state(store_path)
    for k, v in run.summary.controller_state.items():
        np.testing.assert_array_equal(ctl[k], v, err_msg=k)
    from remnant.preisach.bank import BankState

    bs = BankState(**state)
    assert bs.stack.shape == (30, 8)


def test_describe(run, store_path):
    d = _complete_store(store_path, run).describe()
    assert d["status"] == "complete" and d["slots"] == 300 and d["channels_converged"] == 30
    json.dumps(d)


def test_every_array_carries_a_crc32c_and_a_flipped_bit_fails_to_read(run, store_path):
    st = _complete_store(store_path, run, shard_slots=64, chunk_slots=16)
    arrays = dict(_all_arrays(st.group))
    assert len(arrays) > 20
    for name, arr in arrays.items():
        codecs = [type(c).__name__ for c in arr.compressors]
        assert "Crc32cCodec" in codecs, (name, codecs)
    # flip one bit in the middle of a chunk of final_remnant: reading it raises instead of returning numbers
    folder = os.path.join(store_path, "final_remnant", "c")
    chunk = os.path.join(folder, sorted(os.listdir(folder))[0])
    data = bytearray(open(chunk, "rb").read())
    data[len(data) // 2] ^= 0x10
    open(chunk, "wb").write(bytes(data))
    with pytest.raises(Exception, match="(?i)checksum|crc|decompress|blosc"):
        zarr.open_array(store_path, path="final_remnant", mode="r")[...]
