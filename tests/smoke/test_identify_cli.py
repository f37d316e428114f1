"""`remnant identify` end to end on a small synthetic loop file."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from remnant.cli import cli
from remnant.preisach import ActuatorBank, Material


def _loop_file(path):
    m = Material.from_function(lambda a, b: 0.02 * np.exp(-((a - 20) ** 2 + (b + 10) ** 2) / 2000), -100, 100, 8)
    turns = [0, 90, -90, 40, -30, 0]
    legs = [np.linspace(a, b, 25, endpoint=False) for a, b in zip(turns[:-1], turns[1:], strict=True)]
    u = np.concatenate(legs) + 0.3
    bank = ActuatorBank(m, 1)
    bank.apply(u[None, :])
    y = bank.apply(u[None, :])[0]
    y -= y[0]
    rows = "".join(f"{a:.6f},{b:.9f}\n" for a, b in zip(u, y, strict=True))
    path.write_text("# synthetic\nvoltage_V,displacement_nm\n" + rows)
    return path


def test_identify_json_and_plot(tmp_path):
    loop = _loop_file(tmp_path / "loop.csv")
    out, png = tmp_path / "m.npz", tmp_path / "fit.png"
    r = CliRunner().invoke(cli, ["identify", str(loop), "--levels", "8", "--method", "ridge", "--out", str(out),
                                 "--plot", str(png), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    for key in ("method", "levels", "rms_nm", "span_nm", "rms_pct", "condition", "offset_nm", "loops", "validation"):
        assert key in d
    v = d["validation"]
    assert v["n_folds"] == 4 and len(v["folds"]) == 4
    assert v["min_pct"] <= v["mean_pct"] <= v["max_pct"] and v["mean_rms_nm"] > 0
    assert d["method"] == "ridge" and d["levels"] == 8 and len(d["loops"]) == 1
    assert d["lam_units"].startswith("dimensionless") and "identifiable_weights" not in d
    assert d["rms_pct"] < 1.0
    assert out.is_file() and Material.load(out).n == 8
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_identify_default_text(tmp_path):
    loop = _loop_file(tmp_path / "loop.csv")
    r = CliRunner().invoke(cli, ["identify", str(loop), "--levels", "8", "--out", str(tmp_path / "m.npz")])
    assert r.exit_code == 0, r.output
    assert "auto (" in r.stdout and ", 8 levels (cells of 22.5 V) on [-89.7, 90.3] V" in r.stdout
    # every number has its unit, and lam and the design line say what they are
    assert "lam is the prior's weight against the fit residual; units: dimensionless" in r.stdout
    assert "condition number" in r.stdout and "(dimensionless)" in r.stdout and "merged unknowns" in r.stdout
    assert "identifiable_weights" not in r.stdout
    first = r.stdout.splitlines()[0]
    assert first.endswith(" nm") and "] V;" in first
    # the uncertainty, with units: one loop -> leave-one-quarter-out, four folds
    assert "held-out error (leave-one-quarter-out" in r.stdout and "4 fold(s)" in r.stdout
    held = [ln for ln in r.stdout.splitlines() if ln.startswith("held-out error")][0]
    assert " nm = " in held and "% of span" in held and "range" in held
    # progress goes to stderr, one line per stage, and never into the report
    assert r.stderr.startswith("identify: choosing the setting from 1 loop(s) (rules round7)")
    assert "identify:" not in r.stdout


def test_identify_bad_file_exits_2(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("volts,nm\n1,2\n")
    r = CliRunner().invoke(cli, ["identify", str(bad), "--out", str(tmp_path / "m.npz")])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "expected the header" in lines[0]


def test_identify_prior_and_rules_options(tmp_path):
    """``--prior`` takes the Everett priors too, ``--rules`` an evaluation round; both are checked."""
    loop = _loop_file(tmp_path / "loop.csv")
    out = tmp_path / "m.npz"
    r = CliRunner().invoke(cli, ["identify", str(loop), "--levels", "6", "--prior", "ecurv", "--rules", "round5",
                                 "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["prior"] == "ecurv" and out.is_file()
    assert "(rules round5)" in r.stderr
    r = CliRunner().invoke(cli, ["identify", str(loop), "--method", "ridge", "--rules", "round7", "--out", str(out)])
    assert r.exit_code != 0 and "--rules applies to --method auto only" in r.output
    r = CliRunner().invoke(cli, ["identify", str(loop), "--rules", "round99", "--out", str(out)])
    assert r.exit_code == 2 and "round99" in r.output and "Traceback" not in r.output
