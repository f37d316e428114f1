"""`remnant paper`: the trace of the paper's Fig. 3, end to end through the CLI."""

import json

import numpy as np
from click.testing import CliRunner

from remnant.cli import cli


def run(*args):
    res = CliRunner().invoke(cli, ["paper", *args])
    return res


def test_paper_json_matches_fig3():
    res = run("--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    for key in ("gamma_2plus", "gamma_1minus", "gamma_max", "gamma_min", "lambda", "lambda_bound", "rule",
                "remnant", "error", "w"):
        assert key in out
    rem, err, w = np.array(out["remnant"]), np.array(out["error"]), np.array(out["w"])
    assert rem.size == 21 and err.size == 21 and w.size == 20
    assert w[0] == 500.0 and out["lambda"] == 0.28 and out["rule"] == "fixed"
    # error[0] ~ -400 with remnant[0] just above gamma_min (~ -140)
    assert -420 < err[0] < -380 and out["gamma_min"] < rem[0] < out["gamma_min"] + 10
    assert np.all(np.diff(np.abs(err)) <= 1e-9)          # |e_k| never grows
    assert 1100 < w[-1] < 1160 and np.all(np.diff(w) >= 0)  # w rises from 500 to ~1130
    assert abs(err[20]) <= 2.0
    # the four calibration constants, within 5 % of the paper's
    for key, want in (("gamma_2plus", 6.83), ("gamma_1minus", 5.50), ("gamma_max", 433.83), ("gamma_min", -141.96)):
        assert abs(out[key] - want) <= 0.05 * abs(want), key
    assert out["lambda"] < out["lambda_bound"]


def test_secant_needs_fewer_pulses_to_one_nm():
    fixed = json.loads(run("--json").output)
    secant = json.loads(run("--json", "--rule", "secant").output)
    assert secant["rule"] == "secant"
    assert 0 < secant["pulses_to_1nm"] < fixed["pulses_to_1nm"]


def test_overrides_plot_and_warnings(tmp_path):
    png = tmp_path / "fig3.png"
    res = run("--lambda", "auto", "--target", "100", "--pulses", "12", "--plot", str(png))
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    far = run("--target", "900", "--json")
    assert far.exit_code == 0
    assert "unreachable" in far.stderr if hasattr(far, "stderr") else "unreachable" in far.output
    hot = run("--lambda", "0.5", "--json")
    assert "at or above the convergence bound" in (hot.stderr if hasattr(hot, "stderr") else hot.output)


def test_bad_input_is_one_line_exit_2(tmp_path):
    for args in (["--lambda", "fast"], ["--lambda", "-1"], ["--pulses", "0"], ["--material", "unobtanium"],
                 ["--target", "nan"], ["--plot", str(tmp_path / "no" / "such" / "dir.png")]):
        res = run(*args)
        assert res.exit_code == 2, (args, res.output)
        assert "Traceback" not in res.output


def test_pnzt_material_converges():
    out = json.loads(run("--material", "pnzt", "--json").output)
    assert out["material"] == "pnzt" and out["lambda"] < out["lambda_bound"]
    assert out["gamma_min"] <= out["gamma_d"] <= out["gamma_max"]
    assert abs(out["error"][-1]) <= 1.0 and np.all(np.diff(np.abs(out["error"])) <= 1e-9)
