"""A small library of Preisach materials: classical, butterfly, the paper's PZT actuator, PNZT.

* :func:`classical` -- a positive, factorised Gaussian or Lorentzian density:
  ordinary (non-butterfly) hysteresis.
* :func:`butterfly` -- a sign-indefinite density with disjoint positive and
  negative domains, whose major loop is a butterfly.
* :func:`paper` -- a butterfly material standing in for the PZT actuator of
  the remnant-control paper (input in V on ``[-1400, 1400]``, output in nm),
  calibrated so that the paper's four printed constants come out of
  :mod:`remnant.preisach.theory` and its Fig. 3 run comes out pulse by pulse
  (see ``examples/calibrate_paper.py``), with
  :data:`PAPER_I0`, :data:`PAPER_ALPHA2` and :data:`PAPER_BETA2`.
* :func:`pnzt` -- the PNZT material identified from measured loops.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, InputTypeError
from ..validate import positive as _positive
from ..validate import real as _real
from .bank import Interface
from .material import Material
from .shipped import pnzt

__all__ = [
    "classical",
    "butterfly",
    "paper",
    "paper_density",
    "paper_row_integral",
    "paper_beta_profile",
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
    "LIBRARY",
    "named",
]

#: the names :func:`named` (and the ``[material] name`` of an array file) accept
LIBRARY = ("paper", "classical", "butterfly", "pnzt")


def named(ref, *, what: str = "material") -> Material:
    """A library material by name, or a material file written by :meth:`Material.save`.

    Parameters
    ----------
    ref : str or path-like
        One of :data:`LIBRARY` (built with its defaults), or the path of a ``.npz`` file (for
        example from ``remnant identify ... --out M.npz``); a relative path is taken as given, so
        callers resolve it first (array files resolve against their own folder).
    what : str
        How the error line names the setting, e.g. ``"controller.model"``.

    Raises
    ------
    InputError
        For a name not in the library that is not a readable material file.
    """
    text = str(ref)
    if text in LIBRARY:
        return globals()[text]()
    if not (text.lower().endswith(".npz") or os.path.isfile(text)):
        raise InputError(f"{what}: unknown material {text!r}; choose one of {', '.join(LIBRARY)} or a material "
                         f"file (.npz, from `remnant identify ... --out M.npz`)")
    try:
        return Material.load(ref)
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None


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
    Preisach plane, so that ``mu >= 0`` on the paper's ``Q = {0 <= alpha <=
    1400, -850 <= beta <= 0}`` by construction (the negative component is
    exactly zero for ``beta >= beta_neg_edge``).

    ``Q'`` = ``{0 <= alpha <= 1400, -q_edge <= beta <= 0}`` (the relays that the
    paper's pulses from ``I0`` switch), a product ``A(alpha) B(beta)``:
        ``A(alpha) = q_floor + q_band * g(alpha) + q_top * T(alpha)`` (nm / V) is
        the row integral ``int mu d beta``, so a pulse to ``w`` from ``I0``
        raises the remnant by ``2 int_0^w A``: the Fig. 3 curve. ``g`` is a
        broad band, a Gaussian centred at ``q_centre`` with width ``q_rise``
        below and ``q_fall`` above it; ``T`` is the top-edge band, 1 on
        ``[1400 - q_top_width + q_top_ramp / 2, 1400]`` and a smooth step of
        width ``q_top_ramp`` below: the narrow rows that give ``Gamma_2+^Q``,
        above every amplitude of Fig. 3.
        ``B(beta) = (1 - focus) / q_edge + focus * N(beta; focus_beta, focus_width)``
        (1 / V; ``N`` a Gaussian normalised on ``[-q_edge, 0]``, so ``int B d beta = 1`` there): a uniform part and a
        Gaussian concentration in beta, whose column integral gives
        ``Gamma_1-^Q``. The trace of Fig. 3 does not see ``B``.
    ``q_strip`` on ``-850 <= beta < -q_edge``, ``alpha >= 0``:
        a thin strip; ``gamma(I0) - gamma_min = 2 W(strip)``.
    positive quadrant (``0 <= beta <= alpha``):
        ``up_floor + up_corner * exp(-((alpha - 1400)^2 + (beta - 1400)^2) / 2 up_width^2)``
        (the fall of the descending branch from +1400 V to the remnant).
    negative quadrant (``-q_edge <= beta <= alpha <= 0``):
        ``down_floor``.
    below ``beta_neg_edge`` (``R(beta) = S((beta_neg_edge - beta) / neg_ramp)``, S a smooth step):
        ``R(beta) * (lobe_pos * exp(-(alpha - lobe_pos_alpha)^2 / 2 lobe_pos_width^2)
        - lobe_neg * exp(-(alpha - lobe_neg_alpha)^2 / 2 lobe_neg_alpha_width^2
        - (beta - lobe_neg_beta)^2 / 2 lobe_neg_beta_width^2))``: the negative
        domain along the left edge that makes the second lobe of the butterfly
        near -1300 V, and a positive band near alpha ~ 700 V.
    ``corner`` (nm):
        weight of the lowest diagonal cell, relays that switch only between
        ``-1400`` and ``-1400 + du``: it plays the part of an output offset
        (the engine has none), lifting the whole loop except its last cell.
    """

    q_edge: float = 800.0
    q_strip: float = 5.225e-07
    q_floor: float = 0.0044029
    q_band: float = 0.49031
    q_centre: float = 1057.8
    q_rise: float = 247.92
    q_fall: float = 71.37
    q_top: float = 3.4088
    q_top_width: float = 25.051
    q_top_ramp: float = 15.0
    focus: float = 0.31548
    focus_beta: float = -802.33
    focus_width: float = 30.007
    up_floor: float = 0.00013117
    up_corner: float = 0.00068078
    up_width: float = 525.41
    down_floor: float = 6.656e-05
    beta_neg_edge: float = -850.0
    neg_ramp: float = 100.0
    lobe_pos: float = 0.0042202
    lobe_pos_alpha: float = 696.62
    lobe_pos_width: float = 42.168
    lobe_neg: float = 0.0023152
    lobe_neg_alpha: float = 409.43
    lobe_neg_alpha_width: float = 462.38
    lobe_neg_beta: float = -1097.4
    lobe_neg_beta_width: float = 63.59
    corner: float = 594.92


#: The calibrated parameters of :func:`paper` (see ``examples/calibrate_paper.py``).
PAPER_PARAMETERS = PaperParameters()
#: Cells per axis of :func:`paper`: du = 6.25 V, so 0, -800 and -850 V are nodes.
PAPER_N = 448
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


def paper_row_integral(alpha, params: PaperParameters = PAPER_PARAMETERS):
    """``A(alpha)`` (nm / V): the row integral of the ``Q'`` part of :func:`paper_density`.

    A pulse ``0 -> w -> 0`` from ``I0`` raises the remnant by ``2 int_0^w A(alpha) d alpha``
    (for ``0 <= w <= 1400``).
    """
    p = params
    a = np.asarray(alpha, dtype=np.float64)
    width = np.where(a < p.q_centre, p.q_rise, p.q_fall)
    band = np.exp(-0.5 * ((a - p.q_centre) / width) ** 2)
    top = _smoothstep((a - (PAPER_U_MAX - p.q_top_width)) / p.q_top_ramp + 0.5)
    return p.q_floor + p.q_band * band + p.q_top * top


def paper_beta_profile(beta, params: PaperParameters = PAPER_PARAMETERS):
    """``B(beta)`` (1 / V): how the ``Q'`` part of :func:`paper_density` spreads along beta."""
    p = params
    b = np.asarray(beta, dtype=np.float64)
    # the Gaussian's mass inside [-q_edge, 0], so that int B d beta = 1 there and A is the row integral
    s = p.focus_width * math.sqrt(2.0)
    mass = 0.5 * (math.erf((0.0 - p.focus_beta) / s) - math.erf((-p.q_edge - p.focus_beta) / s))
    peak = np.exp(-0.5 * ((b - p.focus_beta) / p.focus_width) ** 2) / (p.focus_width * math.sqrt(2.0 * math.pi) * mass)
    return (1.0 - p.focus) / p.q_edge + p.focus * peak


def paper_density(alpha, beta, params: PaperParameters = PAPER_PARAMETERS):
    """The density of :func:`paper` (nm / V^2) at ``(alpha, beta)``, without the corner weight.

    See :class:`PaperParameters` for the components. Values for
    ``beta > alpha`` are meaningless (the engine ignores them).
    """
    p = params
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    f = np.zeros(np.broadcast(a, b).shape)
    f += paper_row_integral(a, p) * paper_beta_profile(b, p) * ((a >= 0.0) & (b >= -p.q_edge) & (b <= 0.0))
    # the thin strip between -850 V (Q's edge) and -q_edge: gamma(I0) - gamma_min = 2 W(strip)
    f += p.q_strip * ((b >= p.beta_neg_edge) & (b < -p.q_edge) & (a >= 0.0))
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

    On ``[-1400, 1400]`` V with ``n`` cells (default :data:`PAPER_N` = 448,
    du = 6.25 V; 0, -800 and -850 V are nodes for any multiple of 56). The
    paper does not publish its weight function; the default parameters
    (:data:`PAPER_PARAMETERS`, fitted by ``examples/calibrate_paper.py``)
    reproduce, on this grid and on ``2 n`` (and on ``n = 224``):

    * with :mod:`remnant.preisach.theory` on ``Q = {-850 <= beta <= 0,
      0 <= alpha <= 1400}`` and ``I0 = PAPER_I0``: ``mu >= 0`` on ``Q``,
      ``Gamma_2+^Q = 6.83``, ``Gamma_1-^Q = 5.56``, ``gamma_max = 433.3``,
      ``gamma_min = -142.3`` (published: 6.83, 5.50, 433.83, -141.96);
    * the paper's Fig. 3 run (``w0 = 500``, ``lambda = 0.28``, ``gamma_d =
      250``) pulse by pulse, as digitised in ``remnant.paper.FIG3_E`` /
      ``FIG3_W_*``: every ``e_k`` within 11 nm and every ``w_k`` within 7 V
      (k = 0..20; the figure is read to about 7 nm and 16 V);
    * a butterfly major loop like its Fig. 1 (980 nm at +1400 V, -230 nm near
      -975 V, a second lobe of 347 nm near -1220 V, branches crossing near
      (-460 V, 190 nm)).

    The remnant curve from ``I0`` is gentle near 0 V (0.009 nm/V: a 1 V pulse
    moves it by 0.01 nm). The narrow parts the Gammas need lie where Fig. 3
    never goes: the rows of ``Gamma_2+^Q`` at alpha ~ 1370..1400 V (above its
    largest amplitude, ~1150 V; they are ~28 V wide because only
    ``gamma_max - gamma(1150) ~ 190`` nm is left there), and the column of
    ``Gamma_1-^Q`` is a concentration in beta just above -800 V, which the
    trace does not see. The paper's own run, like ours, ends near
    ``e_20 = -7`` nm: it does not reach 1 nm in 20 pulses.

    Parameters
    ----------
    n : int
        Cells per axis; must be a multiple of 56 so that -850, -800 and 0 V are nodes.
    params : PaperParameters
    name : str
    """
    if isinstance(n, bool) or int(n) != n or n < 56 or int(n) % 56:
        raise InputError(f"n must be a positive multiple of 56 (so -850, -800 and 0 V are nodes), got {n!r}")
    if not isinstance(params, PaperParameters):
        raise InputTypeError(f"params must be a PaperParameters, got {type(params).__name__}")
    n = int(n)
    raw = Material.from_function(lambda a, b: paper_density(a, b, params), -PAPER_U_MAX, PAPER_U_MAX, n)
    mu = np.array(raw.mu)
    mu[0, 0] += params.corner
    return Material.from_weights(mu, -PAPER_U_MAX, PAPER_U_MAX, name=name)
