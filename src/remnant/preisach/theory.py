"""The paper's theory, computed from any :class:`~remnant.preisach.material.Material`.

This module evaluates the quantities of *Recursive algorithm for the control of
output remnant of Preisach hysteresis operator* (Vasquez-Beltran, Jayawardhana,
Peletier) on a discrete material, with no printed constants:

* :func:`sector_bounds` -- Prop. 3.2 (``Gamma_{1+}, Gamma_{2+}, Gamma_{1-},
  Gamma_{2-}`` over ``P_mu ∩ P_gamma``) and Prop. 3.3 (the same over a box
  ``Q = {0 <= alpha <= alpha2, beta2 <= beta <= 0}``);
* :func:`remnant_range` -- Lemma 4.1 (``gamma_min = gamma(beta2, I0)`` and
  ``gamma_max = gamma(alpha2, I0)``), by exact pulses of the engine;
* :func:`lambda_bound` -- Prop. 4.2, ``2 / max{Gamma_{2+}^Q, Gamma_{1-}^Q}``;
* :func:`check_conditions` -- the hypotheses of Prop. 3.3 / 4.2 (sign of ``mu``
  on ``Q`` and the shape of ``I0``), with failures named;
* :func:`conditioning_pulse` -- the saturating pulse(s) of the paper's remark
  that make an initial interface satisfy Prop. 3.3.

Units
-----
The Gammas are line integrals of the *density* ``mu(alpha, beta)`` (output per
input squared) along a row (``d beta``) or a column (``d alpha``), times 2:
output per input, i.e. the slope ``Delta gamma / Delta w``. For a discrete
material with cell weights ``m[i, j]`` on cells of width ``du`` the density is
``m / du**2``, so a full-cell row integral is ``sum_j m[i, j] / du``.

The discrete measure
--------------------
Off-diagonal cells spread their weight uniformly, so the density is piecewise
constant and every line integral is piecewise linear in its free end point; it
is evaluated exactly, partial cells included (``alpha2``, ``beta2`` need not be
nodes). Diagonal cells hold their weight on ``alpha = beta``, which meets
``P_gamma = {alpha >= 0 >= beta}`` at the origin only; they carry no weight
there and are left out. ``P_mu`` is taken as the material's input square
``[u_min, u_max]^2`` (there are no relays outside it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, InputTypeError
from ..validate import real as _real
from .bank import ActuatorBank, Interface, checked_interface
from .material import Material
from .sectors import SectorBounds, overlapping_cells
from .sectors import check_box as _box
from .sectors import sector_bounds as _sector_bounds

__all__ = [
    "SectorBounds",
    "RemnantRange",
    "ConditionReport",
    "Conditioning",
    "sector_bounds",
    "remnant_range",
    "lambda_bound",
    "check_conditions",
    "conditioning_pulse",
    "interface_after_pulses",
]


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------
def _material(material) -> Material:
    if not isinstance(material, Material):
        raise InputTypeError(f"material must be a remnant.Material, got {type(material).__name__}")
    return material


# ---------------------------------------------------------------------------
# Prop. 3.2 / 3.3: sector bounds (computed in .sectors; checked here)
# ---------------------------------------------------------------------------
def sector_bounds(material: Material, alpha2: float | None = None,
                  beta2: float | None = None) -> SectorBounds:
    """Sector bounds ``Gamma`` of Prop. 3.2, or ``Gamma^Q`` of Prop. 3.3 when a box is given.

    The type-checked entry point of :func:`remnant.preisach.sectors.sector_bounds`, which documents
    the parameters, the result (Eqs. Gamma_1+, Gamma_2+, Gamma_1-, Gamma_2-) and the errors.
    """
    return _sector_bounds(_material(material), alpha2, beta2)


# ---------------------------------------------------------------------------
# Interfaces: turning points, staircase geometry, pulses
# ---------------------------------------------------------------------------
def _interface(material: Material, I0) -> Interface:
    return checked_interface("I0", I0, material.u_min, material.u_max)


def _in_i_gamma(I0: Interface) -> bool:
    return bool(I0.extrema) and I0.extrema[-1] == 0.0


def interface_after_pulses(material: Material, I0: Interface, amplitudes: Sequence[float]) -> Interface:
    """The interface after triangular pulses ``0 -> w -> 0`` applied from ``I0``.

    Applies the wiping-out rule of the Preisach operator to the turning points
    (inputs saturate at the material's range). ``I0`` must end at zero input.

    Returns
    -------
    Interface
        The dominant turning points after the pulses, with the same ``start``.
    """
    m = _material(material)
    I0 = _interface(m, I0)
    if not _in_i_gamma(I0):
        raise InputError(f"I0 must be in I_gamma (end at zero input); its last turning point is "
                         f"{I0.extrema[-1] if I0.extrema else 'the saturation'}")
    seq = ([math.inf, -math.inf] if I0.start == "negative" else [-math.inf, math.inf]) + list(I0.extrema)

    def push(v: float) -> None:
        v = min(max(v, m.u_min), m.u_max)
        if v == seq[-1]:
            return
        if (v - seq[-1]) * (seq[-1] - seq[-2]) > 0:   # same direction: extend the segment
            seq[-1] = v
        else:
            seq.append(v)
        rising = seq[-1] > seq[-2]
        while len(seq) >= 4 and ((rising and seq[-1] >= seq[-3]) or (not rising and seq[-1] <= seq[-3])):
            del seq[-3:-1]                           # the inner loop is wiped out

    for w in amplitudes:
        w = _real("pulse amplitude", w)
        push(w)
        push(0.0)
    return Interface(seq[2:], start=I0.start)


def _staircase(I0: Interface) -> list[tuple[float, float]]:
    """Vertices ``(alpha, beta)`` of the staircase of ``I0``, from its far end to the diagonal.

    Consecutive turning points ``x_k, x_{k+1}`` make the vertex
    ``(max, min)``; the first one involves the starting saturation, at
    ``beta = -inf`` (negative start: a vertical ray) or ``alpha = +inf``
    (positive start: a horizontal ray). The last vertex is ``(u, u)``.
    """
    seq = [-math.inf if I0.start == "negative" else math.inf] + list(I0.extrema)
    verts = [(max(a, b), min(a, b)) for a, b in zip(seq[:-1], seq[1:], strict=True)]
    verts.append((seq[-1], seq[-1]))
    return verts


def _meets(lo: float, hi: float, left: float, right: float, left_open: bool, right_open: bool) -> bool:
    """Does the closed interval ``[lo, hi]`` meet the interval from ``left`` to ``right``?"""
    if left > right or (left == right and (left_open or right_open)):
        return False
    ok_left = hi > left if left_open else hi >= left
    ok_right = lo < right if right_open else lo <= right
    return ok_left and ok_right


def _shape_failures(material: Material, I0: Interface, alpha2: float, beta2: float) -> tuple[list, bool, bool]:
    """Failures of Prop. 3.3's shape conditions on ``I0``; also which region is violated.

    The conditions ("alpha >= alpha2 whenever beta <= beta2, and beta <= beta2
    whenever alpha >= alpha2") mean, as used in the proof, that ``I0`` meets
    neither ``A = {alpha > alpha2, beta2 < beta <= 0}`` nor
    ``B = {beta < beta2, 0 <= alpha < alpha2}``. Only the part of these
    regions inside the material's input square counts (there are no relays
    outside it).
    """
    m = material
    regions = {
        "A": dict(a=(alpha2, m.u_max, True, False), b=(beta2, 0.0, True, False),
                  text=f"{{alpha > {alpha2:g}, {beta2:g} < beta <= 0}}",
                  why="those relays are +1 and a pulse to w in [beta2, 0) switches them off, outside Q"),
        "B": dict(a=(0.0, alpha2, False, True), b=(m.u_min, beta2, False, True),
                  text=f"{{beta < {beta2:g}, 0 <= alpha < {alpha2:g}}}",
                  why="those relays are -1 and a pulse to w in (0, alpha2] switches them on, outside Q"),
    }
    verts = _staircase(I0)
    failures: list[str] = []
    bad = {"A": False, "B": False}
    for key, reg in regions.items():
        inside = [v for v in verts if _meets(v[0], v[0], *reg["a"]) and _meets(v[1], v[1], *reg["b"])]
        if inside:
            a, b = inside[0]
            more = f" (and {len(inside) - 1} more)" if len(inside) > 1 else ""
            failures.append(f"I0 has a vertex at (alpha={a:g}, beta={b:g}) inside {reg['text']}{more}: {reg['why']}")
            bad[key] = True
            continue
        for (a0, b0), (a1, b1) in zip(verts[:-1], verts[1:], strict=True):
            if _meets(min(a0, a1), max(a0, a1), *reg["a"]) and _meets(min(b0, b1), max(b0, b1), *reg["b"]):
                failures.append(f"I0 passes through {reg['text']} on its segment from (alpha={a0:g}, beta={b0:g}) "
                                f"to (alpha={a1:g}, beta={b1:g}): {reg['why']}")
                bad[key] = True
                break
    return failures, bad["A"], bad["B"]


@dataclass(frozen=True)
class Conditioning:
    """The conditioning pulses of the paper's remark after Prop. 3.3.

    Attributes
    ----------
    amplitudes : tuple of float
        Pulse amplitudes to apply, in order (empty if ``I0`` already
        satisfies Prop. 3.3): ``alpha2`` switches on every relay of
        ``B = {beta < beta2, 0 <= alpha < alpha2}``, ``beta2`` switches off
        every relay of ``A = {alpha > alpha2, beta2 < beta <= 0}``.
    interface : Interface
        The interface after those pulses, to use as the new ``I0``.
    """

    amplitudes: tuple
    interface: Interface


def conditioning_pulse(material: Material, I0: Interface, alpha2: float, beta2: float) -> Conditioning:
    """Saturating pulse(s) to ``alpha2`` and/or ``beta2`` that make ``I0`` satisfy Prop. 3.3.

    The paper remarks that a single triangular pulse of amplitude ``alpha2`` or
    ``beta2`` yields an interface satisfying the assumptions. Precisely: a
    pulse to ``alpha2`` fixes a violation in ``B = {beta < beta2, 0 <= alpha <
    alpha2}`` and a pulse to ``beta2`` fixes one in ``A = {alpha > alpha2,
    beta2 < beta <= 0}``, and neither undoes the other. A staircase cannot
    meet both regions (a point of ``A`` lies above and to the right of every
    point of ``B``, and an interface falls as alpha grows), so one pulse
    always suffices, as the paper says; the code would still return both
    amplitudes, ``(alpha2, beta2)``, if it ever met both.

    Parameters
    ----------
    material : Material
    I0 : Interface
        Initial interface; it must end at zero input.
    alpha2, beta2 : float
        Corners of ``Q``.

    Returns
    -------
    Conditioning
        The amplitudes (possibly none) and the resulting interface.
    """
    m = _material(material)
    a2, b2 = _box(m, alpha2, beta2)
    I0 = _interface(m, I0)
    if not _in_i_gamma(I0):
        raise InputError("I0 must end at zero input (be in I_gamma) before conditioning pulses are applied; "
                         "move the input to 0 first")
    _, bad_a, bad_b = _shape_failures(m, I0, a2, b2)
    amps = tuple(([a2] if bad_b else []) + ([b2] if bad_a else []))
    return Conditioning(amplitudes=amps, interface=interface_after_pulses(m, I0, amps) if amps else I0)


# ---------------------------------------------------------------------------
# Lemma 4.1: remnant range
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RemnantRange:
    """Extreme remnants reachable from ``I0`` with amplitudes in ``[beta2, alpha2]`` (Lemma 4.1).

    Attributes
    ----------
    gamma_min : float
        ``gamma(beta2, I0)``, the remnant after one pulse to ``beta2``.
    gamma_max : float
        ``gamma(alpha2, I0)``, the remnant after one pulse to ``alpha2``.
    gamma_I0 : float
        The remnant of ``I0`` itself (the output at zero input).
    """

    gamma_min: float
    gamma_max: float
    gamma_I0: float

    def __contains__(self, gamma_d) -> bool:
        return self.gamma_min <= float(gamma_d) <= self.gamma_max


def _bank(material: Material, I0: Interface, count: int) -> ActuatorBank:
    cap = max(32, len(I0.extrema) + 8)
    return ActuatorBank(material, count, initial=I0, capacity=cap)


def remnant_range(material: Material, I0: Interface, alpha2: float, beta2: float) -> RemnantRange:
    """``gamma_min``, ``gamma_max`` of Lemma 4.1, computed with exact engine pulses.

    Parameters
    ----------
    material : Material
    I0 : Interface
        The initial interface; it must end at zero input (``I0 ∈ I_gamma``).
    alpha2, beta2 : float
        Corners of ``Q``.

    Returns
    -------
    RemnantRange
        ``gamma_max = gamma(alpha2, I0)``, ``gamma_min = gamma(beta2, I0)`` and
        ``gamma_I0``. They are the extreme reachable remnants when the
        conditions of Prop. 3.3 hold (see :func:`check_conditions`); otherwise
        they are still the remnants of those two pulses.

    Raises
    ------
    ValueError
        On a bad box or an ``I0`` that is invalid or does not end at zero.
    """
    m = _material(material)
    a2, b2 = _box(m, alpha2, beta2)
    I0 = _interface(m, I0)
    if not _in_i_gamma(I0):
        last = I0.extrema[-1] if I0.extrema else ("u_min" if I0.start == "negative" else "u_max")
        raise InputError(f"I0 must end at zero input (I0 ∈ I_gamma), but its current input is {last}")
    bank = _bank(m, I0, 2)
    g0 = float(bank.output[0])
    g = bank.pulse(np.array([a2, b2]))
    return RemnantRange(gamma_min=float(g[1]), gamma_max=float(g[0]), gamma_I0=g0)


# ---------------------------------------------------------------------------
# Prop. 4.2: the gain bound
# ---------------------------------------------------------------------------
def _sign_of_bounds(b: SectorBounds) -> int:
    scale = max(abs(b.gamma1_plus), abs(b.gamma2_plus), abs(b.gamma1_minus), abs(b.gamma2_minus))
    if scale == 0.0:
        return 0
    tol = 1e-12 * scale
    if b.gamma1_plus >= -tol and b.gamma2_minus >= -tol:
        return 1
    if b.gamma2_plus <= tol and b.gamma1_minus <= tol:
        return -1
    return 0


def lambda_bound(bounds: SectorBounds, sign: int | None = None) -> float:
    """Largest admissible adaptation gain of Prop. 4.2: ``lambda < 2 / max{Gamma_{2+}^Q, Gamma_{1-}^Q}``.

    Parameters
    ----------
    bounds : SectorBounds
        Usually ``sector_bounds(material, alpha2, beta2)``.
    sign : {+1, -1}, optional
        ``+1`` for ``mu >= 0`` on ``Q`` (law ``w_{k+1} = w_k - lambda e_k``);
        ``-1`` for ``mu <= 0`` on ``Q`` (the paper's remark: slopes lie in
        ``[min{Gamma_{2-}^Q, Gamma_{1+}^Q}, 0]``, the law flips sign,
        ``w_{k+1} = w_k + lambda e_k``, and the bound uses the magnitudes:
        ``2 / max{|Gamma_{2-}^Q|, |Gamma_{1+}^Q|}``). Inferred from the
        bounds when omitted (``Gamma_{1+} = Gamma_{2-} = 0`` means +1).

    Returns
    -------
    float
        The supremum of admissible gains (every ``0 < lambda <`` it converges).

    Raises
    ------
    ValueError
        If the bounds are sign-indefinite (no monotone sector) or all zero.
    """
    if not isinstance(bounds, SectorBounds):
        raise InputTypeError(f"bounds must be a SectorBounds, got {type(bounds).__name__}")
    inferred = _sign_of_bounds(bounds)
    if sign is None:
        sign = inferred
        if sign == 0:
            raise InputError("the sector bounds are sign-indefinite (Gamma_1+ < 0 < Gamma_2+ or Gamma_2- < 0 < "
                             "Gamma_1-) or all zero: Prop. 4.2 needs mu of one sign on Q")
    if sign not in (1, -1):
        raise InputError(f"sign must be +1 or -1, got {sign!r}")
    if sign == 1:
        top = max(bounds.gamma2_plus, bounds.gamma1_minus)
    else:
        top = max(abs(bounds.gamma2_minus), abs(bounds.gamma1_plus))
    if not top > 0.0:
        raise InputError("the sector bounds are zero for this sign: mu vanishes on Q and no remnant can be steered")
    return 2.0 / top


# ---------------------------------------------------------------------------
# The conditions of Props. 3.3 and 4.2
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ConditionReport:
    """Result of :func:`check_conditions`.

    Attributes
    ----------
    ok : bool
        True when every checked condition holds.
    sign : int
        ``+1`` if ``mu >= 0`` on ``Q``, ``-1`` if ``mu <= 0`` on ``Q``, ``0``
        otherwise (sign-indefinite or identically zero).
    failures : list of str
        One sentence per failed condition, naming what fails and where.
    bounds : SectorBounds
        ``Gamma^Q`` of Prop. 3.3.
    remnant_range : RemnantRange or None
        Lemma 4.1's ``gamma_min``, ``gamma_max`` (None if ``I0`` does not end at 0).
    lambda_max : float or None
        :func:`lambda_bound` (None when the sign is indefinite).
    conditioning : tuple of float
        Pulse amplitudes that make ``I0`` satisfy Prop. 3.3 (see
        :func:`conditioning_pulse`); empty when its shape is fine.
    """

    ok: bool
    sign: int
    failures: list
    bounds: SectorBounds
    remnant_range: RemnantRange | None
    lambda_max: float | None
    conditioning: tuple = field(default=())

    def __str__(self) -> str:
        head = "conditions hold" if self.ok else f"{len(self.failures)} condition(s) fail"
        return "\n".join([head] + [f"- {f}" for f in self.failures])


def check_conditions(material: Material, I0: Interface, alpha2: float, beta2: float, *,
                     gamma_d: float | None = None, w0: float | None = None,
                     gain: float | None = None) -> ConditionReport:
    """Check the hypotheses of Prop. 3.3 (and optionally Prop. 4.2) and name what fails.

    Checks
    ------
    * ``mu >= 0`` on ``Q`` (or ``mu <= 0``: then ``sign = -1`` and the
      flipped-sign law applies); a sign change is a failure naming the
      offending cell (alpha, beta at its centre).
    * ``I0 ∈ I_gamma``: it ends at zero input.
    * The shape of ``I0`` (from its turning points): it meets neither
      ``{alpha > alpha2, beta2 < beta <= 0}`` nor ``{beta < beta2, 0 <=
      alpha < alpha2}``. A failure names a vertex (or segment) inside, and
      the report's ``conditioning`` gives the pulse(s) that fix it.
    * Optionally (Prop. 4.2): ``w0 ∈ [beta2, alpha2]``, ``gamma_d ∈
      [gamma_min, gamma_max]``, and ``0 < gain < lambda_bound``.

    Parameters
    ----------
    material : Material
    I0 : Interface
    alpha2, beta2 : float
        Corners of ``Q`` (``0 < alpha2 <= u_max``, ``u_min <= beta2 < 0``).
    gamma_d, w0, gain : float, optional
        Target remnant, first amplitude and adaptation gain of Prop. 4.2.

    Returns
    -------
    ConditionReport

    Raises
    ------
    ValueError
        For malformed input (a bad box, a non-Interface, an invalid staircase,
        non-finite numbers); unmet *conditions* are reported, not raised.
    """
    m = _material(material)
    a2, b2 = _box(m, alpha2, beta2)
    I0 = _interface(m, I0)
    failures: list[str] = []

    # -- sign of mu on Q (off-diagonal cells with area in Q) ------------------
    rows = overlapping_cells(m.nodes, 0.0, a2)
    cols = overlapping_cells(m.nodes, b2, 0.0)
    sub = np.tril(m.mu, -1)[np.ix_(rows, cols)]
    ii, jj = np.meshgrid(rows, cols, indexing="ij")
    below = jj < ii
    vals = sub[below]
    scale = float(np.abs(m.mu).max()) if m.mu.size else 0.0
    tol = 1e-12 * scale
    neg = vals < -tol
    pos = vals > tol
    lv = m.levels

    def where(mask_sel, pick):
        k = pick(np.where(mask_sel, vals, np.nan))
        return lv[ii[below][k]], lv[jj[below][k]], m.density[ii[below][k], jj[below][k]]

    if not pos.any() and not neg.any():
        sign = 0
        failures.append("mu is zero everywhere on Q: no remnant can be steered there")
    elif not neg.any():
        sign = 1
    elif not pos.any():
        sign = -1
    else:
        sign = 0
        if pos.sum() >= neg.sum():   # name the minority sign
            a, b, d = where(neg, np.nanargmin)
            failures.append(f"mu < 0 on Q at alpha={a:g}, beta={b:g} (density {d:.3g}; {int(neg.sum())} of "
                            f"{vals.size} cells of Q are negative): Prop. 3.3 needs mu >= 0 on Q")
        else:
            a, b, d = where(pos, np.nanargmax)
            failures.append(f"mu > 0 on Q at alpha={a:g}, beta={b:g} (density {d:.3g}; {int(pos.sum())} of "
                            f"{vals.size} cells of Q are positive): Prop. 3.3 needs mu of one sign on Q")

    bounds = sector_bounds(m, a2, b2)
    lam = None
    if sign != 0:
        try:
            lam = lambda_bound(bounds, sign=sign)
        except ValueError as exc:  # pragma: no cover - zero bounds with a nonzero sign
            failures.append(str(exc))

    # -- I0 ---------------------------------------------------------------
    rr = None
    conditioning: tuple = ()
    if not _in_i_gamma(I0):
        last = I0.extrema[-1] if I0.extrema else ("u_min" if I0.start == "negative" else "u_max")
        failures.append(f"I0 is not in I_gamma: its current input is {last}, not 0 (move the input to 0 first)")
    else:
        shape, bad_a, bad_b = _shape_failures(m, I0, a2, b2)
        if shape:
            conditioning = tuple(([a2] if bad_b else []) + ([b2] if bad_a else []))
            fix = ", ".join(f"{w:g}" for w in conditioning)
            shape[-1] += f"; conditioning pulse(s) to {fix} fix this (conditioning_pulse)"
            failures.extend(shape)
        rr = remnant_range(m, I0, a2, b2)

    # -- Prop. 4.2 ------------------------------------------------------------
    if w0 is not None:
        w = _real("w0", w0)
        if not b2 <= w <= a2:
            failures.append(f"w0 = {w:g} is outside [beta2, alpha2] = [{b2:g}, {a2:g}]")
    if gamma_d is not None:
        gd = _real("gamma_d", gamma_d)
        if rr is not None and not (min(rr.gamma_min, rr.gamma_max) <= gd <= max(rr.gamma_min, rr.gamma_max)):
            failures.append(f"gamma_d = {gd:g} is outside [gamma_min, gamma_max] = "
                            f"[{rr.gamma_min:.6g}, {rr.gamma_max:.6g}] (Lemma 4.1)")
    if gain is not None:
        g = _real("gain", gain)
        if not g > 0:
            failures.append(f"gain = {g:g} must be > 0")
        elif lam is not None and not g < lam:
            failures.append(f"gain = {g:g} is not below the bound 2/max(Gamma2+^Q, Gamma1-^Q) = {lam:.6g} (Prop. 4.2)")
    return ConditionReport(ok=not failures, sign=sign, failures=failures, bounds=bounds, remnant_range=rr,
                           lambda_max=lam, conditioning=conditioning)
