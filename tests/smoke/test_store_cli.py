"""`remnant inspect` and `remnant view` on a synthetic run store."""

import json

import pytest
from click.testing import CliRunner

from remnant.cli import cli
from remnant.io.record import ZarrRecorder
from synthetic_run import play, synthetic_run


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("stores")
    done, running = str(root / "done.zarr"), str(root / "running.zarr")
    run = synthetic_run()
    play(ZarrRecorder(done), run)
    play(ZarrRecorder(running), run, finish=False)
    return done, running


def test_inspect_table_and_json(stores):
    done, running = stores
    r = CliRunner().invoke(cli, ["inspect", done])
    assert r.exit_code == 0, r.output
    for text in ("status", "complete", "synthetic-30", "channels", "30", "drivers", "slots", "300",
                 "residual RMS [nm]", "channels converged"):
        assert text in r.output, text
    r = CliRunner().invoke(cli, ["inspect", done, "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["status"] == "complete" and d["channels"] == 30 and d["drivers"] == 3 and d["slots"] == 300
    assert d["converged"] is True and d["residual_rms_nm"] < 1.0
    d = json.loads(CliRunner().invoke(cli, ["inspect", running, "--json"]).output)
    assert d["status"] == "running" and "residual_rms_nm" not in d


def test_inspect_missing_store_is_usage_error(tmp_path):
    r = CliRunner().invoke(cli, ["inspect", str(tmp_path / "nope.zarr")])
    assert r.exit_code == 2 and "Error:" in r.output and "does not exist" in r.output


def test_view_writes_rrd(stores, tmp_path):
    rrd = tmp_path / "run.rrd"
    r = CliRunner().invoke(cli, ["view", stores[0], "--rrd", str(rrd)])
    assert r.exit_code == 0, r.output
    assert rrd.stat().st_size > 1000 and "replayed 300 slots" in r.output and f"rerun {rrd}" in r.output


def test_view_without_display_or_output_is_usage_error(stores, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = CliRunner().invoke(cli, ["view", stores[0]])
    assert r.exit_code == 2 and "--rrd" in r.output
    r = CliRunner().invoke(cli, ["view", stores[0] + "-missing", "--rrd", "x.rrd"])
    assert r.exit_code == 2 and "does not exist" in r.output


def test_help_has_examples():
    for cmd in ("inspect", "view"):
        r = CliRunner().invoke(cli, [cmd, "--help"])
        assert r.exit_code == 0 and "Example" in r.output and f"remnant {cmd} run.zarr" in r.output
