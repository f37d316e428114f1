"""`remnant paper`: the trace of the paper's Fig. 3, end to end through the CLI."""

import json

import numpy as np
from click.testing import CliRunner

from remnant.cli import cli
from remnant.paper import FIG3_E_TOL, FIG3_W_TOL, PAPER_CONSTANTS, PAPER_CONSTANTS_RTOL, fig3_misfit


def run(*args):
    res = CliRunner().invoke(cli, ["paper", *args])
    return res


def test_paper_json_is_the_fig3_run():
    res = run("--json")
    # like the paper's own Fig. 3, the 20-pulse run ends near e_20 = -7 nm: short of 1 nm, so exit 1
    assert res.exit_code == 1, res.output
    out = json.loads(res.output)
    for key in ("gamma_2plus", "gamma_1minus", "gamma_max", "gamma_min", "lambda", "lambda_bound", "rule",
                "remnant", "error", "w"):
        assert key in out
    rem, err, w = np.array(out["remnant"]), np.array(out["error"]), np.array(out["w"])
    assert rem.size == 21 and err.size == 21 and w.size == 20
    assert w[0] == 500.0 and out["lambda"] == 0.28 and out["rule"] == "fixed"
    # the digitised Fig. 3, point by point (tests/unit/preisach/test_paper_fidelity.py has one test per point)
    de, dw = fig3_misfit(w, err, out["lambda"])
    assert np.abs(de).max() <= FIG3_E_TOL and np.abs(dw).max() <= FIG3_W_TOL
    assert out["gamma_min"] <= rem[0] < out["gamma_min"] + 10
    assert np.all(np.diff(np.abs(err)) <= 1e-9)          # |e_k| never grows
    assert np.all(np.diff(w) >= 0)                       # w rises from 500 to ~1150
    for key, want in PAPER_CONSTANTS.items():
        assert abs(out[key] - want) <= PAPER_CONSTANTS_RTOL * abs(want), key
    assert out["lambda"] < out["lambda_bound"]
    assert out["pulses_to_1nm"] == -1


def test_exit_1_with_summary_when_1nm_is_not_reached():
    res = run("--lambda", "2")                  # far above the bound 2 / max Gamma ~ 0.29: it oscillates
    assert res.exit_code == 1
    assert "|e| never reached 1 nm in 20 pulses" in res.output and " 20 " in res.output
    res = run()
    assert res.exit_code == 1 and "|e| never reached 1 nm in 20 pulses" in res.output
    ok = run("--pulses", "60")
    assert ok.exit_code == 0 and "|e| <= 1 nm after" in ok.output
    assert run("--tol", "10").exit_code == 0


def test_fig3_plot_is_written_even_when_the_run_exits_1(tmp_path, monkeypatch):
    import remnant.paper as P

    drawn = []
    import matplotlib.axes

    orig = matplotlib.axes.Axes.errorbar

    def spy(self, *a, **kw):
        drawn.append(kw.get("label", ""))
        return orig(self, *a, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "errorbar", spy)
    png = tmp_path / "fig3.png"
    res = run("--plot", str(png))
    assert res.exit_code == 1 and png.read_bytes()[:4] == b"\x89PNG"
    assert sum("Fig. 3 (digitised" in d for d in drawn) == 3          # the published points on all three panels
    assert P.is_fig3_scenario(P.PaperScenario()) and not P.is_fig3_scenario(P.PaperScenario(lam=0.2))


def test_secant_needs_fewer_pulses_to_one_nm():
    fixed = json.loads(run("--json", "--pulses", "60").output)
    secant = json.loads(run("--json", "--rule", "secant").output)
    assert secant["rule"] == "secant"
    assert 0 < secant["pulses_to_1nm"] < fixed["pulses_to_1nm"]


def test_overrides_plot_and_warnings(tmp_path):
    png = tmp_path / "fig3.png"
    res = run("--lambda", "auto", "--target", "100", "--pulses", "12", "--tol", "200", "--plot", str(png))
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    far = run("--target", "900", "--json")
    assert far.exit_code == 0
    assert "unreachable" in far.stderr if hasattr(far, "stderr") else "unreachable" in far.output
    hot = run("--lambda", "0.5", "--json")
    assert "at or above the convergence bound" in (hot.stderr if hasattr(hot, "stderr") else hot.output)


def test_bad_input_is_one_line_exit_2(tmp_path):
    for args in (["--lambda", "fast"], ["--lambda", "-1"], ["--pulses", "0"], ["--material", "unobtanium"],
                 ["--target", "nan"], ["--tol", "0"], ["--plot", str(tmp_path / "no" / "such" / "dir.png")]):
        res = run(*args)
        assert res.exit_code == 2, (args, res.output)
        assert "Traceback" not in res.output


def test_pnzt_material_converges():
    out = json.loads(run("--material", "pnzt", "--json").output)
    assert out["material"] == "pnzt" and out["lambda"] < out["lambda_bound"]
    assert out["gamma_min"] <= out["gamma_d"] <= out["gamma_max"]
    assert abs(out["error"][-1]) <= 1.0 and np.all(np.diff(np.abs(out["error"])) <= 1e-9)


def test_paper_single_array_runs_the_papers_recursion(tmp_path):
    """`remnant run paper-single --target remnant=250` is the paper's scenario: the same pulses and errors."""
    import xarray as xr

    from remnant.paper import run_paper, scenario_for

    store = tmp_path / "ps.zarr"
    res = CliRunner().invoke(cli, ["run", "paper-single", "--target", "remnant=250", "--out", str(store), "--json"])
    assert res.exit_code == 0, res.output
    ds = xr.open_zarr(store)
    w = ds["driver_w"].values[:, 0]
    err = ds["driver_error"].values[:, 0]                 # slot s (1, 2, ...) pulses w_{s-1} and measures e_s
    paper = run_paper(scenario_for("paper", pulses=60))
    n = w.size
    assert n == paper.pulses_to(1.0) == json.loads(res.stdout)["pulses"]
    assert np.allclose(w, paper.w[:n], rtol=0, atol=1e-9)
    assert np.allclose(err, paper.error[1:n + 1], rtol=0, atol=1e-9)
    assert w[0] == 500.0
