"""Influence functions: how each actuator's remnant shapes the mirror surface (sparse)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import InputError


def gaussian_sigma(pitch_mm: float, coupling: float) -> float:
    """Width of a Gaussian influence with ``coupling`` at one pitch: ``pitch / sqrt(-2 ln c)``."""
    if not 0 < coupling < 1:
        raise InputError(f"influence.coupling must lie in (0, 1), got {coupling}")
    return pitch_mm / np.sqrt(-2.0 * np.log(coupling))


def gaussian_influence(positions_mm: np.ndarray, px_mm: np.ndarray, py_mm: np.ndarray, pitch_mm: float,
                       coupling: float, cutoff_pitches: float, pixel_index: np.ndarray) -> sp.csr_matrix:
    """Sparse influence matrix of Gaussian actuators on a pixel grid.

    Parameters
    ----------
    positions_mm : ndarray, shape (N, 2)
    px_mm, py_mm : ndarray, shapes (W,) and (H,)
        Pixel centre coordinates, strictly increasing (a regular grid, or one per segment:
        :func:`remnant.mirror.targets.segment_pixel_axes`).
    pitch_mm, coupling : float
        ``sigma = pitch / sqrt(-2 ln coupling)``.
    cutoff_pitches : float
        Influence is cut to zero beyond this many pitches.
    pixel_index : ndarray of int, shape (H, W)
        Row of each pixel in the matrix, -1 for pixels outside the aperture.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (pixels, N)
        ``A[p, j]`` is the surface at pixel ``p`` per nm of remnant of actuator ``j``.
    """
    sigma = gaussian_sigma(pitch_mm, coupling)
    if not cutoff_pitches > 0:
        raise InputError(f"influence.cutoff_pitches must be positive, got {cutoff_pitches}")
    rad = cutoff_pitches * pitch_mm
    N = positions_mm.shape[0]
    P = int(pixel_index.max()) + 1
    rows_all, counts_all, vals_all = [], [], []
    for j0 in range(0, N, _CHUNK):  # once per chunk of actuators (bounds the candidate arrays' memory)
        j = np.arange(j0, min(j0 + _CHUNK, N))
        ix, okx = _window(px_mm, positions_mm[j, 0], rad)
        iy, oky = _window(py_mm, positions_mm[j, 1], rad)
        # separable squared distances, added as (x part) + (y part) for every candidate pixel
        d2 = (px_mm[ix] - positions_mm[j, 0][:, None])[:, None, :] ** 2 \
            + (py_mm[iy] - positions_mm[j, 1][:, None])[:, :, None] ** 2
        rows = pixel_index[iy[:, :, None], ix[:, None, :]]
        keep = okx[:, None, :] & oky[:, :, None] & (rows >= 0) & (d2 <= rad * rad)
        rows_all.append(rows[keep])
        counts_all.append(keep.sum(axis=(1, 2)))
        vals_all.append(np.exp(-d2[keep] / (2 * sigma * sigma)))
    # column by column (actuator order, each column's pixels in increasing row order): CSC, then CSR
    cat = (lambda parts, dt: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt))  # noqa: E731
    vals = cat(vals_all, np.float64)
    idx = np.int32 if max(P, N, vals.size) < np.iinfo(np.int32).max else np.int64
    indptr = np.concatenate([[0], np.cumsum(cat(counts_all, np.int64))]).astype(idx)
    return sp.csc_matrix((vals, cat(rows_all, idx), indptr), shape=(P, N)).tocsr()


_CHUNK = 65536  # actuators per chunk of gaussian_influence


def _window(axis: np.ndarray, centre: np.ndarray, rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(n, w)`` into the increasing ``axis`` around each ``centre``, and which of them are real.

    Every pixel within ``rad`` of a centre along this axis is in its row (one more on
    each side for rounding; the distance test comes after), in increasing order.
    """
    i0 = np.maximum(np.searchsorted(axis, centre - rad, side="left") - 1, 0)
    i1 = np.minimum(np.searchsorted(axis, centre + rad, side="right") + 1, axis.size)
    w = int((i1 - i0).max(initial=0))
    idx = i0[:, None] + np.arange(w)[None, :]
    ok = idx < i1[:, None]
    return np.where(ok, idx, 0), ok


def read_matrix(path, what: str) -> sp.csr_matrix:
    """A user-supplied matrix file as CSR: ``.npz`` from ``scipy.sparse.save_npz``, or a dense ``.npy``.

    ``what`` names the setting in the error line (``"influence matrix"``, ``"crosstalk.matrix"``).
    Raises ``InputError`` when the file is missing or unreadable; shapes and values are the caller's.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} file {path} does not exist")
    try:
        M = sp.load_npz(path) if path.suffix == ".npz" else np.load(path, allow_pickle=False)
        return sp.csr_matrix(M)
    except Exception as exc:
        raise InputError(f"{what}: cannot read {path}: {exc}") from None


def load_influence(path, pixels: int, channels: int) -> sp.csr_matrix:
    """Read a user-supplied influence matrix (``.npz`` from ``scipy.sparse.save_npz`` or a dense ``.npy``).

    It must have shape (pixels, channels) for the array's pixel grid inside the aperture.
    """
    A = read_matrix(path, "influence matrix")
    if A.shape != (pixels, channels):
        raise InputError(f"influence matrix {path} has shape {A.shape}, expected (pixels={pixels}, "
                         f"channels={channels}) for this array's pixel grid")
    if not np.all(np.isfinite(A.data)):
        raise InputError(f"influence matrix {path} holds NaN or inf")
    return A.tocsr()
