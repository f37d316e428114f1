"""Identify the shipped PNZT material from the three measured loops, and check it for remnant control.

Run:  python examples/identify_pnzt.py            (fit, write src/remnant/preisach/data/pnzt.npz, report)
      python examples/identify_pnzt.py --check    (only report on the shipped file)

What it does
------------
1. Fit all three loops /work/shared/data/pnzt-loop-{1300,1400,1600}V.csv (one period
   each of a 0.5 Hz triangular sweep, V -> nm) with the earlier default method of
   remnant.preisach.identify (issue 7: "smooth", engine cells, gradient prior on the density,
   lam="cv": chosen from the three loops by leave-one-loop-out cross-validation, the
   geometric mean of the per-fold optima), 128 levels on [-1600, 1600] V, one free
   offset per loop.
   The identified material's output is in nm, its input in V.
2. Save it to src/remnant/preisach/data/pnzt.npz (Material.save layout), which
   remnant.materials.pnzt() loads.
3. Find Q = {0 <= alpha <= alpha2, beta2 <= beta <= 0}: the largest-area box with
   node corners on which mu has one sign (every off-diagonal cell meeting Q has
   mu >= 0, or every one mu <= 0; exact, no tolerance). The sign decides the law:
   + : w_{k+1} = w_k - lambda e_k,   - : w_{k+1} = w_k + lambda e_k.
4. Sector bounds Gamma^Q, the gain bound and the remnant range from
   remnant.preisach.theory (sector_bounds, lambda_bound, remnant_range), for
   I0 = the interface left by the conditioning pulse(s) of Prop. 3.3 from
   alpha2 -> beta2 -> 0 (i.e. theory.conditioning_pulse).
5. Run the fixed-gain remnant controller with lambda = 0.9 * lambda_max on
   ActuatorBank.pulse towards gamma_d = the midpoint of the remnant range, and
   show that the error goes to zero (|e_k| non-increasing, |e_100| < 1e-6 of the range).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from remnant.preisach import ActuatorBank, Interface, Material
from remnant.preisach.identify import identify
from remnant.preisach.theory import (check_conditions, conditioning_pulse, lambda_bound, remnant_range,
                                     sector_bounds)

HERE = Path(__file__).resolve().parent
DATA = Path("/work/shared/data")
LOOPS = [DATA / f"pnzt-loop-{v}V.csv" for v in (1300, 1400, 1600)]
OUT = HERE.parent / "src" / "remnant" / "preisach" / "data" / "pnzt.npz"
LEVELS = 128
GRID = (-1600.0, 1600.0)


def q_region(m: Material):
    """Largest-area node box Q = [0, alpha2] x [beta2, 0] on which the off-diagonal mu has one sign.

    Returns (alpha2, beta2, sign). 0 must be a node of the grid.
    """
    x = m.nodes
    z = int(np.argmin(np.abs(x)))
    if abs(x[z]) > 1e-9 * m.du:
        raise ValueError("0 V must be a grid node for the Q search")
    off = np.tril(np.ones((m.n, m.n), bool), -1)
    best = (0.0, None)
    for sign in (1, -1):
        bad = off & (sign * m.mu < 0)  # cells of the wrong sign
        # Q with alpha cells z..ia-1 and beta cells jb..z-1 is fine iff no bad cell in that block
        blk = bad[z:, :z][:, ::-1]  # rows: alpha cells upwards from 0; cols: beta cells downwards from 0
        # c[r, c] = number of bad cells in rows <= r and cols <= c
        c = np.cumsum(np.cumsum(blk, axis=0), axis=1)
        for r in range(blk.shape[0]):
            ok = np.flatnonzero(c[r] == 0)
            if ok.size == 0:
                break
            # c[r] is non-decreasing, so the ok columns are a prefix
            cols = ok[-1] + 1
            area = (r + 1) * cols * m.du**2
            if area > best[0]:
                best = (area, (float(x[z + r + 1]), float(x[z - cols]), sign))
    if best[1] is None:
        raise ValueError("no box of one sign touches the origin")
    return best[1]


def controller(m: Material, I0: Interface, gamma_d: float, lam: float, sign: int, w0: float, steps: int = 40):
    """w_{k+1} = w_k - sign * lam * (gamma_k - gamma_d) on one actuator; returns (w, errors)."""
    bank = ActuatorBank(m, 1, initial=I0)
    w = [w0]
    errs = [float(bank.output[0]) - gamma_d]
    for _ in range(steps):
        g = float(bank.pulse(np.array([w[-1]]))[0])
        errs.append(g - gamma_d)
        w.append(w[-1] - sign * lam * (g - gamma_d))
    return np.array(w), np.array(errs)


def report(m: Material) -> dict:
    alpha2, beta2, sign = q_region(m)
    cond = conditioning_pulse(m, Interface([alpha2, beta2, 0.0]), alpha2, beta2)
    I0 = cond.interface
    bounds = sector_bounds(m, alpha2, beta2)
    lam_max = lambda_bound(bounds, sign=sign)
    rr = remnant_range(m, I0, alpha2, beta2)
    gamma_d = 0.5 * (rr.gamma_min + rr.gamma_max)
    lam = 0.9 * lam_max
    w0 = 0.5 * alpha2 if sign > 0 else 0.5 * beta2
    chk = check_conditions(m, I0, alpha2, beta2, gamma_d=gamma_d, w0=w0, gain=lam)
    w, e = controller(m, I0, gamma_d, lam, sign, w0, steps=100)
    return {
        "material": repr(m), "alpha2": alpha2, "beta2": beta2, "sign": sign,
        "I0_extrema": list(I0.extrema), "I0_start": I0.start,
        "Gamma1+": bounds.gamma1_plus, "Gamma2+": bounds.gamma2_plus,
        "Gamma1-": bounds.gamma1_minus, "Gamma2-": bounds.gamma2_minus,
        "lambda_max": lam_max, "gamma_I0": rr.gamma_I0, "gamma_min": rr.gamma_min, "gamma_max": rr.gamma_max,
        "gamma_d": gamma_d, "lambda": lam, "w0": w0, "conditions_ok": chk.ok, "failures": chk.failures,
        "w_final": float(w[-1]), "errors_first": [float(v) for v in e[:6]], "error_final": float(e[-1]),
        "errors_nonincreasing": bool(np.all(np.diff(np.abs(e[1:])) <= 1e-9 * max(1.0, abs(e[1])))),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only report on the shipped file")
    args = ap.parse_args(argv)
    if not args.check:
        res = identify([str(p) for p in LOOPS], levels=LEVELS, method="smooth", lam="cv", grid=GRID,
                       name="pnzt")
        OUT.parent.mkdir(parents=True, exist_ok=True)
        res.material.save(OUT)
        summary = res.to_dict()
        print(f"lambda = {res.lam:.4g} (leave-one-loop-out CV)")
        print(f"fit of all three loops: RMS {res.rms:.2f} nm = {res.rms_pct:.2f}% of span; "
              f"condition {res.condition:.3g} (rank {res.rank} of {res.unknowns} merged unknowns)")
        for lp in summary["loops"]:
            print(f"  {Path(lp['name']).name}: {lp['rms_pct']:.2f}% of {lp['span_nm']:.0f} nm, "
                  f"offset {lp['offset_nm']:.1f} nm")
        v = res.validation
        print(f"held-out error ({v['kind']}): mean {v['mean_rms_nm']:.1f} nm = {v['mean_pct']:.2f} % of span, "
              f"range {v['min_pct']:.2f} .. {v['max_pct']:.2f} %")
        print(f"wrote {OUT}")
    m = Material.load(OUT)
    rep = report(m)
    print(json.dumps(rep, indent=2))
    ok = rep["conditions_ok"] and abs(rep["error_final"]) < 1e-6 * (rep["gamma_max"] - rep["gamma_min"])
    print("controller converges on pnzt():", "yes" if ok else "NO")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
