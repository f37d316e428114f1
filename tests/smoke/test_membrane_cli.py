"""`remnant run` on the membrane demonstrator, and its bad inputs: one line, exit 2, nothing written."""

import json

import pytest
from click.testing import CliRunner

from remnant.cli import cli
from remnant.mirror.arrayfile import ARRAYS_DIR


def _array(tmp_path, old, new):
    text = (ARRAYS_DIR / "hdm-5x5.toml").read_text()
    assert old in text
    p = tmp_path / "m.toml"
    p.write_text(text.replace(old, new))
    return p


@pytest.mark.parametrize("old, new, fragment", [
    ('kind = "membrane"', 'kind = "bessel"', "influence.kind must be one of 'gaussian', 'matrix', 'membrane'"),
    ("pupil_radius_mm = 4.0", "pupil_radius_mm = 7.0", "surface.pupil_radius_mm = 7 is larger than the actuator grid"),
])
def test_bad_membrane_inputs_exit_2(tmp_path, old, new, fragment):
    p = _array(tmp_path, old, new)
    out = tmp_path / "RUN.zarr"
    r = CliRunner().invoke(cli, ["run", str(p), "--target", "Z4=20", "--out", str(out), "--json"])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and fragment in lines[0], r.stderr
    assert "Traceback" not in r.output and not out.exists()


def test_hdm5x5_run_json(tmp_path):
    r = CliRunner().invoke(cli, ["run", "hdm-5x5", "--target", "Z5=20.41", "--no-store", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["converged"] and d["residual_rms_nm"] <= d["fit_rms_nm"] + 1.0
    assert abs(d["target_rms_nm"] - 20.41) < 0.6  # nm RMS over the pupil


def test_hdm5x5_runs_its_own_default_target(tmp_path):
    """`remnant run hdm-5x5` with no --target shapes the array's surface.target (100 nm PV defocus), which it
    reaches; the CLI's general default Z4=100 (100 nm RMS) is beyond this mirror and would be refused."""
    r = CliRunner().invoke(cli, ["run", "hdm-5x5", "--no-store", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["converged"] and abs(d["target_rms_nm"] - 28.8675) < 0.8
    r = CliRunner().invoke(cli, ["run", "hdm-5x5", "--target", "Z4=100", "--no-store"])
    assert r.exit_code == 2 and "Z4=" in r.stderr


def test_surface_target_must_be_text(tmp_path):
    p = _array(tmp_path, 'target = "Z4=28.8675"', "target = 5")
    r = CliRunner().invoke(cli, ["run", str(p), "--no-store"])
    assert r.exit_code == 2 and "surface.target must be a string" in r.stderr, r.output
