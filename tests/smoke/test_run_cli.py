"""`remnant run` and `remnant arrays` end to end, on a tiny array written to a temporary folder."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from remnant.cli import cli

TINY = """\
name = "tiny"
description = "6 x 6, 3 drivers"

[geometry]
nx = 6
ny = 6
pitch_mm = 1.0

[material]
name = "paper"
gain_spread = 0.02

[drivers]
count = 3

[pulse]
clamp_V = [-850.0, 1400.0]

[crosstalk]
neighbour = 0.05

[sensor]
noise_nm = 0.2

[controller]
max_pulses = {max_pulses}
"""

KEYS = {"converged", "channels", "drivers", "slots", "pulses", "mirror_time_s", "target_rms_nm",
        "residual_rms_nm", "max_abs_error_nm", "unreachable", "energy_j", "wall_s"}


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY.format(max_pulses=60))
    (tmp_path / "stingy.toml").write_text(TINY.format(max_pulses=1))
    return tmp_path


def _run(*args):
    return CliRunner().invoke(cli, list(args))


def test_arrays_lists_shipped():
    r = _run("arrays")
    assert r.exit_code == 0, r.output
    names = [line.split()[0] for line in r.output.splitlines() if line.strip()]
    assert {"dm-32x32", "hdm-5x5", "hdm-64x64", "paper-single", "giant-1024"} <= set(names)
    assert "actuators in a 32 mm aperture" in r.output and "(invalid" not in r.output


def test_run_json_store_inspect_overwrite(here):
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--out", "RUN.zarr", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert KEYS <= set(d)
    assert d["converged"] is True and d["channels"] == 36 and d["drivers"] == 3
    assert d["slots"] > 0 and d["pulses"] >= d["slots"] and d["unreachable"] == 0
    assert d["mirror_time_s"] == pytest.approx(d["slots"] * 1e-3)
    assert d["target_rms_nm"] == pytest.approx(50.0, rel=0.3) and d["residual_rms_nm"] < d["target_rms_nm"]
    import xarray as xr

    ds = xr.open_zarr(here / "RUN.zarr")
    assert len(ds.data_vars) > 0
    r = _run("inspect", "RUN.zarr", "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["status"] == "complete" and info["channels"] == 36 and info["array"] == "tiny"
    assert info["slots"] == d["slots"]
    assert "complete" in _run("inspect", "RUN.zarr").output
    # the store exists now: a second run refuses, in one line, with no traceback
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--out", "RUN.zarr", "--json")
    assert r.exit_code == 2, r.output
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and "--overwrite" in lines[0], r.stderr
    assert "Traceback" not in r.output and isinstance(r.exception, SystemExit)  # a clean exit, not a crash
    r = _run("run", "tiny.toml", "--target", "Z4=30", "--out", "RUN.zarr", "--overwrite", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["target_rms_nm"] == pytest.approx(d["target_rms_nm"] * 30 / 50, rel=1e-6)
    assert json.loads(_run("inspect", "RUN.zarr", "--json").stdout)["status"] == "complete"


def test_run_text_summary(here):
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--policy", "worst-first", "--rule", "secant")
    assert r.exit_code == 0, r.output
    assert "tiny: 36 channels, 3 drivers: converged in" in r.stdout
    assert "residual RMS" in r.stdout and "store:" not in r.stdout
    assert not (here / "run.zarr").exists()


def test_run_that_cannot_converge_exits_1(here):
    r = _run("run", "stingy.toml", "--target", "Z4=50", "--no-store", "--json")
    assert r.exit_code == 1, r.output
    assert json.loads(r.stdout)["converged"] is False
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "of 36 channels did not reach |e| <= tol within their pulse limit" in lines[0]
    assert "Traceback" not in r.output


def test_run_writes_rrd(here):
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--rrd", "F.rrd", "--quiet")
    assert r.exit_code == 0, r.output
    assert (here / "F.rrd").stat().st_size > 1000
    assert "recording: F.rrd" in r.stdout


@pytest.mark.parametrize("content, fragment", [
    ("name = 'x'\n[geometry\n", "malformed TOML"),
    (TINY.format(max_pulses=60).replace("pitch_mm", "pitch_m"), "did you mean 'pitch_mm'"),
    (TINY.format(max_pulses=60).replace("count = 3", "count = 0"), "drivers.count must be >= 1"),
    (TINY.format(max_pulses=60).replace("count = 3", "count = 99"), "drivers.count = 99 exceeds"),
])
def test_bad_array_file_is_one_error_line(here, content, fragment):
    (here / "bad.toml").write_text(content)
    r = _run("run", "bad.toml", "--no-store", "--json")
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and fragment in lines[0], r.stderr
    assert r.stdout == ""


@pytest.mark.parametrize("args, fragment", [
    (["missing.toml"], "does not exist"),
    (["tiny.toml", "--target", "Z0=5"], "unknown Zernike index Z0"),
    (["tiny.toml", "--target", "remnant=-1e6"], "outside its reachable range"),
])
def test_bad_input_is_one_error_line(here, args, fragment):
    r = _run("run", *args, "--no-store")
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and fragment in lines[0], r.stderr


def test_run_help_has_example():
    r = _run("run", "--help")
    assert r.exit_code == 0
    assert "Example" in r.output and "remnant run hdm-64x64 --target" in r.output
    assert "--overwrite" in r.output and "--clamp" in r.output
    assert "Example" in _run("arrays", "--help").output


def test_default_run_converges(here):
    r = _run("run", "--no-store", "--quiet", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    # a 32 x 32 grid on a 1 mm pitch, cut by a 16 mm aperture
    inside = sum((i + 0.5) ** 2 + (j + 0.5) ** 2 <= 256 for i in range(-16, 16) for j in range(-16, 16))
    assert d["converged"] is True and d["channels"] == inside and d["drivers"] == 8
    assert (here / "run.rrd").exists()  # the default run also records for Rerun
    assert not (here / "run.zarr").exists()


def test_view_without_a_display_is_one_warning_line(here, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--view")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "display" in ln]
    assert len(lines) == 1 and lines[0].startswith("Warning: no display"), r.stderr
    assert "RuntimeWarning" not in r.stderr and "cli" not in lines[0]


def test_inspect_a_recording_says_what_it_is(here):
    (here / "r.rrd").write_bytes(b"RRF2" + bytes(32))
    r = _run("inspect", "r.rrd")
    assert r.exit_code == 2 and "is a Rerun recording, not a run store: open it with `rerun" in r.stderr, r.output
    (here / "f.txt").write_text("x")
    r = _run("inspect", "f.txt")
    assert r.exit_code == 2 and "is a file, not a run store" in r.stderr, r.output


def test_counts_take_their_number():
    from remnant.cli.formatting import _count

    assert _count(1, "driver") == "1 driver" and _count(8, "driver") == "8 drivers"
    assert _count(1, "crosstalk re-entry", "crosstalk re-entries") == "1 crosstalk re-entry"


def test_tol_and_max_pulses_override_the_array(here):
    r = _run("run", "stingy.toml", "--target", "Z4=50", "--no-store", "--json")
    assert r.exit_code == 1  # one pulse per channel is not enough
    r = _run("run", "stingy.toml", "--target", "Z4=50", "--no-store", "--json", "--max-pulses", "60")
    assert r.exit_code == 0, r.output
    loose = json.loads(_run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--json", "--tol", "15").stdout)
    tight = json.loads(_run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--json").stdout)
    assert loose["converged"] and loose["pulses"] < tight["pulses"]
    assert loose["max_abs_error_nm"] <= 15.0 + 1.0  # within the loose tolerance (true error, 0.2 nm noise)
    for bad, why in ((["--tol", "0"], "--tol"), (["--max-pulses", "0"], "--max-pulses")):
        r = _run("run", "tiny.toml", "--no-store", *bad)
        assert r.exit_code == 2 and why in r.output, r.output


def test_store_opens_in_xarray_and_selects_by_time(here):
    xr = pytest.importorskip("xarray")
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--out", "x.zarr", "--quiet")
    assert r.exit_code == 0, r.output
    tree = xr.open_datatree(str(here / "x.zarr"), engine="zarr")
    ds = tree.to_dataset()
    t = ds["time"].values
    assert t.size > 0 and np.all(np.diff(t) > 0)
    mid = float(t[t.size // 2])
    got = ds["trace_u"].sel(time=mid, method="nearest")
    assert got.sizes["trace_channel"] == ds.sizes["trace_channel"]
    assert "engine_state" in tree.children
    # every variable of every group has units and a long_name; every dim of the root has a coordinate
    for node in tree.subtree:
        for name, var in node.dataset.variables.items():
            assert var.attrs.get("units") and var.attrs.get("long_name"), (node.path, name, var.attrs)
    assert set(ds.sizes) <= set(ds.coords), set(ds.sizes) - set(ds.coords)
    np.testing.assert_array_equal(ds["snapshot"].values, np.arange(ds.sizes["snapshot"]))
    assert ds["surface"].sel(snapshot=ds.sizes["snapshot"] - 1).dims == ("y", "x")
    for name in ("driver_w", "driver_measured", "driver_true", "driver_error"):
        assert ds[name].dims == ("slot", "driver"), name
    assert ds["aperture_mask"].attrs["units"] == "1" and ds["final_converged"].attrs["units"] == "1"


def test_wavefront_sensor_run_and_its_bad_input(here):
    r = _run("run", "tiny.toml", "--target", "Z4=50", "--out", "WF.zarr", "--json", "--sensor", "wavefront")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert KEYS <= set(d)
    assert d["sensor"] == "wavefront" and d["converged"] and d["surface_converged"]
    # 1 % of the PV of Z4 = 50 nm RMS, 2 sqrt(3) 50 nm over the disk through the grid's corners
    assert d["surface_max_nm"] <= d["surface_tol_nm"] == pytest.approx(0.01 * 2 * 3 ** 0.5 * 50, rel=0.1)
    # converged: each estimate within tol when a slot last reached the channel, and no re-estimate since
    # beyond tol by more than its 3-sigma noise (noise_nm = 0.2 through ||R[j, :]||_2)
    assert d["estimated_max_abs_error_nm"] <= 1.0 + 3 * 0.2 * d["reconstructor"]["noise_gain_max"]
    assert d["reconstructor"]["leak"] < 1
    import zarr

    g = zarr.open_group(str(here / "WF.zarr"), mode="r")
    assert json.loads(json.dumps(dict(g.attrs)["scenario"]))["sensor"]["kind"] == "wavefront"
    # side by side per pulse: the estimated remnant (measured) and the true one
    meas, true = g["driver_measured"][:], g["driver_true"][:]
    ok = np.isfinite(meas)
    assert ok.any() and not np.allclose(meas[ok], true[ok])
    # and per slot: the true errors beside the estimated ones
    assert g["true_rms_error"].shape == g["rms_error"].shape == (d["slots"],)
    assert g["true_max_abs_error"][-1] == pytest.approx(d["max_abs_error_nm"])
    assert "surface max" in _run("run", "tiny.toml", "--target", "Z4=50", "--no-store", "--sensor",
                                 "wavefront").stdout
    # the remnant sensor's scenario keeps no wavefront keys
    _run("run", "tiny.toml", "--target", "Z4=50", "--out", "R.zarr", "--json")
    rg = zarr.open_group(str(here / "R.zarr"), mode="r")
    assert "kind" not in dict(rg.attrs)["scenario"]["sensor"] and "true_rms_error" not in rg
    coarse = TINY.format(max_pulses=60).replace("[sensor]", "[surface]\npixels_per_pitch = 0.5\n\n[sensor]")
    (here / "coarse.toml").write_text(coarse)
    for args, fragment in ((["tiny.toml", "--sensor", "eyes"], "sensor.kind must be one of"),
                           (["tiny.toml", "--sensor", "slopes"], "not implemented"),
                           (["tiny.toml", "--sensor", "wavefront", "--dask", "local:1"], "drop --dask"),
                           (["tiny.toml", "--sensor", "wavefront", "--outliers", "0.1"], "remnant sensor only"),
                           (["coarse.toml", "--sensor", "wavefront"], "too few to reconstruct")):
        r = _run("run", *args, "--no-store")
        lines = r.stderr.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1 and fragment in lines[0], (args, r.output)
        assert "Traceback" not in r.output
