"""Honest validation of `remnant identify` (issue 16): the default against the Groningen ridge baseline.

Run:  python examples/validate_identify.py [--seeds 5] [--json out.json]
      python examples/validate_identify.py --noise      (re-estimate the shared loops' noise model)

Cases (all fixed before the default was evaluated on them; see
remnant.preisach.identify.synthetic):

* the shared PNZT loops, leave-one-loop-out (every loop held out in turn;
  the 1300 and 1400 V folds are the ones inside the others' range);
* library materials with a known mu -- classical(), butterfly(), paper() --
  on +-1000, +-2000 and +-1400 V: train on 0.6, 0.8, 1.0 U, hold out 0.7
  and 0.9 U, noise like the shared loops', several seeds;
* sample B, unlike the first: a made-up density on [-1000, 3000] V, loops
  over [-A/3, A] from 0 V, train A = 1800, 2400, 3000 V, hold out 2100 and
  2700 V, the same noise;
* sample C, made after the one revision of the fold rule: unipolar, a
  classical density on [0, 150] V, train A = 90, 120, 150 V, hold out 105 and
  135 V, the same noise.

* sample D, made with the round-3 rules before any result of them: a
  lopsided signed density on [-60, 240] V, loops over [-A/4, A] from 0 V,
  train A = 160, 200, 240 V, hold out 180 V (between) and 130 V (smaller
  than every training loop), a rate lag the Preisach model cannot represent
  plus the same noise.

* sample E, made after the round-4 revision, before any result of it: on
  [-600, 1200] V, loops over [-A/2, A], train A = 800, 1000, 1200 V, hold
  out 900 V (between) and 650 V (smaller), creep plus the same noise.

Round 1 (the first rules) used seeds 0-4; round 2 (the revised fold rule)
seeds 5-9; round 3 (the one-standard-error rule) seeds 10-14; round 4 (inside
folds, the authors' ridge a candidate) seeds 15-19 (``--first-seed``), so no
synthetic loop a round is scored on was seen while its rules were changed.
Round 5 (the blend with the authors' ridge on the cells): seeds 20-24 and
sample F (symmetric loops on +-500 V, a rate lag and creep), made before
any result of it.
Round 6 (priors on the Everett function as extra candidates): seeds 25-29
and sample G (a concentrated reversible part and a broad asymmetric lobe on
[-480, 1600] V), made before any result of it.
Round 7 (a stack of every prior family's best fit and the authors' ridge on
the cells, weighed by the selection folds): seeds 30-34 and sample H
(negative-heavy loops over [-A, A/3] on [-2400, 800] V, a rate lag, a
drift that leaves the loops open), made before any result of it.
Round 8 (the stack restricted to members within one standard error of the
best): seeds 35-39 and sample I (biased minor loops on shifted windows of
[-900, 900] V, not nested), made before any result of it.
Round 9 (the stack restricted to members within two standard errors of
the best): seeds 40-44 and sample J (thin loops on [-600, 1000] V, mostly a
reversible part quadratic in the voltage, sweeps from the top down), made
before any result of it.
Round 10 (the stack with every selection fold weighed against its best
single member): seeds 45-49 and sample K (symmetric loops on +-1500 V whose
hysteresis grows steeply with the amplitude, a hard coercive lobe, a
negative lobe, a rate lag and creep), made before any result of it.

Methods: ``default`` = identify() as shipped (auto, round-7 rules since
round 7 met its adoption criterion; round 5 before);
``round10`` .. ``round2`` = auto with the rules of those rounds; ``baseline`` = ridge,
lam 0.1, relays at the cell centres, 64 levels, the symmetric grid, one
offset per loop; ``smooth`` = the earlier default (issue 7) on its
symmetric grid. Held-out RMS as % of the held-out loop's span (its offset the
least-squares one); Everett error = RMS of E_fit - E_true over the training
range, as % of max |E_true|.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from remnant.preisach.identify import identify, predict
from remnant.preisach.identify import synthetic as syn
from remnant.preisach.materials import butterfly, classical, paper

DATA = Path("/work/shared/data")
SHARED = [DATA / f"pnzt-loop-{v}V.csv" for v in (1300, 1400, 1600)]

METHODS = {
    "default": dict(),
    "round10": dict(rules="round10"),
    "round9": dict(rules="round9"),
    "round8": dict(rules="round8"),
    "round7": dict(rules="round7"),
    "round6": dict(rules="round6"),
    "round5": dict(rules="round5"),
    "round4": dict(rules="round4"),
    "round3": dict(rules="round3"),
    "round2": dict(rules="round2"),
    "baseline": dict(method="ridge", lam=0.1, design="relay", levels=64, grid="symmetric"),
    "smooth": dict(method="smooth", grid="symmetric"),
}


def fit(name, train, loops=None):
    """Fit ``train`` by method ``name``; with ``loops`` (all loops of a leave-one-out), the grid rule applies to them.

    So the held-out loop lies inside the grid of every method, as in ``cross_validate``.
    """
    from remnant.preisach.identify.design import _grid

    kw = dict(METHODS[name])
    if loops is not None:
        kw["grid"] = _grid(loops, kw.get("grid"))
    return identify(train, uncertainty=False, **kw)


def synthetic_case(label, make, seeds, methods):
    rows = []
    for seed in seeds:
        m, train, held = make(seed)
        lo = min(float(lp.u.min()) for lp in train)
        hi = max(float(lp.u.max()) for lp in train)
        for meth in methods:
            t0 = time.perf_counter()
            res = fit(meth, train)
            dt = time.perf_counter() - t0
            e = 100.0 * syn.everett_error(m, res.material, lo, hi)
            for lp in held:
                pf = predict(res, lp)
                rows.append({"case": label, "seed": seed, "method": meth, "held_out": lp.name,
                             "rms_pct": pf.rms_pct, "rms_nm": pf.rms, "everett_pct": e, "prior": res.prior,
                             "lam": res.lam, "seconds": dt})
            print(f"  {label} seed {seed} {meth}: " + ", ".join(f"{r['rms_pct']:.2f}" for r in rows[-len(held):])
                  + f" % held out; E error {e:.2f} %; {res.prior} {res.lam}", flush=True)
    return rows


def shared_case(methods):
    from remnant.preisach.identify import load_loop

    loops = [load_loop(p) for p in SHARED]
    rows = []
    for k, lp in enumerate(loops):
        train = [o for j, o in enumerate(loops) if j != k]
        for meth in methods:
            res = fit(meth, train, loops)
            pf = predict(res, lp)
            rows.append({"case": "shared PNZT", "method": meth, "held_out": Path(lp.name).name,
                         "rms_pct": pf.rms_pct, "rms_nm": pf.rms, "prior": res.prior, "lam": res.lam})
            print(f"  shared, held out {Path(lp.name).name}, {meth}: {pf.rms_pct:.2f} % ({pf.rms:.1f} nm)", flush=True)
    return rows


def estimate_noise():
    res = identify([str(p) for p in SHARED], uncertainty=False)
    for lf in res.loops:
        r = lf.y - lf.fitted
        d2 = np.diff(np.r_[r, r[:2]], 2)
        white = np.median(np.abs(d2)) / 0.6745 / np.sqrt(6)
        ac = np.array([np.mean(r * np.roll(r, k)) for k in range(40)]) / np.mean(r**2)
        print(f"{Path(lf.name).name}: residual RMS {lf.rms:.2f} nm = {lf.rms_pct:.3f} % of span; white part "
              f"{white:.2f} nm = {100 * white / lf.span:.3f} %; autocorrelation 1/e at lag "
              f"{int(np.argmax(ac < np.e**-1))} of {lf.u.size} samples")


def table(rows, key="rms_pct"):
    out = {}
    for r in rows:
        out.setdefault((r["case"], r["method"]), []).append(r[key])
    return {k: {"mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1)) if len(v) > 1 else float("nan"),
                "min": float(np.min(v)), "max": float(np.max(v)), "n": len(v)} for k, v in out.items()}


def compare(rows, new, old, base):
    """The README's comparison table (Markdown lines): ``new`` against ``old`` and ``base`` on the synthetic cases.

    Per case a row over every held-out loop and one per held-out loop: mean (sd) [min .. max] of the
    held-out RMS % of span for each method, how many loops (seed by seed) ``new`` predicts better than
    ``base`` and than ``old``, and the mean Everett errors.
    """
    def cell(v):
        v = np.asarray(v)
        return f"{v.mean():.2f} ({v.std(ddof=1) if v.size > 1 else float('nan'):.2f}) [{v.min():.2f} .. {v.max():.2f}]"

    by = {}
    for r in rows:
        if r["case"] != "shared PNZT":
            by.setdefault(r["case"], {}).setdefault(r["method"], {})[(r["seed"], r["held_out"])] = r
    lines = [f"| case | held out | {new} | {old} | {base} | {new} < {base} | {new} < {old} | "
             f"Everett %: {new} / {old} / {base} |", "|---|---|---|---|---|---|---|---|"]
    for case, m in by.items():
        missing = [k for k in (new, old, base) if k not in m]
        if missing:
            raise SystemExit(f"--compare: {case!r} has no rows of {', '.join(missing)}")
        held = list(dict.fromkeys(h for _, h in m[new]))
        for h in [None] + held:
            keys = [k for k in m[new] if h is None or k[1] == h]
            v = {k: [m[k][key]["rms_pct"] for key in keys] for k in (new, old, base)}

            def wins(other, v=v):
                return f"{sum(a < b for a, b in zip(v[new], v[other], strict=True))}/{len(v[new])}"

            ev = " / ".join(f"{np.mean([r['everett_pct'] for r in m[k].values()]):.2f}" for k in (new, old, base))
            label = "all" if h is None else h.split(" ", 1)[1]
            lines.append(f"| {case if h is None else ''} | {label} | {cell(v[new])} | {cell(v[old])} | {cell(v[base])} "
                         f"| {wins(base)} | {wins(old)} | {ev if h is None else ''} |")
    return lines


def plot_compare(rows, methods, path):
    """Every held-out loop's error (% of span, log scale) by case, one column of dots per method, means as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cases = list(dict.fromkeys(r["case"] for r in rows if r["case"] != "shared PNZT"))
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(cases), 4.2))
    width = 0.8 / len(methods)
    for j, meth in enumerate(methods):
        for i, case in enumerate(cases):
            v = np.array([r["rms_pct"] for r in rows if r["case"] == case and r["method"] == meth])
            x = i - 0.4 + (j + 0.5) * width
            ax.plot(np.full(v.size, x), v, ".", color=f"C{j}", alpha=0.5, ms=4)
            ax.hlines(v.mean(), x - 0.4 * width, x + 0.4 * width, color=f"C{j}", lw=2,
                      label=meth if i == 0 else None)
    ax.set_yscale("log")
    ticks = [t for t in (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0) if ax.get_ylim()[0] <= t <= ax.get_ylim()[1]]
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks(range(len(cases)), [c.split(" [")[0] for c in cases], rotation=30, ha="right")
    ax.set_ylabel("held-out RMS, % of span")
    ax.set_title("held-out loops of the synthetic cases (dots: loops; bars: means)")
    ax.legend(frameon=False, ncol=len(methods), loc="upper left")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def synthetic_cases() -> dict:
    """The synthetic cases by label: ``label -> make(seed) -> (material, train, held)``."""
    return {
        "classical +-1000 V": lambda s: syn.family_case(
            classical(1000.0, 64, coercive=400.0, spread=250.0, interaction=200.0), s),
        "butterfly +-2000 V": lambda s: syn.family_case(butterfly(2000.0, 64), s),
        "paper +-1400 V": lambda s: syn.family_case(paper(), s),
        "sample B [-1000, 3000] V": lambda s: syn.sample_b(s),
        "sample C [0, 150] V": lambda s: syn.sample_c(s),
        "sample D [-60, 240] V": lambda s: syn.sample_d(s),
        "sample E [-600, 1200] V": lambda s: syn.sample_e(s),
        "sample F [-500, 500] V": lambda s: syn.sample_f(s),
        "sample G [-480, 1600] V": lambda s: syn.sample_g(s),
        "sample H [-2400, 800] V": lambda s: syn.sample_h(s),
        "sample I [-900, 900] V": lambda s: syn.sample_i(s),
        "sample J [-600, 1000] V": lambda s: syn.sample_j(s),
        "sample K [-1500, 1500] V": lambda s: syn.sample_k(s),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=15,
                    help="round 1 used seeds 0-4, round 2 seeds 5-9, round 3 10-14, round 4 15-19, round 5 20-24, "
                         "round 6 25-29, round 7 30-34, round 8 35-39, round 9 40-44, round 10 45-49")
    ap.add_argument("--json", default=None)
    ap.add_argument("--noise", action="store_true")
    ap.add_argument("--skip-shared", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated parts of case labels, e.g. 'sample D,paper'")
    ap.add_argument("--methods", default="default,round3,round2,baseline,smooth",
                    help="comma-separated, of " + ", ".join(METHODS))
    ap.add_argument("--compare", nargs="+", metavar="F.json",
                    help="print the README table of --methods NEW,OLD,BASE from the rows of earlier --json files")
    ap.add_argument("--plot", default=None, metavar="F.png",
                    help="with --compare: also draw every held-out loop's error")
    args = ap.parse_args(argv)
    if args.compare:
        rows = []
        for f in args.compare:
            try:
                rows += json.loads(Path(f).read_text())["rows"]
            except (OSError, ValueError, KeyError) as exc:
                ap.error(f"--compare: cannot read the rows of {f}: {exc}")
        trio = args.methods.split(",")
        if len(trio) != 3:
            ap.error("--compare needs --methods NEW,OLD,BASE (three methods)")
        print("\n".join(compare(rows, *trio)))
        if args.plot:
            plot_compare(rows, trio, args.plot)
        return 0
    if args.noise:
        estimate_noise()
        return 0
    methods = args.methods.split(",")
    if not set(methods) <= set(METHODS):
        ap.error(f"--methods: choose from {', '.join(METHODS)}")
    cases = synthetic_cases()
    only = [o.strip() for o in args.only.split(",") if o.strip()] if args.only else None
    if only and not any(o in label for label in cases for o in only):
        ap.error(f"--only matches no case; the cases are: {'; '.join(cases)}")
    rows = []
    if not args.skip_shared and all(p.is_file() for p in SHARED):
        rows += shared_case(methods)
    for label, make in cases.items():
        if only and not any(o in label for o in only):
            continue
        rows += synthetic_case(label, make, range(args.first_seed, args.first_seed + args.seeds), methods)
    print("\n| case | method | held-out RMS % of span: mean | sd | min .. max | n | Everett error %: mean |")
    print("|---|---|---|---|---|---|---|")
    t = table(rows)
    te = table([r for r in rows if "everett_pct" in r], "everett_pct")
    for (case, meth), s in t.items():
        e = te.get((case, meth))
        print(f"| {case} | {meth} | {s['mean']:.2f} | {s['sd']:.2f} | {s['min']:.2f} .. {s['max']:.2f} | {s['n']} | "
              + (f"{e['mean']:.2f} |" if e else "- |"))
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
