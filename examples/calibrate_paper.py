"""Calibrate remnant.materials.paper() against the numbers printed in the remnant-control paper.

Run:  python examples/calibrate_paper.py            (check the shipped parameters)
      python examples/calibrate_paper.py --fit      (re-fit them with scipy.optimize, then check)

The paper (Vasquez-Beltran, Jayawardhana, Peletier) does not publish its fitted
weight function, only numbers computed from it. We build a parametric butterfly
density (remnant.materials.PaperParameters) and fit its free parameters so that,
computed with remnant.preisach.theory exactly as the paper defines them:

  * mu >= 0 on Q = {-850 <= beta <= 0, 0 <= alpha <= 1400}     (by construction)
  * Gamma_2+^Q = 6.83, Gamma_1-^Q = 5.50                        (Prop. 3.3)
  * gamma_max = gamma(1400, I0) = 433.83, gamma_min = gamma(-850, I0) = -141.96   (Lemma 4.1)
    with I0 = 1400 -> -800 -> 0 from negative saturation, and gamma(I0) ~ -140

and the major loop at +-1400 V and the controller run look like Figs. 1 and 3:

  * loop from about -230 nm (near -900 V) to 980 nm (at +1400 V), branches crossing
    near (-350 V, 180 nm), second lobe up to ~350 nm near -1300 V;
  * w_{k+1} = w_k - 0.28 (gamma_k - 250) from w_0 = 500: |e_k| non-increasing,
    w levelling off near 1130 V, |e_20| <= 2 nm; pulse peaks of y near 550 nm.

Why the ridge: Lemma 4.1 with this I0 gives gamma_max - gamma(I0) = 2 W, W the weight
of the relays in (0, 1400] x [-800, 0], about 287 nm; yet the largest row and column
integrals of the density in Q are 3.4 and 2.75 nm/V. A broad plateau cannot do both,
so the largest line integrals come from a ridge a few cells wide at the origin end of
the diagonal (it adds to the first row and column of Q while adding little weight).
The controller run then fixes where the rest of W sits in alpha: little below ~1000 V,
a band near 1100 V (the slope at the fixed point 1130 V sets the contraction rate)
and little above 1200 V.

The fit is a weighted least squares (scipy.optimize.least_squares) in log-parameters,
done on the shipped grid (n = 224, du = 12.5 V; a coarser grid would change the ridge).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from remnant import ActuatorBank
from remnant import materials as M
from remnant.preisach import theory

TARGETS = {
    "Gamma2+^Q": 6.83,
    "Gamma1-^Q": 5.50,
    "gamma_max": 433.83,
    "gamma_min": -141.96,
}

# parameters the fit may move (the others stay at their PaperParameters defaults)
FREE = ["q_ramp", "q_floor", "q_band", "q_centre", "q_width", "ridge", "ridge_alpha", "ridge_beta",
        "up_floor", "up_corner", "up_width", "down_floor", "lobe_pos", "lobe_pos_alpha", "lobe_neg",
        "lobe_neg_alpha", "lobe_neg_beta", "lobe_neg_alpha_width", "lobe_neg_beta_width", "lobe_pos_width",
        "corner"]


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

    e[0] is the error of I0 itself; e[k] (k >= 1) is the error after pulse k (amplitude w[k-1]).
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


def major_loop(material):
    """Descending and ascending branches of the +-u_max loop at the nodes (exact)."""
    T = material.everett
    n = material.n
    W = material.total_weight
    x = material.nodes
    y_desc = W - 2.0 * T[n, :]      # from positive saturation down to x
    y_asc = -W + 2.0 * T[:, 0]      # from negative saturation up to x
    return x, y_desc, y_asc


def features(material, fast=False) -> dict:
    b = theory.sector_bounds(material, M.PAPER_ALPHA2, M.PAPER_BETA2)
    rr = theory.remnant_range(material, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    rep = theory.check_conditions(material, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    x, yd, ya = major_loop(material)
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
    absd = np.abs(es)
    return {
        "Gamma2+^Q": b.gamma2_plus, "Gamma1-^Q": b.gamma1_minus,
        "gamma_max": rr.gamma_max, "gamma_min": rr.gamma_min, "gamma_I0": rr.gamma_I0,
        "sign": rep.sign, "ok": rep.ok, "lambda_bound": rep.lambda_max,
        "loop_top": float(yd[-1]), "loop_min": float(yd[k900]), "loop_min_u": float(x[k900]),
        "lobe": float(yd[neg].max()), "lobe_u": float(x[neg][np.argmax(yd[neg])]),
        "y_desc(-1300)": float(np.interp(-1300, x, yd)),
        "cross_u": float(cross_u), "cross_y": float(cross_y),
        "y_desc(-350)": float(np.interp(-350, x, yd)), "y_asc(-350)": float(np.interp(-350, x, ya)),
        "tip_gap": float(yd[1] - ya[1]),
        "asc_min": float(ya[inner].min()), "asc_min_u": float(x[inner][np.argmin(ya[inner])]),
        "e0": float(es[0]), "e1": float(es[1]), "e20": float(es[-1]), "w19": float(ws[-1]), "w12": float(ws[12]),
        "max_growth": float(np.max(absd[1:] - absd[:-1])), "peak_late": float(peaks[-5:].mean()),
        "w": ws, "e": es,
    }


def residuals(f: dict) -> np.ndarray:
    """Weighted misfits; relative for the four constants (the 5% criterion), absolute otherwise."""
    r = [
        50 * (f["Gamma2+^Q"] / 6.83 - 1), 50 * (f["Gamma1-^Q"] / 5.50 - 1),
        50 * (f["gamma_max"] / 433.83 - 1), 50 * (f["gamma_min"] / -141.96 - 1),
        (f["gamma_I0"] + 140.0) / 2.0,
        (f["loop_top"] - 980) / 20, (f["loop_min"] + 230) / 20, (f["loop_min_u"] + 900) / 100,
        (f["lobe"] - 350) / 20, (f["y_desc(-1300)"] - 350) / 30,
        (f["y_desc(-350)"] - 180) / 20, (f["y_asc(-350)"] - 180) / 20, f["tip_gap"] / 40,
        f["e20"] / 1.0, (f["w19"] - 1130) / 20, (f["w12"] - 1125) / 30, max(f["max_growth"], 0.0) / 1.0,
        (f["peak_late"] - 550) / 40,
        (f["asc_min"] + 200) / 20, max(-230 - f["asc_min"], 0.0) / 5,
    ]
    return np.nan_to_num(np.array(r, dtype=float), nan=50.0)


def build(values: np.ndarray, base: M.PaperParameters) -> M.PaperParameters:
    return dataclasses.replace(base, **dict(zip(FREE, (float(v) for v in values))))


def fit(base: M.PaperParameters, n: int, max_nfev: int) -> M.PaperParameters:
    from scipy.optimize import least_squares

    x0 = np.array([getattr(base, k) for k in FREE])
    signs = np.sign(x0)

    def fun(z):
        p = build(signs * np.exp(z), base)
        return residuals(features(M.paper(n, p), fast=True))

    t0 = time.perf_counter()
    res = least_squares(fun, np.log(np.abs(x0)), method="trf", x_scale=1.0, diff_step=1e-3, max_nfev=max_nfev)
    print(f"least_squares: {res.nfev} evaluations in {time.perf_counter() - t0:.1f} s, cost {res.cost:.4g}")
    return build(signs * np.exp(res.x), base)


def report(params: M.PaperParameters, n: int) -> bool:
    f = features(M.paper(n, params))
    print("\nfour constants (5% tolerance):")
    ok = True
    for k, want in TARGETS.items():
        rel = f[k] / want - 1
        good = abs(rel) <= 0.05
        ok &= good
        print(f"  {k:10s} {f[k]:10.3f}   target {want:8.2f}   {100 * rel:+6.2f}%  {'ok' if good else 'MISSED'}")
    print(f"  mu >= 0 on Q: sign = {f['sign']} ({'ok' if f['sign'] == 1 else 'MISSED'});"
          f" conditions ok: {f['ok']}; lambda bound {f['lambda_bound']:.4f} (paper's lambda 0.28)")
    ok &= f["sign"] == 1
    print("\nmajor loop (+-1400 V):")
    print(f"  top {f['loop_top']:.0f} nm at +1400 (target ~980); min {f['loop_min']:.0f} nm at "
          f"{f['loop_min_u']:.0f} V (target ~-230 near -900)")
    print(f"  ascending branch minimum {f['asc_min']:.0f} nm at {f['asc_min_u']:.0f} V (the loop should stay "
          "above about -230 nm)")
    print(f"  second lobe {f['lobe']:.0f} nm at {f['lobe_u']:.0f} V (target ~350 near -1300)")
    print(f"  branches cross at ({f['cross_u']:.0f} V, {f['cross_y']:.0f} nm) (target ~(-350, 180))")
    print("\ncontroller run (w0 = 500, lambda = 0.28, gamma_d = 250):")
    print(f"  gamma(I0) = {f['gamma_I0']:.2f} (target ~-140), e0 = {f['e0']:.1f} (target ~-400 / -390)")
    print(f"  w19 = {f['w19']:.1f} (target ~1130), |e20| = {abs(f['e20']):.3f} (target <= 2)")
    print(f"  |e_k| monotone: {f['max_growth'] <= 1e-9} (largest growth {f['max_growth']:.3g}); "
          f"late pulse peaks {f['peak_late']:.0f} nm (target ~550)")
    print("  w:", np.array2string(f["w"], precision=0, separator=", ", max_line_width=200))
    print("  e:", np.array2string(f["e"], precision=1, separator=", ", max_line_width=200))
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
            print(f"    {k}: float = {getattr(params, k)!r}")
    ok = report(params, args.n)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
