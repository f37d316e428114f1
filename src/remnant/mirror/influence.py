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
        Pixel centre coordinates of a regular grid.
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
    dx = px_mm[1] - px_mm[0] if px_mm.size > 1 else pitch_mm
    dy = py_mm[1] - py_mm[0] if py_mm.size > 1 else pitch_mm
    rad = cutoff_pitches * pitch_mm
    wx, wy = int(np.ceil(rad / dx)), int(np.ceil(rad / dy))
    ox, oy = np.arange(-wx, wx + 1), np.arange(-wy, wy + 1)
    N = positions_mm.shape[0]
    cx = np.rint((positions_mm[:, 0] - px_mm[0]) / dx).astype(np.int64)
    cy = np.rint((positions_mm[:, 1] - py_mm[0]) / dy).astype(np.int64)
    ix = cx[:, None, None] + ox[None, None, :]
    iy = cy[:, None, None] + oy[None, :, None]
    ix, iy = np.broadcast_arrays(ix, iy)
    ok = (ix >= 0) & (ix < px_mm.size) & (iy >= 0) & (iy < py_mm.size)
    cols = np.broadcast_to(np.arange(N)[:, None, None], ix.shape)[ok]
    ix, iy = ix[ok], iy[ok]
    d2 = (px_mm[ix] - positions_mm[cols, 0]) ** 2 + (py_mm[iy] - positions_mm[cols, 1]) ** 2
    rows = pixel_index[iy, ix]
    keep = (rows >= 0) & (d2 <= rad * rad)
    vals = np.exp(-d2[keep] / (2 * sigma * sigma))
    P = int(pixel_index.max()) + 1
    return sp.csr_matrix((vals, (rows[keep], cols[keep])), shape=(P, N))


def load_influence(path, pixels: int, channels: int) -> sp.csr_matrix:
    """Read a user-supplied influence matrix (``.npz`` from ``scipy.sparse.save_npz`` or a dense ``.npy``).

    It must have shape (pixels, channels) for the array's pixel grid inside the aperture.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"influence matrix file {path} does not exist")
    try:
        A = sp.load_npz(path) if path.suffix == ".npz" else sp.csr_matrix(np.load(path, allow_pickle=False))
    except Exception as exc:
        raise InputError(f"cannot read influence matrix {path}: {exc}") from None
    if A.shape != (pixels, channels):
        raise InputError(f"influence matrix {path} has shape {A.shape}, expected (pixels={pixels}, "
                         f"channels={channels}) for this array's pixel grid")
    if not np.all(np.isfinite(A.data)):
        raise InputError(f"influence matrix {path} holds NaN or inf")
    return A.tocsr()
