"""Least-squares systems and solvers: row/column merging, offsets, priors on the density, constrained fits.

All solvers see the *offset-projected* system: ``Xc, yc`` are the design and
targets with each offset group's weighted mean removed (``_center``), and
``rw`` the row weights (multiplicities of merged rows, times the per-loop
weight when loops are weighted equally).
"""

from __future__ import annotations

import functools

import numpy as np

from ...errors import InputError

#: Small ridge on the density added to the gradient and curvature priors, relative to their weight.
SMOOTH_RIDGE = 1e-8
#: Priors on the density of the ``auto`` method (and ``grad`` of the ``smooth`` one); see :func:`penalty`.
PRIORS = ("grad", "curv", "ridge")
#: Priors on the Everett function ``E`` itself (round 6); see :func:`penalty`.
E_PRIORS = ("egrad", "ecurv")


# ---------------------------------------------------------------------------
# Merging and offsets
# ---------------------------------------------------------------------------
def _merge_columns(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of identical columns: ``(first index of each group, group label of every column)``."""
    Xr = np.round(X, 12)
    _, first, labels = np.unique(Xr.T, axis=0, return_index=True, return_inverse=True)
    return first, labels.ravel()


def _merge_rows(X: np.ndarray, y: np.ndarray, owner: np.ndarray, weight: np.ndarray):
    """Merge identical rows of the same owner: weighted mean target, weight = summed sample weights."""
    key = np.hstack([owner[:, None].astype(np.float64), np.round(X, 12)])
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    rw = np.bincount(inv, weights=weight, minlength=first.size)
    ym = np.bincount(inv, weights=weight * y, minlength=first.size) / rw
    return X[first], ym, owner[first], rw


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


def system(loops, Xs, offsets, keep=None, loop_weights=False, scale=1.0):
    """Row-merged design and targets of the rows ``keep`` (all by default), and their offset-projected form.

    ``loop_weights`` gives every loop the total weight 1 (each sample ``1 / T_k``)
    instead of every sample the weight 1; ``scale`` divides the targets.
    Returns ``(groups, Xm, ym, om, rw, Xc, yc)``.
    """
    groups = len(loops) if offsets == "loop" else 1
    X = np.vstack([X[keep[k]] if keep else X for k, X in enumerate(Xs)])
    ys = [lp.y[keep[k]] if keep else lp.y for k, lp in enumerate(loops)]
    y = np.concatenate(ys) / scale
    owner = np.concatenate([np.full(yk.size, k if groups > 1 else 0) for k, yk in enumerate(ys)])
    weight = np.concatenate([np.full(yk.size, 1.0 / yk.size if loop_weights else 1.0) for yk in ys])
    Xm, ym, om, rw = _merge_rows(X, y, owner, weight)
    Xc, yc = _center(Xm, ym, om, rw, groups)
    return groups, Xm, ym, om, rw, Xc, yc


def offsets_of(w, groups, Xm, ym, om, rw, nloops):
    """Least-squares offset of every loop for weights ``w`` (one shared offset repeated if ``groups == 1``)."""
    resid = ym - Xm @ w
    off = np.array([np.average(resid[om == g], weights=rw[om == g]) for g in range(groups)])
    return off if groups > 1 else np.repeat(off, nloops)


# ---------------------------------------------------------------------------
# Priors on the density
# ---------------------------------------------------------------------------
def _add_stencil(rows, k, cols, ok, st, scale):
    """Append one stencil's rows of a difference operator, from row ``k``; return the next free row.

    ``rows`` = the (row, column, value) lists of the COO triplets; ``cols[t]`` the column of the
    stencil's point ``t`` at every base point, ``ok`` the base points whose points all exist, ``st``
    the stencil ``((da, db, coefficient), ...)`` and ``scale`` its factor.
    """
    m = int(ok.sum())
    for c, (_, _, coef) in zip(cols, st, strict=True):
        rows[0].append(np.arange(k, k + m))
        rows[1].append(c[ok])
        rows[2].append(np.full(m, coef * scale))
    return k + m


#: Penalties and their Cholesky factors are kept for reuse up to this many unknowns (n <= 64: a dense
#: matrix is at most 35 MB, the five priors' matrices and factors of one n stay under 0.4 GB).
CACHE_MAX_UNKNOWNS = 2080


def penalty(n: int, du: float, prior: str = "grad", ridge: float = SMOOTH_RIDGE):
    """Sparse quadratic form ``P`` with ``w @ P @ w`` the prior's continuum integral (tril weight vector ``w``).

    With the density ``rho = mu / du**2`` off the diagonal and the line
    density ``rho_d = mu_ii / du`` on it (the reversible part):

    ``"grad"``
        ``int |grad rho|^2 + int |rho_d'|^2`` (first differences),
    ``"curv"``
        ``int (rho_aa^2 + 2 rho_ab^2 + rho_bb^2) + int |rho_d''|^2`` (second
        differences; cells in a stencil must all be off the diagonal),
    ``"ridge"``
        ``int rho^2 + int rho_d^2``,

    plus ``ridge * (int rho^2 + int rho_d^2)`` for ``grad`` and ``curv`` (their
    null spaces are constants or linear functions). The integrals are
    continuum ones, so one weight means the same at any ``n``.

    On the Everett function (round 6; ``E = C w`` on the nodes
    ``0 <= q <= p <= n``, :func:`everett_operator`, ``E = 0`` on the diagonal
    nodes), over the triangle ``beta <= alpha`` with every stencil's nodes in it:

    ``"egrad"``
        ``int |grad E|^2`` (first differences),
    ``"ecurv"``
        ``int (E_aa^2 + 2 E_ab^2 + E_bb^2)`` (second differences, thin-plate;
        its null space is ``E = c (alpha - beta)``, a uniform reversible line density),

    each plus ``ridge * (int rho^2 + int rho_d^2)``. These two are dense
    (``C`` is a cumulative sum) and returned as an ndarray; the others are sparse.

    Up to ``CACHE_MAX_UNKNOWNS`` unknowns the result is kept and the same
    object returned again (a dense one read-only): do not modify it.
    """
    if n * (n + 1) // 2 <= CACHE_MAX_UNKNOWNS:
        return _penalty_kept(int(n), float(du), prior, float(ridge))
    return _penalty(n, du, prior, ridge)


@functools.lru_cache(maxsize=8)
def _penalty_kept(n, du, prior, ridge):
    P = _penalty(n, du, prior, ridge)
    if isinstance(P, np.ndarray):
        P.flags.writeable = False
    return P


def _penalty(n, du, prior, ridge):
    import scipy.sparse as sp

    if prior not in PRIORS + E_PRIORS:
        raise InputError(f"prior must be one of {PRIORS + E_PRIORS}, got {prior!r}")
    if prior in E_PRIORS:
        return _everett_penalty(n, du, prior, ridge)
    ii, jj = np.tril_indices(n)
    p = ii.size
    idx = -np.ones((n + 2, n + 2), dtype=np.int64)  # padded: -1 outside the triangle
    idx[ii, jj] = np.arange(p)
    off = ii > jj
    ridge_w = np.where(off, du**-2.0, du**-1.0)
    if prior == "ridge":
        return sp.diags(ridge_w).tocsc()
    stencils = []  # (list of (da, db, coefficient)), scale, cells: "off" or "diag"
    if prior == "grad":
        stencils += [(((0, 0, -1.0), (1, 0, 1.0)), du**-2.0, "off"), (((0, 0, -1.0), (0, 1, 1.0)), du**-2.0, "off"),
                     (((0, 0, -1.0), (1, 1, 1.0)), du**-1.5, "diag")]
    else:
        s2 = np.sqrt(2.0) * du**-3.0
        stencils += [(((-1, 0, 1.0), (0, 0, -2.0), (1, 0, 1.0)), du**-3.0, "off"),
                     (((0, -1, 1.0), (0, 0, -2.0), (0, 1, 1.0)), du**-3.0, "off"),
                     (((0, 0, 1.0), (1, 0, -1.0), (0, 1, -1.0), (1, 1, 1.0)), s2, "off"),
                     (((-1, -1, 1.0), (0, 0, -2.0), (1, 1, 1.0)), du**-2.5, "diag")]
    r_i, c_i, vals = [], [], []
    k = 0
    for st, scale, kind in stencils:
        base_a, base_b = (ii[off], jj[off]) if kind == "off" else (ii[~off], jj[~off])
        cols, ok = [], np.ones(base_a.size, bool)
        for da, db, _ in st:
            a, b = base_a + da, base_b + db
            inside = (a >= 0) & (b >= 0) & (a < n) & (b < n)
            c = np.where(inside, idx[np.clip(a, 0, n - 1), np.clip(b, 0, n - 1)], -1)
            if kind == "off":
                inside &= b < a
            else:
                inside &= a == b
            ok &= inside & (c >= 0)
            cols.append(c)
        k = _add_stencil((r_i, c_i, vals), k, cols, ok, st, scale)
    G = sp.csr_matrix((np.concatenate(vals), (np.concatenate(r_i), np.concatenate(c_i))), shape=(k, p))
    return ((G.T @ G) + sp.diags(ridge * ridge_w)).tocsc()


def everett_operator(n: int) -> np.ndarray:
    """Dense ``C`` (nodes x cells) with ``C @ w`` the Everett node table ``E(x_p, x_q)``, ``q <= p``.

    Rows in ``np.tril_indices(n + 1)`` order, columns in ``np.tril_indices(n)``
    order: ``E(x_p, x_q)`` is the total weight of the cells ``q <= j <= i < p``
    (as :func:`remnant.preisach.material.everett_table`); zero on ``p = q``.
    """
    ii, jj = np.tril_indices(n)
    pn, qn = np.tril_indices(n + 1)
    return ((pn[:, None] > ii[None, :]) & (qn[:, None] <= jj[None, :])).astype(np.float64)


def _everett_penalty(n: int, du: float, prior: str, ridge: float) -> np.ndarray:
    import scipy.sparse as sp

    pn, qn = np.tril_indices(n + 1)
    idx = -np.ones((n + 3, n + 3), dtype=np.int64)  # padded: -1 outside the closed triangle
    idx[pn, qn] = np.arange(pn.size)
    if prior == "egrad":  # int |E_a|^2 + |E_b|^2: (dE / du)^2 * du^2 per edge
        stencils = [(((0, 0, -1.0), (1, 0, 1.0)), 1.0), (((0, 0, -1.0), (0, 1, 1.0)), 1.0)]
    else:  # int E_aa^2 + 2 E_ab^2 + E_bb^2: (d2E / du^2)^2 * du^2 per stencil
        stencils = [(((-1, 0, 1.0), (0, 0, -2.0), (1, 0, 1.0)), 1.0 / du),
                    (((0, -1, 1.0), (0, 0, -2.0), (0, 1, 1.0)), 1.0 / du),
                    (((0, 0, 1.0), (1, 0, -1.0), (0, 1, -1.0), (1, 1, 1.0)), np.sqrt(2.0) / du)]
    r_i, c_i, vals = [], [], []
    k = 0
    for st, scale in stencils:
        cols, ok = [], np.ones(pn.size, bool)
        for da, db, _ in st:
            a, b = pn + da, qn + db
            inside = (a >= 0) & (b >= 0) & (a <= n) & (b <= a)
            c = np.where(inside, idx[np.clip(a, 0, n + 2), np.clip(b, 0, n + 2)], -1)
            ok &= inside & (c >= 0)
            cols.append(c)
        k = _add_stencil((r_i, c_i, vals), k, cols, ok, st, scale)
    G = sp.csr_matrix((np.concatenate(vals), (np.concatenate(r_i), np.concatenate(c_i))), shape=(k, pn.size))
    GC = G @ everett_operator(n)
    ii, jj = np.tril_indices(n)
    P = GC.T @ GC
    P[np.diag_indices_from(P)] += ridge * np.where(ii > jj, du**-2.0, du**-1.0)
    return P


def penalty_path(Xc, yc, rw, P, lams):
    """Weights minimising ``sum rw (yc - Xc w)^2 + lam w P w`` for every ``lam`` in ``lams``, one factorisation.

    The problem is taken to standard form, ``P = R^T R``, ``v = R w``, and solved by one SVD of
    ``A R^-1`` with ``A = sqrt(rw) Xc``, which gives every ``lam`` (relative residual of the normal
    equations about 1e-12 at every ``lam``). A sparse ``P`` (the density priors) is made dense first.
    Rounds 2-5 were scored with another path, ``w = P^-1 A^T (A P^-1 A^T + lam I)^-1 b`` by one
    eigendecomposition of ``A P^-1 A^T``: it loses the small eigenvalues when ``P`` is nearly singular
    (a relative residual of 207 at ``lam = 1e-10`` with the ``curv`` prior on the shared loops), so
    its answers depended on the BLAS kernels of the machine (the default's held-out error on the
    shared 1400 V loop was 1.37 % with one OpenBLAS kernel family and 4.73 % with another).
    """
    import scipy.linalg as sla

    lams = [float(v) for v in lams]
    for lam in lams:
        if not lam > 0:
            raise InputError(f"the prior's weight must be > 0, got {lam:g}")
    sq = np.sqrt(rw)
    A = Xc * sq[:, None]
    R = _cholesky(P)  # P = R^T R
    U, sv, Vt = np.linalg.svd(sla.solve_triangular(R, A.T, trans="T", check_finite=False).T, full_matrices=False)
    c = U.T @ (yc * sq)
    return [sla.solve_triangular(R, Vt.T @ (sv * c / (sv**2 + lam)), check_finite=False) for lam in lams]


#: Cholesky factors of recent penalties, ``id(P) -> (P, R)`` (P is held, so its id stays its own).
_FACTORS: dict = {}


def _cholesky(P):
    """Upper Cholesky factor of ``P`` (dense or sparse); kept for the last few ``P`` up to ``CACHE_MAX_UNKNOWNS``."""
    import scipy.linalg as sla

    hit = _FACTORS.get(id(P))
    if hit is not None and hit[0] is P:
        return hit[1]
    R = sla.cholesky(P if isinstance(P, np.ndarray) else P.toarray(), check_finite=False)
    if P.shape[0] <= CACHE_MAX_UNKNOWNS:
        while len(_FACTORS) >= 8:
            _FACTORS.pop(next(iter(_FACTORS)))
        _FACTORS[id(P)] = (P, R)
    return R


# ---------------------------------------------------------------------------
# Ridge, least squares, NNLS, bounded (on merged columns)
# ---------------------------------------------------------------------------
def solve_merged(Xc, yc, rw, labels, first, method, lam, bounds):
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


def structure(Xc, rw, labels, first):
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


def fit(loops, Xs, n, du, method, lam, bounds, offsets, keep=None, prior="grad", loop_weights=False, scale=1.0):
    """Weights (tril vector, output units) and per-loop offsets from the rows ``keep`` (all by default).

    ``smooth`` and ``auto`` use :func:`penalty` with cell width ``du`` (in the
    units the prior is measured in) and ``prior``; the others merge columns.
    Returns ``(w, offsets, (Xc, rw, labels, first))``; ``labels``/``first``
    are ``None`` for the penalised fits.
    """
    groups, Xm, ym, om, rw, Xc, yc = system(loops, Xs, offsets, keep, loop_weights=loop_weights, scale=scale)
    if method in ("smooth", "auto"):
        w = penalty_path(Xc, yc, rw, penalty(n, du, prior), (lam,))[0]
        labels = first = None
    else:
        first, labels = _merge_columns(Xc)
        w = solve_merged(Xc, yc, rw, labels, first, method, lam, bounds)
    off = offsets_of(w, groups, Xm, ym, om, rw, len(loops))
    return w * scale, off * scale, (Xc, rw, labels, first)
