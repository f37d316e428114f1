"""A small library of Preisach materials: classical, butterfly, the paper's PZT actuator, PNZT.

* :func:`classical` -- a positive, factorised Gaussian or Lorentzian density:
  ordinary (non-butterfly) hysteresis.
* :func:`butterfly` -- a sign-indefinite density with disjoint positive and
  negative domains, whose major loop is a butterfly.
* :func:`paper` -- a butterfly material standing in for the PZT actuator of
  the remnant-control paper (input in V on ``[-1400, 1400]``, output in nm),
  calibrated so that the paper's printed numbers come out of
  :mod:`remnant.preisach.theory` (see ``examples/calibrate_paper.py``), with
  :data:`PAPER_I0`, :data:`PAPER_ALPHA2` and :data:`PAPER_BETA2`.
* :func:`pnzt` -- the PNZT material identified from measured loops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bank import Interface
from .material import Material
from .pnzt import pnzt
from ..validate import positive as _positive
from ..validate import real as _real
from ..errors import InputError

__all__ = [
    "classical",
    "butterfly",
    "paper",
    "paper_density",
    "pnzt",
    "PaperParameters",
    "PAPER_PARAMETERS",
    "PAPER_N",
    "PAPER_U_MAX",
    "PAPER_I0",
    "PAPER_ALPHA2",
    "PAPER_BETA2",
    "PAPER_LAMBDA",
    "PAPER_GAMMA_D",
    "PAPER_W0",
]


def _smoothstep(x):
    """C^1 step: 0 for x <= 0, 1 for x >= 1, ``3x^2 - 2x^3`` between (exactly zero below 0)."""
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# ---------------------------------------------------------------------------
# classical
# ---------------------------------------------------------------------------
def classical(u_max: float = 1.0, n: int = 64, *, coercive: float = 0.4, spread: float = 0.25,
              interaction: float = 0.2, saturation: float = 1.0, kind: str = "gaussian",
              name: str = "classical") -> Material:
    """A classical Preisach material: a positive, factorised density on ``[-u_max, u_max]``.

    The density, in the usual coordinates of the coercive field
    ``h_c = (alpha - beta) / 2`` and the interaction field
    ``h_i = (alpha + beta) / 2``, is ``A g((h_c - coercive) / spread)
    g(h_i / interaction)`` with ``g(x) = exp(-x^2 / 2)`` (``kind="gaussian"``)
    or ``g(x) = 1 / (1 + x^2)`` (``kind="lorentzian"``); ``A`` is chosen so
    that the output at positive saturation (the total weight) is
    ``saturation``. The major loop is an ordinary, symmetric,
    counter-clockwise loop with coercive input about ``coercive``.

    Parameters
    ----------
    u_max : float
        Half-width of the input range (> 0).
    n : int
        Cells per axis (>= 2).
    coercive, spread, interaction : float
        Centre and width of the coercive-field factor, width of the
        interaction-field factor, in input units (> 0).
    saturation : float
        Output at positive saturation (> 0).
    kind : {"gaussian", "lorentzian"}
    name : str

    Returns
    -------
    Material
        With ``mu > 0`` in every cell.
    """
    u = _positive("u_max", u_max)
    c = _positive("coercive", coercive)
    s = _positive("spread", spread)
    w = _positive("interaction", interaction)
    sat = _positive("saturation", saturation)
    if kind == "gaussian":
        g = lambda x: np.exp(-0.5 * x * x)  # noqa: E731
    elif kind == "lorentzian":
        g = lambda x: 1.0 / (1.0 + x * x)  # noqa: E731
    else:
        raise InputError(f"kind must be 'gaussian' or 'lorentzian', got {kind!r}")

    def density(a, b):
        hc = 0.5 * (a - b)
        hi = 0.5 * (a + b)
        return g((hc - c) / s) * g(hi / w)

    raw = Material.from_function(density, -u, u, n)
    if not raw.total_weight > 0:  # pragma: no cover - g > 0 everywhere
        raise InputError("the classical density has no weight on this grid")
    return Material.from_weights(raw.mu * (sat / raw.total_weight), -u, u, name=name)


# ---------------------------------------------------------------------------
# butterfly
# ---------------------------------------------------------------------------
def butterfly(u_max: float = 1.0, n: int = 64, *, coercive: float = 0.5, softness: float = 0.08,
              positive: float = 1.0, negative: float = 1.0, name: str = "butterfly") -> Material:
    """A butterfly material: a sign-indefinite density with a positive and a negative domain.

    With ``c = coercive * u_max`` and a smooth step ``S`` of width
    ``softness * u_max``, the density on ``[-u_max, u_max]`` is ::

        mu(alpha, beta) = positive * S(alpha - c) * S(beta + c)       (P: alpha > c, beta > -c)
                        - negative * S(c - alpha) * S(-c - beta)      (N: alpha < c, beta < -c)

    scaled so that ``positive = 1`` puts unit output per input squared. On
    the descending branch the output falls while the input passes the
    betas of ``P`` (down to ``-c``) and rises again while it passes those of
    ``N``; on the ascending branch it falls through the alphas of ``N`` (up
    to ``c``) and rises through those of ``P``: a butterfly with its two
    minima near ``-c`` and ``+c``. ``positive`` and ``negative`` set the
    two lobes (equal areas of P and N give tips of equal height).

    Parameters
    ----------
    u_max : float
        Half-width of the input range (> 0).
    n : int
        Cells per axis.
    coercive : float
        ``c / u_max`` in (0, 1).
    softness : float
        Width of the steps, as a fraction of ``u_max`` (> 0).
    positive, negative : float
        Heights of the positive and negative domains (>= 0, not both 0).
    name : str

    Returns
    -------
    Material
    """
    u = _positive("u_max", u_max)
    k = _real("coercive", coercive)
    if not 0.0 < k < 1.0:
        raise InputError(f"coercive must lie in (0, 1) (a fraction of u_max), got {coercive!r}")
    soft = _positive("softness", softness)
    p = _real("positive", positive)
    q = _real("negative", negative)
    if p < 0 or q < 0 or p == q == 0:
        raise InputError(f"positive and negative must be >= 0 and not both 0, got {positive!r}, {negative!r}")
    c = k * u
    h = soft * u

    def step(x):
        return _smoothstep(0.5 + x / h)

    def density(a, b):
        return p * step(a - c) * step(b + c) - q * step(c - a) * step(-c - b)

    return Material.from_function(density, -u, u, n, name=name)


# ---------------------------------------------------------------------------
# the paper's PZT actuator
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PaperParameters:
    """Parameters of :func:`paper_density` (input in V, density in nm / V^2, weights in nm).

    The density is a sum of components, each confined to a part of the
    Preisach plane so that ``mu >= 0`` on the paper's ``Q = {0 <= alpha <=
    1400, -850 <= beta <= 0}`` by construction (the negative component is
    exactly zero for ``beta >= beta_neg_edge``):

    ``Q`` part (``alpha >= 0``, ``-q_edge <= beta <= 0``, faded in over ``q_ramp`` V above ``-q_edge``;
    the fit made the fade a sharp edge):
        ``q_floor`` (a uniform floor) ``+ q_band * exp(-(alpha - q_centre)^2 / 2 q_width^2)``
        (the broad positive band near alpha ~ 1100 V that sets the remnant
        slope the controller sees); and ``q_strip`` on ``-850 <= beta <
        -q_edge``, a thin strip whose small weight puts ``gamma(I0)`` just
        above ``gamma_min``.
    ``ridge`` (``alpha >= 0 >= beta`` only):
        ``ridge * exp(-alpha^2 / 2 ridge_alpha^2 - beta^2 / 2 ridge_beta^2)``:
        a ridge at the origin end of the diagonal; it carries the largest
        row and column integrals (``Gamma_2+^Q``, ``Gamma_1-^Q``) with
        little weight.
    positive quadrant (``0 <= beta <= alpha``):
        ``up_floor + up_corner * exp(-((alpha - 1400)^2 + (beta - 1400)^2) / 2 up_width^2)``
        (the fall of the descending branch from +1400 V to the remnant).
    negative quadrant (``-q_edge <= beta <= alpha <= 0``):
        ``down_floor``.
    below ``beta_neg_edge`` (``R(beta) = S((beta_neg_edge - beta) / neg_ramp)``, S a smooth step):
        ``R(beta) * (lobe_pos * exp(-(alpha - lobe_pos_alpha)^2 / 2 lobe_pos_width^2)
        - lobe_neg * exp(-(alpha - lobe_neg_alpha)^2 / 2 lobe_neg_alpha_width^2
        - (beta - lobe_neg_beta)^2 / 2 lobe_neg_beta_width^2))``: the negative
        domain that makes the second lobe of the butterfly near -1300 V, and
        a positive band near alpha ~ 1000 V.
    ``corner`` (nm):
        weight of the lowest diagonal cell, relays that switch only between
        ``-1400`` and ``-1400 + du``: it plays the part of an output offset
        (the engine has none), lifting the whole loop except its last cell.
    """

    q_edge: float = 800.0
    q_strip: float = 1.4e-05
    q_ramp: float = 0.023246
    q_floor: float = 8.544e-05
    q_band: float = 0.001497
    q_centre: float = 1128.6
    q_width: float = 50.712
    ridge: float = 0.76475
    ridge_alpha: float = 3.9891
    ridge_beta: float = 11.888
    up_floor: float = 0.00025145
    up_corner: float = 0.0021956
    up_width: float = 114.31
    down_floor: float = 1.6837e-06
    beta_neg_edge: float = -850.0
    neg_ramp: float = 100.0
    lobe_pos: float = 0.0030126
    lobe_pos_alpha: float = 865.51
    lobe_pos_width: float = 73.9
    lobe_neg: float = 0.00205
    lobe_neg_alpha: float = 306.83
    lobe_neg_alpha_width: float = 481.91
    lobe_neg_beta: float = -1149.8
    lobe_neg_beta_width: float = 78.702
    corner: float = 619.77


#: The calibrated parameters of :func:`paper` (see ``examples/calibrate_paper.py``).
PAPER_PARAMETERS = PaperParameters()
#: Cells per axis of :func:`paper`: du = 12.5 V, so 0, -800 and -850 V are nodes.
PAPER_N = 224
#: Input range of the paper's actuator, ``[-PAPER_U_MAX, PAPER_U_MAX]`` in V.
PAPER_U_MAX = 1400.0
#: The paper's initial interface: 1400 -> -800 -> 0 from negative saturation.
PAPER_I0 = Interface([1400.0, -800.0, 0.0])
#: Corners of the paper's Q = {-850 <= beta <= 0, 0 <= alpha <= 1400}.
PAPER_ALPHA2 = 1400.0
PAPER_BETA2 = -850.0
#: The paper's simulation: gain, target remnant (nm) and first amplitude (V).
PAPER_LAMBDA = 0.28
PAPER_GAMMA_D = 250.0
PAPER_W0 = 500.0


def paper_density(alpha, beta, params: PaperParameters = PAPER_PARAMETERS):
    """The density of :func:`paper` (nm / V^2) at ``(alpha, beta)``, without the corner weight.

    See :class:`PaperParameters` for the components. Values for
    ``beta > alpha`` are meaningless (the engine ignores them).
    """
    p = params
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    f = np.zeros(np.broadcast(a, b).shape)
    gamma_quadrant = (a >= 0.0) & (b <= 0.0)
    # Q part: floor + band, faded in above beta = -q_edge
    wq = _smoothstep((b + p.q_edge) / p.q_ramp) * gamma_quadrant
    f += wq * (p.q_floor + p.q_band * np.exp(-0.5 * ((a - p.q_centre) / p.q_width) ** 2))
    # the thin strip between -850 V (Q's edge) and -q_edge: gamma(I0) - gamma_min = 2 W(strip)
    f += p.q_strip * ((b >= p.beta_neg_edge) & (b < -p.q_edge) & (a >= 0.0))
    # origin ridge
    f += gamma_quadrant * p.ridge * np.exp(-0.5 * (a / p.ridge_alpha) ** 2 - 0.5 * (b / p.ridge_beta) ** 2)
    # positive quadrant
    up = (b >= 0.0) & (b <= a)
    f += up * (p.up_floor + p.up_corner * np.exp(-0.5 * ((a - PAPER_U_MAX) ** 2 + (b - PAPER_U_MAX) ** 2)
                                                 / p.up_width ** 2))
    # negative quadrant
    down = (a <= 0.0) & (b >= -p.q_edge) & (b <= a)
    f += down * p.down_floor
    # below beta_neg_edge: a positive band near alpha ~ 1000 and the negative lobe
    r = _smoothstep((p.beta_neg_edge - b) / p.neg_ramp)
    f += r * (p.lobe_pos * np.exp(-0.5 * ((a - p.lobe_pos_alpha) / p.lobe_pos_width) ** 2)
              - p.lobe_neg * np.exp(-0.5 * ((a - p.lobe_neg_alpha) / p.lobe_neg_alpha_width) ** 2
                                    - 0.5 * ((b - p.lobe_neg_beta) / p.lobe_neg_beta_width) ** 2))
    return f


def paper(n: int = PAPER_N, params: PaperParameters = PAPER_PARAMETERS, name: str = "paper-pzt") -> Material:
    """A butterfly material standing in for the paper's PZT actuator (V -> nm).

    On ``[-1400, 1400]`` V with ``n`` cells (default :data:`PAPER_N` = 224,
    du = 12.5 V; 0, -800 and -850 V are nodes for any multiple of 56). The
    default parameters (:data:`PAPER_PARAMETERS`) are calibrated so that,
    computed with :mod:`remnant.preisach.theory` on ``Q = {-850 <= beta <= 0,
    0 <= alpha <= 1400}`` and ``I0 = PAPER_I0``: ``mu >= 0`` on ``Q``,
    ``Gamma_2+^Q ≈ 6.83``, ``Gamma_1-^Q ≈ 5.50``, ``gamma_max ≈ 433.83`` and
    ``gamma_min ≈ -141.96``, and the paper's controller run (``w0 = 500``,
    ``lambda = 0.28``, ``gamma_d = 250``) behaves as in its Fig. 3. The
    calibration holds at the shipped ``n`` only: the origin ridge is a few
    cells wide, so other grids give other Gammas.

    Parameters
    ----------
    n : int
        Cells per axis; must be a multiple of 56 so that -850, -800 and 0 V are nodes.
    params : PaperParameters
    name : str
    """
    if isinstance(n, bool) or int(n) != n or n < 56 or int(n) % 56:
        raise ValueError(f"n must be a positive multiple of 56 (so -850, -800 and 0 V are nodes), got {n!r}")
    if not isinstance(params, PaperParameters):
        raise ValueError(f"params must be a PaperParameters, got {type(params).__name__}")
    n = int(n)
    raw = Material.from_function(lambda a, b: paper_density(a, b, params), -PAPER_U_MAX, PAPER_U_MAX, n)
    mu = np.array(raw.mu)
    mu[0, 0] += params.corner
    return Material.from_weights(mu, -PAPER_U_MAX, PAPER_U_MAX, name=name)
