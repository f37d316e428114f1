"""The wavefront sensor's reconstructor: per-channel errors from the surface, sparse and local.

A wavefront sensor (an interferometer, or a sensor that reports the height map) sees the surface
``h = A r + n`` on the pupil pixels, with the influence matrix ``A`` (pixels x channels) and noise
``n`` per pixel. The controller needs per-channel errors ``e = r - r_d``. The regularised least
squares estimate from the surface residual ``h - A r_d`` is

    e_hat = R (h - A r_d),   R = (A^T A + eps I)^-1 A^T,

and the published HDM simulations close their loop the same way. The full ``R`` is dense, and
computing it is out of reach at 10^6 channels. This module builds a local, sparse ``R`` instead.
Row ``j`` uses only the pixels ``S_j`` that channel ``j`` moves (the support of column ``j`` of
``A``). It models as unknowns only the channels ``J_j`` of the same segment within
``sensor.reach_pitches`` of ``j``, so it solves

    min ||A[S_j, J_j] x - h[S_j]||^2 + eps ||x||^2

and keeps the component of ``x`` that belongs to ``j``:

    R[j, S_j] = (e_j^T (B^T B + eps I)^-1 B^T),   B = A[S_j, J_j]   (|S_j| x |J_j|, dense, small).

So ``R`` has exactly the sparsity of ``A^T``, and it shares ``A``'s CSC index arrays: its storage
is one float64 per nonzero of ``A``. For every channel ``k`` in ``J_j``, ``(R A)[j, k]`` equals
``delta_jk`` up to ``eps``. What remains of ``R A - I`` is the leak of channels outside ``J_j``
that reach into ``S_j`` (:attr:`Reconstructor.leak`). The estimate is ``e_hat = (R A) e + R n``.
With a leak below 1, driving ``e_hat`` to zero drives ``e`` to zero. The noise gain of row ``j``
is ``||R[j, :]||_2``, and ``e_hat_j`` has noise ``noise_nm * ||R[j, :]||_2``.

``eps = sensor.regularisation * mean(diag(A^T A))``. With ``regularisation = 0`` a local system
that is singular (fewer pixels than unknowns, or channels the pixels cannot tell apart) is an
:class:`~remnant.errors.InputError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .._jit import parallel_kernel, prange
from ..errors import InputError
from .geometry import same_segment_pairs

__all__ = ["Reconstructor", "build_reconstructor", "SINGULAR"]

#: a Cholesky pivot below this fraction of the largest diagonal counts as singular
SINGULAR = 1e-10


@parallel_kernel
def _local_rows(a_ptr, a_pix, a_val, nb_ptr, nb_idx, eps, r_val, pivot):
    """Row ``j`` of the local reconstructor for every channel ``j`` (parallel over channels).

    ``a_ptr, a_pix, a_val``: ``A`` in CSC (pixels sorted within a column). ``nb_ptr, nb_idx``: the
    unknowns ``J_j`` of each row, ``j`` first. Writes ``r_val[a_ptr[j]:a_ptr[j+1]]`` (the row on
    column ``j``'s pixels) and ``pivot[j]``, the smallest Cholesky pivot over the largest diagonal
    (0 for an empty column).
    """
    N = a_ptr.shape[0] - 1
    for j in prange(N):
        s0, s1 = a_ptr[j], a_ptr[j + 1]
        ns = s1 - s0
        n = nb_ptr[j + 1] - nb_ptr[j]
        if ns == 0:
            pivot[j] = 0.0
            continue
        B = np.zeros((ns, n))
        for k in range(n):  # column J_k of A on the pixels S_j: merge two sorted pixel lists
            c = nb_idx[nb_ptr[j] + k]
            q, q1 = a_ptr[c], a_ptr[c + 1]
            for i in range(ns):
                p = a_pix[s0 + i]
                while q < q1 and a_pix[q] < p:
                    q += 1
                if q == q1:
                    break
                if a_pix[q] == p:
                    B[i, k] = a_val[q]
        M = np.zeros((n, n))
        for a in range(n):
            for b in range(a + 1):
                acc = 0.0
                for i in range(ns):
                    acc += B[i, a] * B[i, b]
                M[a, b] = acc
            M[a, a] += eps
        top = 0.0
        for a in range(n):
            top = max(top, M[a, a])
        # Cholesky M = L L^T in place (lower triangle)
        low = np.inf
        for a in range(n):
            d = M[a, a]
            for k in range(a):
                d -= M[a, k] * M[a, k]
            low = min(low, d / top if top > 0.0 else 0.0)
            if d <= 0.0:
                low = 0.0
                break
            d = np.sqrt(d)
            M[a, a] = d
            for b in range(a + 1, n):
                x = M[b, a]
                for k in range(a):
                    x -= M[b, k] * M[a, k]
                M[b, a] = x / d
        pivot[j] = low
        if low <= 0.0:
            continue
        # z = M^-1 e_0: forward L y = e_0, then back L^T z = y
        z = np.zeros(n)
        for a in range(n):
            x = 1.0 if a == 0 else 0.0
            for k in range(a):
                x -= M[a, k] * z[k]
            z[a] = x / M[a, a]
        for a in range(n - 1, -1, -1):
            x = z[a]
            for k in range(a + 1, n):
                x -= M[k, a] * z[k]
            z[a] = x / M[a, a]
        for i in range(ns):
            acc = 0.0
            for k in range(n):
                acc += B[i, k] * z[k]
            r_val[s0 + i] = acc


@dataclass(frozen=True)
class Reconstructor:
    """A sparse local reconstructor ``R`` (channels x pixels) with the sparsity of ``A^T``.

    Attributes
    ----------
    ptr, pix : ndarray of int64
        ``A`` in CSC: the pixels of channel ``j`` are ``pix[ptr[j]:ptr[j+1]]`` (sorted).
    a_val, r_val : ndarray of float64
        ``A[pix, j]`` and ``R[j, pix]`` on those positions.
    row_ptr, row_ch, row_val : ndarray
        ``A`` in CSR: the channels each pixel sees (a changed pixel refreshes their estimates).
    eps : float
        The absolute regularisation ``eps`` (nm^2 per nm^2).
    noise_gain : ndarray, shape (N,)
        ``||R[j, :]||_2``: the estimate's noise per nm of pixel noise.
    leak : float
        ``max_j sum_k |(R A - I)[j, k]|``: how far ``R A`` is from the identity (below 1: the
        estimates vanish only when the errors do).
    build_s : float
        Wall seconds to build.
    """

    ptr: np.ndarray
    pix: np.ndarray
    a_val: np.ndarray
    r_val: np.ndarray
    row_ptr: np.ndarray
    row_ch: np.ndarray
    row_val: np.ndarray
    eps: float
    noise_gain: np.ndarray
    leak: float
    build_s: float

    @property
    def nbytes(self) -> int:
        """Memory of the kernel's arrays (bytes)."""
        return int(sum(a.nbytes for a in (self.ptr, self.pix, self.a_val, self.r_val, self.row_ptr, self.row_ch,
                                        self.row_val)))

    def matrix(self) -> sp.csr_matrix:
        """``R`` as a SciPy matrix (channels x pixels), for tests and analysis."""
        P = int(self.row_ptr.shape[0] - 1)
        return sp.csc_matrix((self.r_val, self.pix, self.ptr), shape=(P, self.ptr.shape[0] - 1)).T.tocsr()

    def estimate(self, residual: np.ndarray) -> np.ndarray:
        """``R @ residual``: per-channel error estimates (N,) from a surface residual (P,) nm."""
        return self.matrix() @ np.asarray(residual, dtype=np.float64)


def _neighbours(positions_mm: np.ndarray, segment_of: np.ndarray, radius_mm: float):
    """CSR of the channels of the same segment within ``radius_mm`` of each channel, itself first."""
    N = positions_mm.shape[0]
    pr, pc = same_segment_pairs(positions_mm, segment_of, radius_mm * (1 + 1e-9))
    rows = np.concatenate([np.arange(N), pr])
    cols = np.concatenate([np.arange(N), pc])
    # itself first, then the others in channel order: sort by (row, col != row, col)
    order = np.lexsort((cols, cols != rows, rows))
    rows, cols = rows[order], cols[order]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=N))]).astype(np.int64)
    return ptr, cols.astype(np.int64)


def build_reconstructor(A: sp.spmatrix, positions_mm: np.ndarray, segment_of: np.ndarray,
                        pixel_segment: np.ndarray, pitch_mm: float, reach_pitches: float = 2.5,
                        regularisation: float = 1e-3) -> Reconstructor:
    """Build the local regularised least-squares reconstructor of an influence matrix (module doc).

    Parameters
    ----------
    A : scipy.sparse matrix, shape (P, N)
        The influence matrix (surface nm per nm of remnant) on the pupil pixels.
    positions_mm : ndarray, shape (N, 2)
    segment_of : ndarray of int, shape (N,)
    pixel_segment : ndarray of int, shape (P,)
        Segment of each pixel; an entry of ``A`` across segments is an error (segments run in
        parallel and share nothing).
    pitch_mm, reach_pitches : float
        The unknowns of row ``j`` are the channels within ``reach_pitches * pitch_mm`` of ``j``.
    regularisation : float
        ``eps`` relative to the mean of ``diag(A^T A)``; 0 for none.

    Returns
    -------
    Reconstructor

    Raises
    ------
    InputError
        No pixels; a channel with no pixel; a segment with fewer pixels than channels; a singular
        local system without regularisation.
    """
    t0 = time.perf_counter()
    P, N = A.shape
    if P == 0:
        raise InputError("sensor.kind = 'wavefront' needs surface pixels, and this mirror has none; use the "
                         "remnant sensor or a pixel grid (surface.pixels_per_pitch)")
    A = sp.csc_matrix(A, dtype=np.float64)
    A.sum_duplicates()
    A.eliminate_zeros()
    A.sort_indices()
    ptr, pix, val = A.indptr.astype(np.int64), A.indices.astype(np.int64), A.data.astype(np.float64)
    counts = np.diff(ptr)
    if (counts == 0).any():
        j = int(np.flatnonzero(counts == 0)[0])
        raise InputError(f"sensor.kind = 'wavefront': channel {j} moves no surface pixel "
                         f"({int((counts == 0).sum())} such channels), so no sensor can see it; "
                         "raise surface.pixels_per_pitch or use the remnant sensor")
    col_of = np.repeat(np.arange(N), counts)
    across = pixel_segment[pix] != segment_of[col_of]
    if across.any():
        raise InputError(f"sensor.kind = 'wavefront': channel {int(col_of[across][0])} moves pixels of another "
                         "segment; the wavefront sensor needs segments whose surfaces do not overlap")
    seg_px = np.bincount(pixel_segment, minlength=int(segment_of.max()) + 1)
    seg_ch = np.bincount(segment_of, minlength=seg_px.size)
    few = np.flatnonzero(seg_px < seg_ch)
    if few.size:
        g = int(few[0])
        raise InputError(f"sensor.kind = 'wavefront': segment {g} has {int(seg_px[g])} pixels for "
                         f"{int(seg_ch[g])} channels, too few to reconstruct; raise surface.pixels_per_pitch")
    diag = np.bincount(col_of, weights=val * val, minlength=N)
    eps = float(regularisation) * float(diag.mean())
    nb_ptr, nb_idx = _neighbours(np.asarray(positions_mm, dtype=np.float64), np.asarray(segment_of),
                                 float(reach_pitches) * float(pitch_mm))
    r_val = np.zeros_like(val)
    pivot = np.zeros(N)
    _local_rows(ptr, pix, val, nb_ptr, nb_idx, eps, r_val, pivot)
    bad = pivot <= SINGULAR
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise InputError(f"sensor.kind = 'wavefront': the reconstructor is singular at channel {j} "
                         f"({int(bad.sum())} channels; the pixels cannot tell its neighbours apart); set "
                         "sensor.regularisation > 0 or raise surface.pixels_per_pitch")
    gain = np.sqrt(np.bincount(col_of, weights=r_val * r_val, minlength=N))
    R = sp.csc_matrix((r_val, pix, ptr), shape=(P, N)).T.tocsr()
    Ar = A.tocsr()
    Ar.sort_indices()
    RA = (R @ Ar).tocsr()
    RA.setdiag(RA.diagonal() - 1.0)
    leak = float(np.abs(RA).sum(axis=1).max()) if N else 0.0
    return Reconstructor(ptr=ptr, pix=pix, a_val=val, r_val=r_val, row_ptr=Ar.indptr.astype(np.int64),
                         row_ch=Ar.indices.astype(np.int64), row_val=Ar.data.astype(np.float64), eps=eps,
                         noise_gain=gain, leak=leak,
                         build_s=time.perf_counter() - t0)
