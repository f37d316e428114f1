"""Identification of Preisach weights from periodic loops (remnant.preisach.identify)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from remnant.errors import InputError
from remnant.preisach import ActuatorBank, Material
from remnant.preisach.identify import CELL_RIDGE, api, cross_validate, design_matrix, identify, inside_folds, load_loop
from remnant.preisach.identify import predict as _predict
from remnant.preisach.identify import synthetic as _syn

N = 6
GRID = (-1.0, 1.0)


def _sweep(turns, step=0.037):
    """Piecewise-linear periodic input through ``turns`` from 0 back to (just before) 0."""
    pts = [0.0] + list(turns) + [0.0]
    seg = [np.linspace(a, b, max(2, int(abs(b - a) / step)), endpoint=False)
           for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return np.concatenate(seg) + 1e-3  # off the grid nodes


LOOPS = [_sweep([0.95, -0.9, 0.6, -0.45, 0.2, -0.1]), _sweep([0.7, -0.7]), _sweep([0.42, -0.8, 0.3, -0.25])]


def _simulate(m: Material, u: np.ndarray, offset: float) -> np.ndarray:
    bank = ActuatorBank(m, 1)
    bank.apply(u[None, :])  # first period: the unknown initial state is wiped out
    return bank.apply(u[None, :])[0] + offset


def _material(signed: bool, seed: int = 1) -> Material:
    rng = np.random.default_rng(seed)
    mu = rng.uniform(0.1, 1.0, (N, N))
    if signed:
        mu *= rng.choice([-1.0, 1.0], (N, N))
    return Material.from_weights(mu, *GRID)


def _loops(m):
    return [(u, _simulate(m, u, off)) for u, off in zip(LOOPS, (0.3, -1.2, 2.0), strict=True)]


def test_design_matches_engine():
    m = _material(True)
    u = LOOPS[0]
    X = design_matrix(u, GRID, N)
    ii, jj = np.tril_indices(N)
    np.testing.assert_allclose(X @ m.mu[ii, jj], _simulate(m, u, 0.0), atol=1e-12)


@pytest.mark.parametrize("signed,method", [(False, "nnls"), (False, "lstsq"), (True, "lstsq"), (True, "bounded")])
def test_recovers_synthetic_material(signed, method):
    m = _material(signed)
    data = _loops(m)
    res = identify(data, levels=N, method=method, grid=GRID,
                   bounds=(-2.0, 2.0) if method == "bounded" else None)
    scale = max(np.abs(y).max() for _, y in data)
    for lf, (_, y) in zip(res.loops, data, strict=True):
        np.testing.assert_allclose(lf.fitted, y, atol=1e-6 * scale, rtol=0)
    assert res.rms_pct < 1e-6
    ident = res.identifiable
    assert ident.sum() > 0, "the test inputs should identify some weights"
    np.testing.assert_allclose(res.material.mu[ident], m.mu[ident], atol=1e-6 * np.abs(m.mu).max(), rtol=0)
    assert res.rank <= res.unknowns and np.isfinite(res.condition)
    # the offsets come back too, up to the constant of the unidentifiable relays
    assert res.offset.shape == (3,)


def test_smooth_and_ridge_fit_well():
    m = Material.from_function(lambda a, b: np.exp(-((a - 0.3) ** 2 + (b + 0.2) ** 2) / 0.3), *GRID, N)
    data = _loops(m)
    for method in ("smooth", "ridge"):
        res = identify(data, levels=N, method=method, grid=GRID, lam=1e-6)
        assert res.rms_pct < 0.5, method
    cv = cross_validate(data, levels=N, method="ridge", lam=1e-6, grid=GRID)
    assert len(cv) == 3 and all(np.isfinite(c["rms_pct"]) for c in cv)


def test_relay_design_at_nodes_is_the_engine():
    m = _material(True)
    u = np.array([0.0, 1 / 3, 2 / 3, 1.0, 1 / 3, -1 / 3, -1.0, -2 / 3, 0.0, 1 / 3, -1 / 3])  # nodes of n = 6
    ii, jj = np.tril_indices(N)
    np.testing.assert_allclose(design_matrix(u, GRID, N, "relay") @ m.mu[ii, jj], _simulate(m, u, 0.0), atol=1e-12)


def test_save_load_round_trip(tmp_path):
    m = _loops(_material(True))
    res = identify(m, levels=N, method="lstsq", grid=GRID, name="synthetic")
    path = res.material.save(tmp_path / "mat.npz")
    back = Material.load(path)
    np.testing.assert_array_equal(back.mu, res.material.mu)
    assert (back.u_min, back.u_max, back.name) == (res.material.u_min, res.material.u_max, "synthetic")


# -- bad files ------------------------------------------------------------------------------------------
def _write(tmp_path, body, header="voltage_V,displacement_nm", name="loop.csv"):
    p = tmp_path / name
    p.write_text("# a comment\n" + (header + "\n" if header else "") + body)
    return p


def _good_body(n=40):
    u = 100 * np.sin(2 * np.pi * np.arange(n) / n)
    y = 5 * np.sin(2 * np.pi * np.arange(n) / n + 0.5)
    return "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(u, y, strict=True))


def test_good_file_loads(tmp_path):
    lp = load_loop(_write(tmp_path, _good_body()))
    assert lp.u.size == 40 and lp.span > 0


@pytest.mark.parametrize("header,body,match", [
    ("volts,nm", None, r"line 2: expected the header 'voltage_V,displacement_nm'"),
    ("voltage_V,displacement_nm,extra", None, "expected the header"),
    (None, "1,2\n", "expected the header"),
])
def test_wrong_columns(tmp_path, header, body, match):
    p = _write(tmp_path, body or _good_body(), header=header)
    with pytest.raises(ValueError, match=match):
        load_loop(p)


def test_nan_named_with_line_and_column(tmp_path):
    lines = _good_body().splitlines()
    lines[4] = lines[4].split(",")[0] + ",nan"
    p = _write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"loop.csv line 7, column displacement_nm: nan is not a finite number"):
        load_loop(p)


def test_not_a_number(tmp_path):
    p = _write(tmp_path, "1.0,abc\n" + _good_body())
    with pytest.raises(ValueError, match=r"line 3, column displacement_nm: 'abc' is not a number"):
        load_loop(p)


def test_too_few_samples(tmp_path):
    with pytest.raises(ValueError, match="only 5 samples; a loop needs at least 20"):
        load_loop(_write(tmp_path, _good_body(5)))


def test_non_periodic(tmp_path):
    body = "".join(f"{v:.3f},{v / 10:.3f}\n" for v in np.linspace(0, 100, 50))
    with pytest.raises(ValueError, match="not a periodic loop.*Trim the file to exactly one period"):
        load_loop(_write(tmp_path, body))


def test_voltage_outside_grid(tmp_path):
    p = _write(tmp_path, _good_body())
    with pytest.raises(ValueError,
                       match=r"loop.csv line \d+: voltage [\d.]+ V is outside the grid \[-50, 50\] V; widen the grid"):
        identify([p], levels=4, method="lstsq", grid=(-50, 50))


def test_missing_file_and_bad_options(tmp_path):
    with pytest.raises(ValueError, match="no such loop file"):
        load_loop(tmp_path / "nope.csv")
    p = _write(tmp_path, _good_body())
    with pytest.raises(ValueError, match="method must be one of"):
        identify([p], method="magic")
    with pytest.raises(ValueError, match="lam must be a number or 'cv'"):
        identify([p], method="ridge", lam="big")


# -- the PNZT validation target (issue 7) --------------------------------------------------------------
PNZT = [Path("/work/shared/data") / f"pnzt-loop-{v}V.csv" for v in (1300, 1400, 1600)]


@pytest.mark.skipif(not all(p.is_file() for p in PNZT), reason="PNZT loop data not available")
def test_pnzt_held_out_1400_smooth_within_issue7_target():
    """The earlier default (``smooth``, symmetric grid) on 1300 + 1600 V predicts 1400 V within 1.2 % of its span."""
    cv = cross_validate([str(p) for p in PNZT], levels=64, method="smooth", grid="symmetric")
    held = {Path(c["held_out"]).name: c for c in cv}["pnzt-loop-1400V.csv"]
    assert held["rms_pct"] <= 1.2, held


@pytest.mark.skipif(not all(p.is_file() for p in PNZT), reason="PNZT loop data not available")
def test_pnzt_default_is_leak_free_and_beats_the_baseline_on_the_inside_folds():
    """The default on the shared loops, leave one loop out: its mean over the two inside folds (1300 and
    1400 V) is below the ridge baseline's (round 7: 1.94 against 2.35 %; 2.13 % before the tie fix of rule 5).
    Round 5 predicts 1400 V better than the baseline (1.37 against 1.68 %); so does round 7 since the tie fix
    (1.39 %; 1.76 % or 39.9 % by rounding before it).

    The first version (before round 7) guarded round 5's 1400 V fold only; it was written before the
    first run with the issue-7 target of 1.2 %, which round 5 missed. The setting is chosen inside each
    fold from its training loops only.
    """
    loops = [str(p) for p in PNZT]
    cv = {Path(c["held_out"]).name: c for c in cross_validate(loops, levels=64)}
    r5 = {Path(c["held_out"]).name: c for c in cross_validate(loops, levels=64, rules="round5")}
    base = {Path(c["held_out"]).name: c for c in cross_validate(loops, method="ridge", lam=0.1, design="relay",
                                                                  levels=64, grid="symmetric")}
    inside = [k for k, c in cv.items() if c["inside"]]
    assert sorted(inside) == ["pnzt-loop-1300V.csv", "pnzt-loop-1400V.csv"]
    assert np.mean([cv[k]["rms_pct"] for k in inside]) < np.mean([base[k]["rms_pct"] for k in inside]), (cv, base)
    assert r5["pnzt-loop-1400V.csv"]["rms_pct"] < base["pnzt-loop-1400V.csv"]["rms_pct"], (r5, base)
    # the setting came from the training loops: identify() on them alone picks the same
    held = cv["pnzt-loop-1400V.csv"]
    train = identify([loops[0], loops[2]], levels=64, grid=(-1591.19, 1596.21), uncertainty=False)
    assert train.cv_scores and train.lam == pytest.approx(held["lam"]) and train.prior == held["prior"]
    assert train.stack and sum(a for _, a in train.stack.values()) == pytest.approx(1.0)


# -- the second synthetic sample (issue 16): thresholds fixed before the test was first run -----------------
@functools.lru_cache(maxsize=1)
def _sample_b_fits():
    from remnant.preisach.identify import synthetic as syn

    m, train, held = syn.sample_b(seed=0)
    default = identify(train, uncertainty=False)
    base = identify(train, method="ridge", lam=0.1, design="relay", levels=64, grid="symmetric", uncertainty=False)
    return m, train, held, default, base


def test_sample_b_default_beats_the_ridge_baseline_held_out():
    """Sample B (a made-up density on [-1000, 3000] V, noise like the shared loops'): train on three
    loops, predict two loops inside their range. The default must stay within the owner's 3.5 % of span
    on each and beat the Groningen ridge baseline on their mean."""
    from remnant.preisach.identify import predict

    _, _, held, default, base = _sample_b_fits()
    d = [predict(default, lp).rms_pct for lp in held]
    b = [predict(base, lp).rms_pct for lp in held]
    assert max(d) <= 3.5, (d, b)
    assert np.mean(d) < np.mean(b), (d, b)


@pytest.mark.xfail(strict=True, reason="known shortfall (README, Validation): the default's Everett function is "
                   "worse than the baseline's off the measured reversal curves (rounds 4-5: 1.29 % against 1.00 %)")
def test_sample_b_default_recovers_the_everett_function_better_than_the_baseline():
    """Pre-registered with the test above; it failed on its first run, and is kept, strict, as a known failure."""
    from remnant.preisach.identify import synthetic as syn

    m, train, _, default, base = _sample_b_fits()
    lo, hi = min(lp.u.min() for lp in train), max(lp.u.max() for lp in train)
    assert syn.everett_error(m, default.material, lo, hi) < syn.everett_error(m, base.material, lo, hi)


def test_fold_rules_nested_and_unipolar_loops():
    """Selection folds: loops inside the others' range (round 4; rounds 2-3: between two others first)."""
    from remnant.preisach.identify import Loop, loop_folds
    from remnant.preisach.identify.synthetic import triangle

    def lp(lo, hi):
        u = triangle(lo, hi, 40, start=lo)
        return Loop(u=u, y=np.sin(u), name=f"{lo:g}..{hi:g}")

    nested = [lp(-0.6, 0.6), lp(-1.0, 1.0), lp(-0.8, 0.8)]
    assert loop_folds(nested, "select", "between")[0] == [2]  # rounds 2-3
    assert loop_folds(nested, "select")[0] == [0, 2]  # round 4: the folds of the uncertainty
    assert loop_folds(nested, "validate")[0] == [0, 2]
    two = [lp(-1.0, 1.0), lp(-0.5, 0.5)]
    assert loop_folds(two, "select", "between")[0] == [1] and loop_folds(two, "validate")[0] == [1]
    unipolar = [lp(0.0, 90.0), lp(0.0, 150.0), lp(0.0, 120.0)]  # a common end: still nested
    assert loop_folds(unipolar, "select", "between")[0] == [2]
    assert loop_folds(unipolar, "select")[0] == [0, 2]
    apart = [lp(-1.0, 0.0), lp(0.0, 1.0)]
    assert loop_folds(apart, "select")[0] == [0, 1] == loop_folds(apart, "select", "between")[0]
    assert loop_folds(nested[:1])[0] == []  # one loop: quarter folds


# -- round 3 (issue 16): block errors and the one-standard-error rule ---------------------------------------
def test_one_se_step_walks_up_only_while_within_one_standard_error():
    from remnant.preisach.identify.cv import one_se_step

    rng = np.random.default_rng(3)
    N = 16
    base = 1.0 + 0.1 * rng.standard_normal(N)
    noise = 0.02 * rng.standard_normal((N, 5))
    # columns 0..4: best at 1; column 2 equal to the best up to noise; column 3 clearly worse; 4 equal again
    shift = np.array([0.5, 0.0, 0.0, 0.3, 0.0])
    E = base[:, None] + shift[None, :] + noise
    E[:, 1] = base
    d2 = E[:, 2] - E[:, 1]
    assert d2.mean() <= d2.std(ddof=1) / np.sqrt(N)  # the construction: step 2 is allowed
    assert one_se_step(E, 1) == 2  # stops before the clearly worse column 3, never jumps to 4
    assert one_se_step(E, 4) == 4  # at the top of the grid
    assert one_se_step(E[:1], 1) == 1  # one block: no spread, the best stays


def test_block_scores_average_to_the_loop_scores_and_1se_is_no_weaker():
    """Rule 5's block errors average to the fold scores; round 3's walk-up never lowers lam."""
    from remnant.preisach.identify import penalty
    from remnant.preisach.identify.api import AUTO_LAMS, _select_auto
    from remnant.preisach.identify.cv import prior_scores
    from remnant.preisach.identify.loops import Loop
    from remnant.preisach.identify.synthetic import noise, triangle

    m = _material(signed=True)
    rng = np.random.default_rng(0)
    loops = []
    for a in (0.5, 0.9, 0.7):
        u = triangle(-a, a, 48, start=-a)
        y = _simulate(m, u, 0.0)
        loops.append(Loop(u=u, y=y + noise(y, rng), name=f"{a}"))
    n = 8
    Xs = [design_matrix(lp.u, GRID, n) for lp in loops]
    P = penalty(n, 2.0 / n, "grad")
    lams = AUTO_LAMS[::8]
    one = prior_scores(loops, Xs, P, lams, "loop", 1.0)
    blk = prior_scores(loops, Xs, P, lams, "loop", 1.0, blocks=8)
    assert one.shape == (2, len(lams)) and blk.shape == (16, len(lams))  # two folds: the loops inside the largest
    np.testing.assert_allclose(blk.reshape(2, 8, -1).mean(axis=1), one, rtol=1e-12)  # 48 samples: 8 equal blocks
    for pr in ("grad", "curv"):
        p1, lam1, *_ = _select_auto(loops, Xs, n, "loop", 1.0, (pr,), "round3")  # one-standard-error rule
        p0, lam0, *_ = _select_auto(loops, Xs, n, "loop", 1.0, (pr,), "round2")  # lowest score
        assert p1 == p0 == pr and lam1 >= lam0
    with pytest.raises(ValueError, match="rules must be one of"):
        identify(loops, levels=n, rules="round99", uncertainty=False)


def test_auto_can_choose_the_authors_ridge_and_then_fits_predicts_and_validates_with_it(monkeypatch):
    """Rule 3 (round 4): when the authors' ridge scores best, the fit, prediction and uncertainty use it."""
    from remnant.preisach.identify import api, predict

    m = _material(signed=True)
    loops = _loops(m)
    monkeypatch.setattr(api, "baseline_scores", lambda *a, **k: np.zeros(8))  # the ridge wins every fold
    res = identify(loops, levels=N, grid=GRID, rules="round4")
    assert res.method == "auto" and res.prior == "baseline" and res.design == "relay" and res.lam == 0.1
    assert "the authors' ridge" in res.notes[0]
    ref = identify(loops, levels=N, grid=GRID, method="ridge", lam=0.1, design="relay", uncertainty=False)
    np.testing.assert_allclose(res.material.mu, ref.material.mu, rtol=1e-10, atol=1e-12)
    assert predict(res, loops[1]).rms == pytest.approx(predict(ref, loops[1]).rms)
    assert res.validation["n_folds"] >= 1 and np.isfinite(res.validation["mean_pct"])
    one = identify(loops[:1], levels=N, grid=GRID, rules="round4")  # one loop: quarter folds, also with the ridge
    assert one.prior == "baseline" and one.validation["n_folds"] == 4
    assert "authors' ridge" in api._lam_units(one)


def test_round5_blend_is_the_chosen_mix_of_the_prior_fit_and_the_ridge_on_cells(monkeypatch):
    """Rule 6 (round 5): the material is t * prior fit + (1 - t) * the authors' ridge on the engine's cells."""
    from remnant.preisach.identify import api, predict

    m = _material(signed=True)
    loops = _loops(m)
    t, e = api._blend_choice(loops, [design_matrix(u, GRID, N) for u, _ in loops], N, "loop", 1.0, "grad", 1e-6, [])
    assert t == 1.0 and e is None  # no loop folds: no blend
    real = api._blend_choice
    seen = {}

    def half(*a, **k):
        seen["t"], seen["e"] = real(*a, **k)
        return 0.5, seen["e"]

    monkeypatch.setattr(api, "_blend_choice", half)
    res = identify(loops, levels=N, grid=GRID, rules="round5", uncertainty=False)
    assert seen["t"] in api.BLENDS and seen["e"].shape == (len(api.BLENDS),)
    assert seen["e"][api.BLENDS.index(seen["t"])] == seen["e"].min()
    A = identify(loops, levels=N, grid=GRID, prior=res.prior, lam=res.lam, uncertainty=False)
    R = identify(loops, levels=N, grid=GRID, method="ridge", lam=0.1, uncertainty=False)
    assert res.blend == 0.5 and res.design == "cell" and res.to_dict()["blend"] == 0.5
    np.testing.assert_allclose(res.material.mu, 0.5 * A.material.mu + 0.5 * R.material.mu, rtol=1e-9, atol=1e-12)
    for k, (u, y) in enumerate(loops):  # each loop's offset is its least-squares one
        assert res.offset[k] == pytest.approx(predict(res, (u, y)).offset, abs=1e-9)


def test_everett_priors_are_the_continuum_integrals_of_E_and_vanish_on_a_linear_E():
    """Round 6: E = C w is the engine's Everett node table; ``egrad``/``ecurv`` are int |grad E|^2 and the
    thin-plate integral of E over the triangle (dimensionless), PSD, zero for E = c (alpha - beta)."""
    from remnant.preisach.identify import everett_operator, penalty
    from remnant.preisach.material import everett_table

    rng = np.random.default_rng(3)
    ii, jj = np.tril_indices(N)
    w = rng.standard_normal(ii.size)
    mu = np.zeros((N, N))
    mu[ii, jj] = w
    pn, qn = np.tril_indices(N + 1)
    np.testing.assert_allclose(everett_operator(N) @ w, everett_table(mu)[pn, qn], atol=1e-12)
    for n in (8, 16):
        du = 2.0 / n
        x = -1.0 + du * np.arange(n + 1)
        C = everett_operator(n)
        pn, qn = np.tril_indices(n + 1)
        lin = x[pn] - x[qn]
        quad = lin**2
        # on the triangle over [-1, 1]: int |grad (a - b)|^2 = 2 * area 2 = 4; thin-plate of (a - b)^2: 16 * 2 = 32
        for E, prior, exact in ((lin, "egrad", 4.0), (quad, "ecurv", 32.0), (lin, "ecurv", 0.0)):
            wE = np.linalg.lstsq(C, E, rcond=None)[0]
            np.testing.assert_allclose(C @ wE, E, atol=1e-12)
            P = penalty(n, du, prior, ridge=0.0)
            assert abs(wE @ P @ wE - exact) <= exact / n + 1e-9, (prior, n, wE @ P @ wE)
        P = penalty(n, du, "ecurv")
        assert np.linalg.eigvalsh(P).min() > 0.0  # the small ridge makes it definite
        assert np.linalg.eigvalsh(penalty(n, du, "egrad", ridge=0.0)).min() > -1e-9


def test_round6_chooses_among_density_and_everett_priors():
    from remnant.preisach.identify import E_PRIORS, PRIORS

    data = _loops(_material(True))
    r6 = identify(data, levels=N, grid=GRID, rules="round6", uncertainty=False)
    r5 = identify(data, levels=N, grid=GRID, rules="round5", uncertainty=False)
    assert set(r6.prior_scores) == set(PRIORS + E_PRIORS) and set(r5.prior_scores) == set(PRIORS)
    assert r6.prior_scores[r6.prior][1] <= min(v[1] for v in r6.prior_scores.values())
    fixed = identify(data, levels=N, grid=GRID, prior="ecurv", uncertainty=False)
    assert fixed.prior == "ecurv" and fixed.rms_pct < 5.0


def test_prior_path_solves_its_normal_equations_at_small_lam():
    """Every prior goes through an SVD in standard form: accurate where the eigendecomposition of
    A P^-1 A^T was not (relative residual 0.79 at lam 1e-10 for ``ecurv`` in this case; README, round 6;
    the density priors were on that path until their answers were found to depend on the BLAS kernels)."""
    from remnant.preisach.identify import penalty
    from remnant.preisach.identify.solvers import penalty_path
    from remnant.preisach.identify.synthetic import triangle

    n = 12
    u = triangle(-0.9, 1.0, 200, start=0.0)
    X = design_matrix(u, GRID, n)
    Xc, y = X - X.mean(axis=0), np.sin(3.0 * u) + 0.1 * u**2
    yc, rw = y - y.mean(), np.full(u.size, 1.0 / u.size)
    A, b = Xc * np.sqrt(rw)[:, None], (y - y.mean()) * np.sqrt(rw)
    for prior in ("ecurv", "egrad", "curv", "grad", "ridge"):
        P = penalty(n, 2.0 / n, prior)
        for lam, w in zip((1e-10, 1e-6, 1e-2), penalty_path(Xc, yc, rw, P, (1e-10, 1e-6, 1e-2)), strict=True):
            r = A.T @ (A @ w) + lam * (P @ w) - A.T @ b  # (P sparse for the density priors)
            assert np.linalg.norm(r) <= 1e-8 * np.linalg.norm(A.T @ b), (prior, lam)


# ---------------------------------------------------------------------------
# Round 7 (issue 16): a stack of every prior's best fit and the authors' ridge on the cells
# ---------------------------------------------------------------------------


def _objective(P, y, a):
    return float(np.sum((P @ a - y) ** 2))


def test_stack_weights_recover_a_convex_mix_and_are_optimal_on_the_simplex():
    rng = np.random.default_rng(7)
    P = rng.standard_normal((300, 5)) * 0.05
    a_true = np.array([0.5, 0.0, 0.3, 0.2, 0.0])
    np.testing.assert_allclose(api._stack_weights(P, P @ a_true), a_true, atol=1e-6)
    for trial in range(5):
        y = rng.standard_normal(300) * 0.05
        a = api._stack_weights(P, y)
        assert np.all(a >= 0.0) and a.sum() == pytest.approx(1.0, abs=1e-12)
        # against a general constrained optimiser started from the centre of the simplex
        ref = minimize(lambda x, y=y: _objective(P, y, x), np.full(5, 0.2), method="SLSQP", bounds=[(0, 1)] * 5,
                       constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1.0}],
                       options={"ftol": 1e-15, "maxiter": 500})
        assert _objective(P, y, a) <= ref.fun * (1 + 1e-7) + 1e-15, trial
        for v in np.eye(5):  # no single member is better than the stack
            assert _objective(P, y, a) <= _objective(P, y, v) + 1e-15


def _member(train, m, lam):
    if m == CELL_RIDGE:
        return identify(train, levels=N, grid=GRID, method="ridge", lam=0.1, uncertainty=False)
    return identify(train, levels=N, grid=GRID, prior=m, lam=lam, uncertainty=False)


def test_round7_material_is_the_stack_of_its_members_and_beats_each_on_the_folds():
    data = _loops(_material(True))
    res = identify(data, levels=N, grid=GRID, rules="round7", uncertainty=False)
    st = res.stack
    assert st and all(a > 0 for _, a in st.values()) and sum(a for _, a in st.values()) == pytest.approx(1.0)
    assert set(st) <= set(res.prior_scores) | {CELL_RIDGE}
    for m, (lam, _) in st.items():  # each member at its own lowest-score lam
        assert lam == (0.1 if m == CELL_RIDGE else res.prior_scores[m][0])
    mix = sum(a * _member(data, m, lam).material.mu for m, (lam, a) in st.items())
    np.testing.assert_allclose(res.material.mu, mix, rtol=1e-9, atol=1e-12)
    for k, (u, y) in enumerate(data):  # each loop's offset is its least-squares one
        assert res.offset[k] == pytest.approx(_predict(res, (u, y)).offset, abs=1e-9)
    d = res.to_dict()["stack"]
    assert {k: v["weight"] for k, v in d.items()} == {k: v[1] for k, v in st.items()}

    # the defining property, recomputed from public fits: on the selection folds the stack's held-out
    # error is at most that of any single member (every member of the round, weights from scratch)
    members = {m: v[0] for m, v in res.prior_scores.items()} | {CELL_RIDGE: 0.1}
    from remnant.preisach.identify import Loop

    ks = inside_folds([Loop(u=u, y=y, name=f"loop {k}") for k, (u, y) in enumerate(data)])
    assert ks
    cols, ys = [], []
    for k in ks:
        train = [lp for j, lp in enumerate(data) if j != k]
        y = data[k][1]
        pred = np.column_stack([_predict(_member(train, m, lam), data[k]).fitted for m, lam in members.items()])
        s = 1.0 / (np.ptp(y) * np.sqrt(y.size))
        cols.append((pred - pred.mean(axis=0)) * s)
        ys.append((y - y.mean()) * s)
    P, Y = np.vstack(cols), np.concatenate(ys)
    a = np.array([st.get(m, (0, 0.0))[1] for m in members])
    for v in np.eye(len(members)):
        assert _objective(P, Y, a) <= _objective(P, Y, v) * (1 + 1e-6) + 1e-14
    q = len(members)
    ref = minimize(lambda x: _objective(P, Y, x), np.full(q, 1.0 / q), method="SLSQP", bounds=[(0, 1)] * q,
                   constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1.0}],
                   options={"ftol": 1e-15, "maxiter": 500})
    assert _objective(P, Y, a) <= ref.fun * (1 + 1e-6) + 1e-14  # the best mix on the simplex, not just a vertex
    from remnant.preisach.identify.report import text

    if len(st) > 1:
        assert "stack:" in text(res)[0]


def test_round7_with_one_loop_is_the_lowest_score_prior_alone():
    u, y = _loops(_material(False))[0]
    res = identify([(u, y)], levels=N, grid=GRID, rules="round7", uncertainty=False)
    assert res.stack == {res.prior: (res.lam, 1.0)}
    alone = identify([(u, y)], levels=N, grid=GRID, prior=res.prior, lam=res.lam, uncertainty=False)
    np.testing.assert_allclose(res.material.mu, alone.material.mu, rtol=1e-12, atol=1e-14)


def test_sample_h_is_the_setup_its_docstring_gives():
    m, train, held = _syn.sample_h(3)
    assert (m.u_min, m.u_max) == (-2400.0, 800.0)
    for lp, A in zip(train + held, (1600, 2000, 2400, 1800, 1200), strict=True):
        assert lp.u.min() == pytest.approx(-A, rel=0.02) and lp.u.max() == pytest.approx(A / 3, rel=0.02)
    big = _syn.loop(m, train[-1].u).y  # noiseless, no lag: scaled to SPAN_NM
    assert np.ptp(big) == pytest.approx(_syn.SPAN_NM, rel=1e-9)
    loops = train + held
    assert set(inside_folds(loops)) >= {3, 4}
    # the drift leaves a loop open by at most DRIFT_MAX of its span, plus the noise
    for lp in train:
        assert abs(lp.y[-1] - lp.y[0]) < (_syn.DRIFT_MAX + 0.05) * np.ptp(lp.y)


def test_within_one_se_keeps_the_best_and_members_the_blocks_cannot_tell_worse():
    rng = np.random.default_rng(11)
    base = rng.uniform(0.5, 1.5, 24)
    E = np.column_stack([base + 0.3,                                  # clearly worse: every block higher
                         base,                                        # the best
                         base + 0.2 * (-1.0) ** np.arange(24) + 0.01,  # a hair worse on the mean, noisy
                         base + 0.05 + rng.normal(0.0, 0.01, 24)])   # slightly but consistently worse
    keep = api._within_se(E)
    assert keep.tolist() == [False, True, True, False]
    assert api._within_se(E[:1]).tolist() == [False, True, False, False]  # one block: the best alone


def test_within_two_se_keeps_a_member_between_one_and_two_standard_errors_worse():
    rng = np.random.default_rng(12)
    base = rng.uniform(0.5, 1.5, 24)
    u = rng.normal(size=24)
    u = (u - u.mean()) / u.std(ddof=1)  # mean 0, sd 1 exactly
    sd = 0.05
    E = np.column_stack([base, base + sd * (1.5 / np.sqrt(24) + u), base + sd * (2.5 / np.sqrt(24) + u)])
    assert api._within_se(E, 1.0).tolist() == [True, False, False]
    assert api._within_se(E, 2.0).tolist() == [True, True, False]
    assert api._within_se(E, 3.0).tolist() == [True, True, True]
    with pytest.raises(InputError, match="se must be > 0"):
        api._within_se(E, 0.0)


@pytest.mark.parametrize("rules, se", [("round8", 1.0), ("round9", 2.0)])
def test_round8_and_9_stack_only_members_within_their_standard_errors_of_the_best(monkeypatch, rules, se):
    data = _loops(_material(True))
    seen = {}
    real = api._within_se

    def spy(E, se):
        seen["E"], seen["se"], seen["keep"] = E, se, real(E, se)
        return seen["keep"]

    monkeypatch.setattr(api, "_within_se", spy)
    r8 = identify(data, levels=N, grid=GRID, rules=rules, uncertainty=False)
    assert seen["se"] == se
    members = list(r8.prior_scores) + [CELL_RIDGE]
    kept = {m for m, k in zip(members, seen["keep"], strict=True) if k}
    assert seen["E"].shape[1] == len(members) and set(r8.stack) <= kept
    assert sum(a for _, a in r8.stack.values()) == pytest.approx(1.0)
    best = members[int(np.argmin(seen["E"].mean(axis=0)))]
    assert best in kept
    mix = sum(a * _member(data, m, lam).material.mu for m, (lam, a) in r8.stack.items())
    np.testing.assert_allclose(r8.material.mu, mix, rtol=1e-9, atol=1e-12)


def test_sample_i_is_the_setup_its_docstring_gives():
    from remnant.preisach.identify.cv import between_folds

    m, train, held = _syn.sample_i(3)
    assert (m.u_min, m.u_max) == (-900.0, 900.0)
    windows = [(-600, 600), (-300, 900), (-900, 300), (-450, 750), (-400, 400)]
    for lp, (lo, hi) in zip(train + held, windows, strict=True):
        assert lp.u.min() == pytest.approx(lo, abs=10) and lp.u.max() == pytest.approx(hi, abs=10)
        assert lp.u[0] == pytest.approx(0.5 * (lo + hi), abs=10)  # from the window's midpoint
    loops = train + held
    assert set(inside_folds(loops)) >= {3, 4} and 3 not in between_folds(loops)  # nested in none
    big = _syn.loop(m, _syn.triangle(-900.0, 900.0, start=-900.0)).y
    assert np.ptp(big) == pytest.approx(_syn.SPAN_NM, rel=1e-9)


def test_stack_reuses_the_fold_fits_of_the_scores_and_gives_the_same_shares(monkeypatch):
    """The stack takes each prior's fold fits from the scoring pass (no refit), and they are the refits' bits."""
    data = _loops(_material(True))
    calls = []
    real_member, real_choice = api._member_weights, api._stack_choice
    seen = {}

    def member(loops, *a, **k):
        calls.append((len(loops), a[4]))
        return real_member(loops, *a, **k)

    def choice(*a, **k):
        seen["args"], seen["kw"] = a, k
        seen["out"] = real_choice(*a, **k)
        return seen["out"]

    monkeypatch.setattr(api, "_member_weights", member)
    monkeypatch.setattr(api, "_stack_choice", choice)
    identify(data, levels=N, grid=GRID, rules="round7", uncertainty=False)
    fold_calls = [m for size, m in calls if size < len(data)]
    assert fold_calls and set(fold_calls) == {CELL_RIDGE}  # only the ridge on cells is fitted per fold
    assert set(seen["kw"]["fold_w"]) == set(api.PRIORS + api.E_PRIORS)
    refit = real_choice(*seen["args"], **{**seen["kw"], "fold_w": None})
    assert refit == seen["out"]  # bit for bit: the same fits


def test_penalties_and_their_factors_are_kept_only_up_to_the_size_limit():
    from remnant.preisach.identify import solvers

    for prior in ("grad", "ecurv"):
        P = solvers.penalty(16, 2.0 / 16, prior)
        assert solvers.penalty(16, 2.0 / 16, prior) is P  # kept
        if isinstance(P, np.ndarray):
            assert not P.flags.writeable  # a kept dense penalty cannot be changed by a caller
        R = solvers._cholesky(P)
        assert solvers._cholesky(P) is R
        D = P if isinstance(P, np.ndarray) else P.toarray()
        np.testing.assert_allclose(R.T @ R, D, rtol=1e-12, atol=1e-12 * np.abs(D).max())
    assert solvers.penalty(16, 2.0 / 16, "grad") is not solvers.penalty(16, 2.0 / 17, "grad")
    n = 65  # 2145 unknowns: over CACHE_MAX_UNKNOWNS, made afresh every time
    assert n * (n + 1) // 2 > solvers.CACHE_MAX_UNKNOWNS
    assert solvers.penalty(n, 2.0 / n, "ridge") is not solvers.penalty(n, 2.0 / n, "ridge")


def test_lowest_breaks_ties_towards_the_larger_weight_and_only_within_the_tolerance():
    from remnant.preisach.identify.cv import TIE_RTOL, lowest

    assert lowest([3.0, 1.0, 2.0]) == 1
    tied = 1.0 + 0.5 * TIE_RTOL
    assert lowest([1.0, tied, tied, 1.5]) == 2  # the largest weight of the tie
    assert lowest([1.0, 1.0 + 2.0 * TIE_RTOL, 1.0]) == 2  # ties need not be contiguous
    assert lowest([1.0, 1.0 + 2.0 * TIE_RTOL, 1.5]) == 0  # just outside the tolerance: no tie
    assert lowest([0.0, 0.0, 1e-300]) == 1  # a zero score ties only with zero
    for bad in ([], [1.0, np.nan], [[1.0]]):
        with pytest.raises(ArithmeticError):
            lowest(bad)


@pytest.mark.skipif(not all(p.is_file() for p in PNZT), reason="PNZT loop data not available")
def test_the_chosen_weight_does_not_follow_rounding_on_a_flat_stretch_of_the_scores(monkeypatch):
    """The 1400 V fold of the shared loops (train 1300 + 1600 V, prior ecurv): the selection fold cannot tell
    the weights 1e-12 .. 1e-8 apart (scores within 1e-7), while the fits along that stretch predict 1400 V
    with 1.8 to 160 % of its span. With a plain argmin, last-bit changes of the penalty moved the choice
    between 1e-12 and 1.8e-9 (11 grid steps, and the nested validation's 1400 V fold between 1.76 and 39.9 %
    from one run to the next); ties now go to the larger weight, and the choice moves one step at most.
    """
    loops = [str(PNZT[0]), str(PNZT[2])]
    real = api.penalty
    chosen = []
    for k in range(3):
        monkeypatch.setattr(api, "penalty", lambda *a, k=k, **kw: real(*a, **kw) * (1.0 + k * 2.0**-52))
        r = identify(loops, levels=64, grid=(-1591.19, 1596.21), prior="ecurv", uncertainty=False)
        chosen.append(api.E_LAMS.index(r.lam))
        assert r.stack["ecurv"][0] == r.lam
    assert max(chosen) - min(chosen) <= 1, [api.E_LAMS[c] for c in chosen]


def test_sample_j_is_the_setup_its_docstring_gives():
    m, train, held = _syn.sample_j(3)
    assert (m.u_min, m.u_max) == (-600.0, 1000.0)
    for lp, A in zip(train + held, (600.0, 800.0, 1000.0, 700.0, 450.0), strict=True):
        assert lp.u.max() == pytest.approx(A, abs=10) and lp.u.min() == pytest.approx(-0.6 * A, abs=10)
        assert lp.u[0] == pytest.approx(A, abs=10) and lp.u[1] < lp.u[0]  # from the top, down first
    assert set(inside_folds(train + held)) >= {3, 4}
    big = _syn.loop(m, _syn.triangle(-600.0, 1000.0, start=1000.0)).y
    assert np.ptp(big) == pytest.approx(_syn.SPAN_NM, rel=1e-9)
    # mostly reversible: the loop's two branches at 0 V are close against its span (thin loops)
    u = _syn.triangle(-600.0, 1000.0, start=1000.0)
    down, up = np.flatnonzero(np.diff(u) < 0), np.flatnonzero(np.diff(u) > 0)
    gap = abs(np.interp(0.0, u[down][::-1], big[down][::-1]) - np.interp(0.0, u[up], big[up]))
    assert 0.02 * _syn.SPAN_NM < gap < 0.3 * _syn.SPAN_NM


def test_relative_fold_makes_the_best_single_members_error_one_and_keeps_an_exact_fold():
    rng = np.random.default_rng(13)
    P, y = rng.normal(size=(50, 4)), rng.normal(size=50)
    Pr, yr = api._relative_fold(P, y)
    errs = np.sum((Pr - yr[:, None]) ** 2, axis=0)
    assert errs.min() == pytest.approx(1.0)
    # the ranking of the members and the ratios of their errors do not change
    np.testing.assert_allclose(errs / errs.min(), np.sum((P - y[:, None]) ** 2, axis=0)
                               / np.sum((P - y[:, None]) ** 2, axis=0).min(), rtol=1e-12)
    P[:, 2] = y  # one member predicts the fold exactly: the heaviest weight allowed, not an infinite one
    Pe, ye = api._relative_fold(P, y)
    np.testing.assert_allclose(ye, y / np.sqrt(api.RELATIVE_FLOOR), rtol=1e-15)
    np.testing.assert_allclose(Pe, P / np.sqrt(api.RELATIVE_FLOOR), rtol=1e-15)
    P[0, 1] = np.nan
    with pytest.raises(ArithmeticError, match="not finite"):
        api._relative_fold(P, y)


def test_round10_weighs_each_fold_by_its_best_member_and_round7_does_not(monkeypatch):
    """Round 10's shares minimise sum_k e_k(a) / min_m e_km over the selection folds; round 7's sum_k e_k(a)."""
    data = _loops(_material(True))
    seen = {}
    real_w, real_c = api._stack_weights, api._stack_choice

    def spy_w(P, y):
        seen["P"], seen["y"] = P, y
        return real_w(P, y)

    def spy_c(*a, **kw):
        seen["relative"], seen["loops"], seen["ks"] = kw["relative"], a[0], a[6]
        return real_c(*a, **kw)

    monkeypatch.setattr(api, "_stack_weights", spy_w)
    monkeypatch.setattr(api, "_stack_choice", spy_c)
    out = {}
    for rules in ("round7", "round10"):
        r = identify(data, levels=N, grid=GRID, rules=rules, uncertainty=False)
        rows = np.cumsum([0] + [seen["loops"][k].y.size for k in seen["ks"]])
        P, y = seen["P"], seen["y"]
        fold_err = [np.sum((P[a:b] - y[a:b, None]) ** 2, axis=0) for a, b in zip(rows[:-1], rows[1:], strict=True)]
        out[rules] = (seen["relative"], [float(e.min()) for e in fold_err], r)
        mix = sum(a * _member(data, m, lam).material.mu for m, (lam, a) in r.stack.items())
        np.testing.assert_allclose(r.material.mu, mix, rtol=1e-9, atol=1e-12)
    assert len(out["round10"][1]) >= 2
    assert out["round7"][0] is False and out["round10"][0] is True
    assert out["round10"][1] == pytest.approx([1.0] * len(out["round10"][1]))  # every fold: best member at 1
    assert not out["round7"][1] == pytest.approx([1.0] * len(out["round7"][1]))
    # the rest of round 10 is round 7's
    assert {k: v for k, v in api.ROUNDS["round10"].items() if k != "relative"} == \
        {k: v for k, v in api.ROUNDS["round7"].items() if k != "relative"}


def test_sample_k_is_the_setup_its_docstring_gives():
    m, train, held = _syn.sample_k(3)
    assert (m.u_min, m.u_max, m.mu.shape[0]) == (-1500.0, 1500.0, 96)
    for lp, A in zip(train + held, (900.0, 1200.0, 1500.0, 1050.0, 700.0), strict=True):
        assert lp.u.max() == pytest.approx(A, abs=10) and lp.u.min() == pytest.approx(-A, abs=10)
        assert abs(lp.u[0]) < 10 and lp.u[1] > lp.u[0]  # from 0 V, rising first
    assert set(inside_folds(train + held)) >= {3, 4}
    big = _syn.loop(m, _syn.triangle(-1500.0, 1500.0, start=0.0)).y
    assert np.ptp(big) == pytest.approx(_syn.SPAN_NM, rel=1e-9)
    assert (m.mu < 0).any() and (m.mu > 0).any()  # sign-indefinite
    # hysteresis grows steeply: the smallest held-out loop spans under a fifth of the largest
    small = _syn.loop(m, _syn.triangle(-700.0, 700.0, start=0.0)).y
    assert np.ptp(small) < 0.2 * np.ptp(big)
