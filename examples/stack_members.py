"""The members of the round-7 stack, one by one, on a synthetic case (issue 16, README round 10).

Run:  python examples/stack_members.py paper 30 31 32      (a case of validate_identify, then seeds)
      python examples/stack_members.py "sample K" 45
      python examples/stack_members.py "sample C" 3 --levels 16   (a coarser grid than the default 64)

For each seed: every member's error on each selection fold (the held-out RMS, % of span), the
shares of the round-7 stack (folds weighing 1) and of the round-10 stack (folds weighed against
their best member), and the held-out loops' errors of every member alone and of both stacks. This is
the look behind the README's account of round 10; the shares and the stacks' errors are
those of ``identify(rules="round7")`` and ``rules="round10"``.
"""

from __future__ import annotations

import sys

import numpy as np

from remnant.preisach.identify import api, identify
from remnant.preisach.identify.cv import loop_block_errors, loop_folds
from remnant.preisach.identify.design import design_matrix

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
import validate_identify as vi  # noqa: E402  (the cases, as validated)


def rms_pct(pred, y):
    """Rule 5's held-out RMS of ``pred`` as % of the loop's span (its offset the least-squares one)."""
    return 100.0 * np.sqrt(loop_block_errors(y, pred, 1)[0])


def shares(rows):
    """Rule 6's shares on the stacking rows ``[(Pk, yk), ...]`` of the selection folds."""
    return api._stack_weights(np.vstack([Pk for Pk, _ in rows]), np.concatenate([yk for _, yk in rows]))


def members(train, held, levels=64):
    """(member names, fold errors (folds, members) in %, shares of rounds 7 and 10, held-out errors), or None.

    None when no training loop lies inside the others' range: there are no selection folds, so no stack.
    """
    loops, lo, hi, Xs = api._prepare(train, levels, None, "cell")
    ks, _ = loop_folds(loops, "select", "inside")
    if not ks:
        return None
    res = identify(train, levels=levels, uncertainty=False, rules="round7")
    n, scale = levels, max(lp.span for lp in loops)
    names, mlam = api._stack_members({p: lam for p, (lam, _) in res.prior_scores.items()})
    rows = [api._stack_rows(P, y) for P, y in api._fold_predictions(loops, Xs, n, "loop", scale, mlam, ks)]
    fold_err = np.array([[100.0 * np.sqrt(np.sum((Pk[:, j] - yk) ** 2)) for j in range(len(names))]
                         for Pk, yk in rows])
    a7, a10 = shares(rows), shares([api._relative_fold(Pk, yk) for Pk, yk in rows])
    W = [api._member_weights(loops, Xs, n, "loop", scale, m, mlam[m]) for m in names]
    tests = []
    for lp in held:
        X = design_matrix(lp.u, (lo, hi), n, "cell")
        preds = np.column_stack([X @ w for w in W])
        tests.append([rms_pct(preds[:, j], lp.y) for j in range(len(names))]
                     + [rms_pct(preds @ a7, lp.y), rms_pct(preds @ a10, lp.y)])
    return names, fold_err, a7, a10, np.array(tests), [lp.name for lp in held]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    levels = 64
    if "--levels" in argv:
        i = argv.index("--levels")
        levels = int(argv[i + 1])
        del argv[i:i + 2]
    if len(argv) < 2:
        print(__doc__.split("\n\n")[1])
        return 2
    label, seeds = argv[0], [int(s) for s in argv[1:]]
    cases = vi.synthetic_cases()
    match = [c for c in cases if label in c]
    if len(match) != 1:
        print(f"case {label!r} matches {len(match)} of: {'; '.join(cases)}")
        return 2
    for seed in seeds:
        _, train, held = cases[match[0]](seed)
        look = members(train, held, levels)
        if look is None:
            print(f"{match[0]}, seed {seed}: no loop lies inside the others' range, so there is no stack")
            continue
        names, fe, a7, a10, tests, held_names = look
        short = [m[:6] for m in names]
        print(f"{match[0]}, seed {seed}")
        print("  " + " " * 24 + " ".join(f"{m:>7s}" for m in short + ["r7", "r10"]))
        for i, e in enumerate(fe):
            print(f"  {'selection fold ' + str(i + 1):24s}" + " ".join(f"{v:7.2f}" for v in e))
        print(f"  {'shares, round 7':24s}" + " ".join(f"{v:7.2f}" for v in a7))
        print(f"  {'shares, round 10':24s}" + " ".join(f"{v:7.2f}" for v in a10))
        for name, t in zip(held_names, tests, strict=True):
            print(f"  {'held out ' + name.split(' ', 1)[-1]:24s}" + " ".join(f"{v:7.2f}" for v in t))
    return 0


if __name__ == "__main__":
    sys.exit(main())
