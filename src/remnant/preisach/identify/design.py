"""Design matrices: the cell states ``phi_ij(t)`` of the periodic steady state, and the grid."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ...errors import InputError
from .loops import Loop

DESIGNS = ("cell", "relay")
def _nice_ceil(x: float) -> float:
    if x <= 0:
        return 1.0
    e = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / e - 1e-9) * e


def _grid(loops: Sequence[Loop], grid) -> tuple[float, float]:
    """The material's input range: ``None`` -> the data range, ``"symmetric"`` -> ``+-G``, or a checked pair.

    ``None`` (the default) is ``[min u, max u]`` over the given loops: nothing
    is assumed about the sign or size of the voltages. ``"symmetric"`` is the
    rule of the first identification work: ``+-G`` with ``G`` the largest
    ``|u|`` rounded up to two significant digits (1596.2 V -> 1600 V).
    """
    if grid is None:
        lo = min(float(lp.u.min()) for lp in loops)
        hi = max(float(lp.u.max()) for lp in loops)
        if not hi > lo:
            raise InputError("the loops' voltages do not span a range; a loop needs a periodic sweep")
        return lo, hi
    if isinstance(grid, str):
        if grid != "symmetric":
            raise InputError(f"grid must be None, 'symmetric' or a pair (u_min, u_max), got {grid!r}")
        g = _nice_ceil(max(float(np.abs(lp.u).max()) for lp in loops))
        return -g, g
    try:
        lo, hi = (float(v) for v in grid)
    except (TypeError, ValueError):
        raise InputError(f"grid must be a pair (u_min, u_max), got {grid!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"grid must be finite with u_min < u_max, got ({lo:g}, {hi:g})")
    tol = 1e-9 * (hi - lo)
    for lp in loops:
        bad = np.flatnonzero((lp.u < lo - tol) | (lp.u > hi + tol))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{lp.name} {lp.line_of(k)}: voltage {lp.u[k]:g} V is outside the grid "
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
        raise InputError(f"design must be one of {DESIGNS}, got {design!r}")
    if isinstance(levels, bool) or int(levels) != levels or levels < 2:
        raise InputError(f"levels must be an integer >= 2, got {levels!r}")
    lo, hi = (float(v) for v in grid)
    u = np.asarray(u, dtype=np.float64).ravel()
    f = _cell_design if design == "cell" else _relay_design
    return f(u, lo, hi, int(levels))

