"""Recursive remnant control laws, run per channel in a compiled loop.

The paper's law (Prop. 4.2) updates the amplitude of the next triangular pulse
from the remnant error left by the last one:

    w_{k+1} = w_k - lambda * e_{k+1},    e_{k+1} = gamma(w_k, I_k) - gamma_d,

with ``w`` clamped to ``[beta2, alpha2]``. Index convention (the paper's Fig. 3):
``e_0`` is the error of ``I_0`` before any pulse, ``e_k`` (``k >= 1``) the error
after pulse ``k - 1`` (amplitude ``w_{k-1}``), ``w_0`` the first amplitude. When mu is negative on Q the
remnant falls as ``w`` rises, and the sign of the step flips (the paper's
remark): ``w_{k+1} = w_k + lambda * e_{k+1}``.

The safeguarded secant rule uses the last two pairs ``(w, gamma)``:
``w_{k+1} = w_k - e_{k+1} / s_k`` with ``s_k = (gamma(w_k) - gamma(w_{k-1})) / (w_k -
w_{k-1})``. It falls back to the paper's step when the slope is unusable (no
earlier pulse, equal amplitudes, the two pulses on different branches, a
slope of the wrong sign or zero, which is what a pulse inside the last loop
gives, or steeper than the sector bound allows), and its step is never longer
than ``SECANT_TRUST`` fixed-gain steps: on a convex remnant curve an
unbounded secant from below overshoots far. Both rules stay in the clamps.

Hysteresis leaves a dead zone: after a pulse to ``w_k > 0``, pulses with
``0 <= w <= w_k`` change nothing (Prop. 3.1). The paper's scenario rises
monotonically and never meets it, but a correction that reverses direction,
or a channel nudged by crosstalk, does. ``reversal="edge"`` starts each step
at the dead zone's edge, read off the engine's memory.

``reversal="reset"`` approaches every target from one side only (see
:func:`_one_sided`): from the reset state the remnant is lowered by ever
deeper pulses along the reset curve, and a channel that went past its target
is reset by one pulse to ``alpha2`` and approaches again from above.

``reversal="rise"`` is its mirror image from an initial history that ends on a
rising branch, such as the paper's ``I0 = [1400, -800, 0]`` (see :func:`_rising`):
the remnant is raised by ever higher pulses along that branch, and a channel that
went past its target returns to ``I0`` by one pulse to the history's last minimum
(``floor``, -800 V), which wipes out everything above it (Prop. 3.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import inline_kernel, noalloc_kernel, parallel_kernel, prange
from ..errors import InputError
from ..preisach import ActuatorBank
from ..preisach.kernels import _clip, _everett, _move_inline

RULES = {"fixed": 0, "secant": 1}
REVERSALS = {"paper": 0, "edge": 1, "reset": 2, "rise": 3}
SECANT_TRUST = 2.0  # a secant step is at most this many fixed-gain steps
#: ``reversal="reset"``: each step aims to remove only ``1 - APPROACH`` of the error (and the model's first
#: pulse stops ``APPROACH`` of its travel short), so a slope or gain off by less than 10 % never overshoots
APPROACH = 0.1
#: ``reversal="reset"``: a turning point above ``RESET_LEVEL * alpha2`` is a reset; crosstalk alone stays below
#: it on the shipped arrays (neighbour 0.05 and all-to-all 0.35 give at most 0.35 alpha2)
RESET_LEVEL = 0.5
#: the one-sided approaches never go as deep (``"rise"``: as high) as the shallowest depth seen to overshoot,
#: ``w_over``. A reading that an outlier made look past the target would pin the channel short of ``w_over``
#: for good, its steps halving towards it. The remnant curve is continuous, its slope bounded, so a real
#: overshoot at ``w_over`` cannot leave the channel ``|e| > tol`` on its own side arbitrarily close to it.
#: When ``|e| - tol > FALSE_OVERSHOOT slope_max (w - w_over)``, the gap signed (``w`` the deepest input since
#: the reset, crosstalk included: one deeper than ``w_over`` forgets it too), the curve would have to be this many times
#: steeper than the largest sector bound of the controller's model, and ``w_over`` is forgotten. Two orders
#: of magnitude: the model can be far off the plant (a ``pnzt`` model of the ``paper`` plant on hdm-5x5 has a
#: bound of 2.2 nm/V against the plant's 7.9, and a real overshoot there came at 6.8 nm/V), while the false
#: overshoot of tests/unit/test_faults.py (seed 3) implied 640 nm/V. A trap costs a few more halvings before
#: it is seen
FALSE_OVERSHOOT = 100.0


@inline_kernel
def _dead_zone(S, i, K):
    """``(m, M)``: pulses ``0 -> w -> 0`` with ``m <= w <= M`` leave actuator ``i``'s remnant alone.

    ``K`` is the depth of its stack.

    These are ``m_{k+1} = l_beta^m(0, I)`` and ``M_{k+1} = l_alpha^M(0, I)`` of
    Prop. 3.1, read off the memory stack of an actuator whose input is at zero:
    one edge is zero, the other the turning point its current segment starts at.
    """
    top = S[i, K]
    if K & 1 == 1:  # rising from the minimum ``top`` to 0
        return min(top, 0.0), 0.0
    return 0.0, max(top, 0.0)


@noalloc_kernel
def _next_amplitude(rule, w, e, w_prev, g_prev, g, lam, sign, slope_max, lo, hi, aware, S, i, K, boost):
    """The next amplitude from the last pulse ``w`` and its error ``e`` (fixed gain or secant).

    The step has the size ``lambda |e|`` (or ``|e / s|`` for a usable secant
    slope ``s``) and the direction that moves the remnant towards the target.
    ``aware`` off is the paper's law as written, ``w_{k+1} = w_k - lambda e_{k+1}``.

    With ``aware`` on, the step starts from ``w_k`` or from the edge of the
    dead zone ``[m, M]`` of actuator ``i`` (stack depth ``K``) on its side,
    whichever lies farther in the step's direction: amplitudes inside the
    dead zone change nothing (Prop. 3.1), so a step that reverses direction,
    or follows a crosstalk pulse that went past ``w_k``, would otherwise spend
    pulses crossing it; when crosstalk only nicked the memory, re-applying
    ``w_k`` restores it. Past the dead zone, a small inner loop (a small
    correction, a crosstalk pulse) leaves a weak stretch that only slowly
    undoes that loop, up to the turning point the loop sits inside; there the
    caller grows ``boost`` (the step is ``boost`` times longer), and the step
    never goes more than one plain step past that turning point. In the
    paper's monotone regime the base is ``w_k`` and both laws agree.
    """
    if e == 0.0:
        return w
    direction = -sign if e > 0.0 else sign
    size = lam * abs(e)
    plain = size
    span = hi - lo
    if rule == 1 and w != w_prev and w_prev == w_prev:  # w_prev is nan when unusable
        # the last two pulses must have moved outward on the side the step goes to,
        # else they lie on different branches of the hysteresis and their slope means nothing
        if (w - w_prev) * direction > 0.0 and w * direction > 0.0:
            s = (g - g_prev) / (w - w_prev)
            if s * sign > 0.0 and abs(s) <= slope_max:
                size = min(abs(e / s), SECANT_TRUST * size, span)
    base = w
    if aware:
        m_edge, M_edge = _dead_zone(S, i, K)
        edge = M_edge if direction > 0.0 else m_edge
        if edge * direction > w * direction:
            base = edge
    nxt = base + direction * size * boost
    if boost > 1.0:
        for k in range(K, 0, -1):  # the turning point the weak stretch ends at
            v = S[i, k]
            if v * direction > base * direction and lo < v < hi:
                if nxt * direction > (v + direction * plain) * direction:
                    nxt = v + direction * plain
                break
    if nxt < lo:
        nxt = lo
    elif nxt > hi:
        nxt = hi
    return nxt


@inline_kernel
def _deepest(S, i, K, w, hi):
    """The deepest input actuator ``i`` (stack depth ``K``) saw since its last reset, and ``w``: at most 0.

    After a reset (a pulse to ``alpha2``) every relay of Q is +1. A pulse to ``w < 0``
    switches off the relays with ``beta > w`` (Prop. 3.1), and nothing shallower
    changes them again; a small positive pulse (crosstalk) opens an inner loop
    that the next pulse down to the deepest input wipes out. So the state is the
    reset curve at this depth, plus such loops.
    """
    base = min(w, 0.0)
    for k in range(K, 0, -1):
        v = S[i, k]
        if v >= RESET_LEVEL * hi:
            break
        base = min(base, v)
    return base


@inline_kernel
def _one_sided(w, e, w_prev, g_prev, g, slope, kicks, w_over, lam, sign, slope_max, lo, hi, tol, S, i, K):
    """The one-sided approach (``reversal="reset"``) after pulse ``w`` left error ``e``.

    Returns ``(w_next, slope, w_pair, g_pair, kicks, w_over)``.

    After the reset the remnant falls along the reset curve ``gamma(w)`` as the
    pulses get deeper, at about 0.5 nm/V on the paper material, while raising it
    again takes positive pulses of 500-1000 V (Fig. 3's gentle rising branch).
    So every target is approached from the reset side only:

    - ``e`` on the reset side (``e * sign > tol``): go deeper than the deepest
      input since the reset (:func:`_deepest`) by ``(1 - APPROACH) e / s``,
      with ``s`` the channel's own slope of the reset curve, so that a slope off
      by less than ``APPROACH`` never overshoots;
    - past the target (``e * sign < -tol``): one pulse to ``alpha2``, which
      switches every relay of Q back on and restores the reset state exactly;
    - after that reset pulse: interpolate from the overshoot ``(w_prev, g_prev)``
      with the slope learnt on the way down (the bracket between the last pulse
      that stayed above and the one that overshot), aiming ``APPROACH |e_b| + tol / 4``
      short of the target, instead of starting again from 0 V. Near ``beta2`` the
      reset curve has a steep knee (up to ~6 nm/V) above a flat floor, where that
      slope can be far off: every re-approach in a row that overshoots again
      doubles the way back up;
    - on the way down, never as deep as ``w_over``, the shallowest depth seen to
      overshoot (``beta2`` while none): a step that would get there stops halfway
      (the reset curve steepens towards ``beta2``, so a secant from above
      underestimates the slope and overshoots); ``w_over`` is forgotten when no
      curve within :data:`FALSE_OVERSHOOT` times the sector bound can have overshot there;
    - within ``tol``: a pulse to the deepest input since the reset, which wipes
      out the loop of a positive crosstalk pulse that lifted the channel.

    ``slope`` is the estimate carried from pulse to pulse (the scheduler keeps it
    in its ``boost`` field). Every point ``(depth, remnant)`` after an own pulse
    lies on the channel's reset curve, before or after a reset alike, so a pair
    of them with ``|g - g_prev| > 4 tol`` (well above sensor noise) gives the
    local slope, the bracket's across a reset. ``(w_pair, g_pair)`` is the pair's
    next first point: the depth this pulse reached (its own amplitude plus the
    crosstalk of its slot) and ``g``; after a reset, the overshoot, kept for the
    bracket. ``w_prev >= alpha2`` marks the reset point ``(0, g_prev)`` (the reset
    curve is flat on ``[0, alpha2]``); that chord is used only while there is no
    estimate yet, since the curve steepens towards ``beta2``. Without a usable
    estimate the step falls back to the sector bound, ``s = 1 / lambda``.
    ``kicks >= 0`` counts the re-approaches in a row that overshot; ``kicks < 0``
    (``-1 - count``) says that the last pulse was a reset.
    """
    misses = kicks if kicks >= 0 else -1 - kicks
    target = g - e
    if w >= RESET_LEVEL * hi:  # a reset (alpha2, less the crosstalk the driver took off it in its slot)
        if S[i, K] < hi - 1e-6 * abs(hi):  # (the driver's compensation can round a hair below alpha2)
            # the neighbours' crosstalk held the pulse below alpha2 (the driver is clamped there), and
            # relays with alpha above what it reached stay off: not the reset state, so reset again
            return hi, slope, w_prev, g_prev, kicks, w_over
        s = slope if slope * sign > 0.0 else sign / lam
        if not np.isnan(w_prev) and w_prev < 0.0:  # back towards the overshoot, from the reset side
            e_b = g_prev - target
            nxt = w_prev + (sign * (APPROACH * abs(e_b) + 0.25 * tol) - e_b) / s * 2.0 ** min(misses, 6)
            return min(max(nxt, w_over, lo), 0.0), slope, w_prev, g_prev, -1 - misses, w_over
        return min(max(-(1.0 - APPROACH) * e / s, lo), 0.0), slope, hi, g, -1 - misses, w_over
    w_eff = _deepest(S, i, K, w, hi)
    wp = 0.0 if w_prev >= hi else w_prev
    if w_prev >= hi and slope * sign > 0.0:
        wp = np.nan  # the chord from the reset point is only a first guess: keep the local slope learnt since
    if not np.isnan(wp) and wp <= 0.0 and w_eff != wp and abs(g - g_prev) > 4.0 * tol:
        s = (g - g_prev) / (w_eff - wp)
        if s * sign > 0.0 and abs(s) <= slope_max:
            slope = s
    if abs(e) <= tol:
        return w_eff, slope, w_eff, g, 0, w_over
    if e * sign < 0.0:  # overshot; a miss if this was the re-approach right after a reset
        return hi, slope, w_eff, g, (misses + 1 if kicks < 0 else 0), max(w_over, w_eff)
    if w_over > lo and e * sign - tol > FALSE_OVERSHOOT * slope_max * (w_eff - w_over):
        w_over = lo  # no curve within the bound can have overshot at w_over: a false reading
    s = slope if slope * sign > 0.0 else sign / lam
    nxt = w_eff - (1.0 - APPROACH) * e / s
    if nxt <= w_over:
        nxt = 0.5 * (w_eff + w_over)
    return max(nxt, lo), slope, w_eff, g, 0, w_over


@inline_kernel
def _top(S, i, K, w, floor):
    """The highest input actuator ``i`` (stack depth ``K``) saw since its last return to ``floor``, and ``w``:
    at least 0.

    A pulse down to ``floor`` (the last minimum of the initial history) wipes out every turning point
    above it and restores the initial state; a rise to ``t`` then switches on the relays with
    ``alpha <= t`` and nothing lower changes them again; a small negative pulse (crosstalk) opens an
    inner loop that the next pulse up to the highest input wipes out.
    """
    top = max(w, 0.0)
    for k in range(K, 0, -1):
        v = S[i, k]
        if v <= floor + 1e-9 * abs(floor):
            break
        top = max(top, v)
    return top


@inline_kernel
def _rising(w, e, w_prev, g_prev, g, slope, kicks, w_over, lam, sign, slope_max, lo, hi, floor, tol, S, i, K):
    """The one-sided approach from below (``reversal="rise"``) after pulse ``w`` left error ``e``.

    Returns ``(w_next, slope, w_pair, g_pair, kicks, w_over)``, like :func:`_one_sided`, of which it is
    the mirror image: from an initial history ending on a rising branch (the paper's ``I0``), every
    target is approached from below, by pulses higher than the highest input since the last return to
    ``I0`` (:func:`_top`), each of ``(1 - APPROACH) |e| / s`` with ``s`` the channel's own slope of the
    branch (learnt from two of its points more than ``4 tol`` apart; the sector bound ``1 / lambda``
    before that, which never overshoots). A channel past its target returns to ``I0`` by one pulse to
    ``floor`` and approaches again from just below the overshoot, with the slope of the bracket, twice as
    far back after each re-approach in a row that overshot; never as high as ``w_over``, the lowest
    height seen to overshoot (``alpha2`` for none). Within ``tol``: a pulse to the highest input, which
    wipes out the inner loop of a negative crosstalk pulse that lowered the channel.
    ``w_prev <= floor`` marks the return point (no pair).
    """
    misses = kicks if kicks >= 0 else -1 - kicks
    target = g - e
    at_floor = floor + 1e-9 * abs(floor)
    if w <= at_floor:  # a return to I0
        if S[i, K] > floor + 1e-6 * abs(floor):
            return floor, slope, w_prev, g_prev, kicks, w_over  # held above the floor: not I0, go again
        s = slope if slope * sign > 0.0 else sign / lam
        if not np.isnan(w_prev) and w_prev > 0.0:  # back towards the overshoot, from below
            e_b = g_prev - target
            nxt = w_prev + (-sign * (APPROACH * abs(e_b) + 0.25 * tol) - e_b) / s * 2.0 ** min(misses, 6)
            return max(min(nxt, w_over, hi), 0.0), slope, w_prev, g_prev, -1 - misses, w_over
        return max(min(-(1.0 - APPROACH) * e / s, hi), 0.0), slope, floor, g, -1 - misses, w_over
    w_eff = _top(S, i, K, w, floor)
    if w_prev > at_floor and w_eff != w_prev and abs(g - g_prev) > 4.0 * tol:
        s = (g - g_prev) / (w_eff - w_prev)
        if s * sign > 0.0 and abs(s) <= slope_max:
            slope = s
    if abs(e) <= tol:
        return w_eff, slope, w_eff, g, 0, w_over
    if e * sign > 0.0:  # overshot; a miss if this was the re-approach right after a return
        return floor, slope, w_eff, g, (misses + 1 if kicks < 0 else 0), min(w_over, w_eff)
    if w_over < hi and -e * sign - tol > FALSE_OVERSHOOT * slope_max * (w_over - w_eff):
        w_over = hi  # no curve within the bound can have overshot at w_over: a false reading
    s = slope if slope * sign > 0.0 else sign / lam
    nxt = w_eff - (1.0 - APPROACH) * e / s
    if nxt >= w_over:
        nxt = 0.5 * (w_eff + w_over)
    return min(nxt, hi), slope, w_eff, g, 0, w_over


@noalloc_kernel
def _approach(aware, w, e, w_prev, g_prev, g, slope, kicks, w_over, lam, sign, slope_max, lo, hi, floor, tol, S, i,
              K):
    """The one-sided approach of ``reversal`` code ``aware``: 2 from above (:func:`_one_sided`), 3 from below
    (:func:`_rising`)."""
    if aware == 3:
        return _rising(w, e, w_prev, g_prev, g, slope, kicks, w_over, lam, sign, slope_max, lo, hi, floor, tol, S,
                       i, K)
    return _one_sided(w, e, w_prev, g_prev, g, slope, kicks, w_over, lam, sign, slope_max, lo, hi, tol, S, i, K)


@inline_kernel
def _weak(w, w_prev, g, g_prev, target, sign):
    """The last pulse moved the same way as the one before but changed the remnant by little."""
    if not (w_prev == w_prev) or w == w_prev:
        return False
    e_prev = g_prev - target
    e = g - target
    direction = -sign if e_prev > 0.0 else sign
    return e_prev * e > 0.0 and (w - w_prev) * direction > 0.0 and abs(g - g_prev) < 0.25 * abs(e_prev)


@parallel_kernel
def _control(idx, w0, gamma_d, rule, lam, sign, slope_max, lo, hi, tol, max_pulses, aware,
             T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops,
             w_out, g_out, pulses_out):
    """Recursive remnant control of the actuators ``idx`` (one thread per channel).

    Writes the amplitude of every pulse into ``w_out[r, k]``, the remnant after
    it into ``g_out[r, k]`` and the number of pulses used into
    ``pulses_out[r]``; a channel stops as soon as ``|e_k| <= tol``.
    """
    zero = _clip(0.0, u_min, u_max)
    for r in prange(idx.shape[0]):
        i = idx[r]
        K = depth[i]
        up = last[i]
        if up != zero:
            K = _move_inline(S, P, i, K, up, zero, T, u_min, inv_du, n, drops)
            up = zero
        w = w0[r]
        w_prev = np.nan
        g_prev = np.nan
        slope = 0.0  # reversal="reset": no estimate of the reset curve's slope yet
        kicks = 0
        w_over = lo
        used = 0
        for k in range(max_pulses):
            wc = _clip(w, u_min, u_max)
            K = _move_inline(S, P, i, K, zero, wc, T, u_min, inv_du, n, drops)
            K = _move_inline(S, P, i, K, wc, zero, T, u_min, inv_du, n, drops)
            g = gain[i] * (P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, zero, S[i, K])) + offset[i]
            w_out[r, k] = w
            g_out[r, k] = g
            used = k + 1
            e = g - gamma_d[r]
            if abs(e) <= tol:
                break
            if aware == 2:
                nxt, slope, w_prev, g, kicks, w_over = _one_sided(w, e, w_prev, g_prev, g, slope, kicks, w_over, lam,
                                                                  sign, slope_max, lo, hi, max(tol, 0.0), S, i, K)
            else:
                nxt = _next_amplitude(rule, w, e, w_prev, g_prev, g, lam, sign, slope_max, lo, hi, aware,
                                      S, i, K, 1.0)
                w_prev = w
            g_prev = g
            w = nxt
        pulses_out[r] = used
        depth[i] = K
        last[i] = up


@dataclass(frozen=True)
class ControlTrace:
    """The pulses and remnants of a recursive remnant control run.

    Attributes
    ----------
    w : ndarray, shape (channels, max_pulses)
        ``w[c, k]`` is the amplitude ``w_k`` of pulse ``k`` on channel ``c``
        (NaN after the channel stopped).
    remnant : ndarray, shape (channels, max_pulses + 1)
        ``remnant[c, 0]`` is ``gamma(I_0)`` before any pulse; ``remnant[c, k]``
        (``k >= 1``) the remnant after pulse ``k - 1``, ``gamma(w_{k-1}, I_{k-1})``;
        NaN after the channel stopped.
    error : ndarray, shape (channels, max_pulses + 1)
        ``e_k = remnant[:, k] - gamma_d``: ``e_0`` is the error of ``I_0``, ``e_k`` the
        error after pulse ``k - 1``, and ``w_{k+1} = w_k - lambda e_{k+1}``.
    pulses : ndarray of int, shape (channels,)
        Pulses applied to each channel.
    converged : ndarray of bool, shape (channels,)
        ``|e| <= tol`` after the last pulse.
    gamma_d : ndarray, shape (channels,)
        The targets used (after clamping to the reachable range, if asked).
    """

    w: np.ndarray
    remnant: np.ndarray
    error: np.ndarray
    pulses: np.ndarray
    converged: np.ndarray
    gamma_d: np.ndarray

    def pulses_to(self, tol: float) -> np.ndarray:
        """Per channel, the first pulse count after which ``|e| <= tol`` (-1 if never)."""
        hit = np.abs(self.error[:, 1:]) <= tol
        first = np.argmax(hit, axis=1) + 1
        return np.where(hit.any(axis=1), first, -1)


def run_control(bank: ActuatorBank, gamma_d, w0, *, lam: float, clamp: tuple[float, float],
                rule: str = "fixed", tol: float = 0.0, max_pulses: int = 20, sign: int = 1,
                slope_max: float = np.inf, reversal: str = "paper", channels=None) -> ControlTrace:
    """Run the recursive remnant law on some channels of a bank until ``|e_k| <= tol``.

    Parameters
    ----------
    bank : ActuatorBank
        Its state is advanced by the pulses.
    gamma_d : float or array_like, shape (channels,)
        Desired remnants ``gamma_d``.
    w0 : float or array_like, shape (channels,)
        First amplitudes ``w_0``.
    lam : float
        The gain ``lambda > 0`` of the paper's law (also the secant's fallback).
    clamp : (beta2, alpha2)
        Amplitudes are clamped to this interval.
    rule : {"fixed", "secant"}
    tol : float
        Stop a channel once ``|e_k| <= tol``; ``-inf`` runs all ``max_pulses``.
    max_pulses : int
        Pulse limit per channel.
    sign : {+1, -1}
        ``+1`` when mu >= 0 on Q (remnant rises with w), ``-1`` when mu <= 0.
    slope_max : float
        Largest credible ``|d gamma / d w|`` (the sector bound); steeper secant
        slopes are not trusted.
    reversal : {"paper", "edge", "reset"}
        ``"paper"`` is the paper's law as written; ``"edge"`` starts each step
        at the edge of the dead zone of Prop. 3.1 (see :func:`_next_amplitude`);
        ``"reset"`` approaches from the reset side only and resets on overshoot
        (see :func:`_one_sided`).
    channels : array_like of int, optional
        Distinct channels to control (default: all).
    """
    if reversal not in REVERSALS:
        raise InputError(f"reversal must be one of {sorted(REVERSALS)}, got {reversal!r}")
    if rule not in RULES:
        raise InputError(f"rule must be one of {sorted(RULES)}, got {rule!r}")
    if not (np.isfinite(lam) and lam > 0):
        raise InputError(f"lambda must be a positive number, got {lam}")
    if sign not in (1, -1):
        raise InputError(f"sign must be +1 or -1, got {sign}")
    lo, hi = (float(clamp[0]), float(clamp[1]))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"clamp must be a finite interval (beta2, alpha2) with beta2 < alpha2, got {clamp}")
    if int(max_pulses) != max_pulses or max_pulses < 1:
        raise InputError(f"max_pulses must be a positive integer, got {max_pulses}")
    if not (tol >= 0 or tol == -np.inf):
        raise InputError(f"tol must be >= 0 (or -inf to run every pulse), got {tol}")
    idx = bank._channels(channels)
    rows = idx.shape[0]
    gd = np.ascontiguousarray(np.broadcast_to(np.asarray(gamma_d, dtype=np.float64), (rows,)))
    w_start = np.ascontiguousarray(np.broadcast_to(np.asarray(w0, dtype=np.float64), (rows,)))
    for name, arr in (("gamma_d", gd), ("w0", w_start)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} must be finite, got {arr[~np.isfinite(arr)][0]}")
    w_start = np.clip(w_start, lo, hi)
    g0 = bank.output[idx]
    w_out = np.full((rows, int(max_pulses)), np.nan)
    g_out = np.full((rows, int(max_pulses)), np.nan)
    used = np.zeros(rows, dtype=np.int64)
    T, u_min, u_max, inv, n = bank.kernel_grid()
    s = bank.state
    _control(idx, w_start, gd, RULES[rule], float(lam), float(sign), float(slope_max), lo, hi, float(tol),
             int(max_pulses), REVERSALS[reversal], T, u_min, u_max, inv, n, s.stack, s.psum, s.depth, s.last, bank.gain,
             bank.offset, s.drops, w_out, g_out, used)
    remnant = np.concatenate([g0[:, None], g_out], axis=1)
    error = remnant - gd[:, None]
    last_e = error[np.arange(rows), used]
    return ControlTrace(w=w_out, remnant=remnant, error=error, pulses=used,
                        converged=np.abs(last_e) <= tol, gamma_d=gd)


@dataclass(frozen=True)
class RemnantController:
    """The recursive remnant controller of the paper, with its clamps and gain.

    Parameters
    ----------
    alpha2, beta2 : float
        Corners of Q; amplitudes are clamped to ``[beta2, alpha2]``.
    lam : float
        The gain ``lambda``.
    lambda_bound : float
        ``2 / max(Gamma2+^Q, Gamma1-^Q)`` (Prop. 4.2); ``inf`` if unknown.
    rule : {"fixed", "secant"}
    tol : float
        Stop a channel at ``|e_k| <= tol``.
    max_pulses : int
        Pulse limit per channel.
    sign : {+1, -1}
        Sign of mu on Q.
    slope_max : float
        ``max(Gamma2+^Q, Gamma1-^Q)``: the steepest remnant slope the sector
        bounds allow (used to distrust secant slopes).
    reversal : {"paper", "edge", "reset"}
    """

    alpha2: float
    beta2: float
    lam: float
    lambda_bound: float = np.inf
    rule: str = "fixed"
    tol: float = 0.0
    max_pulses: int = 20
    sign: int = 1
    slope_max: float = np.inf
    reversal: str = "paper"

    @property
    def gain_warning(self) -> str | None:
        """A warning when ``lambda`` is at or above the bound of Prop. 4.2, else None."""
        if self.lam >= self.lambda_bound:
            return (f"lambda = {self.lam:g} is at or above the convergence bound "
                    f"2/max(Gamma^Q) = {self.lambda_bound:.4g}: the remnant may not converge")
        return None

    def run(self, bank: ActuatorBank, gamma_d, w0, channels=None) -> ControlTrace:
        """Pulse the channels until ``|e_k| <= tol`` or ``max_pulses``; see :func:`run_control`."""
        return run_control(bank, gamma_d, w0, lam=self.lam, clamp=(self.beta2, self.alpha2), rule=self.rule,
                           tol=self.tol, max_pulses=self.max_pulses, sign=self.sign, slope_max=self.slope_max,
                           reversal=self.reversal, channels=channels)
