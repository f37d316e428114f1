"""The Rerun viewer: .rrd recordings read back, bounded failures, no-display spawn, replay."""

import os
import socket
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from remnant.io.observers import Broadcast
from remnant.io.record import ZarrRecorder, open_run
from remnant.io.viewer import RerunViewer, diverging_rgba, replay
from synthetic_run import play, synthetic_run

pytest.importorskip("datafusion", reason="reading .rrd files needs rerun-sdk[catalog]")
from rerun.chunk import RrdReader  # noqa: E402

ENTITIES = {"/info", "/residual/rms", "/residual/max_abs", "/converged", "/drivers/channel", "/drivers/w",
            "/traces/u", "/traces/y", "/mirror/target", "/mirror/surface", "/mirror/residual",
            "/mirror/actuators", "/mirror/channel_error", "/summary"}


@pytest.fixture(scope="module")
def run():
    return synthetic_run()


@pytest.fixture(autouse=True)
def _no_rerun_off(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)


def _read(path):
    return RrdReader(str(path)).stream().collect()


def _scalars(store, entity):
    df = store.reader("slot", contents=entity).to_pandas()
    col = f"{entity}:Scalars:scalars"
    df = df[df[col].notna()].sort_values("slot")
    return df["slot"].to_numpy(), np.stack([np.asarray(v, dtype=float) for v in df[col]])


def test_rrd_recording_read_back(run, tmp_path):
    rrd = tmp_path / "run.rrd"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        play(RerunViewer(rrd=rrd, recording_id="test-run"), run)
    store = _read(rrd)
    assert ENTITIES <= set(store.schema().entity_paths())
    slots, rms = _scalars(store, "/residual/rms")
    np.testing.assert_array_equal(slots, run.all_slots["slot"])
    np.testing.assert_allclose(rms[:, 0], run.all_slots["rms_error"])
    _, conv = _scalars(store, "/converged")
    np.testing.assert_array_equal(conv[:, 0], run.all_slots["converged"])
    _, ch = _scalars(store, "/drivers/channel")
    want = run.all_slots["channel"].astype(float)
    want[want < 0] = np.nan
    np.testing.assert_array_equal(ch, want)  # one series per driver, NaN where it idled
    # per-channel error bars at every snapshot (and the final one at the last slot)
    t = store.reader("slot", contents="/mirror/channel_error").to_arrow_table()
    col = t.column("/mirror/channel_error:BarChart:values").to_pylist()
    snap_slots = [s.slot for s in run.snapshots]
    assert sorted(set(t.column("slot").to_pylist())) == snap_slots
    bars = [np.asarray(v[0]["buffer"]) for v in col if v]
    np.testing.assert_allclose(bars[0], run.snapshots[0].remnant - run.info.target_remnant)
    assert all(len(b) == run.info.channels for b in bars)
    # traces on the time timeline: (T, C)
    tr = store.reader("time", contents="/traces/u").to_pandas()
    u = np.stack([np.asarray(v) for v in tr["/traces/u:Scalars:scalars"].dropna()])
    assert u.shape == (400, 3)
    np.testing.assert_allclose(u, run.traces.u.T)


def test_unreachable_connect_is_bounded_and_harmless(run, tmp_path):
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rrd = tmp_path / "still.rrd"
    t0 = time.monotonic()
    with pytest.warns(RuntimeWarning, match="no Rerun viewer reachable"):
        v = RerunViewer(connect=f"127.0.0.1:{port}", rrd=rrd)
        play(v, run)
    assert time.monotonic() - t0 < 4.0
    assert v.url is None and "/residual/rms" in _read(rrd).schema().entity_paths()
    # with nothing else to do the viewer is a no-op, still without raising
    with pytest.warns(RuntimeWarning):
        v2 = RerunViewer(connect=f"rerun+http://127.0.0.1:{port}/proxy")
    assert not v2.enabled
    play(v2, run)


def test_spawn_without_display_warns(run, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    with pytest.warns(RuntimeWarning, match=r"no display.*rerun .*\.rrd"):
        v = RerunViewer(spawn=True, rrd=tmp_path / "x.rrd")
    assert time.monotonic() - t0 < 1.0 and v.enabled  # still records the file
    with pytest.warns(RuntimeWarning, match="--rrd"):
        assert not RerunViewer(spawn=True).enabled


def test_rerun_off_warns(monkeypatch, tmp_path):
    monkeypatch.setenv("RERUN", "off")
    with pytest.warns(RuntimeWarning, match="RERUN=off"):
        RerunViewer(rrd=tmp_path / "off.rrd").close()


def test_viewer_failure_never_kills_the_run(run, tmp_path, monkeypatch):
    viewer = RerunViewer(rrd=tmp_path / "v.rrd")

    def dead(*a, **k):
        raise RuntimeError("gRPC has been unable to connect")

    monkeypatch.setattr(viewer.rec, "send_columns", dead)
    store = str(tmp_path / "run.zarr")
    with pytest.warns(RuntimeWarning, match="RerunViewer.slots failed"):
        play(Broadcast([ZarrRecorder(store), viewer]), run)
    assert open_run(store).status == "complete"


def test_streams_to_a_live_server(run, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = ("import sys, time, rerun as rr\n"
            "rec = rr.RecordingStream('server')\n"
            f"rec.serve_grpc(grpc_port={port})\n"
            "print('up', flush=True)\n"
            "time.sleep(30)\n")
    server = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout.readline().strip() == "up"
        t0 = time.monotonic()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            v = RerunViewer(connect=f"127.0.0.1:{port}")
            play(v, run)
        assert v.url == f"rerun+http://127.0.0.1:{port}/proxy" and time.monotonic() - t0 < 10
    finally:
        server.kill()
        server.wait()


def test_replay_store_into_rrd(run, tmp_path):
    store = str(tmp_path / "run.zarr")
    play(ZarrRecorder(store, shard_slots=64, chunk_slots=16), run)
    rrd = tmp_path / "replay.rrd"
    v = RerunViewer(rrd=rrd)
    assert replay(store, v) == 300
    v.close()
    st = _read(rrd)
    assert ENTITIES <= set(st.schema().entity_paths())
    _, mx = _scalars(st, "/residual/max_abs")
    np.testing.assert_allclose(mx[:, 0], run.all_slots["max_abs_error"])


def test_diverging_colours():
    c = diverging_rgba(np.array([-10.0, 0.0, 10.0, np.nan]), scale=10.0)
    assert c.dtype == np.uint8 and c.shape == (4, 4)
    assert c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2]  # negative blue, positive red
    assert tuple(c[1, :3]) == (247, 247, 247) and c[3, 3] == 0 and c[0, 3] == 255
    lg = diverging_rgba(np.array([0.5, 1000.0]), scale=1000.0, log_tol=1.0)
    assert lg[1, 0] == 103  # saturated end of the map


@pytest.mark.skipif(not os.environ.get("REMNANT_TEST_SPAWN"), reason="needs a display; set REMNANT_TEST_SPAWN=1")
def test_spawn_with_display(run):  # pragma: no cover - manual
    play(RerunViewer(spawn=True), run)


def _blueprint_timeline(path):
    r = RrdReader(str(path))
    bp = r.stream(store=r.blueprints()[0]).collect()
    df = bp.reader("blueprint", contents="/time_panel", include_semantically_empty_columns=True).to_pandas()
    return [v[0] for v in df["/time_panel:TimePanelBlueprint:timeline"].dropna()]


def test_opens_on_the_time_timeline_where_every_panel_has_data(run, tmp_path):
    rrd = tmp_path / "run.rrd"
    play(RerunViewer(rrd=rrd), run)
    assert _blueprint_timeline(rrd) == ["time"]
    store = _read(rrd)
    for entity in ("/residual/rms", "/residual_log10/rms", "/converged", "/drivers/channel", "/drivers/w",
                   "/traces/u", "/traces/y", "/mirror/surface", "/mirror/residual", "/mirror/actuators",
                   "/mirror/channel_error"):
        t = store.reader("time", contents=entity).to_arrow_table()
        assert t.column("time").drop_null().length() > 0, f"{entity} has no data on the time timeline"


def test_log10_residual_panel(run, tmp_path):
    rrd = tmp_path / "run.rrd"
    play(RerunViewer(rrd=rrd), run)
    store = _read(rrd)
    _, lg = _scalars(store, "/residual_log10/rms")
    np.testing.assert_allclose(lg[:, 0], np.log10(run.all_slots["rms_error"]))
    _, lm = _scalars(store, "/residual_log10/max_abs")
    np.testing.assert_allclose(lm[:, 0], np.log10(run.all_slots["max_abs_error"]))
    assert {"/mirror/residual_scale", "/mirror/residual_scale/ticks", "/mirror/surface_scale"} <= set(
        store.schema().entity_paths())


def test_large_mirror_is_reduced_and_says_so(run, tmp_path, monkeypatch):
    import remnant.io.viewer as viewer

    monkeypatch.setattr(viewer, "MAX_DRIVER_SERIES", 2)   # the run has 3 drivers
    monkeypatch.setattr(viewer, "MAX_CHANNEL_MARKS", 10)  # ... 30 channels
    monkeypatch.setattr(viewer, "WORST_CHANNELS", 5)
    monkeypatch.setattr(viewer, "MAX_IMAGE_SIDE", 8)      # ... 16 x 12 pixels
    rrd = tmp_path / "big.rrd"
    play(RerunViewer(rrd=rrd), run)
    store = _read(rrd)
    text = store.reader(None, contents="/info").to_arrow_table().column("/info:TextDocument:text").to_pylist()[0][0]
    assert "reduced recording" in text and "block-averaged 2 x 2" in text and "only the 5 channels" in text
    _, active = _scalars(store, "/drivers/channel")
    np.testing.assert_array_equal(active[:, 0], (run.all_slots["channel"] >= 0).sum(axis=1))
    _, w = _scalars(store, "/drivers/w")
    assert w.shape[1] == 3  # min, median, max
    ww = np.where(run.all_slots["channel"] >= 0, run.all_slots["w"], np.nan)
    busy = np.isfinite(ww).any(axis=1)
    np.testing.assert_allclose(w[busy, 2], np.nanmax(ww[busy], axis=1))
    t = store.reader("slot", contents="/mirror/channel_error").to_arrow_table()
    bars = [np.asarray(v[0]["buffer"]) for v in t.column("/mirror/channel_error:BarChart:values").to_pylist() if v]
    err0 = run.snapshots[0].remnant - run.info.target_remnant
    np.testing.assert_allclose(bars[0], err0[np.argsort(-np.abs(err0))[:5]])  # the worst 5, largest first
    img = store.reader("slot", contents="/mirror/surface").to_arrow_table()
    fmt = [c for c in img.column_names if c.endswith("Image:format")][0]
    f0 = [v for v in img.column(fmt).to_pylist() if v][0][0]
    assert (f0["width"], f0["height"]) == (8, 6)


def test_rrd_keeps_a_partial_name_until_complete(run, tmp_path, monkeypatch):
    import remnant.io.viewer as viewer

    rrd = tmp_path / "run.rrd"
    v = RerunViewer(rrd=rrd)
    v.start(run.info)
    v.slots(run.blocks[0])
    v.rec.flush()
    assert os.path.exists(str(rrd) + ".partial") and not rrd.exists()
    v.close()
    assert v.complete and rrd.exists() and not os.path.exists(str(rrd) + ".partial")
    assert viewer._footer_ok(str(rrd))
    # a recording whose footer never reached the disk keeps its temporary name, with a warning
    monkeypatch.setattr(viewer, "_footer_ok", lambda path: False)
    v2 = RerunViewer(rrd=tmp_path / "cut.rrd")
    v2.start(run.info)
    with pytest.warns(RuntimeWarning, match="incomplete.*cut.rrd.partial"):
        v2.close()
    assert not v2.complete and not (tmp_path / "cut.rrd").exists()


def test_a_hanging_disconnect_does_not_hang_close(run, tmp_path, monkeypatch):
    v = RerunViewer(rrd=tmp_path / "h.rrd", flush_timeout_s=0.5)
    v.start(run.info)
    monkeypatch.setattr(v.rec, "disconnect", lambda: time.sleep(30))
    t0 = time.monotonic()
    with pytest.warns(RuntimeWarning) as got:
        v.close()
    msgs = [str(w.message) for w in got]
    assert any("disconnect failed" in m for m in msgs) and any("h.rrd.partial" in m for m in msgs)
    assert time.monotonic() - t0 < 5 and not v.complete


def test_error_colours_use_the_scenario_tolerance(run, tmp_path):
    """The knee of the error colours is the run's ``tol_nm`` (the viewer once read a ``tol`` key no
    scenario has, so it was always 1.0)."""
    from dataclasses import replace

    v = RerunViewer(rrd=tmp_path / "tol.rrd")
    v.start(replace(run.info, scenario=dict(run.info.scenario, tol_nm=0.25)))
    assert v._tol == 0.25
    v.close()

    from remnant.io.viewer import colour_tolerance

    assert colour_tolerance({"tol_nm": 0.25}) == 0.25
    assert colour_tolerance({}) == 1.0 and colour_tolerance({"tol_nm": True}) == 1.0
