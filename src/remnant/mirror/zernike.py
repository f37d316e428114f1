"""Noll-indexed Zernike modes, normalised to unit RMS over the unit disk (Noll 1976)."""

from __future__ import annotations

from math import factorial

import numpy as np

from ..errors import InputError

MAX_NOLL = 1000


def noll_to_nm(j: int) -> tuple[int, int]:
    """Radial order ``n`` and azimuthal frequency ``m`` of Noll index ``j >= 1``.

    ``m > 0`` is a cosine mode, ``m < 0`` a sine mode (even ``j`` cosine, odd ``j`` sine).
    """
    if isinstance(j, bool) or int(j) != j or not 1 <= j <= MAX_NOLL:
        raise InputError(f"unknown Zernike index Z{j}: Noll indices run from Z1 (piston) to Z{MAX_NOLL}")
    j = int(j)
    n, j1 = 0, j - 1
    while j1 > n:
        n += 1
        j1 -= n
    m = (-1) ** j * ((n % 2) + 2 * ((j1 + ((n + 1) % 2)) // 2))
    return n, m


def radial(n: int, m: int, rho: np.ndarray) -> np.ndarray:
    """Zernike radial polynomial ``R_n^|m|(rho)``."""
    m = abs(m)
    out = np.zeros_like(rho, dtype=float)
    for s in range((n - m) // 2 + 1):
        c = (-1) ** s * factorial(n - s) / (factorial(s) * factorial((n + m) // 2 - s) * factorial((n - m) // 2 - s))
        out += c * rho ** (n - 2 * s)
    return out


def zernike(j: int, rho: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Noll-normalised Zernike mode ``Z_j`` at polar coordinates (unit RMS on the unit disk)."""
    n, m = noll_to_nm(j)
    r = radial(n, m, np.asarray(rho, dtype=float))
    if m == 0:
        return np.sqrt(n + 1) * r
    trig = np.cos(m * theta) if m > 0 else np.sin(-m * theta)
    return np.sqrt(2 * (n + 1)) * r * trig


def parse_modes(spec: str) -> dict[int, float]:
    """Parse ``"Z4=120,Z7=-30"`` into ``{4: 120.0, 7: -30.0}`` (amplitudes in nm RMS).

    Raises ``ValueError`` with the offending term on malformed input or an unknown index.
    """
    modes: dict[int, float] = {}
    terms = [t.strip() for t in spec.split(",") if t.strip()]
    if not terms:
        raise InputError(f"empty Zernike target {spec!r}; write it like Z4=120,Z7=-30 (nm RMS)")
    for term in terms:
        key, sep, val = term.partition("=")
        key = key.strip()
        if not sep or key[:1] not in ("Z", "z") or not key[1:].isdigit():
            raise InputError(f"cannot read Zernike term {term!r}; write it like Z4=120 (Noll index = nm RMS)")
        j = int(key[1:])
        noll_to_nm(j)
        try:
            amp = float(val)
        except ValueError:
            raise InputError(f"amplitude of {key} must be a number in nm, got {val.strip()!r}") from None
        if not np.isfinite(amp):
            raise InputError(f"amplitude of {key} must be finite, got {amp}")
        modes[j] = modes.get(j, 0.0) + amp
    return modes


def surface(modes: dict[int, float], x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Sum of modes (nm RMS each) at points ``(x, y)``, over a disk of ``radius``."""
    rho = np.hypot(x, y) / radius
    theta = np.arctan2(y, x)
    out = np.zeros(np.broadcast(x, y).shape)
    for j, a in modes.items():
        out += a * zernike(j, rho, theta)
    return out
