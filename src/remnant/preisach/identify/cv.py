"""Cross-validation folds and scores: how every setting of a fit is chosen from its training loops alone.

Fold rules (see the package doc, rules 4 and 7). With two or more loops,
leave one loop out:

* to *choose* a setting (``loop_folds(loops, "select")``): the folds whose
  held-out loop lies *between* two others (``between_folds``: its input range
  contains another loop's range and is contained in a third's), the case of
  predicting a loop inside the training range from loops on both sides of it;
  if there is none, the folds whose held-out loop lies inside the range of
  the others (``inside_folds``); if none either, every loop in turn;
* to *report the uncertainty* (``loop_folds(loops, "validate")``): the
  ``inside_folds``, or every loop if there is none.

With one loop, every quarter period is held out in turn (``quarter_folds``).
"""

from __future__ import annotations

import numpy as np

from .solvers import offsets_of, penalty_path, system

#: Ridge weight of the authors' method (weights and residuals in nm), the ``baseline`` candidate of ``auto``.
BASELINE_LAM = 0.1
#: A held-out loop is "inside" the others when its range exceeds theirs by at most this fraction of the whole range.
INSIDE_TOL = 0.01


def _tol(loops) -> float:
    lo_all = min(float(lp.u.min()) for lp in loops)
    hi_all = max(float(lp.u.max()) for lp in loops)
    return INSIDE_TOL * (hi_all - lo_all)


def _contains(outer_lo, outer_hi, inner, tol) -> bool:
    return float(inner.u.min()) >= outer_lo - tol and float(inner.u.max()) <= outer_hi + tol


def inside_folds(loops) -> list:
    """Indices of the loops whose input range lies inside the range of the other loops (``INSIDE_TOL``)."""
    if len(loops) < 2:
        return []
    tol = _tol(loops)
    out = []
    for k, lp in enumerate(loops):
        lo = min(float(o.u.min()) for j, o in enumerate(loops) if j != k)
        hi = max(float(o.u.max()) for j, o in enumerate(loops) if j != k)
        if _contains(lo, hi, lp, tol):
            out.append(k)
    return out


def between_folds(loops) -> list:
    """Indices of the loops whose range contains another loop's and lies inside a third's (``INSIDE_TOL``)."""
    if len(loops) < 3:
        return []
    tol = _tol(loops)
    out = []
    for k, lp in enumerate(loops):
        others = [o for j, o in enumerate(loops) if j != k]
        lo, hi = float(lp.u.min()), float(lp.u.max())
        if (any(_contains(float(o.u.min()), float(o.u.max()), lp, tol) for o in others)
                and any(_contains(lo, hi, o, tol) for o in others)):
            out.append(k)
    return out


def loop_folds(loops, purpose: str = "select", select: str = "inside") -> tuple[list, str]:
    """The held-out loops of the fold rule for ``purpose`` ("select" or "validate") and a description.

    ``select`` is the selection rule of the round (rule 4): ``"inside"``
    (round 4: the same folds as ``"validate"``) or ``"between"`` (rounds 2-3:
    the loops between two others first). ``[]`` for one loop: use quarter folds.
    """
    if len(loops) < 2:
        return [], "leave-one-quarter-out (one loop)"
    if purpose == "select" and select == "between":
        ks = between_folds(loops)
        if ks:
            return ks, "leave-one-loop-out, loops between two others"
    ks = inside_folds(loops)
    if ks:
        return ks, "leave-one-loop-out, loops inside the others' range"
    return list(range(len(loops))), "leave-one-loop-out (no loop lies inside the others' range)"


def quarter_folds(loops):
    """``(k, loop, held, keep)`` for every quarter period of every loop held out."""
    for k, lp in enumerate(loops):
        q = (np.arange(lp.u.size) * 4) // lp.u.size
        for b in range(4):
            held = q == b
            keep = [np.ones(other.u.size, bool) for other in loops]
            keep[k] = ~held
            yield k, lp, held, keep


def _blocks(sq: np.ndarray, blocks: int) -> list:
    """Mean of ``sq`` over each of ``blocks`` contiguous parts of (nearly) equal length."""
    return [float(b.mean()) for b in np.array_split(sq, blocks)] if blocks > 1 else [float(sq.mean())]


def loop_block_errors(y: np.ndarray, pred: np.ndarray, blocks: int) -> list:
    """Rule 5's errors of a held-out loop ``y`` predicted by ``pred``: ``(r - mean r)^2 / span^2`` over ``blocks``.

    ``r = y - pred``; the loop's offset is its least-squares one (the mean of
    ``r`` is removed); one value per contiguous block (:func:`_blocks`).
    """
    r = y - pred
    return _blocks((r - r.mean()) ** 2 / np.ptp(y) ** 2, blocks)


def prior_scores(loops, Xs, P, lams, offsets, scale, loop_weights=True, ks=None, blocks=1,
                 select="inside", weights_out=None) -> np.ndarray:
    """Relative squared CV errors, shape (folds * blocks, len(lams)), of the prior ``P`` by the fold rule.

    Each entry is ``mean((r - mean r)^2) / span^2`` of the held-out loop
    (its offset the least-squares one) for loop folds, and
    ``mean(r^2) / span^2`` of the held-out quarter (offset from the kept
    samples) for quarter folds. Targets are divided by ``scale``. ``ks``
    overrides the held-out loops of the rule (``[]``: quarter folds).
    ``blocks > 1`` (rule 5): the mean is taken over each of ``blocks``
    contiguous blocks of the held-out loop (``max(1, blocks // 4)`` of a
    held-out quarter) instead, one row per fold and block, fold-major.
    ``weights_out`` (a list; loop folds only) receives, per fold, the
    weights of every ``lam`` (array ``(len(lams), unknowns)``, in units of
    ``scale``), so a caller can reuse a fold's fit instead of repeating it.
    """
    if ks is None:
        ks, _ = loop_folds(loops, "select", select)
    errs = []
    if ks:
        for k in ks:
            tr = [j for j in range(len(loops)) if j != k]
            groups, Xm, ym, om, rw, Xc, yc = system([loops[j] for j in tr], [Xs[j] for j in tr], offsets,
                                                     loop_weights=loop_weights, scale=scale)
            y = loops[k].y / scale
            ws = penalty_path(Xc, yc, rw, P, lams)
            rows = [loop_block_errors(y, Xs[k] @ w, blocks) for w in ws]
            errs.extend(np.asarray(rows).T.tolist())
            if weights_out is not None:
                weights_out.append(np.asarray(ws))
    else:
        for k, lp, held, keep in quarter_folds(loops):
            groups, Xm, ym, om, rw, Xc, yc = system(loops, Xs, offsets, keep, loop_weights=loop_weights,
                                                     scale=scale)
            y = lp.y / scale
            span2 = np.ptp(y) ** 2
            rows = []
            for w in penalty_path(Xc, yc, rw, P, lams):
                off = offsets_of(w, groups, Xm, ym, om, rw, len(loops))
                rows.append(_blocks((Xs[k][held] @ w + off[k] - y[held]) ** 2 / span2, max(1, blocks // 4)))
            errs.extend(np.asarray(rows).T.tolist())
    return np.asarray(errs)


def baseline_scores(loops, Xr, n, offsets, ks, blocks=1) -> np.ndarray:
    """Block errors, shape (folds * blocks,), of the authors' ridge (relay design ``Xr``, lam 0.1) on the folds ``ks``.

    The same folds and block errors as :func:`prior_scores` (``ks = []``: quarter folds).
    """
    from .solvers import fit

    errs = []
    if ks:
        for k in ks:
            tr = [j for j in range(len(loops)) if j != k]
            w, _, _ = fit([loops[j] for j in tr], [Xr[j] for j in tr], n, 1.0, "ridge", BASELINE_LAM, None, offsets)
            errs.extend(loop_block_errors(loops[k].y, Xr[k] @ w, blocks))
    else:
        for k, lp, held, keep in quarter_folds(loops):
            w, off, _ = fit(loops, Xr, n, 1.0, "ridge", BASELINE_LAM, None, offsets, keep)
            errs.extend(_blocks((Xr[k][held] @ w + off[k] - lp.y[held]) ** 2 / np.ptp(lp.y) ** 2,
                                max(1, blocks // 4)))
    return np.asarray(errs)


#: Scores within this relative distance of the lowest are a tie, broken towards the larger weight. The
#: scores' rounding spread (one run against another, or last-bit changes of the penalty) reaches 2e-5 at
#: the smallest weights on the shared loops; the spread of a score over its blocks is about 1e-2.
TIE_RTOL = 1e-4


def lowest(e) -> int:
    """Index of the lowest score in ``e`` (over ascending weights), ties going to the largest weight.

    Scores within ``TIE_RTOL`` (relative) of the lowest count as equal: on a
    flat stretch of the curve (weights too small to change the held-out fit)
    a plain argmin is decided by rounding, and the fits along the stretch
    can differ off the scored loops by orders of magnitude. The largest
    tied weight is the most regularised of the equally good fits.
    """
    e = np.asarray(e, dtype=np.float64)
    if e.ndim != 1 or e.size == 0 or not np.all(np.isfinite(e)):
        raise ArithmeticError(f"scores must be a finite non-empty vector, got {e!r}")
    return int(np.flatnonzero(e <= e.min() + TIE_RTOL * abs(e.min()))[-1])


def one_se_step(E: np.ndarray, best: int) -> int:
    """Rule 6: from column ``best`` of the block errors ``E`` (blocks, lams), walk up while within one SE.

    A step to column ``c`` is allowed when ``mean(d) <= sd(d) / sqrt(N)``
    with ``d = E[:, c] - E[:, best]`` over the ``N`` blocks; returns the last
    column reached (``best`` itself if the first step fails or ``N < 2``).
    """
    E = np.asarray(E, dtype=np.float64)
    N = E.shape[0]
    c = best
    if N < 2:
        return c
    while c + 1 < E.shape[1]:
        d = E[:, c + 1] - E[:, best]
        if d.mean() > d.std(ddof=1) / np.sqrt(N):
            break
        c += 1
    return c


def summarize(folds: list, kind: str) -> dict:
    """Mean, spread and per-fold records of a held-out validation (``rms_nm``, ``span_nm``, ``rms_pct``)."""
    pct = np.array([f["rms_pct"] for f in folds])
    nm = np.array([f["rms_nm"] for f in folds])
    return {"kind": kind, "folds": folds, "n_folds": len(folds),
            "mean_rms_nm": float(nm.mean()), "mean_pct": float(pct.mean()),
            "sd_pct": float(pct.std(ddof=1)) if pct.size > 1 else float("nan"),
            "min_pct": float(pct.min()), "max_pct": float(pct.max())}
