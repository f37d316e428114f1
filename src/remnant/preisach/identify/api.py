"""Public API: :func:`identify`, :func:`predict`, :func:`cross_validate` and their results (see the package doc)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..._blas import one_blas_thread
from ...errors import InputError
from ..material import Material
from .cv import (
    BASELINE_LAM,
    baseline_scores,
    between_folds,
    loop_block_errors,
    loop_folds,
    lowest,
    one_se_step,
    prior_scores,
    quarter_folds,
    summarize,
)
from .design import DESIGNS, _grid, design_matrix
from .loops import Loop, _as_loop
from .solvers import E_PRIORS, PRIORS, _merge_columns, fit, penalty, structure

METHODS = ("auto", "smooth", "ridge", "lstsq", "nnls", "bounded")
#: Candidate prior weights of the ``auto`` method (dimensionless, see the package doc): quarter decades 1e-12 .. 1.
AUTO_LAMS = tuple(float(v) for v in 10.0 ** np.arange(-12.0, 0.01, 0.25))
#: Candidate weights of the Everett priors ``E_PRIORS`` (round 6, dimensionless): quarter decades 1e-12 .. 1e2.
E_LAMS = tuple(float(v) for v in 10.0 ** np.arange(-12.0, 2.01, 0.25))
#: Hand-picked gradient weight of the ``smooth`` method (nm^2 of misfit per unit of
#: ``int |grad rho|^2``, rho in nm/V^2), chosen after looking at held-out loops. Kept for reference.
SMOOTH_LAM = 1e10
#: Candidates for ``lam="cv"`` with the ``smooth`` method: quarter decades 1e8 .. 1e12 (dimensional, nm and V).
SMOOTH_GRID = tuple(float(v) for v in 10.0 ** np.arange(8.0, 12.01, 0.25))
#: Candidates for ``lam="cv"`` with the ``ridge`` method.
RIDGE_GRID = tuple(float(v) for v in 10.0 ** np.arange(-3, 4))
#: Blocks each held-out loop is cut into for the spread of a score (rule 5).
SCORE_BLOCKS = 8
#: The rules of ``auto`` by evaluation round (README): selection folds (rule 4), choice (rule 6), and
#: whether the authors' ridge is a candidate (rule 3), the blend (rule 6), the Everett priors
#: (rule 3, round 6) and whether the stack weighs each selection fold relative to its best member (round 10).
ROUNDS = {
    "round2": dict(folds="between", choice="min", baseline=False, blend=False, everett=False, relative=False),
    "round3": dict(folds="between", choice="1se", baseline=False, blend=False, everett=False, relative=False),
    "round4": dict(folds="inside", choice="min", baseline=True, blend=False, everett=False, relative=False),
    "round5": dict(folds="inside", choice="min", baseline=False, blend=True, everett=False, relative=False),
    "round6": dict(folds="inside", choice="min", baseline=False, blend=True, everett=True, relative=False),
    "round7": dict(folds="inside", choice="stack", baseline=False, blend=False, everett=True, relative=False),
    "round8": dict(folds="inside", choice="stack1se", baseline=False, blend=False, everett=True, relative=False),
    "round9": dict(folds="inside", choice="stack2se", baseline=False, blend=False, everett=True, relative=False),
    "round10": dict(folds="inside", choice="stack", baseline=False, blend=False, everett=True, relative=True),
}
#: The stacking choices of rule 6 (rounds 7-10): a member enters the stack unless it is worse than the best by more
#: than this many standard errors (None: every member enters).
STACK_SE = {"stack": None, "stack1se": 1.0, "stack2se": 2.0}
#: The default rules of ``auto``: round 7 (the stack) since it met its adoption criterion (README); before, round 5.
DEFAULT_RULES = "round7"
#: Candidate shares ``t`` of the prior fit in the round-5 blend with the authors' ridge on the cells (rule 6).
BLENDS = tuple(round(0.1 * i, 1) for i in range(11))
#: The name of the authors' ridge among the candidates of ``auto`` (``result.prior``).
BASELINE = "baseline"
#: The name of the authors' ridge on the engine's cells among the members of the round-7 stack (``result.stack``).
CELL_RIDGE = "authors-ridge-cells"
#: Stack weights below this share are dropped and the rest renormalised (round 7, rule 6).
STACK_MIN = 1e-6

LoopLike = str | Path | Loop | tuple


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------
@dataclass
class LoopFit:
    """One loop's measured and fitted curves (``fitted`` includes the loop's offset)."""

    name: str
    u: np.ndarray
    y: np.ndarray
    fitted: np.ndarray
    offset: float

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean((self.fitted - self.y) ** 2)))

    @property
    def span(self) -> float:
        return float(np.ptp(self.y))

    @property
    def rms_pct(self) -> float:
        return 100.0 * self.rms / self.span if self.span > 0 else float("nan")

    def to_dict(self) -> dict:
        return {"name": self.name, "samples": int(self.u.size), "rms_nm": self.rms, "span_nm": self.span,
                "rms_pct": self.rms_pct, "offset_nm": self.offset}


@dataclass
class IdentificationResult:
    """What :func:`identify` found.

    Attributes
    ----------
    material : Material
        The identified weights (output units of the loops, nm; input V).
    offset : ndarray, shape (loops,)
        The output offset of every loop: ``y = P(u) + offset``.
    rms, span, rms_pct : float
        RMS error of the fit over all samples (nm), the largest loop span
        (nm), and their ratio in %: how well the *training* loops are fitted.
    condition : float
        ``sigma_max / sigma_r`` of the merged design (offsets projected out)
        over its rank-``r`` part.
    rank, unknowns : int
        Numerical rank of the merged design, and its number of merged
        columns (groups of cells the data cannot tell apart): the data fix
        ``rank`` combinations of the ``unknowns``; the prior (or ridge) sets
        the rest.
    identifiable : ndarray of bool, shape (n, n)
        Weights fixed by the data alone (a column of its own, outside the
        null space of the merged design); False in the upper triangle. With
        loops that do not cross, few or none are.
    method, design, lam, levels, prior :
        How the fit was made (``lam`` is the value used, after
        cross-validation; ``prior`` the density prior of ``auto``/``smooth``).
    loops : list of LoopFit
        Per-loop curves and errors of the fit.
    cv_scores : dict
        ``lam -> CV RMS %`` of the chosen prior when ``lam="cv"``, else empty.
    prior_scores : dict
        ``auto``: ``prior -> (best lam, its CV RMS %)``.
    validation : dict
        The uncertainty of the fit: the held-out error of the whole procedure
        (every setting chosen again inside each fold), see :func:`validate`;
        empty when not asked for.
    notes : list of str
        Warnings, e.g. a lam at the edge of its candidate grid.
    blend : float or None
        ``auto`` round 5: the share ``t`` of the prior fit in the material
        ``t * mu_prior + (1 - t) * mu_ridge`` (the authors' ridge on the
        cells); None for the other rules and methods.
    stack : dict or None
        ``auto`` round 7: ``member -> (lam, a)``, the material being
        ``sum_m a_m * mu_m`` (``a_m >= 0``, ``sum a_m = 1``; members: every
        prior at its lowest-score lam and ``CELL_RIDGE``, the authors' ridge
        on the cells at lam 0.1); only members with ``a_m > 0``. ``prior``
        and ``lam`` are then the lowest-score prior's. None otherwise.
    """

    material: Material
    offset: np.ndarray
    rms: float
    span: float
    rms_pct: float
    condition: float
    rank: int
    unknowns: int
    identifiable: np.ndarray
    method: str
    design: str
    lam: float | None
    levels: int
    loops: list
    cv_scores: dict = field(default_factory=dict)
    prior: str | None = None
    prior_scores: dict = field(default_factory=dict)
    validation: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    blend: float | None = None
    stack: dict | None = None

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``--json`` output of ``remnant identify``)."""
        return {
            "method": self.method, "prior": self.prior, "design": self.design, "levels": self.levels,
            "lam": self.lam, "lam_units": _lam_units(self), "u_min": self.material.u_min, "u_max": self.material.u_max,
            "rms_nm": self.rms, "span_nm": self.span, "rms_pct": self.rms_pct,
            "condition": self.condition if np.isfinite(self.condition) else None,
            "rank": self.rank, "unknowns": self.unknowns,
            "offset_nm": [float(c) for c in self.offset],
            "loops": [lf.to_dict() for lf in self.loops],
            **({"cv_scores": {f"{k:g}": v for k, v in self.cv_scores.items()}} if self.cv_scores else {}),
            **({"prior_scores": {k: {"lam": v[0], "cv_rms_pct": v[1]} for k, v in self.prior_scores.items()}}
               if self.prior_scores else {}),
            **({"validation": self.validation} if self.validation else {}),
            **({"blend": self.blend} if self.blend is not None else {}),
            **({"stack": {k: {"lam": v[0], "weight": v[1]} for k, v in self.stack.items()}}
               if self.stack is not None else {}),
            "notes": list(self.notes),
        }


def _lam_units(res) -> str:
    from .report import lam_units

    return lam_units(res)


# ---------------------------------------------------------------------------
# identify
# ---------------------------------------------------------------------------
def _check_method(method, lam, design, prior):
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if design not in DESIGNS:
        raise InputError(f"design must be one of {DESIGNS}, got {design!r}")
    if method in ("smooth", "auto") and design != "cell":
        raise InputError(f"the {method} method works on the engine's cells: use design='cell'")
    if prior is not None:
        if method != "auto":
            raise InputError("prior applies to the auto method only")
        if prior not in PRIORS + E_PRIORS:
            raise InputError(f"prior must be one of {', '.join(PRIORS + E_PRIORS)}, got {prior!r}")
    if lam is None:
        lam = "cv" if method in ("smooth", "auto") else 0.1
    if isinstance(lam, str):
        if lam != "cv":
            raise InputError(f"lam must be a number or 'cv', got {lam!r}")
        if method not in ("auto", "smooth", "ridge"):
            raise InputError("lam='cv' applies to the auto, smooth and ridge methods only")
    else:
        try:
            lam = float(lam)
        except (TypeError, ValueError):
            raise InputError(f"lam must be a number or 'cv', got {lam!r}") from None
        if not (np.isfinite(lam) and lam >= 0):
            raise InputError(f"lam must be finite and >= 0, got {lam}")
        if method in ("smooth", "auto") and not lam > 0:
            raise InputError(f"the {method} method needs lam > 0, got {lam:g}")
    return lam


def _prepare(loops, levels, grid, design):
    if isinstance(loops, (str, Path, Loop)):
        loops = [loops]
    loops = [_as_loop(lp, k) for k, lp in enumerate(loops)]
    if not loops:
        raise InputError("give at least one loop")
    if isinstance(levels, bool) or int(levels) != levels or levels < 2:
        raise InputError(f"levels must be an integer >= 2, got {levels!r}")
    lo, hi = _grid(loops, grid)
    Xs = [design_matrix(lp.u, (lo, hi), int(levels), design) for lp in loops]
    return loops, lo, hi, Xs


def _select_auto(loops, Xs, n, offsets, scale, priors, rules=None, Xr=None):
    """(prior, lam, cv_scores of that prior, {prior: (lam, score)}, notes, blend, stack) by rules 3-6.

    ``Xr`` (relay designs) is needed when the round has the ``baseline``
    candidate; ``blend`` is the share ``t`` of the prior fit (round 5), else
    None; ``stack`` is ``{member: (lam, a)}`` (round 7), else None.
    """
    rule = ROUNDS[rules or DEFAULT_RULES]
    ks, _ = loop_folds(loops, "select", rule["folds"])
    best = None
    per_prior = {}
    stacking = rule["choice"] in STACK_SE
    fold_w = {}  # stacking: each prior's fold fits at its chosen lam, reused by _stack_choice
    for pr in priors:
        lams = E_LAMS if pr in E_PRIORS else AUTO_LAMS
        ws = [] if stacking else None
        E = prior_scores(loops, Xs, penalty(n, 2.0 / n, pr), lams, offsets, scale, ks=ks, blocks=SCORE_BLOCKS,
                         weights_out=ws)
        e = E.mean(axis=0)
        c = lowest(e)
        per_prior[pr] = (lams[c], float(100.0 * np.sqrt(e[c])))
        if stacking and ks:
            fold_w[pr] = [W[c] * scale for W in ws]
        if best is None or e[c] < best[0]:
            best = (float(e[c]), pr, c, e, E)
    _, pr, c, e, E = best
    lams = E_LAMS if pr in E_PRIORS else AUTO_LAMS
    notes = []
    if rule["baseline"] and Xr is not None:
        eb = float(baseline_scores(loops, Xr, n, offsets, ks, SCORE_BLOCKS).mean())
        per_prior[BASELINE] = (BASELINE_LAM, float(100.0 * np.sqrt(eb)))
        if eb < e[c]:
            notes.append(f"the authors' ridge (relay design, lam {BASELINE_LAM:g}) scored best in the "
                         f"cross-validation: {100.0 * np.sqrt(eb):.2f} against {100.0 * np.sqrt(e[c]):.2f} % of span")
            return BASELINE, BASELINE_LAM, {}, per_prior, notes, None, None
    if rule["choice"] == "1se":
        c1 = one_se_step(E, c)
        if c1 != c:
            notes.append(f"one-standard-error rule: lam {lams[c1]:g} instead of the lowest score's "
                         f"{lams[c]:g} (CV {100.0 * np.sqrt(e[c1]):.2f} against "
                         f"{100.0 * np.sqrt(e[c]):.2f} % of span)")
        c = c1
    if c in (0, len(lams) - 1):
        notes.append(f"the chosen lam {lams[c]:g} is at the edge of the candidate grid")
    scores = {v: float(100.0 * np.sqrt(e[i])) for i, v in enumerate(lams)}
    blend = stack = None
    if stacking:
        stack = _stack_choice(loops, Xs, n, offsets, scale, {p: v[0] for p, v in per_prior.items()}, ks, pr,
                              se=STACK_SE[rule["choice"]], fold_w=fold_w, relative=rule["relative"])
        notes.append("stack of " + " + ".join(f"{a:.3g} x {m}" for m, (_, a) in stack.items())
                     + " (weights from the held-out loops of the selection folds)")
    if rule["blend"]:
        blend, eb = _blend_choice(loops, Xs, n, offsets, scale, pr, lams[c], ks)
        if eb is not None:
            notes.append(f"blend with the authors' ridge on the cells: t = {blend:g} of the prior fit, CV "
                         f"{100.0 * np.sqrt(eb[BLENDS.index(blend)]):.2f} % of span (t = 1: "
                         f"{100.0 * np.sqrt(eb[-1]):.2f} %, t = 0: {100.0 * np.sqrt(eb[0]):.2f} %)")
    return pr, lams[c], scores, per_prior, notes, blend, stack


def _member_weights(loops, Xs, n, offsets, scale, member, lam):
    """Cell weights (nm) of one stack member fitted on ``loops``: a prior of ``auto`` or ``CELL_RIDGE``."""
    if member == CELL_RIDGE:
        return fit(loops, Xs, n, 1.0, "ridge", BASELINE_LAM, None, offsets)[0]
    return fit(loops, Xs, n, 2.0 / n, "auto", lam, None, offsets, prior=member, loop_weights=True, scale=scale)[0]


def _stack_weights(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``a >= 0``, ``sum a = 1`` minimising ``|P a - y|^2`` (NNLS with the sum as a heavy extra row, renormalised).

    Shares below ``STACK_MIN`` are dropped and the rest renormalised.
    """
    from scipy.optimize import nnls

    heavy = 1e4 * max(1.0, float(np.abs(P).max()) * np.sqrt(P.shape[0]))
    A = np.vstack([P, np.full((1, P.shape[1]), heavy)])
    a, _ = nnls(A, np.append(y, heavy), maxiter=50 * P.shape[1])
    if not a.sum() > 0:
        raise ArithmeticError("stack weights: no solution")
    a = a / a.sum()
    a[a < STACK_MIN] = 0.0
    return a / a.sum()


def _stack_members(lams: dict) -> tuple[list, dict]:
    """The members of the round-7 stack and their weights: each prior at its ``lams`` entry, then ``CELL_RIDGE``."""
    return list(lams) + [CELL_RIDGE], {**lams, CELL_RIDGE: BASELINE_LAM}


def _fold_predictions(loops, Xs, n, offsets, scale, mlam: dict, ks, fold_w=None) -> list:
    """Per selection fold ``k`` of ``ks``: ``(P, y)``, every member of ``mlam`` fitted without loop ``k``.

    ``P[:, m]`` (samples, members) is member ``m``'s prediction of loop ``k``
    (nm), ``y`` the loop's measured output. ``fold_w`` maps a member to its
    weights on each fold (nm), fitted already; the others are fitted here.
    """
    fold_w = fold_w or {}
    out = []
    for i, k in enumerate(ks):
        tr = [j for j in range(len(loops)) if j != k]
        TL, TX = [loops[j] for j in tr], [Xs[j] for j in tr]
        P = np.column_stack([Xs[k] @ (fold_w[m][i] if m in fold_w else
                                      _member_weights(TL, TX, n, offsets, scale, m, lam)) for m, lam in mlam.items()])
        out.append((P, loops[k].y))
    return out


def _stack_rows(P: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One fold's stacking rows: prediction and output centred and divided by ``span sqrt(samples)``.

    ``|_stack_rows(P, y)[0] @ a - _stack_rows(P, y)[1]|^2`` is rule 5's
    ``mean (r - mean r)^2 / span^2`` of the mix ``P a`` (the held-out loop's
    offset its least-squares one).
    """
    s = 1.0 / (np.ptp(y) * np.sqrt(y.size))
    return (P - P.mean(axis=0)) * s, (y - y.mean()) * s


def _stack_choice(loops, Xs, n, offsets, scale, lams, ks, best, se=None, fold_w=None, relative=False):
    """Rule 6 (round 7): ``{member: (lam, a)}`` over the priors at their lowest-score ``lams`` and ``CELL_RIDGE``.

    On each selection fold ``k`` every member is fitted on the fold's
    training loops and predicts loop ``k``; the shares ``a`` minimise the sum
    over folds of ``mean_t (r - mean r)^2 / span^2`` of the stacked
    prediction (each held-out loop's offset its least-squares one, each fold
    weighing 1). No folds (one loop): ``{best: (lam, 1)}``.

    ``se`` (round 8: 1, round 9: 2): only the members within ``se`` standard
    errors of the best member enter the stack (:func:`_within_se` on their
    block errors from the same fold predictions). ``fold_w`` maps a member to its
    weights on each fold of ``ks`` (nm), fitted already; the others are fitted here.

    ``relative`` (round 10): fold ``k`` weighs ``1 / min_m e_km`` instead of 1,
    ``e_km`` the same error of member ``m`` alone on that fold, so the shares
    minimise ``sum_k e_k(a) / min_m e_km``: every fold counts by how much the
    mix loses against the best single member there, and a fold that every
    member predicts badly (an extrapolation) no longer sets the shares alone.
    """
    members, mlam = _stack_members(lams)
    if not ks:
        return {best: (lams[best], 1.0)}
    rows, rhs, blocks = [], [], []
    for P, y in _fold_predictions(loops, Xs, n, offsets, scale, mlam, ks, fold_w):
        Pk, yk = _stack_rows(P, y)
        if relative:
            Pk, yk = _relative_fold(Pk, yk)
        rows.append(Pk)
        rhs.append(yk)
        if se is not None:
            blocks.append(np.array([loop_block_errors(y, P[:, j], SCORE_BLOCKS) for j in range(len(members))]).T)
    P, y = np.vstack(rows), np.concatenate(rhs)
    keep = _within_se(np.vstack(blocks), se) if se is not None else np.ones(len(members), dtype=bool)
    a = np.zeros(len(members))
    a[keep] = _stack_weights(P[:, keep], y)
    return {m: (float(mlam[m]), float(a[i])) for i, m in enumerate(members) if a[i] > 0}


#: Round 10: the least best-member error a fold is weighed by (squared, in spans: an RMS of 1e-12 of the span,
#: about the rounding of the predictions; noiseless test loops are predicted to 1e-11), so that a fold some
#: member predicts exactly gets a large, finite weight.
RELATIVE_FLOOR = 1e-24


def _relative_fold(Pk: np.ndarray, yk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Round 10: one fold's stacking rows ``(Pk, yk)`` divided by ``sqrt(max(min_m |Pk[:, m] - yk|^2, floor))``.

    After it, the best single member's error on the fold is 1 (``RELATIVE_FLOOR``
    bounds the weight of a fold some member predicts exactly).
    """
    e = float(np.min(np.sum((Pk - yk[:, None]) ** 2, axis=0)))
    if not np.isfinite(e):
        raise ArithmeticError("stack weights: a member's prediction of a selection fold is not finite")
    e = max(e, RELATIVE_FLOOR)
    return Pk / np.sqrt(e), yk / np.sqrt(e)


def _within_se(E: np.ndarray, se: float = 1.0) -> np.ndarray:
    """Rounds 8-9: the columns of the block errors ``E`` (blocks, members) within ``se`` SEs of the lowest mean.

    Member ``m`` is kept when ``mean(d) <= se * sd(d) / sqrt(N)`` for the
    paired differences ``d = E[:, m] - E[:, best]`` over the ``N`` blocks
    (the best is always kept; with ``N < 2`` only the best). Round 8 has
    ``se = 1``, round 9 ``se = 2``.
    """
    if not se > 0:
        raise InputError(f"se must be > 0, got {se!r}")
    E = np.asarray(E, dtype=np.float64)
    b = int(np.argmin(E.mean(axis=0)))
    keep = np.zeros(E.shape[1], dtype=bool)
    keep[b] = True
    N = E.shape[0]
    if N < 2:
        return keep
    for m in range(E.shape[1]):
        d = E[:, m] - E[:, b]
        keep[m] |= bool(d.mean() <= se * d.std(ddof=1) / np.sqrt(N))
    return keep


def _ls_offsets(loops, Xs, w, offsets) -> np.ndarray:
    """Each loop's least-squares offset for the weights ``w`` (``offsets="shared"``: their mean for all)."""
    means = np.array([float(np.mean(lp.y - X @ w)) for lp, X in zip(loops, Xs, strict=True)])
    return means if offsets == "loop" else np.full(len(loops), means.mean())


def _blend_choice(loops, Xs, n, offsets, scale, pr, lam, ks):
    """Rule 6 (round 5): ``(t, scores)`` of ``t A + (1 - t) R`` on the folds ``ks`` (none: ``(1.0, None)``)."""
    if not ks:
        return 1.0, None
    E = []
    for k in ks:
        tr = [j for j in range(len(loops)) if j != k]
        TL, TX = [loops[j] for j in tr], [Xs[j] for j in tr]
        wA, _, _ = fit(TL, TX, n, 2.0 / n, "auto", lam, None, offsets, prior=pr, loop_weights=True, scale=scale)
        wR, _, _ = fit(TL, TX, n, 1.0, "ridge", BASELINE_LAM, None, offsets)
        pA, pR = Xs[k] @ wA, Xs[k] @ wR
        rows = [loop_block_errors(loops[k].y, t * pA + (1.0 - t) * pR, SCORE_BLOCKS) for t in BLENDS]
        E.extend(np.asarray(rows).T.tolist())
    e = np.asarray(E).mean(axis=0)
    best = max(i for i in range(len(BLENDS)) if e[i] <= e.min())  # ties to the larger t
    return BLENDS[best], e


@one_blas_thread
def identify(loops: LoopLike | Sequence[LoopLike], levels: int = 64, method: str = "auto",
             lam=None, grid=None, design: str = "cell", bounds=None, offsets: str = "loop",
             name: str = "", prior: str | None = None, uncertainty: bool = True,
             rules: str | None = None, progress=None) -> IdentificationResult:
    """Identify Preisach weights from measured periodic loops (see the package doc).

    Parameters
    ----------
    loops : path, Loop, (u, y) pair, or a sequence of them
        One period each.
    levels : int
        Cells per axis, ``n``.
    method : {"auto", "smooth", "ridge", "lstsq", "nnls", "bounded"}
    lam : float or "cv", optional
        The prior's weight (``auto``: dimensionless, default ``"cv"``;
        ``smooth``: dimensional, default ``"cv"``) or the ridge weight
        (``ridge``, default 0.1). ``"cv"`` chooses it from these loops only.
    grid : None, "symmetric" or (u_min, u_max)
        Input range of the material; default the data range.
    design : {"cell", "relay"}
    bounds : (lo, hi), optional
        Weight bounds of ``bounded`` (default ``+-span/2``).
    offsets : {"loop", "shared"}
        One free output offset per loop, or one for all.
    name : str
        Name of the material.
    prior : {"grad", "curv", "ridge", "egrad", "ecurv"}, optional
        ``auto`` only: fix the prior instead of choosing it (its lam is still chosen by
        cross-validation). Round 7 then stacks that one prior fit with the authors' ridge on the
        cells, and round 5 blends the two; in round 4 the authors' ridge on relays is no candidate.
    uncertainty : bool
        Also estimate the held-out error of the whole procedure (see
        :func:`validate`); stored in ``result.validation``.
    rules : {"round7", "round10", "round9", "round8", "round6", "round5", "round4", "round3", "round2"}, optional
        ``auto`` with ``lam="cv"``: the selection rules of an evaluation
        round (``ROUNDS``; README, "Identification"); default
        ``DEFAULT_RULES``, the current one; the others reproduce earlier
        tables.
    progress : callable, optional
        Called with one line of text at the start of every long stage (the
        choice of the setting, each fold of the held-out validation).

    Raises
    ------
    ValueError
        On a bad loop (file, line, column named), a loop outside ``grid`` or
        bad options.
    """
    lam_arg, bounds_arg = lam, bounds
    lam = _check_method(method, lam, design, prior)
    if offsets not in ("loop", "shared"):
        raise InputError(f"offsets must be 'loop' or 'shared', got {offsets!r}")
    rules = rules or DEFAULT_RULES
    if rules not in ROUNDS:
        raise InputError(f"rules must be one of {', '.join(ROUNDS)}, got {rules!r}")
    loops, lo, hi, Xs = _prepare(loops, levels, grid, design)
    n = int(levels)
    span = max(lp.span for lp in loops)
    if method == "bounded":
        if bounds is None:
            bounds = (-span / 2, span / 2)
        try:
            bl, bh = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise InputError(f"bounds must be a pair (lo, hi), got {bounds!r}") from None
        if not bl < bh:
            raise InputError(f"bounds need lo < hi, got ({bl:g}, {bh:g})")
        bounds = (bl, bh)
    cv_scores, per_prior, notes = {}, {}, []
    fit_design = design
    blend = stack = None
    used_prior = None
    if method == "auto":
        scale = span if span > 0 else 1.0
        du, lw = 2.0 / n, True
        if lam == "cv":
            if progress:
                progress(f"choosing the setting from {len(loops)} loop(s) (rules {rules})")
            Xr = None
            if ROUNDS[rules]["baseline"] and not prior:
                Xr = [design_matrix(lp.u, (lo, hi), n, "relay") for lp in loops]
            used_prior, lam, cv_scores, per_prior, notes, blend, stack = _select_auto(
                loops, Xs, n, offsets, scale,
                (prior,) if prior else PRIORS + (E_PRIORS if ROUNDS[rules]["everett"] else ()), rules, Xr)
            if used_prior == BASELINE:  # the authors' ridge won the inner cross-validation
                Xs, fit_design, scale, du, lw = Xr, "relay", 1.0, 1.0, False
        else:
            used_prior = prior or "grad"
    else:
        scale, du, lw = 1.0, (hi - lo) / n, False
        if method == "smooth":
            used_prior = "grad"
        if lam == "cv" and method == "smooth":
            ks = list(range(len(loops))) if len(loops) >= 2 else []
            e = prior_scores(loops, Xs, penalty(n, du, "grad"), SMOOTH_GRID, offsets, 1.0, False, ks)
            cv_scores = {v: float(100.0 * np.sqrt(e[:, c].mean())) for c, v in enumerate(SMOOTH_GRID)}
            if ks:  # the geometric mean of the per-fold optima (the rule of the first identification work)
                lam = float(10.0 ** np.mean(np.log10([SMOOTH_GRID[lowest(r)] for r in e])))
            else:
                lam = SMOOTH_GRID[lowest(e.mean(axis=0))]
        elif lam == "cv":  # ridge: leave-one-quarter-out
            for v in RIDGE_GRID:
                errs = []
                for k, lp, held, keep in quarter_folds(loops):
                    w, off, _ = fit(loops, Xs, n, du, method, v, bounds, offsets, keep)
                    errs.append(np.mean((Xs[k][held] @ w + off[k] - lp.y[held]) ** 2) / lp.span**2)
                cv_scores[v] = float(100.0 * np.sqrt(np.mean(errs)))
            lam = RIDGE_GRID[lowest([cv_scores[v] ** 2 for v in RIDGE_GRID])]
    fit_method = "ridge" if used_prior == BASELINE else method
    w, off, (Xc, rw, labels, first) = fit(loops, Xs, n, du, fit_method, lam, bounds, offsets,
                                          prior=used_prior or "grad", loop_weights=lw, scale=scale)
    if blend is not None and blend < 1.0:  # round 5: t A + (1 - t) R, offsets again least squares
        wR = fit(loops, Xs, n, 1.0, "ridge", BASELINE_LAM, None, offsets)[0]
        w = blend * w + (1.0 - blend) * wR
        off = _ls_offsets(loops, Xs, w, offsets)
    if stack is not None and stack != {used_prior: (lam, 1.0)}:  # round 7: sum_m a_m mu_m
        w = sum(a * (w if (m == used_prior and ml == lam) else _member_weights(loops, Xs, n, offsets, scale, m, ml))
                for m, (ml, a) in stack.items())
        off = _ls_offsets(loops, Xs, w, offsets)
    if labels is None:
        first, labels = _merge_columns(Xc)
    cond, rank, ident = structure(Xc, rw, labels, first)
    mu = np.zeros((n, n))
    ii, jj = np.tril_indices(n)
    mu[ii, jj] = w
    idm = np.zeros((n, n), dtype=bool)
    idm[ii, jj] = ident
    fits = [LoopFit(name=lp.name, u=lp.u, y=lp.y, fitted=X @ w + off[k], offset=float(off[k]))
            for k, (lp, X) in enumerate(zip(loops, Xs, strict=True))]
    r2 = np.concatenate([(f.fitted - f.y) ** 2 for f in fits])
    rms = float(np.sqrt(r2.mean()))
    res = IdentificationResult(
        material=Material.from_weights(mu, lo, hi, name=name), offset=off, rms=rms, span=span,
        rms_pct=100.0 * rms / span if span > 0 else float("nan"), condition=cond, rank=rank,
        unknowns=int(first.size), identifiable=idm, method=method, design=fit_design,
        lam=None if method in ("lstsq", "nnls", "bounded") else float(lam), levels=n, loops=fits,
        cv_scores=cv_scores, prior=used_prior, prior_scores=per_prior, notes=notes, blend=blend, stack=stack)
    if uncertainty:
        res.validation = validate(loops, levels=n, method=method, lam=lam_arg, grid=(lo, hi), design=design,
                                  bounds=bounds_arg, offsets=offsets, prior=prior, _fitted=res, rules=rules,
                                  progress=progress)
    return res


@one_blas_thread
def predict(result: IdentificationResult, loop: LoopLike) -> LoopFit:
    """Periodic steady-state prediction of ``loop`` by an identified material.

    The loop's own zero is arbitrary, so its offset is the least-squares one
    (the mean residual): one number taken from the held-out data, the same for
    every method. The prediction uses the fit's design (``cell`` is the
    engine); inputs beyond the material's range saturate, as in the engine.
    """
    lp = _as_loop(loop, 0)
    m = result.material
    X = design_matrix(lp.u, (m.u_min, m.u_max), m.n, result.design)
    ii, jj = np.tril_indices(m.n)
    pr = X @ m.mu[ii, jj]
    off = float(np.mean(lp.y - pr))
    return LoopFit(name=lp.name, u=lp.u, y=lp.y, fitted=pr + off, offset=off)


def validate(loops, levels=64, method="auto", lam=None, grid=None, design="cell", bounds=None, offsets="loop",
             prior=None, _fitted=None, rules=None, progress=None) -> dict:
    """Held-out error of the whole identification procedure on ``loops``: the uncertainty of a fit.

    Two or more loops: the fold rule (:func:`remnant.preisach.identify.cv.loop_folds`);
    every fold runs :func:`identify` on its training loops with the same
    options, so ``lam="cv"`` and the prior are chosen again inside the fold
    (nested cross-validation), and predicts the held-out loop. One loop: each
    quarter period is predicted from the rest by the setting chosen on the
    whole loop (the same folds chose it: optimistic, said so in ``kind``).

    Returns
    -------
    dict
        ``kind``, ``folds`` (``held_out``, ``rms_nm``, ``span_nm``,
        ``rms_pct``), ``n_folds``, ``mean_rms_nm``, ``mean_pct``, ``sd_pct``
        (sample standard deviation over folds), ``min_pct``, ``max_pct``.
    """
    loops = [_as_loop(lp, k) for k, lp in enumerate(loops)]
    lo, hi = _grid(loops, grid)
    ks, kind = loop_folds(loops, "validate")
    between = set(between_folds(loops))
    folds = []
    if ks:
        for i, k in enumerate(ks):
            if progress:
                progress(f"held-out error: fold {i + 1} of {len(ks)}, holding out {Path(str(loops[k].name)).name}")
            train = [lp for j, lp in enumerate(loops) if j != k]
            res = identify(train, levels=levels, method=method, lam=lam, grid=(lo, hi), design=design,
                           bounds=bounds, offsets=offsets, prior=prior, uncertainty=False, rules=rules)
            pf = predict(res, loops[k])
            folds.append({"held_out": loops[k].name, "between": k in between, "rms_nm": pf.rms, "span_nm": pf.span,
                          "rms_pct": pf.rms_pct})
        return summarize(folds, kind + " (nested: every setting chosen again inside each fold)")
    res = _fitted or identify(loops, levels=levels, method=method, lam=lam, grid=(lo, hi), design=design,
                              bounds=bounds, offsets=offsets, prior=prior, uncertainty=False, rules=rules)
    n = res.levels
    base = res.prior == BASELINE  # auto chose the authors' ridge
    Xs = [design_matrix(lp.u, (lo, hi), n, "relay" if base else design) for lp in loops]
    auto = method == "auto" and not base
    scale = res.span if auto and res.span > 0 else 1.0
    du = 2.0 / n if auto else (hi - lo) / n
    b = None
    if method == "bounded":
        b = bounds if bounds is not None else (-res.span / 2, res.span / 2)
    for q, (k, lp, held, keep) in enumerate(quarter_folds(loops)):
        w, off, _ = fit(loops, Xs, n, du, "ridge" if base else method, res.lam if res.lam is not None else 0.0,
                        b, offsets, keep,
                        prior=res.prior or "grad", loop_weights=auto, scale=scale)
        r = Xs[k][held] @ w + off[k] - lp.y[held]
        rms = float(np.sqrt(np.mean(r**2)))
        folds.append({"held_out": f"{lp.name} quarter {q % 4 + 1}", "rms_nm": rms, "span_nm": lp.span,
                      "rms_pct": 100.0 * rms / lp.span})
    return summarize(folds, kind + ("; the setting was chosen on these folds, so this is optimistic"
                                    if lam in (None, "cv") and method in ("auto", "smooth", "ridge") else ""))


@one_blas_thread
def cross_validate(loops: Sequence[LoopLike], levels: int = 64, method: str = "auto", lam=None,
                   grid=None, design: str = "cell", bounds=None, offsets: str = "loop", prior=None,
                   rules: str | None = None) -> list:
    """Fit on all loops but one and predict the held-out one, for every choice of held-out loop.

    The grid is fixed over all folds (``grid=None``: the range of all loops,
    so a held-out loop always lies inside it). ``lam="cv"`` (and the prior of
    ``auto``) is chosen inside each fold from the training loops only.

    Returns
    -------
    list of dict
        ``held_out`` (name), ``inside`` (whether the loop lies inside the
        range of the others), ``rms_nm``, ``span_nm``, ``rms_pct``,
        ``fit_rms_pct`` (training fit), ``lam`` and ``prior`` (the values used).
    """
    from .cv import inside_folds

    loops = [_as_loop(lp, k) for k, lp in enumerate(loops)]
    if len(loops) < 2:
        raise InputError("cross-validation needs at least two loops")
    lo, hi = _grid(loops, grid)
    inside = set(inside_folds(loops))
    out = []
    for k, held in enumerate(loops):
        train = [lp for j, lp in enumerate(loops) if j != k]
        res = identify(train, levels=levels, method=method, lam=lam, grid=(lo, hi), design=design,
                       bounds=bounds, offsets=offsets, prior=prior, uncertainty=False, rules=rules)
        pf = predict(res, held)
        out.append({"held_out": held.name, "inside": k in inside, "rms_nm": pf.rms, "span_nm": pf.span,
                    "rms_pct": pf.rms_pct, "fit_rms_pct": res.rms_pct, "lam": res.lam, "prior": res.prior})
    return out
