"""Membrane influence: a clamped membrane with a spring under each electrode, solved on a pixel lattice.

The model is the one of the Groningen HDM simulations (a membrane Green's function plus a
spring per electrode, ``H = (I + M K A^T)^-1 M``): a membrane of tension ``T`` is clamped
(``z = 0``) on a circle of radius ``R``; under electrode ``j`` (a square of side
``fill * pitch`` centred on the actuator) the piezo patch pushes with a pressure
``k (d r_j - zbar_j)``, where ``r_j`` is the actuator's remnant, ``zbar_j`` the mean
deflection over the electrode and ``d`` the drive fraction (the patch's share of the total
spring stiffness ``k``; the rest is the passive support). In units of the pitch ``p``,

    -lap z + kappa sum_j chi_j (zbar_j - d r_j) = 0,   zbar_j = <z>_j,   kappa = k p^2 / T,

with ``chi_j`` the electrode's cover of each lattice cell. The spring acts on the electrode's
mean deflection (the patch is stiff in its plane), which is what gives the influence its
negative ring: a pushed electrode lifts its neighbours' patches, whose springs pull their
whole area down, also beyond them.

The lattice is the pixel grid's, refined by an odd factor so that pixel centres are lattice
nodes, and extended to the clamp circle. The 5-point Laplacian and the springs form one sparse
system in ``(z, zbar)`` per domain. Each actuator's influence is solved either on the whole
membrane (exact; one factorisation for all actuators) or on a window of ``window_pitches``
around it with ``z = 0`` on the window's edge (inside the electrode array the springs screen
the membrane, so the influence decays within a few pitches); windows of the same shape (same
electrode offsets, same clamp cut) share one solve, so a regular grid needs one solve per
distinct edge configuration, not one per actuator.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..errors import InputError

__all__ = ["membrane_influence", "MAX_WHOLE_NODES"]

#: above this many lattice nodes on the whole membrane, the default is a window per actuator
MAX_WHOLE_NODES = 40_000
#: the default window (pitches either side) when the whole membrane is too large
DEFAULT_WINDOW = 6.0
#: the lattice has at least this many nodes per pitch
MIN_NODES_PER_PITCH = 6


def _overlap(c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Length of ``[c - 1/2, c + 1/2]`` (a unit cell) inside ``[lo, hi]``, broadcast."""
    return np.clip(np.minimum(c + 0.5, hi) - np.maximum(c - 0.5, lo), 0.0, None)


def _solve_domain(mask: np.ndarray, h: float, ex: np.ndarray, ey: np.ndarray, half: float, kappa: float,
                  drive: float, sources: np.ndarray) -> np.ndarray:
    """Deflection on the nodes of ``mask`` for unit remnant on each of ``sources``.

    Parameters
    ----------
    mask : ndarray of bool, shape (H, W)
        Free nodes (``z = 0`` elsewhere); node ``(i, k)`` sits at ``(k, i)`` lattice units.
    h : float
        Lattice step in pitches.
    ex, ey : ndarray, shape (E,)
        Electrode centres in lattice units.
    half : float
        Half the electrode side in lattice units.
    kappa, drive : float
    sources : ndarray of int, shape (S,)
        Electrodes (indices into ``ex``) pushed with unit remnant.

    Returns
    -------
    ndarray, shape (H, W, S)
    """
    H, W = mask.shape
    idx = np.full(mask.shape, -1, dtype=np.int64)
    n = int(mask.sum())
    idx[mask] = np.arange(n)
    ii, kk = np.nonzero(mask)
    me = idx[ii, kk]
    rows, cols, vals = [me], [me], [np.full(n, 4.0 / (h * h))]
    for di, dk in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        a, b = ii + di, kk + dk
        ok = (a >= 0) & (a < H) & (b >= 0) & (b < W)
        nb = np.full(n, -1, dtype=np.int64)
        nb[ok] = idx[a[ok], b[ok]]
        k = nb >= 0
        rows.append(me[k])
        cols.append(nb[k])
        vals.append(np.full(int(k.sum()), -1.0 / (h * h)))
    lap = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    # electrode cover of each node's cell (fraction of the cell's area), sparse (n, E)
    E = ex.size
    cover_rows, cover_cols, cover_vals = [], [], []
    xs, ys = kk.astype(float), ii.astype(float)
    for e in range(E):  # once per electrode of the domain, at build time
        sel = np.flatnonzero((np.abs(xs - ex[e]) < half + 1) & (np.abs(ys - ey[e]) < half + 1))
        v = _overlap(xs[sel], ex[e] - half, ex[e] + half) * _overlap(ys[sel], ey[e] - half, ey[e] + half)
        k = v > 0
        cover_rows.append(sel[k])
        cover_cols.append(np.full(int(k.sum()), e))
        cover_vals.append(v[k])
    chi = sp.csr_matrix((np.concatenate(cover_vals), (np.concatenate(cover_rows), np.concatenate(cover_cols))),
                        shape=(n, E))
    area = np.asarray(chi.sum(axis=0)).ravel()
    used = area > 0
    avg = sp.diags(np.where(used, 1.0 / np.where(used, area, 1.0), 0.0)) @ chi.T
    # unknowns (z, zbar): -lap z + kappa chi zbar = kappa d chi r ; zbar - avg z = 0
    M = sp.bmat([[lap, kappa * chi], [-avg, sp.eye(E)]], format="csc")
    rhs = np.zeros((n + E, sources.size))
    rhs[:n] = kappa * drive * chi[:, sources].toarray()
    sol = sla.splu(M).solve(rhs)[:n]
    out = np.zeros((H, W, sources.size))
    out[mask] = sol
    return out


def membrane_influence(positions_mm: np.ndarray, pitch_mm: float, px_mm: np.ndarray, py_mm: np.ndarray,
                       pixel_index: np.ndarray, spring: float, drive: float, fill: float,
                       clamp_radius_mm: float, window_pitches: float | None = None,
                       tol: float = 1e-4) -> sp.csr_matrix:
    """Sparse influence matrix of a clamped membrane with a spring under each electrode.

    Parameters
    ----------
    positions_mm : ndarray, shape (N, 2)
        Actuator (electrode) centres.
    pitch_mm : float
    px_mm, py_mm : ndarray, shapes (W,) and (H,)
        Pixel centres of the mirror's regular pixel grid.
    pixel_index : ndarray of int, shape (H, W)
        Row of each pixel in the matrix, -1 outside the mirror.
    spring : float
        ``kappa = k p^2 / T``: the spring stiffness per area under the electrodes ``k``
        against the membrane tension ``T``, in units of the pitch ``p``.
    drive : float
        ``d`` in (0, 1]: the piezo patch's share of the spring; a remnant ``r`` pushes with
        ``k d r`` over the electrode.
    fill : float
        Electrode side over the pitch, in (0, 1].
    clamp_radius_mm : float
        Radius of the clamped edge (centred on the mirror centre).
    window_pitches : float, optional
        Solve each actuator on a window of this many pitches either side of it. Default: the
        whole membrane (exact) when it has at most :data:`MAX_WHOLE_NODES` lattice nodes, else
        :data:`DEFAULT_WINDOW` pitches.
    tol : float
        Entries below ``tol`` times the column's peak are dropped (the matrix stays sparse).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (pixels, N)
        ``A[p, j]``: surface at pixel ``p`` (nm) per nm of remnant of actuator ``j``.
    """
    if not spring > 0 or not np.isfinite(spring):
        raise InputError(f"influence.spring must be a positive number (k p^2 / T), got {spring}")
    if not 0 < drive <= 1:
        raise InputError(f"influence.drive must lie in (0, 1], got {drive}")
    if not 0 < fill <= 1:
        raise InputError(f"influence.fill must lie in (0, 1] (electrode side / pitch), got {fill}")
    N = positions_mm.shape[0]
    step = float(px_mm[1] - px_mm[0]) if px_mm.size > 1 else (float(py_mm[1] - py_mm[0]) if py_mm.size > 1
                                                              else pitch_mm)
    corner = float(np.max(np.hypot(np.abs(positions_mm[:, 0]) + fill * pitch_mm / 2,
                                   np.abs(positions_mm[:, 1]) + fill * pitch_mm / 2)))
    if not clamp_radius_mm > corner:
        raise InputError(f"influence.clamp_radius_mm = {clamp_radius_mm:g} must exceed the electrodes' extent "
                         f"{corner:.3g} mm (the membrane is clamped outside them)")
    s = int(np.ceil(MIN_NODES_PER_PITCH * step / pitch_mm))
    s += 1 - s % 2  # odd: pixel centres are lattice nodes
    hf = step / s  # lattice step, mm
    # lattice node k sits at x0 + k * hf; pixel column c is node c * s
    x0, y0 = float(px_mm[0]), float(py_mm[0])
    kx0 = int(np.floor((-clamp_radius_mm - x0) / hf)) - 1
    kx1 = int(np.ceil((clamp_radius_mm - x0) / hf)) + 1
    ky0 = int(np.floor((-clamp_radius_mm - y0) / hf)) - 1
    ky1 = int(np.ceil((clamp_radius_mm - y0) / hf)) + 1
    gx = x0 + hf * np.arange(kx0, kx1 + 1)
    gy = y0 + hf * np.arange(ky0, ky1 + 1)
    disk = np.hypot(gx[None, :], gy[:, None]) < clamp_radius_mm
    # electrode centres in lattice units of the full lattice
    ex = (positions_mm[:, 0] - gx[0]) / hf
    ey = (positions_mm[:, 1] - gy[0]) / hf
    half = fill * pitch_mm / 2 / hf
    h = hf / pitch_mm
    # mirror pixels as lattice nodes
    pr, pc = np.nonzero(pixel_index >= 0)
    prow = pixel_index[pr, pc]
    ni = pr * s - ky0
    nk = pc * s - kx0
    if window_pitches is None:
        window_pitches = None if int(disk.sum()) <= MAX_WHOLE_NODES else DEFAULT_WINDOW
    elif not window_pitches > 0:
        raise InputError(f"influence.window_pitches must be positive, got {window_pitches}")
    P = int(pixel_index.max()) + 1
    rows_out, cols_out, vals_out = [], [], []

    def emit(z_nodes, j):  # z_nodes: values at the mirror pixels' nodes for actuator j
        peak = np.abs(z_nodes).max()
        keep = np.abs(z_nodes) > tol * peak if peak > 0 else np.zeros(z_nodes.shape, bool)
        rows_out.append(prow[keep])
        cols_out.append(np.full(int(keep.sum()), j))
        vals_out.append(z_nodes[keep])

    if window_pitches is None:
        z = _solve_domain(disk, h, ex, ey, half, spring, drive, np.arange(N))
        for j in range(N):  # gather per actuator (build time)
            emit(z[ni, nk, j], j)
    else:
        w = int(np.ceil(window_pitches * pitch_mm / hf))
        groups: dict[bytes, list[int]] = {}
        cx = np.rint(ex).astype(np.int64)
        cy = np.rint(ey).astype(np.int64)
        near = []
        for j in range(N):  # the window's shape, once per actuator at build time
            i0, i1, k0, k1 = cy[j] - w, cy[j] + w + 1, cx[j] - w, cx[j] + w + 1
            sub = np.zeros((2 * w + 1, 2 * w + 1), dtype=bool)
            a0, a1 = max(i0, 0), min(i1, disk.shape[0])
            b0, b1 = max(k0, 0), min(k1, disk.shape[1])
            sub[a0 - i0:a1 - i0, b0 - k0:b1 - k0] = disk[a0:a1, b0:b1]
            nb = np.flatnonzero((np.abs(ex - ex[j]) < w + half + 1) & (np.abs(ey - ey[j]) < w + half + 1))
            off = np.stack([ex[nb] - k0, ey[nb] - i0], axis=1)
            key = np.packbits(sub).tobytes() + np.round(off[np.lexsort(off.T[::-1])], 6).tobytes()
            groups.setdefault(key, []).append(j)
            near.append((nb, k0, i0))
        for members in groups.values():  # one solve per distinct window shape
            j = members[0]
            nb, k0, i0 = near[j]
            sub = np.zeros((2 * w + 1, 2 * w + 1), dtype=bool)
            a0, a1 = max(i0, 0), min(i0 + 2 * w + 1, disk.shape[0])
            b0, b1 = max(k0, 0), min(k0 + 2 * w + 1, disk.shape[1])
            sub[a0 - i0:a1 - i0, b0 - k0:b1 - k0] = disk[a0:a1, b0:b1]
            me = int(np.flatnonzero(nb == j)[0])
            z = _solve_domain(sub, h, ex[nb] - k0, ey[nb] - i0, half, spring, drive, np.array([me]))[:, :, 0]
            for m in members:
                _, mk0, mi0 = near[m]
                li, lk = ni - mi0, nk - mk0
                inside = (li >= 0) & (li <= 2 * w) & (lk >= 0) & (lk <= 2 * w)
                zn = np.zeros(prow.size)
                zn[inside] = z[li[inside], lk[inside]]
                emit(zn, m)
    A = sp.csr_matrix((np.concatenate(vals_out), (np.concatenate(rows_out), np.concatenate(cols_out))),
                      shape=(P, N))
    return A
