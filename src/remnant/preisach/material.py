"""Preisach materials: relay weights on a uniform grid and their Everett table."""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validate import real
from .sectors import sector_bounds as _sector_bounds

NPZ_FORMAT = "remnant-material-1"


def everett_table(mu: np.ndarray) -> np.ndarray:
    """Antisymmetric node table of the Everett function of cell weights ``mu``.

    Parameters
    ----------
    mu : ndarray, shape (n, n)
        Relay weights; only the lower triangle ``j <= i`` is used.

    Returns
    -------
    ndarray, shape (n + 1, n + 1)
        ``T[p, q] = E(x_p, x_q)``, the total weight of the cells with
        ``q <= j <= i < p`` when ``p > q``; ``T[q, p] = -T[p, q]`` and the
        diagonal is zero.
    """
    m = np.tril(np.asarray(mu, dtype=np.float64))
    n = m.shape[0]
    # R[i, q] = sum_{j >= q} m[i, j], with a zero column at q = n
    r = np.zeros((n, n + 1))
    r[:, :n] = np.cumsum(m[:, ::-1], axis=1)[:, ::-1]
    # E[p, q] = sum_{i < p} R[i, q]
    e = np.zeros((n + 1, n + 1))
    e[1:, :] = np.cumsum(r, axis=0)
    e = np.tril(e, -1)
    return np.ascontiguousarray(e - e.T)


@dataclass(frozen=True, eq=False)
class Material:
    """A discrete Preisach material.

    The input range ``[u_min, u_max]`` is cut into ``n`` equal cells of width
    ``du``. ``mu[i, j]`` (``j <= i``) is the weight of the relays with alpha in
    cell ``i`` and beta in cell ``j``, in output units (a relay switching from
    -1 to +1 adds ``2 * mu[i, j]``). Weights may have any sign, as butterfly
    materials need. Off-diagonal cells spread their weight uniformly; a
    diagonal cell holds its weight on the line ``alpha = beta``, so the output
    is continuous and piecewise bilinear in the input, and exact at the nodes.

    Build one with :meth:`from_weights` or :meth:`from_function`.

    Attributes
    ----------
    mu : ndarray, shape (n, n)
        Cell weights, upper triangle zero.
    u_min, u_max : float
        Input range; inputs beyond it saturate.
    nodes : ndarray, shape (n + 1,)
        Cell edges ``x_p = u_min + p * du``, where the Everett table lives.
    levels : ndarray, shape (n,)
        Cell centres: the alpha and beta of the relays of the discrete model.
    everett : ndarray, shape (n + 1, n + 1)
        Antisymmetric Everett table on the nodes (see :func:`everett_table`).
    total_weight : float
        ``sum(mu)``; the output at positive saturation (``-total_weight`` at
        negative saturation).
    """

    mu: np.ndarray
    u_min: float
    u_max: float
    everett: np.ndarray = field(repr=False)
    name: str = ""

    @classmethod
    def from_weights(cls, mu, u_min: float, u_max: float, name: str = "") -> Material:
        """Material from an (n, n) weight array whose upper triangle is ignored.

        Raises
        ------
        ValueError
            If ``mu`` is not a square real 2-D array with n >= 2, holds NaN or
            inf in its lower triangle, or if ``u_min >= u_max``.
        """
        arr = np.asarray(mu)
        if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
            raise InputError(f"mu must be a square (n, n) array, got shape {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise InputError(f"mu must hold real numbers, got dtype {arr.dtype}")
        n = arr.shape[0]
        if n < 2:
            raise InputError(f"a material needs n >= 2 levels, got n = {n}")
        m = np.tril(arr.astype(np.float64))
        bad = ~np.isfinite(m)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise InputError(f"mu[{i}, {j}] is {m[i, j]}: weights must be finite")
        lo = real("u_min", u_min)
        hi = real("u_max", u_max)
        if not lo < hi:
            raise InputError(f"u_min must be below u_max, got u_min={lo}, u_max={hi}")
        m.setflags(write=False)
        table = everett_table(m)
        table.setflags(write=False)
        return cls(mu=m, u_min=lo, u_max=hi, everett=table, name=name)

    @classmethod
    def from_function(
        cls, f: Callable[[np.ndarray, np.ndarray], np.ndarray], u_min: float, u_max: float, n: int, name: str = ""
    ) -> Material:
        """Material from a density ``f(alpha, beta)`` (output per input squared).

        Each off-diagonal cell gets ``f`` at its centre times ``du**2``; the
        diagonal cells get half of that (the cell's half below the diagonal).
        ``f`` is called once on the arrays of cell-centre coordinates.
        """
        if int(n) != n or n < 2:
            raise InputError(f"a material needs an integer n >= 2 levels, got {n!r}")
        n = int(n)
        lo = real("u_min", u_min)
        hi = real("u_max", u_max)
        if not lo < hi:
            raise InputError(f"u_min must be below u_max, got u_min={lo}, u_max={hi}")
        du = (hi - lo) / n
        c = lo + (np.arange(n) + 0.5) * du
        alpha, beta = np.meshgrid(c, c, indexing="ij")
        dens = np.asarray(f(alpha, beta), dtype=np.float64)
        if dens.shape != (n, n):
            raise InputError(f"f(alpha, beta) must return shape {(n, n)}, got {dens.shape}")
        m = np.tril(dens) * du * du
        m[np.diag_indices(n)] *= 0.5
        return cls.from_weights(m, lo, hi, name=name)

    # -- derived quantities -------------------------------------------------
    @property
    def n(self) -> int:
        """Number of cells (levels) per axis."""
        return self.mu.shape[0]

    @property
    def du(self) -> float:
        """Cell width in input units."""
        return (self.u_max - self.u_min) / self.n

    @property
    def nodes(self) -> np.ndarray:
        return self.u_min + np.arange(self.n + 1) * self.du

    @property
    def levels(self) -> np.ndarray:
        return self.u_min + (np.arange(self.n) + 0.5) * self.du

    @property
    def total_weight(self) -> float:
        return float(self.everett[self.n, 0])

    @property
    def density(self) -> np.ndarray:
        """Weights as a density ``mu / du**2`` (output per input squared), shape (n, n)."""
        return self.mu / self.du**2

    def everett_at(self, a, b) -> np.ndarray:
        """Everett function ``E(a, b)`` at arbitrary inputs (vectorised, antisymmetric)."""
        a = np.clip(np.asarray(a, dtype=np.float64), self.u_min, self.u_max)
        b = np.clip(np.asarray(b, dtype=np.float64), self.u_min, self.u_max)

        def cell(x):
            t = (x - self.u_min) / self.du
            p = np.clip(np.floor(t).astype(np.int64), 0, self.n - 1)
            return p, t - p

        pa, fa = cell(a)
        pb, fb = cell(b)
        T = self.everett
        lo = T[pa, pb] + fb * (T[pa, pb + 1] - T[pa, pb])
        hi = T[pa + 1, pb] + fb * (T[pa + 1, pb + 1] - T[pa + 1, pb])
        return lo + fa * (hi - lo)

    def major_loop(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The major loop at the nodes, exact: ``(nodes, y_desc, y_asc)``.

        ``y_desc[p]`` is the output on the way down from positive saturation at
        ``nodes[p]`` (``W - 2 E(u_max, x_p)``), ``y_asc[p]`` on the way up from
        negative saturation (``-W + 2 E(x_p, u_min)``), ``W`` the total weight.
        """
        T, W = self.everett, self.total_weight
        return self.nodes, W - 2.0 * T[self.n, :], -W + 2.0 * T[:, 0]

    def sector_bounds(self, alpha2: float | None = None, beta2: float | None = None):
        """Sector bounds ``Gamma`` of the paper's Prop. 3.2 (or ``Gamma^Q`` of Prop. 3.3).

        Delegates to :func:`remnant.preisach.sectors.sector_bounds`; see there.

        Parameters
        ----------
        alpha2, beta2 : float, optional
            Corners of ``Q = {0 <= alpha <= alpha2, beta2 <= beta <= 0}``; leave
            both out for the whole ``P_mu ∩ P_gamma``.

        Returns
        -------
        remnant.preisach.theory.SectorBounds
        """
        return _sector_bounds(self, alpha2, beta2)

    # -- persistence --------------------------------------------------------
    def save(self, path) -> Path:
        """Write the material to a ``.npz`` file.

        Layout (format ``remnant-material-1``): ``format`` (str), ``mu``
        (float64, (n, n), lower triangle), ``u_min`` and ``u_max`` (float64
        scalars), ``name`` (str). Returns the path written.
        """
        path = Path(path)
        with open(path, "wb") as fh:
            np.savez(fh, format=np.array(NPZ_FORMAT), mu=self.mu, u_min=np.float64(self.u_min),
                     u_max=np.float64(self.u_max), name=np.array(self.name))
        return path

    @classmethod
    def load(cls, path) -> Material:
        """Read a material written by :meth:`save`. Raises ``ValueError`` on a bad file."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"material file {path} does not exist")
        if not zipfile.is_zipfile(path):
            raise InputError(f"material file {path} is not a .npz archive (write one with Material.save or "
                             f"`remnant identify ... --out M.npz`)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # not a zip, damaged, or holding pickled objects
            raise InputError(f"cannot read material file {path}: {exc}") from None
        fmt = str(data.get("format", ""))
        if fmt != NPZ_FORMAT:
            raise InputError(f"{path} is not a remnant material file (format {fmt or 'missing'!r}, "
                             f"expected {NPZ_FORMAT!r})")
        missing = [k for k in ("mu", "u_min", "u_max") if k not in data]
        if missing:
            raise InputError(f"material file {path} lacks {', '.join(missing)}")
        return cls.from_weights(data["mu"], float(data["u_min"]), float(data["u_max"]),
                                name=str(data.get("name", "")))

    def __repr__(self) -> str:
        label = f"{self.name!r}, " if self.name else ""
        return (f"Material({label}n={self.n}, u=[{self.u_min:g}, {self.u_max:g}], "
                f"total_weight={self.total_weight:.6g})")
