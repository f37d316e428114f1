"""Bounded least squares of remnant targets, block by block (segments share no influence).

The problem of :func:`remnant.mirror.targets.solve_remnants` is

    min  || A r + p 1 - s ||^2   over  lo <= r <= hi  and a free piston p,

with ``A`` (P pixels x N channels) sparse and, on a segmented mirror, block
diagonal up to a permutation: no pixel sees two segments. The channels and
pixels then split into independent blocks ``b`` (:func:`influence_blocks`),
and only the one piston ``p`` couples them.

The primal-dual active set method (Hintermueller, Ito and Kunisch 2002: a
semismooth Newton method for the box constraints) runs on the whole problem.
For given active sets (channels held at ``lo`` or ``hi``) each block's free
channels solve their normal equations for two right-hand sides,
``M_FF x_F = A_F^T (s - A_B r_B)`` and ``M_FF y_F = A_F^T 1`` with ``M = A^T A``
(:func:`solve_block_sets`), so that ``r_F(p) = x_F - p y_F`` for every piston;
the piston is then the root of the residual sum
``S(p) = sum_b 1^T (A_b r_b(p) + p - s_b)``, one scalar equation; and every block
updates its active sets from its bounds and its gradient (:func:`active_sets`).
A pass re-solves only the blocks whose sets changed. When no set changes, all
KKT conditions hold: the answer is the optimum. The unbounded fit is the first
pass with empty sets.

Both block functions are pure functions of one block's data (:class:`BlockData`),
run here on a thread pool (SciPy's sparse products and SuperLU release the GIL);
a Dask run submits them as tasks (:func:`solve_blocks_dask`: per pass the parts'
blocks on the workers, then the piston on the client). The answer depends neither
on the thread count nor on threads against tasks: every block's arithmetic is its
own, and the sums run in block order.

Inside a block the solver was chosen by measurement (the README has the table):
a square ``A_F`` (one pixel per channel) is factorised itself; otherwise
Jacobi-preconditioned conjugate gradients on ``M_FF``, handing over to SuperLU of
``M_FF`` for blocks where CG stalls (ill-conditioned sampling). Blocks of the same
geometry (the segments of a segmented mirror, each on its own pixel grid) share one
factorisation for the unbounded pass: each block refines against its own matrix
(:class:`BlockFactor`), so one segment is factorised instead of all of them.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InputError

SET_TOL = 1e-10  # relative slack of the active-set tests (bounds and gradients)
CG_RTOL = 1e-12  # relative residual of the normal equations at which CG stops
CG_MAX_ITER = 200  # with method "auto", CG iterations before a block is factorised instead
PDAS_MAX_ITER = 100  # active-set passes before the global lsq_linear takes over
PISTON_FREE = 1e-8  # below this slope per pixel the residual sum does not depend on the piston


@dataclass(frozen=True)
class Blocks:
    """A partition of the channels and pixels of ``A`` into blocks that share no entry.

    Attributes
    ----------
    cols : ndarray of int, shape (N,)
        Channels in block order; block ``b`` holds ``cols[col_ptr[b]:col_ptr[b+1]]``.
    col_ptr : ndarray of int, shape (B + 1,)
    rows : ndarray of int, shape (P_used,)
        Pixels seen by some channel, in block order; block ``b`` holds
        ``rows[row_ptr[b]:row_ptr[b+1]]``.
    row_ptr : ndarray of int, shape (B + 1,)
    empty_rows : ndarray of int
        Pixels no channel reaches: only the piston moves them.
    """

    cols: np.ndarray
    col_ptr: np.ndarray
    rows: np.ndarray
    row_ptr: np.ndarray
    empty_rows: np.ndarray

    @property
    def count(self) -> int:
        return self.col_ptr.shape[0] - 1


def influence_blocks(A: sp.csr_matrix, labels: np.ndarray | None = None) -> Blocks:
    """Split the channels of ``A`` into blocks that no pixel couples.

    Parameters
    ----------
    A : scipy.sparse matrix, shape (P, N)
        Influence matrix.
    labels : ndarray of int, shape (N,), optional
        A first partition of the channels (the segments). Labels that some
        pixel couples are merged, so the blocks are exact whatever the labels
        say; with no labels the blocks are the connected components of the
        pixel-channel graph of ``A`` (slower on large mirrors).

    Returns
    -------
    Blocks
        Blocks ordered by their smallest label (or component), channels and
        pixels in ascending order inside a block.
    """
    A = sp.csr_matrix(A)
    P, N = A.shape
    if labels is None:
        from scipy.sparse.csgraph import connected_components

        graph = sp.bmat([[None, A], [A.T, None]], format="csr")
        _, comp = connected_components(graph, directed=False)
        col_block = comp[P:]
    else:
        labels = np.asarray(labels, dtype=np.int64)
        if labels.shape != (N,):
            raise InputError(f"labels have shape {labels.shape}, expected ({N},)")
        uniq, col_block = np.unique(labels, return_inverse=True)
        col_block = col_block.astype(np.int64)
        nz = np.flatnonzero(np.diff(A.indptr) > 0)
        if nz.size:
            lab = col_block[A.indices]
            starts = A.indptr[nz]
            lo_lab = np.minimum.reduceat(lab, starts)
            hi_lab = np.maximum.reduceat(lab, starts)
            cross = lo_lab != hi_lab
            if cross.any():  # some pixels see two labels: merge them (union-find over the labels)
                parent = np.arange(uniq.size)

                def root(a):
                    while parent[a] != a:
                        parent[a] = parent[parent[a]]
                        a = parent[a]
                    return a

                for r in nz[cross]:  # once per coupling pixel
                    ls = np.unique(col_block[A.indices[A.indptr[r]:A.indptr[r + 1]]])
                    base = root(ls[0])
                    for other in ls[1:]:
                        o = root(other)
                        if o != base:
                            parent[max(o, base)] = min(o, base)
                            base = min(o, base)
                col_block = np.array([root(a) for a in range(uniq.size)])[col_block]
    # renumber the blocks by first appearance order of their smallest member
    _, col_block = np.unique(col_block, return_inverse=True)
    nblocks = int(col_block.max()) + 1 if N else 0
    cols = np.argsort(col_block, kind="stable").astype(np.int64)
    col_ptr = np.concatenate([[0], np.cumsum(np.bincount(col_block, minlength=nblocks))]).astype(np.int64)
    # a pixel belongs to the block of its channels (all of them share one now)
    counts = np.diff(A.indptr)
    row_block = np.full(P, -1, dtype=np.int64)
    has = counts > 0
    row_block[has] = col_block[A.indices[A.indptr[:-1][has]]]
    used = np.flatnonzero(has)
    rows = used[np.argsort(row_block[used], kind="stable")].astype(np.int64)
    row_ptr = np.concatenate([[0], np.cumsum(np.bincount(row_block[used], minlength=nblocks))]).astype(np.int64)
    return Blocks(cols=cols, col_ptr=col_ptr, rows=rows, row_ptr=row_ptr,
                  empty_rows=np.flatnonzero(~has).astype(np.int64))


@dataclass(frozen=True)
class BlockData:
    """One block's bounded problem: ``min ||A r + p - s||`` over ``lo <= r <= hi`` at a given ``p``.

    Attributes
    ----------
    A : scipy.sparse.csr_matrix, shape (P_b, N_b)
    At : scipy.sparse.csr_matrix, shape (N_b, P_b)
        ``A.T`` in CSR (the products with it run as fast as with ``A``).
    s : ndarray, shape (P_b,)
        Target surface on the block's pixels.
    lo, hi : ndarray, shape (N_b,)
        Bounds of the block's channels.
    """

    A: sp.csr_matrix
    At: sp.csr_matrix
    s: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def mu_scale(self) -> float:
        """Scale of the gradient ``A^T (A r + p - s)``: ``max |A^T s|`` (at least 1)."""
        return max(1.0, float(np.abs(self.At @ self.s).max(initial=0.0)))

    @property
    def diag(self) -> np.ndarray:
        """Diagonal of ``M = A^T A`` (squared column norms)."""
        return np.asarray(self.A.multiply(self.A).sum(axis=0)).ravel()


@dataclass(frozen=True)
class BlockAffine:
    """A block's least squares for given active sets, as a function of the piston.

    The channels of ``lower`` sit at ``lo``, those of ``upper`` at ``hi``; the
    free ones are ``r_F(p) = x_F - p y_F`` (``x`` holds the bound values on the
    active sets, ``y`` zeros there). ``S(p) = sum0 + p * slope`` is the block's
    residual sum ``1^T (A r(p) + p - s)``.
    """

    x: np.ndarray
    y: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    sum0: float
    slope: float
    direct: bool = False  # solved by a factorisation (the next active sets of this block go straight to one)

    def at(self, p: float) -> np.ndarray:
        """The remnants ``r(p)``."""
        return self.x - p * self.y


def _cg(data: BlockData, free: np.ndarray, rhs: np.ndarray, x0: np.ndarray, inv_diag: np.ndarray,
        rtol: float = CG_RTOL, max_iter: int | None = None) -> tuple[np.ndarray, int, bool]:
    """Solve ``M_FF x = rhs`` (columns of ``rhs`` at once) by Jacobi-preconditioned CG.

    ``M = A^T A`` restricted to the channels where ``free`` is True; entries of
    ``x`` outside ``free`` stay 0. ``rhs`` and ``x0`` are (N_b, k).
    Converges to the minimum-norm solution from ``x0 = 0`` when ``M_FF`` is singular
    (the right-hand sides are in its range).
    """
    A, At = data.A, data.At
    f = free[:, None].astype(float)

    def op(v):  # column by column: scipy's CSR product of one vector beats its (n, k) product
        v = v * f
        return np.stack([At @ (A @ v[:, j]) for j in range(v.shape[1])], axis=1) * f

    x = x0 * f
    r = rhs * f - op(x)
    z = r * inv_diag[:, None]
    d = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    bnorm = np.sqrt(np.einsum("ij,ij->j", rhs * f, rhs * f))
    stop = rtol * np.where(bnorm > 0, bnorm, 1.0)
    n = int(free.sum())
    top = 10 * n + 20 if max_iter is None else int(max_iter)
    it = 0
    ok = False
    while True:  # once per CG iteration
        if np.all(np.sqrt(np.einsum("ij,ij->j", r, r)) <= stop):
            ok = True
            break
        if it >= top:
            break
        it += 1
        q = op(d)
        dq = np.einsum("ij,ij->j", d, q)
        alpha = np.divide(rz, dq, out=np.zeros_like(rz), where=dq > 0)
        x += alpha * d
        r -= alpha * q
        z = r * inv_diag[:, None]
        rz_new = np.einsum("ij,ij->j", r, z)
        beta = np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0)
        rz = rz_new
        d = z + beta * d
    return x, it, ok


def _inv_diag(data: BlockData) -> np.ndarray:
    dg = data.diag
    return np.divide(1.0, dg, out=np.ones_like(dg), where=dg > 0)


METHODS = ("auto", "cg", "lu")


def _lu(matrix: sp.spmatrix, symmetric: bool):
    """SuperLU with the minimum degree ordering of ``A + A^T``, preferring diagonal pivots.

    SPD ``M`` takes its diagonal pivots; a square influence matrix keeps threshold
    pivoting (0.1) but prefers the diagonal, which on giant-1024's segments factorises
    in about 2/3 of the time of plain partial pivoting, with the same residual.
    """
    import scipy.sparse.linalg as spl

    return spl.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0 if symmetric else 0.1,
                    options={"SymmetricMode": True})


def _free_solver(data: BlockData, free: np.ndarray, method: str, info: dict | None = None):
    """``solve(rhs, x0)``: the least squares of the free channels for (N_b, k) right-hand sides.

    ``rhs`` are ``A_F^T t`` for targets ``t``; the answer is 0 outside ``free``.

    * ``"cg"``: Jacobi-preconditioned CG on ``M_FF = A_F^T A_F`` from ``x0``.
    * ``"lu"``: SuperLU of ``M_FF``.
    * ``"auto"`` (what the plan uses, chosen by measurement, see the README): a square
      ``A_F`` (as many pixels as free channels, ``pixels_per_pitch = 1``) is factorised
      itself, which squares no condition number; otherwise CG, handing over to the LU of
      ``M_FF`` when it has not converged in ``CG_MAX_ITER`` iterations (an ill-conditioned
      block: sampling that misses the checkerboard mode).

    ``info["direct"]`` is set when a factorisation was used.
    """
    info = {} if info is None else info
    info["direct"] = method == "lu"
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    idx = np.flatnonzero(free)
    if idx.size == 0:
        return lambda rhs, x0: np.zeros_like(rhs)
    AF = data.A[:, idx] if idx.size < free.size else data.A

    def scatter(fn):
        def solve(rhs, x0):
            out = np.zeros_like(rhs)
            out[idx] = fn(rhs, x0)
            return out
        return solve

    if method == "auto" and AF.shape[0] == idx.size:
        try:
            lu = _lu(AF, symmetric=False)
        except RuntimeError:  # exactly singular: least squares it is
            pass
        else:
            # rhs = A_F^T t; with A_F square the fit is exact, A_F r = t, and A_F^T is invertible too
            luT = lambda rhs, x0: lu.solve(np.ascontiguousarray(rhs[idx]), trans="T")  # noqa: E731
            info["direct"] = True
            return scatter(lambda rhs, x0: lu.solve(luT(rhs, x0)))
    if method in ("cg", "auto"):
        cap = CG_MAX_ITER if method == "auto" else None

        def cg_or_lu(rhs, x0):
            x, it, ok = _cg(data, free, rhs, x0, _inv_diag(data), max_iter=cap)
            if ok:
                return x[idx]
            info["direct"] = True
            return _lu(AF.T @ AF, symmetric=True).solve(np.ascontiguousarray(rhs[idx]))

        return scatter(cg_or_lu)
    lu = _lu(AF.T @ AF, symmetric=True)
    return scatter(lambda rhs, x0: lu.solve(np.ascontiguousarray(rhs[idx])))


REFINE_RTOL = 1e-12  # relative residual at which the refinement on a template factorisation stops (as CG)
REFINE_MAX_ITER = 8  # refinement steps before the block's own solver takes over


def pattern_key(A: sp.csr_matrix) -> tuple:
    """Shape and sparsity pattern of ``A`` as a hashable key (blocks with equal keys share a template)."""
    import hashlib

    h = hashlib.blake2b(np.ascontiguousarray(A.indptr, dtype=np.int64).tobytes(), digest_size=16)
    h.update(np.ascontiguousarray(A.indices, dtype=np.int64).tobytes())
    return A.shape, A.nnz, h.hexdigest()


@dataclass(frozen=True)
class BlockFactor:
    """A factorisation of one block, used for every block of the same geometry.

    The segments of a segmented mirror meet their pixel grids at the same offset
    (:func:`remnant.mirror.targets.segment_pixel_axes`), so their influence blocks
    agree up to rounding. One SuperLU factorisation ``T`` of a block's matrix ``K``
    (``A`` itself when square, else ``M = A^T A``) then solves every such block
    ``K_b z = t`` by iterative refinement against the block's own ``K_b``:
    ``z <- z + T^{-1} (t - K_b z)`` until ``||t - K_b z|| <= REFINE_RTOL ||t||`` (as CG's
    stop), or back to the block's own solver when a step does not halve the residual.
    The answer is that of block ``b``'s own equations; ``T`` only speeds it up
    (one or two steps when ``K_b - K`` is rounding).

    Attributes
    ----------
    key : tuple
        :func:`pattern_key` of the block it was made from.
    square : bool
        ``T`` factorises ``A`` (one pixel per channel) rather than ``A^T A``.
    lu : scipy.sparse.linalg.SuperLU
    """

    key: tuple
    square: bool
    lu: object

    @classmethod
    def of(cls, data: BlockData) -> BlockFactor | None:
        """Factorise a block with every channel free (None if it is singular)."""
        A = data.A
        square = A.shape[0] == A.shape[1]
        try:
            lu = _lu(A if square else data.At @ A, symmetric=not square)
        except RuntimeError:  # exactly singular
            return None
        return cls(key=pattern_key(A), square=square, lu=lu)

    def solve(self, data: BlockData, s: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
        """The least squares of ``data``'s block with every channel free, for targets ``[s, 1]``.

        ``rhs`` are ``A^T [s, 1]`` (N_b, 2). Returns the (N_b, 2) solutions, or None when
        the block is not of this geometry or the refinement does not converge.
        """
        A, At = data.A, data.At
        if pattern_key(A) != self.key:
            return None
        if self.square:  # A invertible: the fit is exact, A z = [s, 1]
            t = np.stack([s, np.ones(s.size)], axis=1)

            def op(z):
                return np.stack([A @ z[:, 0], A @ z[:, 1]], axis=1)
        else:
            t = rhs

            def op(z):
                return np.stack([At @ (A @ z[:, 0]), At @ (A @ z[:, 1])], axis=1)
        tn = np.sqrt(np.einsum("ij,ij->j", t, t))
        stop = REFINE_RTOL * np.where(tn > 0, tn, 1.0)
        z = self.lu.solve(np.ascontiguousarray(t))
        last = np.inf
        for _ in range(REFINE_MAX_ITER):  # once per refinement step
            res = t - op(z)
            rn = np.sqrt(np.einsum("ij,ij->j", res, res))
            if np.all(rn <= stop):
                return z
            worst = float(np.max(rn / stop))
            if worst > 0.5 * last:  # not contracting (another matrix, or rounding of an ill-conditioned one)
                return None
            last = worst
            z = z + self.lu.solve(np.ascontiguousarray(res))
        return None


def solve_block_sets(data: BlockData, lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                     start: BlockAffine | None = None, method: str = "auto",
                     template: BlockFactor | None = None) -> BlockAffine:
    """One block's least squares with the channels of ``lower``/``upper`` held at their bounds (pure).

    Solves ``M_FF x_F = A_F^T (s - A_B r_B)`` and ``M_FF y_F = A_F^T 1`` (the free
    channels F, ``M = A^T A``), so that ``r_F(p) = x_F - p y_F`` for any piston
    ``p``. A thread or a Dask task can run it: it reads only its arguments.

    Parameters
    ----------
    data : BlockData
    lower, upper : ndarray of bool, shape (N_b,), optional
        Channels held at ``lo`` and at ``hi`` (default: none, the unbounded fit).
    start : BlockAffine, optional
        A warm start (the same block's solution for other active sets).
    method : {"auto", "cg", "lu"}
        How the free channels' least squares is solved (see :func:`_free_solver`).
        With CG from zero, ``x`` and ``y`` are the minimum-norm solutions when ``M_FF``
        is singular.
    template : BlockFactor, optional
        The factorisation of a block with the same sparsity (another segment of the same
        geometry): with no channel held it solves this block by iterative refinement
        against the block's own matrix (:meth:`BlockFactor.solve`), falling back to
        ``method`` should the refinement not converge.
    """
    A, At = data.A, data.At
    P_b, n = A.shape
    lower = np.zeros(n, dtype=bool) if lower is None else lower
    upper = np.zeros(n, dtype=bool) if upper is None else upper
    free = ~(lower | upper)
    rb = np.where(lower, data.lo, np.where(upper, data.hi, 0.0))
    resid = data.s - A @ rb if (lower.any() or upper.any()) else data.s
    rhs = np.stack([At @ resid, At @ np.ones(P_b)], axis=1)
    x0 = np.zeros((n, 2)) if start is None else np.stack([start.x, start.y], axis=1)
    info: dict = {}
    if method == "auto" and start is not None and start.direct and free.sum() < data.A.shape[0]:
        method = "lu"  # CG stalled on this block (or it was square): factorise at once
    xy = None
    if template is not None and not (lower.any() or upper.any()):
        xy = template.solve(data, data.s, rhs)
        info["direct"] = xy is not None
    if xy is None:
        xy = _free_solver(data, free, method, info)(rhs, x0)
    x = np.where(free, xy[:, 0], rb)
    y = np.where(free, xy[:, 1], 0.0)
    return BlockAffine(x=x, y=y, lower=lower, upper=upper, sum0=float(np.sum(A @ x - data.s)),
                       slope=float(P_b - np.sum(A @ y)), direct=bool(info.get("direct")))


def active_sets(data: BlockData, sol: BlockAffine, p: float) -> tuple[np.ndarray, np.ndarray]:
    """The next active sets of the primal-dual active set method for one block at piston ``p`` (pure).

    A free channel past a bound joins that bound's set; a held channel stays held
    while the gradient ``mu = A^T (A r + p - s)`` pushes it against its bound
    (``mu > 0`` at ``lo``, ``mu < 0`` at ``hi``) and is freed otherwise.
    """
    r = sol.at(p)
    free = ~(sol.lower | sol.upper)
    if not (sol.lower.any() or sol.upper.any()):
        return r < data.lo, r > data.hi
    mu = data.At @ (data.A @ r + p - data.s)
    # tolerances keep a channel that sits on its bound with no pull either way from toggling
    tr = SET_TOL * (data.hi - data.lo)
    tm = SET_TOL * data.mu_scale
    return (np.where(free, r < data.lo - tr, sol.lower & (mu > -tm)),
            np.where(free, r > data.hi + tr, sol.upper & (mu < tm)))


def block_pieces(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray, blocks: Blocks) -> list:
    """``(A_b, s_b, lo_b, hi_b)`` of every block (one permutation of ``A``, then contiguous slices)."""
    Ap = sp.csr_matrix(A)[blocks.rows]
    if not np.array_equal(blocks.cols, np.arange(blocks.cols.size)):  # segments not contiguous channel ranges
        Ap = Ap[:, blocks.cols].tocsr()
    out = []
    for b in range(blocks.count):  # once per block
        r0, r1 = blocks.row_ptr[b], blocks.row_ptr[b + 1]
        c0, c1 = blocks.col_ptr[b], blocks.col_ptr[b + 1]
        cols = blocks.cols[c0:c1]
        out.append((Ap[r0:r1, c0:c1].tocsr(), surface[blocks.rows[r0:r1]], lo[cols], hi[cols]))
    return out


def block_data(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray, blocks: Blocks) -> list:
    """The :class:`BlockData` of every block (:func:`block_pieces` with ``A_b^T``)."""
    return _part_data(block_pieces(A, surface, lo, hi, blocks))


@dataclass(frozen=True)
class BlockSolveStats:
    """How a block solve went: blocks, active-set passes, block solves, whether the reference took over."""

    blocks: int
    passes: int
    bounded_blocks: int
    block_solves: int
    fallback: bool = False


def _map(fn, items: list, workers: int, progress, stage: str) -> list:
    """``[fn(i) for i in items]`` on ``workers`` threads, in order; ``progress(done, total, stage)``."""
    total = len(items)
    if progress is not None:
        progress(0, total, stage)
    if workers <= 1 or total <= 1:
        out = []
        for k, it in enumerate(items):  # once per block
            out.append(fn(it))
            if progress is not None:
                progress(k + 1, total, stage)
        return out
    with ThreadPoolExecutor(max_workers=workers) as ex:
        futures = [ex.submit(fn, it) for it in items]
        out = []
        for k, fut in enumerate(futures):  # results in block order: the answer is thread-count free
            out.append(fut.result())
            if progress is not None:
                progress(k + 1, total, stage)
    return out


def default_workers() -> int:
    """Threads for the block solves: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _piston_terms(sol: BlockAffine) -> tuple[float, float, float, float]:
    """A block's share of the piston equation: ``(sum0, slope, x . y, y . y)``."""
    return sol.sum0, sol.slope, float(sol.x @ sol.y), float(sol.y @ sol.y)


def _piston(sols: list, empty_s: np.ndarray, P: int) -> float:
    """The piston that zeroes the total residual sum of the affine block solutions.

    ``sols`` are the blocks' :class:`BlockAffine` or their :func:`_piston_terms`, in block
    order (the sums run in that order, whoever computed the terms).
    When no piston moves it (a constant is in the range of the free channels'
    influence) every piston fits equally: take the one of least norm
    ``||r||^2 + p^2``, as LSMR from zero does.
    """
    terms = [t if isinstance(t, tuple) else _piston_terms(t) for t in sols]
    sum0 = sum(t[0] for t in terms) - float(empty_s.sum())
    slope = sum(t[1] for t in terms) + float(empty_s.size)
    if slope > PISTON_FREE * max(P, 1):
        return -sum0 / slope
    return sum(t[2] for t in terms) / (1.0 + sum(t[3] for t in terms))


def _shared_patterns(keys: list) -> dict:
    """``{pattern key: [blocks]}`` of the sparsity patterns that two or more blocks share, in block order."""
    groups: dict = {}
    for b, k in enumerate(keys):  # once per block
        groups.setdefault(k, []).append(b)
    return {k: bs for k, bs in groups.items() if len(bs) > 1}


def block_templates(data: list) -> list:
    """A shared :class:`BlockFactor` for every block whose sparsity another block repeats (None elsewhere).

    Blocks are grouped by :func:`pattern_key`; the first block of each group of two or
    more is factorised, and the group shares it. The factorisations are made in the
    calling thread, which outlives the pool threads that solve with them (SuperLU's
    solve only reads a factor, so the threads may share one).
    """
    groups = list(_shared_patterns([pattern_key(d.A) for d in data]).values())
    factors = [BlockFactor.of(data[bs[0]]) for bs in groups]  # once per group (one on a segmented mirror)
    out = [None] * len(data)
    for bs, f in zip(groups, factors, strict=True):
        for b in bs:  # once per block of the group
            out[b] = f
    return out


def solve_blocks(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 labels: np.ndarray | None = None, workers: int | None = None,
                 progress: Callable[[int, int, str], None] | None = None, method: str = "auto"):
    """Bounded least squares with a free piston, block by block (see the module docstring).

    The primal-dual active set method runs on the whole problem at once: each pass
    solves the blocks whose active sets changed (in parallel), then the piston from
    the scalar equation ``S(p) = 0``, then every block's next active sets. It stops
    when no set changes, which is the optimum (all KKT conditions hold). Should the
    sets not settle in ``PDAS_MAX_ITER`` passes, the global ``lsq_linear`` takes over.

    Returns
    -------
    r_free, p_free : ndarray (N,), float
        The unbounded solution.
    r, p : ndarray (N,), float
        The bounded solution.
    stats : BlockSolveStats
    """
    P, N = A.shape
    workers = default_workers() if workers is None else int(workers)
    blocks = influence_blocks(A, labels)
    data = block_data(A, surface, lo, hi, blocks)
    empty_s = surface[blocks.empty_rows]
    B = blocks.count

    def gather(sols, p):
        r = np.empty(N)
        for b in range(B):  # once per block
            r[blocks.cols[blocks.col_ptr[b]:blocks.col_ptr[b + 1]]] = sols[b].at(p)
        return r

    templates = block_templates(data) if method == "auto" else [None] * B
    sols = _map(lambda b: solve_block_sets(data[b], method=method, template=templates[b]), list(range(B)), workers,
                progress, "fit")
    p_free = _piston(sols, empty_s, P)
    r_free = gather(sols, p_free)
    solves, bounded = B, set()
    p = p_free
    for it in range(1, PDAS_MAX_ITER + 1):  # once per active-set pass
        sets = _map(lambda b, p=p: active_sets(data[b], sols[b], p), list(range(B)), workers, None, "")
        todo = [b for b in range(B) if not (np.array_equal(sets[b][0], sols[b].lower)
                                             and np.array_equal(sets[b][1], sols[b].upper))]
        if not todo:
            return r_free, p_free, gather(sols, p), p, BlockSolveStats(B, it - 1, len(bounded), solves)
        bounded.update(todo)
        new = _map(lambda b, sets=sets: solve_block_sets(data[b], *sets[b], start=sols[b], method=method), todo,
                   workers, progress, f"bounds (pass {it})")
        for b, sol in zip(todo, new, strict=True):
            sols[b] = sol
        solves += len(todo)
        p = _piston(sols, empty_s, P)
    from .targets import solve_remnants_lsq

    ref = solve_remnants_lsq(A, surface, lo, hi)
    return r_free, p_free, ref.remnant, ref.piston, BlockSolveStats(B, PDAS_MAX_ITER, len(bounded), solves, True)


# ---------------------------------------------------------------------------
# the same solve as Dask tasks: parts of consecutive blocks live on the workers
# ---------------------------------------------------------------------------
def _part_data(items: list) -> list:
    """A part's :class:`BlockData` from ``(A, s, lo, hi)`` (``A^T`` is made on the worker)."""
    return [BlockData(A=A, At=A.T.tocsr(), s=s, lo=lo, hi=hi) for A, s, lo, hi in items]


def _part_fit(data: list, templates: dict, keys: list, method: str) -> list:
    """The unbounded fit of a part's blocks, with the templates their groups share (as the threads do).

    ``templates`` maps a pattern key to the :func:`block_pieces` of its template block.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        factors = {k: BlockFactor.of(_part_data([pc])[0]) for k, pc in templates.items()}
        return [solve_block_sets(d, method=method, template=factors.get(k)) for d, k in zip(data, keys, strict=True)]


def _part_pass(data: list, sols: list, p: float, method: str) -> tuple[list, list]:
    """One active-set pass of a part: the next sets at piston ``p``, and the re-solve of the blocks they change."""
    from threadpoolctl import threadpool_limits

    out, changed = list(sols), []
    with threadpool_limits(limits=1, user_api="blas"):
        for i, (d, sol) in enumerate(zip(data, sols, strict=True)):  # once per block of the part
            lower, upper = active_sets(d, sol, p)
            if not (np.array_equal(lower, sol.lower) and np.array_equal(upper, sol.upper)):
                out[i] = solve_block_sets(d, lower, upper, start=sol, method=method)
                changed.append(i)
    return out, changed


def _part_terms(sols: list) -> list:
    return [_piston_terms(f) for f in sols]


def _pass_summary(result: tuple) -> tuple[list, list]:
    return result[1], _part_terms(result[0])


def _pass_sols(result: tuple) -> list:
    return result[0]


def _part_at(sols: list, p: float) -> list:
    return [f.at(p) for f in sols]


def solve_blocks_dask(client, A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      labels: np.ndarray | None = None, progress: Callable[[int, int, str], None] | None = None,
                      method: str = "auto", parts: int | None = None):
    """:func:`solve_blocks` with the blocks as Dask tasks, bit for bit the same answer.

    The blocks are cut into ``parts`` runs of consecutive blocks (default: two per
    worker), scattered once to the workers, where they stay: every pass is one task
    per part (the fit, then the active-set passes), and only the piston terms, the
    changed blocks and finally the remnants come back. Each part factorises the
    template of its groups (the same block the threads factorise, so the same LU),
    and the client sums the piston terms in block order, as :func:`solve_blocks` does.
    """
    P, N = A.shape
    blocks = influence_blocks(A, labels)
    pieces = block_pieces(A, surface, lo, hi, blocks)  # A^T is made on the workers
    empty_s = surface[blocks.empty_rows]
    B = blocks.count
    keys = [pattern_key(pc[0]) for pc in pieces]
    shared = {k: bs[0] for k, bs in _shared_patterns(keys).items()} if method == "auto" else {}
    tkeys = [k if k in shared else None for k in keys]
    n_parts = parts or 2 * max(1, len(client.scheduler_info().get("workers", {})))
    n_parts = max(1, min(int(n_parts), B))
    bounds = np.linspace(0, B, n_parts + 1).round().astype(int)
    spans = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]

    def report(done, stage):
        if progress is not None:
            progress(done, B, stage)

    report(0, "fit")
    # hash=False: no token of the 0.3 GB of blocks (giant-1024), they are sent once anyway
    items = client.scatter([pieces[a:b] for a, b in spans], hash=False)
    # the template blocks once to every worker (the same pieces the threads factorise); none may be shared
    tdata = client.scatter({str(i): pieces[b] for i, b in enumerate(shared.values())}, broadcast=True,
                           hash=False) if shared else {}
    tname = {k: str(i) for i, k in enumerate(shared)}
    dfut = [client.submit(_part_data, it, pure=False) for it in items]
    sfut = [client.submit(_part_fit, df, {k: tdata[tname[k]] for k in set(tkeys[a:b]) if k is not None},
                          tkeys[a:b], method, pure=False) for df, (a, b) in zip(dfut, spans, strict=True)]
    terms = [t for part in client.gather([client.submit(_part_terms, f, pure=False) for f in sfut]) for t in part]
    report(B, "fit")

    def gather(p):
        r = np.empty(N)
        blocks_r = [x for part in client.gather([client.submit(_part_at, f, p, pure=False) for f in sfut])
                    for x in part]
        for b in range(B):  # once per block
            r[blocks.cols[blocks.col_ptr[b]:blocks.col_ptr[b + 1]]] = blocks_r[b]
        return r

    p_free = _piston(terms, empty_s, P)
    r_free = gather(p_free)
    solves, bounded, p = B, set(), p_free
    for it in range(1, PDAS_MAX_ITER + 1):  # once per active-set pass
        pfut = [client.submit(_part_pass, df, f, p, method, pure=False) for df, f in zip(dfut, sfut, strict=True)]
        summary = client.gather([client.submit(_pass_summary, f, pure=False) for f in pfut])
        todo = [a + i for (a, _), (changed, _) in zip(spans, summary, strict=True) for i in changed]
        if not todo:
            return r_free, p_free, gather(p), p, BlockSolveStats(B, it - 1, len(bounded), solves)
        report(0, f"bounds (pass {it})")
        bounded.update(todo)
        solves += len(todo)
        sfut = [client.submit(_pass_sols, f, pure=False) for f in pfut]
        terms = [t for _, part in summary for t in part]
        report(B, f"bounds (pass {it})")
        p = _piston(terms, empty_s, P)
    from .targets import solve_remnants_lsq

    ref = solve_remnants_lsq(A, surface, lo, hi)
    return r_free, p_free, ref.remnant, ref.piston, BlockSolveStats(B, PDAS_MAX_ITER, len(bounded), solves, True)
