"""Preisach weights from measured periodic hysteresis loops (issue 7).

The Preisach output is linear in the weights: ``y(t) = sum_ij mu[i, j] *
phi_ij(t) + c_loop``, where ``phi_ij(t)`` in ``[-1, 1]`` is the state of cell
``(i, j)`` after the input history up to sample ``t``. Stacking ``phi`` over
the samples of every loop gives a design matrix ``X``; the weights solve a
(regularised or constrained) linear least-squares problem.

Loop files
----------
CSV, ``#`` comment lines first, then a header ``voltage_V,displacement_nm``
and one sample per line: exactly one period of a periodic input (the sample
after the last one is the first one again). The displacement zero is
arbitrary, so every loop gets its own, unpenalised output offset ``c_loop``
(``offsets="shared"`` fits one offset for all loops instead).

Design matrix (``design=``)
---------------------------
``"cell"`` (default)
    The engine's own measure: off-diagonal cells spread their weight
    uniformly, diagonal cells hold it on ``alpha = beta``. ``phi_ij(t)`` is
    ``2 * (up fraction of the cell) - 1``, computed exactly from the
    wiping-out staircase and the cell-wise Everett fractions, so the fitted
    output equals :meth:`ActuatorBank.apply` of the identified material at
    *every* input, not only at the grid nodes.
``"relay"``
    One relay per cell at the cell centres (alpha = beta = the centre of the
    cell), as in the Groningen group's code and ``tests/reference.py``:
    relay states at the measured inputs. It equals the engine only at node
    inputs.

Initial state
-------------
The state before a measured period is unknown. Each loop's input is applied
twice from negative saturation and the design is taken from the second
period. For a periodic input this is the periodic steady state exactly: the
first period wipes out every relay whose thresholds lie inside the loop's
input range, and the relays it cannot reach (alpha above the loop's maximum
or beta below its minimum) stay constant over the second period; their
contribution is a constant that the loop's offset absorbs. Those relays are
unidentifiable from that loop and are reported so (see ``identifiable``).

Grid
----
``grid=None`` takes the symmetric range ``+-G`` with ``G`` the largest
``|voltage|`` over the loops rounded up to two significant digits (1596.2 V
-> 1600 V). A given ``grid=(u_min, u_max)`` must contain every sample, or a
``ValueError`` names the file and line.

Merging
-------
Identical rows (repeated cell states in one loop) carry the same equation and
are merged, with weights equal to their multiplicity, so the least-squares
problem is unchanged. Identical columns (cells whose state never differs over
the data) can only be identified through their sum; they are merged into one
unknown and the solution is spread equally over the group (for ridge this is
exactly the full ridge solution, because the penalty of a group of ``k`` is
``lam * g**2 / k``). A weight is *identifiable* when its column is alone in
its group and is not in the span of the other columns (it has no component
in the null space of the merged design).

Methods
-------
``"smooth"`` (default)
    Engine cells, with a smoothness prior on the density
    ``rho = mu / du**2``: ``lam * int |grad rho|^2`` over the off-diagonal
    density, the same weight ``lam * int |rho_d'|^2`` on the line density
    ``rho_d = mu_ii / du`` of the diagonal (the reversible part), and a small
    ``1e-8 * lam * (int rho^2 + int rho_d^2)`` (``SMOOTH_RIDGE``), all
    against the sum of squared residuals (output units squared). The penalties are the
    continuum integrals, so one ``lam`` means the same at any ``levels``.
    ``lam`` defaults to ``"cv"``: chosen from the given (training) loops only.
    With two or more loops, by leave-one-loop-out cross-validation: every
    loop is predicted from the others (its offset the least-squares one) for
    every candidate in ``SMOOTH_GRID``, and ``lam`` is the geometric mean of
    the per-fold optima. (With two loops the folds are the extrapolation
    "small loop -> large loop", which favours a weak prior, and the
    interpolation "large loop -> small loop" from half the data, which
    favours a strong one; the mean in log-lambda splits the two biases.)
    With one loop, by leave-one-quarter-out cross-validation (every quarter
    period held out in turn). ``SMOOTH_LAM`` (1e10) is the old hand-picked
    value, kept for reference: it was chosen by looking at held-out loops.
``"ridge"``
    ``min |y - X mu - c|^2 + lam |mu|^2`` (``lam`` default 0.1): the
    Groningen group's method.
``"lstsq"``
    Plain minimum-norm least squares.
``"nnls"``
    ``mu >= 0`` (``scipy.optimize.nnls``), for classical materials.
``"bounded"``
    ``lo <= mu <= hi`` by ``scipy.optimize.lsq_linear``, for sign-indefinite
    materials; ``bounds=None`` uses ``|mu| <= span / 2`` (a single relay cannot
    move the output by more than the span of the data).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from .._blas import one_blas_thread
from .material import Material

__all__ = [
    "Loop",
    "LoopFit",
    "IdentificationResult",
    "load_loop",
    "design_matrix",
    "identify",
    "cross_validate",
    "METHODS",
    "SMOOTH_LAM",
    "SMOOTH_GRID",
]

METHODS = ("smooth", "ridge", "lstsq", "nnls", "bounded")
DESIGNS = ("cell", "relay")
COLUMNS = ("voltage_V", "displacement_nm")
MIN_SAMPLES = 20
#: Hand-picked gradient weight of the ``smooth`` method (nm^2 of misfit per unit of
#: ``int |grad rho|^2``, rho in nm/V^2), chosen after looking at held-out loops. No
#: longer the default (``lam="cv"`` is); kept for reference and reproducibility.
SMOOTH_LAM = 1e10
#: Candidates for ``lam="cv"`` with the ``smooth`` method: quarter decades 1e8 .. 1e12.
SMOOTH_GRID = tuple(float(v) for v in 10.0 ** np.arange(8.0, 12.01, 0.25))
#: Small ridge on the density in the ``smooth`` method, relative to ``lam``.
SMOOTH_RIDGE = 1e-8
# The loop must close: the voltage gap between the last and first sample at most
# this many median steps, the displacement gap at most this fraction of the span
# (or that many median displacement steps, if larger).
_PERIODIC_STEPS = 3.0
_PERIODIC_SPAN = 0.05


# ---------------------------------------------------------------------------
# Loop files
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Loop:
    """One measured period: input ``u`` (V) and output ``y`` (nm), named for messages."""

    u: np.ndarray
    y: np.ndarray
    name: str = "loop"
    lines: Optional[np.ndarray] = field(default=None, repr=False)  # 1-based file line of each sample

    @property
    def span(self) -> float:
        return float(np.ptp(self.y))

    def line_of(self, k: int) -> str:
        return f"line {int(self.lines[k])}" if self.lines is not None else f"sample {k}"


def _check_loop(loop: Loop) -> Loop:
    name = loop.name
    u, y = loop.u, loop.y
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"{name}: voltage and displacement must be 1-D of equal length, got {u.shape}, {y.shape}")
    if u.size < MIN_SAMPLES:
        raise ValueError(f"{name}: only {u.size} samples; a loop needs at least {MIN_SAMPLES} "
                         "(give one full period of the sweep)")
    for arr, col in ((u, COLUMNS[0]), (y, COLUMNS[1])):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"{name} {loop.line_of(k)}, column {col}: {arr[k]} is not a finite number; "
                             "remove or fill in that sample")
    step = float(np.median(np.abs(np.diff(u))))
    if not step > 0:
        raise ValueError(f"{name}: the voltage does not move; a loop needs a periodic sweep")
    span = float(np.ptp(y))
    gap_u = abs(float(u[-1] - u[0]))
    gap_y = abs(float(y[-1] - y[0]))
    step_y = float(np.median(np.abs(np.diff(y))))
    tol_y = max(_PERIODIC_SPAN * span, _PERIODIC_STEPS * step_y)
    if gap_u > _PERIODIC_STEPS * step or gap_y > tol_y:
        raise ValueError(
            f"{name}: not a periodic loop: it starts at ({u[0]:g} V, {y[0]:g}) and ends at ({u[-1]:g} V, "
            f"{y[-1]:g}); the gaps must be within {_PERIODIC_STEPS:g} voltage steps ({_PERIODIC_STEPS * step:g} V) "
            f"and {tol_y:g} in displacement. Trim the file to exactly one period")
    return loop


def load_loop(path) -> Loop:
    """Read one loop CSV (see the module doc) and check it.

    Raises
    ------
    ValueError
        Naming the file (and line and column where it applies) and the fix:
        missing file, wrong header, a non-number, NaN/inf, fewer than
        ``MIN_SAMPLES`` samples, or a loop that does not close.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such loop file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the loop file ({exc})") from None
    header = None
    u, y, lines = [], [], []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            if [c.lower() for c in cells] != [c.lower() for c in COLUMNS]:
                raise ValueError(f"{path} line {lineno}: expected the header '{','.join(COLUMNS)}', got {s!r}; "
                                 "the file needs exactly these two columns (voltage in V, displacement in nm)")
            header = cells
            continue
        if len(cells) != 2:
            raise ValueError(f"{path} line {lineno}: expected 2 columns ({','.join(COLUMNS)}), got {len(cells)}")
        vals = []
        for c, col in zip(cells, COLUMNS):
            try:
                vals.append(float(c))
            except ValueError:
                raise ValueError(f"{path} line {lineno}, column {col}: {c!r} is not a number") from None
        u.append(vals[0])
        y.append(vals[1])
        lines.append(lineno)
    if header is None:
        raise ValueError(f"{path}: no header line; expected '{','.join(COLUMNS)}' before the samples")
    return _check_loop(Loop(u=np.array(u, dtype=np.float64), y=np.array(y, dtype=np.float64),
                            name=str(path), lines=np.array(lines)))


def _as_loop(obj, k: int) -> Loop:
    if isinstance(obj, Loop):
        return _check_loop(obj)
    if isinstance(obj, (str, Path)):
        return load_loop(obj)
    try:
        u, y = obj
        return _check_loop(Loop(u=np.asarray(u, dtype=np.float64).ravel(),
                                y=np.asarray(y, dtype=np.float64).ravel(), name=f"loop {k}"))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("loop "):
            raise
        raise ValueError(f"loop {k}: give a file path, a Loop or a (voltage, displacement) pair") from None


# ---------------------------------------------------------------------------
# Design matrix
# ---------------------------------------------------------------------------
def _nice_ceil(x: float) -> float:
    if x <= 0:
        return 1.0
    e = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / e - 1e-9) * e


def _grid(loops: Sequence[Loop], grid) -> tuple[float, float]:
    if grid is None:
        g = _nice_ceil(max(float(np.abs(lp.u).max()) for lp in loops))
        return -g, g
    try:
        lo, hi = (float(v) for v in grid)
    except (TypeError, ValueError):
        raise ValueError(f"grid must be a pair (u_min, u_max), got {grid!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"grid must be finite with u_min < u_max, got ({lo:g}, {hi:g})")
    tol = 1e-9 * (hi - lo)
    for lp in loops:
        bad = np.flatnonzero((lp.u < lo - tol) | (lp.u > hi + tol))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"{lp.name} {lp.line_of(k)}: voltage {lp.u[k]:g} V is outside the grid "
                             f"[{lo:g}, {hi:g}] V; widen the grid (--umin/--umax) to cover the data")
    return lo, hi


def _staircases(u: np.ndarray, lo: float, hi: float) -> list:
    """Wiping-out histories ``[m0, M1, m1, ...]`` (current input last) after each sample, from -saturation."""
    h = [lo]
    out = []
    for x in np.clip(u, lo, hi):
        x = float(x)
        if len(h) % 2 == 1:  # the last entry is a minimum (falling or at rest)
            if x < h[-1]:
                h[-1] = x
            elif x > h[-1]:
                h.append(x)
        else:
            if x > h[-1]:
                h[-1] = x
            elif x < h[-1]:
                h.append(x)
        while len(h) >= 3 and ((len(h) % 2 == 0 and h[-1] >= h[-3]) or (len(h) % 2 == 1 and h[-1] <= h[-3])):
            del h[-3:-1]
        out.append(tuple(h))
    return out


def _cell_design(u: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    """Engine-exact cell states ``phi`` (T, n(n+1)/2) over the second of two periods of ``u``."""
    du = (hi - lo) / n
    x = lo + np.arange(n + 1) * du
    ii, jj = np.tril_indices(n)
    diag = ii == jj
    T = u.size
    hist = _staircases(np.concatenate([u, u]), lo, hi)[T:]
    out = np.empty((T, ii.size))
    cache: dict = {}

    def frac(a: float, b: float) -> np.ndarray:
        # fraction of every cell inside the triangle {b <= beta <= alpha <= a}
        key = (a, b)
        f = cache.get(key)
        if f is None:
            A = np.clip((a - x[:-1]) / du, 0.0, 1.0)
            B = np.clip((x[1:] - b) / du, 0.0, 1.0)
            f = A[ii] * B[jj]
            seg = np.clip(np.minimum(a, x[1:]) - np.maximum(b, x[:-1]), 0.0, None) / du
            f[diag] = seg
            if len(cache) < 4096:
                cache[key] = f
        return f

    for t, h in enumerate(hist):
        up = np.zeros(ii.size)
        for k in range(1, len(h), 2):
            up += frac(h[k], h[k - 1])
            if k + 1 < len(h):
                up -= frac(h[k], h[k + 1])
        out[t] = 2.0 * up - 1.0
    return out


def _relay_design(u: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    """Relay states (+-1) of relays at the cell centres, second of two periods, (T, n(n+1)/2)."""
    c = lo + (np.arange(n) + 0.5) * (hi - lo) / n
    U = np.clip(np.concatenate([u, u]), lo, hi)
    idx = np.arange(U.size)
    last_up = np.maximum.accumulate(np.where(U[None, :] > c[:, None], idx, -1), axis=1)[:, u.size:]
    last_dn = np.maximum.accumulate(np.where(U[None, :] < c[:, None], idx, -1), axis=1)[:, u.size:]
    ii, jj = np.tril_indices(n)
    return np.where(last_up[ii] > last_dn[jj], 1.0, -1.0).T.copy()


def design_matrix(u, grid: tuple, levels: int, design: str = "cell") -> np.ndarray:
    """Cell states ``phi`` of one periodic loop, shape (T, n(n+1)/2), columns in ``np.tril_indices(n)`` order.

    ``y = phi @ mu[np.tril_indices(n)] + offset`` is the periodic steady-state
    output of the material (see the module doc for ``design``).
    """
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    if isinstance(levels, bool) or int(levels) != levels or levels < 2:
        raise ValueError(f"levels must be an integer >= 2, got {levels!r}")
    lo, hi = (float(v) for v in grid)
    u = np.asarray(u, dtype=np.float64).ravel()
    f = _cell_design if design == "cell" else _relay_design
    return f(u, lo, hi, int(levels))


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
        RMS error over all samples, the largest loop span, and their ratio in %.
    condition : float
        ``sigma_max / sigma_r`` of the merged design (offsets projected out)
        over its rank-``r`` part; ``rank`` and ``unknowns`` say how much of the
        problem that part is.
    rank, unknowns : int
        Numerical rank of the merged design, and its number of merged columns.
    identifiable : ndarray of bool, shape (n, n)
        Weights fixed by the data (see the module doc); False in the upper triangle.
    method, design, lam, levels :
        How the fit was made (``lam`` is the value used, after cross-validation).
    loops : list of LoopFit
        Per-loop curves and errors.
    cv_scores : dict
        ``lam -> CV RMS %`` when ``lam="cv"`` was asked for, else empty.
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
    lam: Optional[float]
    levels: int
    loops: list
    cv_scores: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``--json`` output of ``remnant identify``)."""
        return {
            "method": self.method, "design": self.design, "levels": self.levels, "lam": self.lam,
            "u_min": self.material.u_min, "u_max": self.material.u_max,
            "rms_nm": self.rms, "span_nm": self.span, "rms_pct": self.rms_pct,
            "condition": self.condition if np.isfinite(self.condition) else None,
            "rank": self.rank, "unknowns": self.unknowns,
            "identifiable_weights": int(self.identifiable.sum()),
            "offset_nm": [float(c) for c in self.offset],
            "loops": [lf.to_dict() for lf in self.loops],
            **({"cv_scores": {f"{k:g}": v for k, v in self.cv_scores.items()}} if self.cv_scores else {}),
        }


# ---------------------------------------------------------------------------
# Solvers
# ---------------------------------------------------------------------------
def _merge_columns(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of identical columns: ``(first index of each group, group label of every column)``."""
    Xr = np.round(X, 12)
    _, first, labels = np.unique(Xr.T, axis=0, return_index=True, return_inverse=True)
    return first, labels.ravel()


def _merge_rows(X: np.ndarray, y: np.ndarray, owner: np.ndarray):
    """Merge identical rows of the same loop: mean target, weight = multiplicity."""
    key = np.hstack([owner[:, None].astype(np.float64), np.round(X, 12)])
    _, first, inv, counts = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    ym = np.bincount(inv, weights=y, minlength=first.size) / counts
    return X[first], ym, owner[first], counts.astype(np.float64)


def _center(X: np.ndarray, y: np.ndarray, owner: np.ndarray, w: np.ndarray, groups: int):
    """Weighted projection that removes one free offset per group (the offsets' least-squares part)."""
    Xc = X.copy()
    yc = y.copy()
    for g in range(groups):
        s = owner == g
        ws = w[s] / w[s].sum()
        Xc[s] -= ws @ X[s]
        yc[s] -= ws @ y[s]
    return Xc, yc


def _smooth_penalty(n: int, lo: float, hi: float, lam: float, ridge: float):
    import scipy.sparse as sp

    du = (hi - lo) / n
    ii, jj = np.tril_indices(n)
    p = ii.size
    idx = -np.ones((n, n), dtype=np.int64)
    idx[ii, jj] = np.arange(p)
    off = ii > jj
    rows = []
    # first differences of the off-diagonal density rho = mu / du^2 along alpha and beta:
    # int |grad rho|^2 ~ sum (d mu)^2 / du^4
    a, b = ii[off], jj[off]
    for da, db in ((1, 0), (0, 1)):
        a2, b2 = a + da, b + db
        ok = (a2 < n) & (b2 < a2)
        rows.append((idx[a[ok], b[ok]], idx[a2[ok], b2[ok]], 1.0 / du**2))
    # the diagonal's line density rho_d = mu_ii / du: int |rho_d'|^2 ~ sum (d mu_ii)^2 / du^3
    d = np.arange(n - 1)
    rows.append((idx[d, d], idx[d + 1, d + 1], du**-1.5))
    r_i, c_i, vals = [], [], []
    k = 0
    for i0, i1, s in rows:
        m = i0.size
        r_i += [np.arange(k, k + m)] * 2
        c_i += [i0, i1]
        vals += [np.full(m, s), np.full(m, -s)]
        k += m
    G = sp.csr_matrix((np.concatenate(vals), (np.concatenate(r_i), np.concatenate(c_i))), shape=(k, p))
    # ridge on the density: int rho^2 = sum mu^2 / du^2 (off-diagonal), int rho_d^2 = sum mu_ii^2 / du
    ridge_w = np.where(off, du**-2.0, du**-1.0)
    return (lam * (G.T @ G) + sp.diags(ridge * ridge_w)).tocsc()


def _solve_smooth(Xc, yc, rw, n, lo, hi, lam, ridge=SMOOTH_RIDGE):
    return _smooth_path(Xc, yc, rw, n, lo, hi, (lam,), ridge)[0]


def _smooth_path(Xc, yc, rw, n, lo, hi, lams, ridge=SMOOTH_RIDGE):
    """Smooth-method weights for every ``lam`` in ``lams`` from one factorisation.

    The penalty is ``lam * P1``, so ``w = P1^-1 A^T (A P1^-1 A^T + lam I)^-1 b``;
    one eigendecomposition of the (samples x samples) ``A P1^-1 A^T`` gives all.
    """
    import scipy.sparse.linalg as spl

    lams = [float(v) for v in lams]
    for lam in lams:
        if not lam > 0:
            raise ValueError(f"the smooth method needs lam > 0, got {lam:g}")
    P1 = _smooth_penalty(n, lo, hi, 1.0, ridge)
    fac = spl.splu(P1)
    sq = np.sqrt(rw)
    A = Xc * sq[:, None]
    Z = fac.solve(np.ascontiguousarray(A.T))
    K = A @ Z
    s, V = np.linalg.eigh(0.5 * (K + K.T))
    s = np.clip(s, 0.0, None)
    c = V.T @ (yc * sq)
    ZV = Z @ V
    return [ZV @ (c / (s + lam)) for lam in lams]


def _solve_merged(Xc, yc, rw, labels, first, method, lam, bounds):
    """Solve on merged columns, then spread each group's weight equally over its members."""
    from scipy.optimize import lsq_linear, nnls

    k = np.bincount(labels, minlength=first.size).astype(np.float64)
    Xm = Xc[:, first]
    sq = np.sqrt(rw)
    A = Xm * sq[:, None]
    b = yc * sq
    if method in ("ridge", "lstsq"):
        lam_ = 0.0 if method == "lstsq" else float(lam)
        if lam_ > 0:
            # group of k equal weights g/k: penalty lam * g^2 / k, i.e. D = diag(lam / k);
            # solved in the (smaller) sample space: g = D^-1 A^T (A D^-1 A^T + I)^-1 b
            DiAt = A.T * (k / lam_)[:, None]
            K = A @ DiAt
            K[np.diag_indices_from(K)] += 1.0
            g = DiAt @ np.linalg.solve(K, b)
        else:
            # minimum norm in the *unmerged* weights: scale column by 1/sqrt(k)
            s = 1.0 / np.sqrt(k)
            g = np.linalg.lstsq(A * s, b, rcond=None)[0] * s
    elif method == "nnls":
        g = nnls(A, b, maxiter=50 * A.shape[1])[0]
    else:  # bounded
        lo_b, hi_b = bounds
        g = lsq_linear(A, b, bounds=(lo_b * k, hi_b * k), method="bvls", lsmr_tol="auto",
                       tol=1e-12, max_iter=None).x
    return g[labels] / k[labels]


def _structure(Xc, rw, labels, first):
    """Condition, rank and identifiable columns of the merged, offset-projected design."""
    A = Xc[:, first] * np.sqrt(rw)[:, None]
    if A.size == 0:
        return float("nan"), 0, np.zeros(labels.size, bool)
    _, s, vt = np.linalg.svd(A, full_matrices=True)
    tol = s.max() * max(A.shape) * 1e-12 if s.size else 0.0
    r = int((s > tol).sum())
    cond = float(s[0] / s[r - 1]) if r else float("inf")
    null = vt[r:]
    ident_m = np.all(np.abs(null) < 1e-8, axis=0) if null.size else np.ones(first.size, bool)
    k = np.bincount(labels, minlength=first.size)
    ident = ident_m[labels] & (k[labels] == 1)
    return cond, r, ident


# ---------------------------------------------------------------------------
# identify
# ---------------------------------------------------------------------------
LoopLike = Union[str, Path, Loop, tuple]


def _prepare(loops, levels, grid, design):
    if isinstance(loops, (str, Path, Loop)):
        loops = [loops]
    loops = [_as_loop(lp, k) for k, lp in enumerate(loops)]
    if not loops:
        raise ValueError("give at least one loop")
    if isinstance(levels, bool) or int(levels) != levels or levels < 2:
        raise ValueError(f"levels must be an integer >= 2, got {levels!r}")
    lo, hi = _grid(loops, grid)
    Xs = [design_matrix(lp.u, (lo, hi), int(levels), design) for lp in loops]
    return loops, lo, hi, Xs


def _system(loops, Xs, offsets, keep=None):
    """Row-merged design and targets of the rows ``keep`` (all by default), and their offset-projected form."""
    groups = len(loops) if offsets == "loop" else 1
    X = np.vstack([X[keep[k]] if keep else X for k, X in enumerate(Xs)])
    y = np.concatenate([lp.y[keep[k]] if keep else lp.y for k, lp in enumerate(loops)])
    owner = np.concatenate([np.full(int(keep[k].sum()) if keep else lp.y.size, k if groups > 1 else 0)
                            for k, lp in enumerate(loops)])
    Xm, ym, om, rw = _merge_rows(X, y, owner)
    Xc, yc = _center(Xm, ym, om, rw, groups)
    return groups, Xm, ym, om, rw, Xc, yc


def _offsets(w, groups, Xm, ym, om, rw, nloops):
    resid = ym - Xm @ w
    off = np.array([np.average(resid[om == g], weights=rw[om == g]) for g in range(groups)])
    return off if groups > 1 else np.repeat(off, nloops)


def _fit(loops, Xs, lo, hi, n, method, lam, bounds, offsets, keep=None):
    """Weights (tril vector) and per-loop offsets from the rows ``keep`` (all by default)."""
    groups, Xm, ym, om, rw, Xc, yc = _system(loops, Xs, offsets, keep)
    if method == "smooth":
        w = _solve_smooth(Xc, yc, rw, n, lo, hi, lam)
        labels = first = None
    else:
        first, labels = _merge_columns(Xc)
        w = _solve_merged(Xc, yc, rw, labels, first, method, lam, bounds)
    return w, _offsets(w, groups, Xm, ym, om, rw, len(loops)), (Xc, rw, labels, first)


def _loop_cv(loops, Xs, lo, hi, n, grid_vals, offsets):
    """Leave-one-loop-out CV of the smooth method within ``loops`` (at least two).

    Every loop is predicted in turn from the others (its offset the least-squares
    one, as in :func:`predict`) for every candidate. Returns ``(lam, scores,
    optima)``: the geometric mean of the per-fold optimal ``lam``, the pooled
    CV RMS % of every candidate, and the optimum of every fold.
    """
    errs = np.zeros((len(loops), len(grid_vals)))
    for k, lp in enumerate(loops):
        tr = [j for j in range(len(loops)) if j != k]
        groups, Xm, ym, om, rw, Xc, yc = _system([loops[j] for j in tr], [Xs[j] for j in tr], offsets)
        for c, w in enumerate(_smooth_path(Xc, yc, rw, n, lo, hi, grid_vals)):
            pr = Xs[k] @ w
            r = lp.y - pr
            errs[k, c] = np.mean((r - r.mean()) ** 2) / lp.span**2
    optima = [float(grid_vals[int(np.argmin(e))]) for e in errs]
    lam = float(10.0 ** np.mean(np.log10(optima)))
    scores = {float(v): float(100.0 * np.sqrt(errs[:, c].mean())) for c, v in enumerate(grid_vals)}
    return lam, scores, optima


def _check_method(method, lam, bounds, design):
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    if method == "smooth" and design != "cell":
        raise ValueError("the smooth method works on the engine's cells: use design='cell'")
    if lam is None:
        lam = "cv" if method == "smooth" else 0.1
    if isinstance(lam, str):
        if lam != "cv":
            raise ValueError(f"lam must be a number or 'cv', got {lam!r}")
        if method not in ("smooth", "ridge"):
            raise ValueError("lam='cv' applies to the smooth and ridge methods only")
    else:
        try:
            lam = float(lam)
        except (TypeError, ValueError):
            raise ValueError(f"lam must be a number or 'cv', got {lam!r}") from None
        if not (np.isfinite(lam) and lam >= 0):
            raise ValueError(f"lam must be finite and >= 0, got {lam}")
    return lam


def _quarter_folds(loops):
    """``(k, loop, held, keep)`` for every quarter period of every loop held out."""
    for k, lp in enumerate(loops):
        q = (np.arange(lp.u.size) * 4) // lp.u.size
        for b in range(4):
            held = q == b
            keep = [np.ones(other.u.size, bool) for other in loops]
            keep[k] = ~held
            yield k, lp, held, keep


def _quarter_cv(loops, Xs, lo, hi, n, method, grid_vals, bounds, offsets):
    """CV RMS % (pooled over folds) of every candidate: each quarter period of each loop held out."""
    if method == "smooth":  # one factorisation per fold for all candidates
        errs = []
        for k, lp, held, keep in _quarter_folds(loops):
            groups, Xm, ym, om, rw, Xc, yc = _system(loops, Xs, offsets, keep)
            row = []
            for w in _smooth_path(Xc, yc, rw, n, lo, hi, grid_vals):
                off = _offsets(w, groups, Xm, ym, om, rw, len(loops))
                pr = Xs[k][held] @ w + off[k]
                row.append(np.mean((pr - lp.y[held]) ** 2) / lp.span**2)
            errs.append(row)
        e = np.asarray(errs)
        return {float(v): float(100.0 * np.sqrt(e[:, c].mean())) for c, v in enumerate(grid_vals)}
    scores = {}
    for lam in grid_vals:
        errs = []
        for k, lp, held, keep in _quarter_folds(loops):
            w, off, _ = _fit(loops, Xs, lo, hi, n, method, lam, bounds, offsets, keep)
            pr = Xs[k][held] @ w + off[k]
            errs.append(np.mean((pr - lp.y[held]) ** 2) / lp.span**2)
        scores[float(lam)] = float(100.0 * np.sqrt(np.mean(errs)))
    return scores


@one_blas_thread
def identify(loops: Union[LoopLike, Sequence[LoopLike]], levels: int = 64, method: str = "smooth",
             lam=None, grid=None, design: str = "cell", bounds=None, offsets: str = "loop",
             name: str = "") -> IdentificationResult:
    """Identify Preisach weights from measured periodic loops (see the module doc).

    Parameters
    ----------
    loops : path, Loop, (u, y) pair, or a sequence of them
        One period each.
    levels : int
        Cells per axis, ``n``.
    method : {"smooth", "ridge", "lstsq", "nnls", "bounded"}
    lam : float or "cv", optional
        Ridge weight (``ridge``, default 0.1) or gradient weight (``smooth``,
        default ``"cv"``); ``"cv"`` picks it by cross-validation on these
        loops only (``SMOOTH_GRID`` and leave-one-loop-out, see the module doc;
        ``10**[-3..3]`` and leave-one-quarter-out for ridge).
    grid : (u_min, u_max), optional
        Input range of the material; default symmetric around the data.
    design : {"cell", "relay"}
    bounds : (lo, hi), optional
        Weight bounds of ``bounded`` (default ``+-span/2``).
    offsets : {"loop", "shared"}
        One free output offset per loop, or one for all.

    Raises
    ------
    ValueError
        On a bad loop (file, line, column named), a loop outside ``grid`` or
        bad options.
    """
    lam = _check_method(method, lam, bounds, design)
    if offsets not in ("loop", "shared"):
        raise ValueError(f"offsets must be 'loop' or 'shared', got {offsets!r}")
    loops, lo, hi, Xs = _prepare(loops, levels, grid, design)
    n = int(levels)
    span = max(lp.span for lp in loops)
    if method == "bounded":
        if bounds is None:
            bounds = (-span / 2, span / 2)
        try:
            bl, bh = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"bounds must be a pair (lo, hi), got {bounds!r}") from None
        if not bl < bh:
            raise ValueError(f"bounds need lo < hi, got ({bl:g}, {bh:g})")
        bounds = (bl, bh)
    cv_scores = {}
    if lam == "cv":
        if method == "smooth" and len(loops) >= 2:
            lam, cv_scores, _ = _loop_cv(loops, Xs, lo, hi, n, SMOOTH_GRID, offsets)
        else:
            cands = SMOOTH_GRID if method == "smooth" else tuple(10.0 ** np.arange(-3, 4))
            cv_scores = _quarter_cv(loops, Xs, lo, hi, n, method, cands, bounds, offsets)
            lam = min(cv_scores, key=cv_scores.get)
    w, off, (Xc, rw, labels, first) = _fit(loops, Xs, lo, hi, n, method, lam, bounds, offsets)
    if labels is None:
        first, labels = _merge_columns(Xc)
    cond, rank, ident = _structure(Xc, rw, labels, first)
    mu = np.zeros((n, n))
    ii, jj = np.tril_indices(n)
    mu[ii, jj] = w
    idm = np.zeros((n, n), dtype=bool)
    idm[ii, jj] = ident
    fits = [LoopFit(name=lp.name, u=lp.u, y=lp.y, fitted=X @ w + off[k], offset=float(off[k]))
            for k, (lp, X) in enumerate(zip(loops, Xs))]
    r2 = np.concatenate([(f.fitted - f.y) ** 2 for f in fits])
    rms = float(np.sqrt(r2.mean()))
    return IdentificationResult(
        material=Material.from_weights(mu, lo, hi, name=name), offset=off, rms=rms, span=span,
        rms_pct=100.0 * rms / span if span > 0 else float("nan"), condition=cond, rank=rank,
        unknowns=int(first.size), identifiable=idm, method=method, design=design,
        lam=None if method in ("lstsq", "nnls", "bounded") else float(lam), levels=n, loops=fits,
        cv_scores=cv_scores)


@one_blas_thread
def predict(result: IdentificationResult, loop: LoopLike) -> LoopFit:
    """Periodic steady-state prediction of ``loop`` by an identified material.

    The loop's own zero is arbitrary, so its offset is the least-squares one
    (the mean residual): one number taken from the held-out data, the same for
    every method. The prediction uses the fit's design (``cell`` is the engine).
    """
    lp = _as_loop(loop, 0)
    m = result.material
    _grid([lp], (m.u_min, m.u_max))
    X = design_matrix(lp.u, (m.u_min, m.u_max), m.n, result.design)
    ii, jj = np.tril_indices(m.n)
    pr = X @ m.mu[ii, jj]
    off = float(np.mean(lp.y - pr))
    return LoopFit(name=lp.name, u=lp.u, y=lp.y, fitted=pr + off, offset=off)


@one_blas_thread
def cross_validate(loops: Sequence[LoopLike], levels: int = 64, method: str = "smooth", lam=None,
                   grid=None, design: str = "cell", bounds=None, offsets: str = "loop") -> list:
    """Fit on all loops but one and predict the held-out one, for every choice of held-out loop.

    The grid is fixed over all folds (``grid=None``: from all loops, so a
    held-out loop always lies inside it). ``lam="cv"`` is chosen inside each
    fold from the training loops only.

    Returns
    -------
    list of dict
        ``held_out`` (name), ``rms_nm``, ``span_nm``, ``rms_pct``, ``fit_rms_pct``
        (training fit) and ``lam`` (the value used).
    """
    loops = [_as_loop(lp, k) for k, lp in enumerate(loops)]
    if len(loops) < 2:
        raise ValueError("cross-validation needs at least two loops")
    lo, hi = _grid(loops, grid)
    out = []
    for k, held in enumerate(loops):
        train = [lp for j, lp in enumerate(loops) if j != k]
        res = identify(train, levels=levels, method=method, lam=lam, grid=(lo, hi), design=design,
                       bounds=bounds, offsets=offsets)
        pf = predict(res, held)
        out.append({"held_out": held.name, "rms_nm": pf.rms, "span_nm": pf.span, "rms_pct": pf.rms_pct,
                    "fit_rms_pct": res.rms_pct, "lam": res.lam})
    return out


def _safe_name(s: str) -> str:  # pragma: no cover - helper for scripts
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s)
