"""An identified material file (``.npz``) wherever a material is named: `remnant paper --material m.npz`
and ``[material] file = "m.npz"`` in an array file; a bad file is one line and exit 2."""

import json

import pytest
from click.testing import CliRunner

from remnant.cli import cli
from remnant.preisach import materials

ARRAY = """\
name = "tiny-file"
description = "4 x 4, 2 drivers"

[geometry]
nx = 4
ny = 4
pitch_mm = 1.0

[material]
{material}
gain_spread = 0.02

[drivers]
count = 2

[pulse]
clamp_V = [-850.0, 1400.0]

[crosstalk]
neighbour = 0.05

[sensor]
noise_nm = 0.2

[controller]
max_pulses = 60
"""


def _one_line(r):
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("compiling")]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    return lines[0]


def test_paper_with_a_material_file_equals_the_named_material(tmp_path):
    m = tmp_path / "m.npz"
    materials.paper().save(m)
    run = CliRunner().invoke
    named = run(cli, ["paper", "--json", "--pulses", "40"])
    filed = run(cli, ["paper", "--material", str(m), "--lambda", "0.28", "--pulses", "40", "--json"])
    assert named.exit_code == filed.exit_code == 0, filed.output
    a, b = json.loads(named.output), json.loads(filed.output)
    for k in ("remnant", "error", "w", "gamma_max", "gamma_min", "gamma_d", "lambda"):
        assert a[k] == b[k], k
    auto = json.loads(run(cli, ["paper", "--material", str(m), "--pulses", "40", "--json"]).output)
    assert auto["lambda"] == pytest.approx(auto["lambda_bound"] / 2, rel=1e-12)  # lambda auto: 1 / max Gamma^Q


def test_paper_rejects_bad_material_files(tmp_path):
    narrow = tmp_path / "narrow.npz"
    materials.classical(n=16).save(narrow)  # inputs [-1, 1]: cannot hold the paper's I0
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    for path, why in ((narrow, "covers inputs"), (junk, "is not a .npz archive"),
                      (tmp_path / "missing.npz", "does not exist"), ("nacre", "unknown material")):
        r = CliRunner().invoke(cli, ["paper", "--material", str(path)])
        assert r.exit_code == 2 and why in _one_line(r), r.output


def test_array_file_with_a_material_file_runs_like_the_named_material(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    materials.paper().save(tmp_path / "m.npz")
    (tmp_path / "named.toml").write_text(ARRAY.format(material='name = "paper"'))
    (tmp_path / "filed.toml").write_text(ARRAY.format(material='file = "m.npz"'))
    run = CliRunner().invoke
    a = run(cli, ["run", "named.toml", "--target", "Z4=40", "--no-store", "--json"])
    b = run(cli, ["run", "filed.toml", "--target", "Z4=40", "--no-store", "--json"])
    assert a.exit_code == b.exit_code == 0, b.output
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    for k in ("pulses", "slots", "residual_rms_nm", "max_abs_error_nm", "energy_j"):
        assert ja[k] == jb[k], k
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 broken")
    (tmp_path / "bad.toml").write_text(ARRAY.format(material='file = "junk.npz"'))
    r = run(cli, ["run", "bad.toml", "--target", "Z4=40", "--out", "bad.zarr"])
    assert r.exit_code == 2 and "material file" in _one_line(r), r.output
    assert not (tmp_path / "bad.zarr").exists()
