"""Calibrate remnant.materials.paper() against the paper: its four constants and its Fig. 3, point by point.

Run:  python examples/calibrate_paper.py            (check the shipped parameters)
      python examples/calibrate_paper.py --fit      (re-fit them with scipy.optimize, then check)

The paper (Vasquez-Beltran, Jayawardhana, Peletier) does not publish its fitted
weight function, only numbers computed from it and its figures. The targets:

  * mu >= 0 on Q = {-850 <= beta <= 0, 0 <= alpha <= 1400}     (by construction)
  * Gamma_2+^Q = 6.83, Gamma_1-^Q = 5.50                        (Prop. 3.3), within 5 %
  * gamma_max = gamma(1400, I0) = 433.83, gamma_min = gamma(-850, I0) = -141.96 (Lemma 4.1), within 5 %
    with I0 = 1400 -> -800 -> 0 from negative saturation;
  * Fig. 3 (remnant.paper.FIG3_E, FIG3_W_*): the run w0 = 500 V, lambda = 0.28, gamma_d = 250,
    e_k within 25 nm and w_k within 30 V for k = 0..20;
  * Fig. 1, the major loop at +-1400 V, as a butterfly: about -230 nm near -900 V, 980 nm at
    +1400 V, a second lobe up to ~350 nm near -1300 V, branches crossing near (-350 V, 180 nm);
  * all of it on the shipped grid n and on 2n.

Why the density looks as it does (remnant.materials.PaperParameters): from I0, a pulse to w
raises the remnant by 2 int_0^w A(alpha) d alpha, A the row integral of mu over beta in
[-800, 0]. Fig. 3 fixes A up to its last amplitude (~1147 V): about 0.05 nm/V below 500 V,
about 0.2 nm/V near 600-700 V, 0.8-1 nm/V above 850 V. Gamma_2+^Q = 2 max A = 6.83 therefore
cannot sit below ~1150 V; above it there is only the weight gamma_max - gamma(1147) ~ 190 nm
(2 W), so the rows that carry it are ~190 / 6.83 ~ 28 V wide: the top-edge band at
alpha ~ 1370..1400 V. Gamma_1-^Q = 2 max int mu d alpha = 5.5 is a column: the trace does not see
how the weight spreads in beta, so a concentration of the whole Q' weight (2 W ~ 580 nm) in beta,
about 100 V wide, gives it without a narrow feature.

The fit is a weighted least squares (scipy.optimize.least_squares) over the free parameters, on
the grids n and 2n at once, each feature kept at least a couple of 12.5 V cells wide (LOWER). The
shipped parameters came from `--fit --n 224` (grids 224 and 448, ~3 min); the check runs on the
shipped n = 448 and on 896.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from remnant import ActuatorBank
from remnant import materials as M
from remnant.paper import (
    FIG3_E,
    FIG3_E_TOL,
    FIG3_W_HI,
    FIG3_W_LO,
    FIG3_W_TOL,
    PAPER_CONSTANTS,
    PAPER_CONSTANTS_RTOL,
    fig3_amplitudes,
    fig3_misfit,
)
from remnant.preisach import theory

NAMES = {"gamma_2plus": "Gamma2+^Q", "gamma_1minus": "Gamma1-^Q", "gamma_max": "gamma_max", "gamma_min": "gamma_min"}

# parameters the fit may move (the others stay at their PaperParameters defaults)
FREE = ["q_strip", "q_floor", "q_band", "q_centre", "q_rise", "q_fall", "q_top", "q_top_width",
        "focus", "focus_beta", "focus_width",
        "up_floor", "up_corner", "up_width", "down_floor", "lobe_pos", "lobe_pos_alpha", "lobe_pos_width",
        "lobe_neg", "lobe_neg_alpha", "lobe_neg_beta", "lobe_neg_alpha_width", "lobe_neg_beta_width", "corner"]


def _output(material, itf) -> float:
    """Output of an interface from its turning points: -W + 2 sum_j E(x_j, x_{j-1}) (E antisymmetric)."""
    x = [material.u_min if itf.start == "negative" else material.u_max] + list(itf.extrema)
    s = material.total_weight if itf.start == "positive" else -material.total_weight
    a = np.array(x[1:])
    b = np.array(x[:-1])
    return float(s + 2.0 * material.everett_at(a, b).sum()) if len(a) else float(s)


def controller_run_fast(material, w0=M.PAPER_W0, lam=M.PAPER_LAMBDA, gamma_d=M.PAPER_GAMMA_D, steps=20):
    """Same as controller_run, from the turning points and the Everett table (no engine calls).

    Used inside the fit, where it is faster than stepping a bank; the report uses the engine.
    """
    itf = M.PAPER_I0
    errors = [_output(material, itf) - gamma_d]
    ws, peaks = [], []
    w = w0
    for _ in range(steps):
        ws.append(w)
        up = theory.interface_after_pulses(material, itf, [w])
        # the peak: the turning points up to w, without the final return to 0
        peaks.append(_output(material, type(itf)(up.extrema[:-1], start=itf.start)))
        itf = up
        r = _output(material, itf)
        errors.append(r - gamma_d)
        w = w - lam * (r - gamma_d)
    return np.array(ws), np.array(errors), np.array(peaks)


def controller_run(material, w0=M.PAPER_W0, lam=M.PAPER_LAMBDA, gamma_d=M.PAPER_GAMMA_D, steps=20):
    """The paper's fixed-gain law from PAPER_I0 with the engine: (w[0..steps-1], e[0..steps], peaks).

    e[0] is the error of I0 itself; e[k] (k >= 1) is the error after pulse k - 1 (amplitude w[k-1]).
    """
    bank = ActuatorBank(material, 1, initial=M.PAPER_I0)
    errors = [float(bank.output[0]) - gamma_d]
    ws, peaks = [], []
    w = w0
    for _ in range(steps):
        ws.append(w)
        peak = bank.copy()
        peak.apply(np.array([[w]]))
        peaks.append(float(peak.output[0]))
        r = float(bank.pulse(np.array([w]))[0])
        errors.append(r - gamma_d)
        w = w - lam * (r - gamma_d)
    return np.array(ws), np.array(errors), np.array(peaks)


def constants(material) -> dict:
    b = theory.sector_bounds(material, M.PAPER_ALPHA2, M.PAPER_BETA2)
    rr = theory.remnant_range(material, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    return {"gamma_2plus": b.gamma2_plus, "gamma_1minus": b.gamma1_minus, "gamma_max": rr.gamma_max,
            "gamma_min": rr.gamma_min, "gamma_I0": rr.gamma_I0}


def features(material, fast=False) -> dict:
    f = constants(material)
    rep = theory.check_conditions(material, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    x, yd, ya = material.major_loop()
    inner = (x > x[0] + 1e-9)                          # leave out the last cell (the corner's plunge)
    neg = inner & (x <= -1000)
    ws, es, peaks = (controller_run_fast if fast else controller_run)(material)
    k900 = np.argmin(np.where(inner & (x < 0), yd, np.inf))
    diff = yd - ya
    # crossing of the branches in [-800, 0]
    sel = np.flatnonzero((x >= -800) & (x <= 0))
    cross_u = cross_y = np.nan
    for k in sel[:-1]:
        if diff[k] <= 0 < diff[k + 1] or diff[k] >= 0 > diff[k + 1]:
            t = diff[k] / (diff[k] - diff[k + 1])
            cross_u = x[k] + t * (x[k + 1] - x[k])
            cross_y = yd[k] + t * (yd[k + 1] - yd[k])
    de, dw = fig3_misfit(ws, es, M.PAPER_LAMBDA)
    f.update({
        "sign": rep.sign, "ok": rep.ok, "lambda_bound": rep.lambda_max,
        "loop_top": float(yd[-1]), "loop_min": float(yd[k900]), "loop_min_u": float(x[k900]),
        "lobe": float(yd[neg].max()), "lobe_u": float(x[neg][np.argmax(yd[neg])]),
        "cross_u": float(cross_u), "cross_y": float(cross_y),
        "y_desc(-350)": float(np.interp(-350, x, yd)), "y_asc(-350)": float(np.interp(-350, x, ya)),
        "asc_min": float(ya[inner].min()), "asc_min_u": float(x[inner][np.argmin(ya[inner])]),
        "peaks": peaks, "w": fig3_amplitudes(ws, es, M.PAPER_LAMBDA), "e": es, "de": de, "dw": dw,
    })
    return f


def residuals(f: dict, f2: dict) -> np.ndarray:
    """Weighted misfits, in units of (a fraction of) each tolerance; ``f2`` is the 2n grid."""
    r = []
    for g in (f, f2):
        r += [3 * (g[k] / v - 1) / PAPER_CONSTANTS_RTOL for k, v in PAPER_CONSTANTS.items()]
    r += list(2 * f["de"] / FIG3_E_TOL) + list(2 * f["dw"] / FIG3_W_TOL)
    r += list((f2["de"] - f["de"]) / 5.0)
    pk = f["peaks"]
    r += [
        (f["loop_top"] - 980) / 30, (f["loop_min"] + 230) / 30, (f["loop_min_u"] + 900) / 150,
        (f["lobe"] - 350) / 30, (f["lobe_u"] + 1300) / 150,
        (f["y_desc(-350)"] - 180) / 30, (f["y_asc(-350)"] - 180) / 30,
        (f["asc_min"] + 230) / 30,
        (pk[:4].mean() + 50) / 60, (pk[6] - 300) / 60, (pk[-5:].mean() - 550) / 60,
    ]
    return np.nan_to_num(np.array(r, dtype=float), nan=50.0)


# the fit keeps every feature at least a couple of cells of the coarser grid wide (du = 12.5 V at n = 224)
LOWER = {"focus_width": 30.0, "q_top_width": 25.0, "q_rise": 50.0, "q_fall": 30.0}
UPPER = {"focus": 0.95}


def build(values: np.ndarray, base: M.PaperParameters) -> M.PaperParameters:
    return dataclasses.replace(base, **dict(zip(FREE, (float(v) for v in values), strict=True)))


def fit(base: M.PaperParameters, n: int, max_nfev: int) -> M.PaperParameters:
    from scipy.optimize import least_squares

    x0 = np.array([getattr(base, k) for k in FREE])
    signs = np.sign(x0)

    def fun(z):
        p = build(signs * np.exp(z), base)
        return residuals(features(M.paper(n, p), fast=True), features(M.paper(2 * n, p), fast=True))

    lo = np.array([np.log(LOWER[k]) if k in LOWER else -np.inf for k in FREE])
    hi = np.array([np.log(UPPER[k]) if k in UPPER else np.inf for k in FREE])
    z0 = np.clip(np.log(np.abs(x0)), lo + 1e-9, hi - 1e-9)
    t0 = time.perf_counter()
    res = least_squares(fun, z0, bounds=(lo, hi), method="trf", x_scale=1.0, diff_step=1e-3, max_nfev=max_nfev)
    print(f"least_squares: {res.nfev} evaluations in {time.perf_counter() - t0:.1f} s, cost {res.cost:.4g}")
    return build(signs * np.exp(res.x), base)


def small_pulse_changes(material, amplitudes=(0.35, 1.0, 5.0, 12.5)) -> dict:
    """Remnant change (nm) of one pulse 0 -> w -> 0 from I0, for small w."""
    out = {}
    for w in amplitudes:
        bank = ActuatorBank(material, 1, initial=M.PAPER_I0)
        g0 = float(bank.output[0])
        out[w] = float(bank.pulse(np.array([w]))[0]) - g0
    return out


def report(params: M.PaperParameters, n: int) -> bool:
    fs = {g: features(M.paper(g, params)) for g in (n, 2 * n)}
    ok = True
    print(f"four constants, published vs ours (tolerance {100 * PAPER_CONSTANTS_RTOL:g} %), grids n = {n}, {2 * n}:")
    for k, want in PAPER_CONSTANTS.items():
        cells = []
        for f in fs.values():
            rel = f[k] / want - 1
            good = abs(rel) <= PAPER_CONSTANTS_RTOL
            ok &= good
            cells.append(f"{f[k]:9.3f} ({100 * rel:+5.2f} %, {'ok' if good else 'MISSED'})")
        print(f"  {NAMES[k]:10s} {want:8.2f}   " + "   ".join(cells))
    f = fs[n]
    for g, fg in fs.items():
        print(f"  n = {g}: mu >= 0 on Q: sign = {fg['sign']} ({'ok' if fg['sign'] == 1 else 'MISSED'}); "
              f"conditions ok: {fg['ok']}; lambda bound {fg['lambda_bound']:.4f}; gamma(I0) = {fg['gamma_I0']:.2f}")
        ok &= fg["sign"] == 1
    print(f"\nFig. 3, published vs ours: e_k within {FIG3_E_TOL:g} nm, w_k within {FIG3_W_TOL:g} V")
    print(f"  {'k':>2} {'e pub':>6} " + " ".join(f"{'e n=' + str(g):>9}" for g in fs)
          + f"  {'w pub':>11} " + " ".join(f"{'w n=' + str(g):>9}" for g in fs))
    for k in range(FIG3_E.size):
        wp = f"{FIG3_W_LO[k]:.0f}" if FIG3_W_LO[k] == FIG3_W_HI[k] else f"{FIG3_W_LO[k]:.0f}-{FIG3_W_HI[k]:.0f}"
        es, ww = [], []
        for fg in fs.values():
            ge = abs(fg["de"][k]) <= FIG3_E_TOL
            gw = abs(fg["dw"][k]) <= FIG3_W_TOL
            ok &= bool(ge and gw)
            es.append(f"{fg['e'][k]:7.1f}{' ' if ge else '!'} ")
            ww.append(f"{fg['w'][k]:7.1f}{' ' if gw else '!'} ")
        print(f"  {k:>2} {FIG3_E[k]:6.0f} " + " ".join(es) + f"  {wp:>11} " + " ".join(ww))
    print(f"  largest misfits (n = {n}): |de| {np.abs(f['de']).max():.1f} nm, |dw| {np.abs(f['dw']).max():.1f} V"
          "   ('!' marks a point outside its tolerance)")
    pk = f["peaks"]
    print(f"  pulse peaks of y: first four {pk[:4].min():.0f}..{pk[:4].max():.0f} nm (Fig. 3: -100..0), "
          f"k = 6: {pk[6]:.0f} (~300), last five {pk[-5:].mean():.0f} (~550)")
    print("\nmajor loop (+-1400 V), Fig. 1:")
    print(f"  top {f['loop_top']:.0f} nm at +1400 (~980); descending minimum {f['loop_min']:.0f} nm at "
          f"{f['loop_min_u']:.0f} V (~-230 near -900); ascending minimum {f['asc_min']:.0f} nm at "
          f"{f['asc_min_u']:.0f} V")
    print(f"  second lobe {f['lobe']:.0f} nm at {f['lobe_u']:.0f} V (~350 near -1300); "
          f"branches cross at ({f['cross_u']:.0f} V, {f['cross_y']:.0f} nm) (~(-350, 180))")
    print("\nsmall pulses from I0 (remnant change; Fig. 3 slope <= ~0.2 nm/V below 700 V):")
    for w, d in small_pulse_changes(M.paper(n, params)).items():
        print(f"  w = {w:5.2f} V: {d:+.4f} nm  ({d / w:.3f} nm/V)")
    print("\nresult:", "all within tolerance" if ok else "SOME POINTS MISSED")
    return bool(ok)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="re-fit the free parameters first")
    ap.add_argument("--n", type=int, default=M.PAPER_N)
    ap.add_argument("--max-nfev", type=int, default=400)
    args = ap.parse_args(argv)
    params = M.PAPER_PARAMETERS
    if args.fit:
        params = fit(params, args.n, args.max_nfev)
        print("\nfitted parameters (paste into PaperParameters):")
        for k in FREE:
            print(f"    {k}: float = {getattr(params, k):.5g}")
    ok = report(params, args.n)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
