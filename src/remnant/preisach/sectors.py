"""Sector bounds of the remnant rate (Props. 3.2, 3.3) from a material's weights alone.

This module needs nothing but numpy and the validators, so that :class:`~remnant.preisach.Material`
(whose ``sector_bounds`` method uses it) and :mod:`remnant.preisach.theory` (which re-exports it,
type-checked) both import it without an import cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..validate import real

__all__ = ["SectorBounds", "check_box", "overlapping_cells", "sector_bounds"]


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------
def check_box(material, alpha2, beta2) -> tuple[float, float]:
    """Validated ``(alpha2, beta2)`` of Q, or the whole ``P_mu ∩ P_gamma`` when both are None."""
    m = material
    if not (m.u_min < 0.0 < m.u_max):
        raise InputError(f"P_mu ∩ P_gamma is empty: the input range [{m.u_min:g}, {m.u_max:g}] must "
                         "contain 0 in its interior (remnants are outputs at zero input)")
    if alpha2 is None and beta2 is None:
        return m.u_max, m.u_min
    if alpha2 is None or beta2 is None:
        raise InputError("give both alpha2 and beta2 (the corners of Q), or neither for the whole "
                         "P_mu ∩ P_gamma")
    a2 = real("alpha2", alpha2)
    b2 = real("beta2", beta2)
    if not a2 > 0.0:
        raise InputError(f"alpha2 must be > 0 (Q = {{0 <= alpha <= alpha2, beta2 <= beta <= 0}}), got {a2:g}")
    if not b2 < 0.0:
        raise InputError(f"beta2 must be < 0 (Q = {{0 <= alpha <= alpha2, beta2 <= beta <= 0}}), got {b2:g}")
    if a2 > m.u_max:
        raise InputError(f"alpha2 = {a2:g} exceeds the material's u_max = {m.u_max:g}: Q must lie in P_mu")
    if b2 < m.u_min:
        raise InputError(f"beta2 = {b2:g} is below the material's u_min = {m.u_min:g}: Q must lie in P_mu")
    return a2, b2


def overlapping_cells(nodes: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Indices of the cells ``[x_k, x_k+1]`` that meet the open interval ``(lo, hi)``."""
    left, right = nodes[:-1], nodes[1:]
    return np.flatnonzero((right > lo) & (left < hi))


def _offdiag_density(material) -> np.ndarray:
    d = np.tril(material.density, -1)
    return d


# ---------------------------------------------------------------------------
# Prop. 3.2 / 3.3: sector bounds
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SectorBounds:
    """Sector bounds of the remnant rate ``Delta_k gamma / Delta_k w`` (Props. 3.2, 3.3).

    Attributes
    ----------
    gamma1_plus, gamma2_plus : float
        ``Gamma_{1+} = 2 min`` and ``Gamma_{2+} = 2 max`` over ``(alpha, beta_1)``
        of the row integral ``int_{beta_1}^0 mu(alpha, beta) d beta``;
        ``Gamma_{1+} Dw <= Dgamma <= Gamma_{2+} Dw`` when ``Dw > 0``.
    gamma1_minus, gamma2_minus : float
        ``Gamma_{1-} = 2 max`` and ``Gamma_{2-} = 2 min`` over ``(alpha_1, beta)``
        of the column integral ``int_0^{alpha_1} mu(alpha, beta) d alpha``;
        ``Gamma_{1-} Dw <= Dgamma <= Gamma_{2-} Dw`` when ``Dw < 0``.
    alpha2, beta2 : float or None
        The corners of ``Q`` (Eq. (Q)); both None for the whole ``P_mu ∩ P_gamma``.

    All four are output per input (e.g. nm / V). The minima are <= 0 and the
    maxima >= 0 (the empty integral at ``beta_1 = 0`` / ``alpha_1 = 0`` is 0).
    """

    gamma1_plus: float
    gamma2_plus: float
    gamma1_minus: float
    gamma2_minus: float
    alpha2: float | None = None
    beta2: float | None = None

    @property
    def on_q(self) -> bool:
        """True for the bounds over a box ``Q`` (Prop. 3.3), False for ``P_mu ∩ P_gamma``."""
        return self.alpha2 is not None


def sector_bounds(material, alpha2: float | None = None,
                  beta2: float | None = None) -> SectorBounds:
    """Sector bounds ``Gamma`` of Prop. 3.2, or ``Gamma^Q`` of Prop. 3.3 when a box is given.

    Parameters
    ----------
    material : remnant.Material
        The Preisach weights ``mu`` (not type-checked here: :func:`remnant.preisach.theory.sector_bounds` is
        the checked entry point).
    alpha2, beta2 : float, optional
        Corners of ``Q = {0 <= alpha <= alpha2, beta2 <= beta <= 0}`` with
        ``0 < alpha2 <= u_max`` and ``u_min <= beta2 < 0``. Leave both out for
        the whole ``P_mu ∩ P_gamma`` (``alpha2 = u_max``, ``beta2 = u_min``).

    Returns
    -------
    SectorBounds
        With, for ``(alpha, beta_1)`` and ``(alpha_1, beta)`` ranging over the box,

        * ``gamma2_plus  = 2 max  int_{beta_1}^0 mu(alpha, beta) d beta``  (Eq. Gamma_2+)
        * ``gamma1_plus  = 2 min  int_{beta_1}^0 mu(alpha, beta) d beta``  (Eq. Gamma_1+)
        * ``gamma1_minus = 2 max  int_0^{alpha_1} mu(alpha, beta) d alpha`` (Eq. Gamma_1-)
        * ``gamma2_minus = 2 min  int_0^{alpha_1} mu(alpha, beta) d alpha`` (Eq. Gamma_2-)

        computed exactly for the piecewise-constant density ``mu / du**2``
        (partial cells at non-node box edges included).

    Raises
    ------
    ValueError
        If only one of ``alpha2``, ``beta2`` is given, if ``alpha2 <= 0`` or
        ``beta2 >= 0``, if the box leaves the input range, or if the range does
        not contain 0.
    """
    m = material
    a_hi, b_lo = check_box(m, alpha2, beta2)
    x = m.nodes
    du = m.du
    dens = _offdiag_density(m)
    rows = overlapping_cells(x, 0.0, a_hi)   # alpha cells meeting (0, a_hi)
    cols = overlapping_cells(x, b_lo, 0.0)   # beta cells meeting (b_lo, 0)

    # Row primitives: Phi[i, p] = int_{u_min}^{x_p} dens(alpha_i, beta) d beta
    phi = np.zeros((m.n, m.n + 1))
    phi[:, 1:] = np.cumsum(dens, axis=1) * du
    # Column primitives: Psi[j, p] = int_{u_min}^{x_p} dens(alpha, beta_j) d alpha
    psi = np.zeros((m.n, m.n + 1))
    psi[:, 1:] = np.cumsum(dens.T, axis=1) * du

    # Candidate end points: the box edge, the nodes inside, and 0 (the integrals
    # are piecewise linear between nodes, so their extrema sit on these).
    b_cand = np.unique(np.concatenate(([b_lo, 0.0], x[(x > b_lo) & (x < 0.0)])))
    a_cand = np.unique(np.concatenate(([0.0, a_hi], x[(x > 0.0) & (x < a_hi)])))

    def interp_rows(prim, idx, pts):
        return np.array([np.interp(pts, x, prim[k]) for k in idx]).reshape(len(idx), len(pts))

    if rows.size and cols.size:
        pr = interp_rows(phi, rows, b_cand)             # Phi_i(b)
        row_int = pr[:, [-1]] - pr                     # int_b^0  (last candidate is 0)
        pc = interp_rows(psi, cols, a_cand)             # Psi_j(a)
        col_int = pc - pc[:, [0]]                      # int_0^a  (first candidate is 0)
    else:  # pragma: no cover - _box guarantees a non-empty box
        row_int = col_int = np.zeros((1, 1))
    return SectorBounds(
        gamma1_plus=float(2.0 * row_int.min()),
        gamma2_plus=float(2.0 * row_int.max()),
        gamma1_minus=float(2.0 * col_int.max()),
        gamma2_minus=float(2.0 * col_int.min()),
        alpha2=None if alpha2 is None else float(a_hi),
        beta2=None if beta2 is None else float(b_lo),
    )
