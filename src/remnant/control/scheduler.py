"""Multiplexed remnant control: drivers x channels x time slots, compiled.

In each slot of length tau, every driver of every segment pulses one channel of
its bank (chosen by the policy). A pulse of amplitude ``w`` on channel ``j``
also reaches channel ``i`` as a pulse of amplitude ``c_ij * w`` in the same
slot (crosstalk); all of these go through the Preisach engine, so crosstalk
changes memory exactly as a pulse does. A sensor then measures the remnants
of every channel the slot touched (with noise), and each pulsed channel takes
its recursive update. A converged channel that crosstalk pushes out of
tolerance re-enters.

Policies: ``round-robin`` pulses each driver's active channels in turn;
``worst-first`` pulses, per driver, first every active channel that has not
had its first pulse yet (largest ``|e|`` first), then always the active
channel with the largest ``|e|``. Without that first pass, worst-first keeps
interleaving large first pulses with fine corrections, and the crosstalk of
the large ones knocks the fine-tuned neighbours out again (on ``dm-32x32``,
``Z4=100``: 20 channels out of pulses, 20x the re-entries).

A channel disturbed by crosstalk re-applies its last pulse (which restores
the state the crosstalk nicked) plus a step for the new error. When that
last pulse overshot and the crosstalk knocked the channel back past its
target, re-applying it restores the overshoot; if this happens after
``KICK_LOOP`` own pulses in a row (``kicks``), the channel is caught in a
loop with a neighbour that pulses right after it, and it aims instead
between its dead zone's edge and the last pulse (the secant through the two
known errors). A segment stops when every channel is within tolerance or
has used its pulse limit.

``reversal="rise"`` (``laws._rising``) is the mirror image from the paper's ``I0``: ever higher
pulses along the rising branch, one pulse to the history's last minimum on overshoot.

With ``reversal="reset"`` (the one-sided approach of ``laws._one_sided``) a
channel only ever goes deeper along its reset curve, and resets (one pulse to
alpha2) when it overshoots. Its per-channel fields then mean: ``boost`` its
estimate of the reset curve's slope (nm/V, 0 for none yet), ``kicks`` its
re-approaches in a row that overshot (``-1 - count`` right after a reset),
``(w_prev, g_prev)`` its last point of the reset curve (depth reached,
remnant), ``w_last`` the shallowest depth seen to overshoot (beta2 for none). A
disturbed channel answers the error after its own last pulse when crosstalk
lifted it (the next pulse down wipes the lift out), or the new error when
crosstalk lowered it. The drivers of a slot take the crosstalk of the slot's
other pulses off their own amplitudes, and a negative pulse next to a reset
waits a slot.

The slot loop runs compiled: one serial body per segment (:func:`_run_segment`), under a thin
shell parallel over segments, which share nothing (:func:`slot_kernel` picks the shell); the Python
side calls it once per chunk of slots so that observers and progress bars see the run as it goes.

With the wavefront sensor (``[sensor] kind = "wavefront"``, the :class:`Wavefront` pack) the
sensor reads the surface instead: the slot's pulses move the pupil pixels, and every channel whose
reconstructor row reads a moved pixel gets a fresh estimate ``R (h - A r_d)`` (:func:`_estimate`),
with pixel noise and dropouts hashed per ``(seed, slot, pixel)``; the law then takes it as the
channel's reading. A converged channel that no pulse or crosstalk of the slot reached (its remnant
did not move; only its estimate's noise was drawn again) re-enters only beyond ``tol`` plus
:data:`REESTIMATE_SIGMAS` times its estimate's noise ``noise_nm ||R[j, :]||_2``.

Sensor noise, dropouts and outliers are counter-based hashes of ``(seed, slot,
channel)``, so a run is bit-identical whatever the thread count and can be
resumed at any chunk. Channels excluded by faults (dead, or on a failed driver
with no rewiring) are measured but never pulsed.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, fields

import numpy as np

from .._jit import inline_kernel, kernel, noalloc_kernel, parallel_kernel, prange, prefetch
from ..declare import array_field, array_fields, pack_type
from ..preisach.kernels import _pulse_rows
from .laws import RESET_LEVEL, _approach, _dead_zone, _next_amplitude, _weak

ACTIVE, CONVERGED, EXHAUSTED, EXCLUDED = 0, 1, 2, 3
POLICIES = {"round-robin": 0, "worst-first": 1}
MAX_BOOST = 64.0  # a step through a weak stretch grows at most this many times
COMPENSATE = 4  # reversal="reset": sweeps that take the same-slot crosstalk off the drivers' amplitudes
KICK_LOOP = 4  # after this many knock-backs past the target, a disturbed channel stops re-applying w_last

#: wavefront sensor: a converged channel that no pulse or crosstalk of the slot reached, re-estimated only
#: because a pixel its reconstructor row reads moved, re-enters only when its estimate exceeds the
#: tolerance by more than this many of the estimate's noise deviations (``noise_nm ||R[j, :]||_2``)
REESTIMATE_SIGMAS = 3.0

#: the odd multiplier of the noise hash; :func:`remnant.run.parts.noise_seed` inverts it
NOISE_M1 = 0x9E3779B97F4A7C15
_M1 = np.uint64(NOISE_M1)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


@inline_kernel
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M2
    z = (z ^ (z >> np.uint64(27))) * _M3
    return z ^ (z >> np.uint64(31))


def _ziggurat(layers=128):
    """The ziggurat's layers for ``f(x) = exp(-x^2 / 2)``, x >= 0 (Marsaglia and Tsang 2000, Doornik 2005).

    ``layers`` regions of equal area ``v``: the base (the box ``[0, r] x [0, f(r)]`` and the tail
    beyond ``r``) and ``layers - 1`` boxes stacked on it, box ``i`` ``[0, x_i]`` wide between the
    heights ``f(x_i)`` and ``f(x_{i+1})``. Returns ``(x, f(x), r)`` with ``x`` of ``layers + 1``
    edges, decreasing from ``x_0 = v / f(r)`` (the base's equivalent width) through ``x_1 = r`` to
    ``x_layers = 0``. ``r`` is found here (bisection, 64 halvings) as the one for which the top box
    closes at the peak, ``x_{layers-1} (1 - f(x_{layers-1})) = v``; for 128 layers it is the
    published 3.442619855899 to 1e-11.
    """

    def f(x):
        return math.exp(-0.5 * x * x)

    def build(r):
        v = r * f(r) + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
        x = [v / f(r), r]
        while len(x) < layers:
            a = v / x[-1] + f(x[-1])
            if a >= 1.0:  # r too small: the boxes reach the peak before the top one
                return -1.0, x
            x.append(math.sqrt(-2.0 * math.log(a)))
        return x[-1] * (1.0 - f(x[-1])) - v, x

    lo, hi = 3.0, 4.0
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if build(mid)[0] > 0.0 else (mid, hi)
    x = np.array(build(hi)[1] + [0.0])
    return x, np.exp(-0.5 * x * x), hi


#: the ziggurat of :func:`_normal` (128 layers): edges ``x_i`` (129,), ``f(x_i)``, the ratio
#: ``x_{i+1} / x_i`` under which a draw of layer ``i`` lies inside the next box up (128,), and ``r``
_ZIG_X, _ZIG_F, _ZIG_R = _ziggurat()
_ZIG_IN = _ZIG_X[1:] / _ZIG_X[:-1]
_ZIG_LAYER = np.uint64(_ZIG_IN.shape[0] - 1)


@inline_kernel
def _open01(h):
    """A uniform number in (0, 1) from the top 52 bits of the hash ``h``: ``(m + 1/2) / 2^52``, exact, never 0
    or 1 (so a log is finite and nonzero)."""
    return (np.float64(h >> np.uint64(12)) + 0.5) * (1.0 / 4503599627370496.0)


@inline_kernel
def _signed(h):
    """A uniform number in (-1, 1) from the top 52 bits of ``h``: ``(m + 1/2) / 2^51``, exact and symmetric."""
    return (np.float64(h >> np.uint64(12)) - 2251799813685248.0 + 0.5) * (1.0 / 2251799813685248.0)


@noalloc_kernel
def _normal_edge(h, i, u):
    """:func:`_normal` off its fast path (2.8 % of draws): layer ``i``'s wedge, or the tail.

    ``h`` is the hash that drew layer ``i`` and ``u`` in (-1, 1); further uniforms come from the
    chain ``h <- mix(h + M1)``, and a rejected draw starts again from a fresh layer and ``u``.
    Called, not inlined, so that every inlined :func:`_normal` stays a few instructions.
    """
    while True:
        h = _mix(h + _M1)
        if i == 0:  # the tail beyond r (Marsaglia 1964): r + a with a ~ Exp(r), accepted w.p. exp(-a^2 / 2)
            r = _ZIG_R
            while True:
                a = -np.log(_open01(h)) / r
                h = _mix(h + _M1)
                b = -np.log(_open01(h))
                h = _mix(h + _M1)
                if b + b >= a * a:
                    return r + a if u > 0.0 else -(r + a)
        x = u * _ZIG_X[i]
        if _ZIG_F[i] + _open01(h) * (_ZIG_F[i + 1] - _ZIG_F[i]) < np.exp(-0.5 * x * x):
            return x
        h = _mix(h + _M1)
        i = np.int64(h & _ZIG_LAYER)
        u = _signed(h)
        if abs(u) < _ZIG_IN[i]:
            return u * _ZIG_X[i]


@inline_kernel
def _normal(seed, slot, channel):
    """A standard normal number from the hash of ``(seed, slot, channel)`` (a ziggurat, exact).

    One 64-bit hash gives the layer (its low 7 bits) and ``u`` in (-1, 1) (its top 52 bits, disjoint
    from those): ``u x_i`` is the draw when ``|u| < x_{i+1} / x_i`` (97.2 % of draws, the mean of those
    ratios: one hash, one compare, one multiply); otherwise :func:`_normal_edge` decides. Exact up to
    the arithmetic of the table and of the wedge test (no approximation of the density). About 5 ns against 38 ns for
    the Box-Muller transform of two hashes that it replaced (a log, a square root and a cosine).
    """
    h = _mix(np.uint64(seed) * _M1 + np.uint64(slot) * _M2 + np.uint64(channel) + _M1)
    i = np.int64(h & _ZIG_LAYER)
    u = _signed(h)
    if abs(u) < _ZIG_IN[i]:
        return u * _ZIG_X[i]
    return _normal_edge(h, i, u)


@inline_kernel
def _uniform(seed, slot, key):
    """A uniform number in [0, 1) from the hash of ``(seed, slot, key)``."""
    h = _mix(np.uint64(seed) * _M1 + np.uint64(slot) * _M2 + np.uint64(key) + _M3)
    return np.float64(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


# offsets that separate the sensor's random streams of one channel
_OUTLIER_KEY = 1 << 41
_DROPOUT_KEY = 1 << 45


@noalloc_kernel
def _reading(g, slot, seed, c, k, sensor):
    """Reading ``k`` of channel ``c``: the remnant plus noise, sometimes plus an outlier.

    Called, with ``k`` an int64 (a literal would compile one copy per reading): :func:`_sense`
    inlined three copies of its hashes.
    """
    x = g
    if sensor[0] > 0.0:
        x += sensor[0] * _normal(seed, slot, c + k * 2 * _OUTLIER_KEY)
    if sensor[2] > 0.0 and _uniform(seed, slot, c + (2 * k + 1) * _OUTLIER_KEY) < sensor[2]:
        x += sensor[3] if _uniform(seed, slot, c + (2 * k + 2) * _OUTLIER_KEY) < 0.5 else -sensor[3]
    return x


@noalloc_kernel
def _sense(g, slot, seed, c, sensor, dropout):
    """What the sensor reports for a channel whose remnant is ``g``: ``(value, ok)``.

    ``sensor = [noise_nm, dropout, outliers, outlier_nm, readings]``. A dropout (probability
    ``dropout``: ``sensor[1]`` in the slots, 0 for none) gives no reading; with ``readings = 3`` the
    median of three independent readings is reported, which rejects a single outlier.

    Called, not inlined (without reference counting, which would cost every call), and always with
    the same argument types (``c`` int64, ``dropout`` a float, not a literal flag): one compiled copy
    serves the slot loop and :func:`_sense_many`.
    """
    if dropout > 0.0 and _uniform(seed, slot, c + _DROPOUT_KEY) < dropout:
        return np.nan, False
    r0 = _reading(g, slot, seed, c, np.int64(0), sensor)
    if sensor[4] < 3.0:
        return r0, True
    r1 = _reading(g, slot, seed, c, np.int64(1), sensor)
    r2 = _reading(g, slot, seed, c, np.int64(2), sensor)
    return max(min(r0, r1), min(max(r0, r1), r2)), True


@kernel
def _sense_many(seed, slot, g, sensor, out):
    """``out[c]`` = the sensor's reading of every channel at ``slot`` (no dropouts).

    Serial: it runs once per run (a few hashes per channel), where a parallel kernel would cost
    a cold first run seconds of compiling.
    """
    for c in range(out.shape[0]):
        out[c] = _sense(g[c], slot, seed, c, sensor, 0.0)[0]


# offsets of the wavefront sensor's random streams of one pixel (apart from every channel's streams)
_PIXEL_KEY = 1 << 52
_PIXEL_DROP_KEY = (1 << 52) + (1 << 50)


@noalloc_kernel
def _estimate(j, slot, seed, sensor, wf, dropout):
    """The wavefront sensor's estimate of channel ``j``'s error: ``(R[j, :] (h - A r_d), ok)`` at ``slot``.

    ``h`` is the surface ``wf.surf`` plus noise ``sensor[0] * N(0, 1)`` hashed per ``(seed, slot, pixel)``.
    Every channel that reads a pixel in a slot reads the same value. A pixel drops out with
    probability ``dropout`` (``sensor[1]`` in the slots, 0 for none; hashed the same way); a channel
    whose row reads a dropped pixel gets no estimate in that slot (``ok`` False), as a remnant
    reading that drops out.
    """
    acc = 0.0
    for q in range(wf.ptr[j], wf.ptr[j + 1]):
        p = wf.pix[q]
        if dropout > 0.0 and _uniform(seed, slot, p + _PIXEL_DROP_KEY) < dropout:
            return np.nan, False
        h = wf.surf[p]
        if sensor[0] > 0.0:
            h += sensor[0] * _normal(seed, slot, p + _PIXEL_KEY)
        acc += wf.r_val[q] * (h - wf.goal[p])
    return acc, True


@parallel_kernel
def _surface_rows(row_ptr, row_ch, row_val, g, out):
    """``out[p] = sum_j A[p, j] g[j]`` row by row, in the order ``_run_slots`` sums a moved pixel."""
    for p in prange(out.shape[0]):
        acc = 0.0
        for q in range(row_ptr[p], row_ptr[p + 1]):
            acc += row_val[q] * g[row_ch[q]]
        out[p] = acc


@parallel_kernel
def _estimate_many(seed, slot, sensor, wf, out):
    """``out[c]`` = the wavefront sensor's estimate of every channel's error at ``slot`` (no dropouts)."""
    for c in prange(out.shape[0]):
        out[c] = _estimate(np.int64(c), slot, seed, sensor, wf, 0.0)[0]


@inline_kernel
def _judge(c, y, ok, target, tol, max_pulses, e_meas, status, seg_sum_e2, seg_conv, g_idx, drv_active, driver_of,
           pulses, margin):
    """Channel ``c`` read ``y`` (``ok``: a reading came): update its error and status; ``(e, reentered, ok)``.

    A converged channel re-enters when ``|e| > tol + margin``. ``margin`` is 0 except for a wavefront
    estimate of a channel that no pulse or crosstalk of the slot reached (its remnant cannot have
    changed, only the estimate's noise was re-drawn): then it is the estimate's own uncertainty.
    """
    if not ok:
        return np.nan, 0, False
    e = y - target[c]
    old = e_meas[c]
    seg_sum_e2[g_idx] += e * e - old * old
    e_meas[c] = e
    st = status[c]
    reentered = 0
    if st == EXCLUDED:
        return e, 0, True
    if abs(e) <= tol:
        if st == ACTIVE:
            drv_active[driver_of[c]] -= 1
        if st != CONVERGED:
            seg_conv[g_idx] += 1
        status[c] = CONVERGED
    elif st == CONVERGED and not (margin > 0.0 and abs(e) <= tol + margin):
        reentered = 1
        seg_conv[g_idx] -= 1
        if pulses[c] < max_pulses:
            status[c] = ACTIVE
            drv_active[driver_of[c]] += 1
        else:
            status[c] = EXHAUSTED
    return e, reentered, True


@noalloc_kernel
def _move_surface(c, g, wf, g_idx, slot, touched, stack, c0, nt, npx):
    """The wavefront sensor after a pulse left channel ``c`` at remnant ``g``: ``(nt, npx)``.

    Sets the remnant cache and lists each pixel ``c`` moves once per slot (``wf.px_stamp``, on
    ``wf.moved`` from ``wf.px_ptr[g_idx] + npx``); the first time a pixel is listed, every channel
    of segment ``g_idx`` whose reconstructor row reads it and that the slot has not touched yet
    joins the touched ones (``touched = -1``, on ``stack`` from ``c0 + nt``). A pixel listed again
    adds nobody (its row's channels are all touched by then). :func:`_sum_moved` then sums each
    listed pixel once, from its row.
    """
    wf.g_now[c] = g
    m0 = wf.px_ptr[g_idx]
    for q in range(wf.ptr[c], wf.ptr[c + 1]):
        px = wf.pix[q]
        if wf.px_stamp[px] == slot:
            continue
        wf.px_stamp[px] = slot
        wf.moved[m0 + npx] = px
        npx += 1
        for q2 in range(wf.row_ptr[px], wf.row_ptr[px + 1]):
            j = wf.row_ch[q2]
            if touched[j] == 0 and wf.seg_of[j] == g_idx:
                touched[j] = -1  # re-estimated only: no pulse or crosstalk reached it
                stack[c0 + nt] = j
                nt += 1
    return nt, npx


@noalloc_kernel
def _sum_moved(wf, g_idx, npx):
    """Sum each pixel the slot moved (``wf.moved``, listed by :func:`_move_surface`) again from its row.

    Summed afresh, not incremented, so the surface stays the same function of the remnants as after
    a resume; once per pixel and slot, after every pulse of the slot, which gives the value the last
    of several sums would give (the same row, the same remnants, the same order).
    """
    m0 = wf.px_ptr[g_idx]
    for k in range(npx):
        px = wf.moved[m0 + k]
        acc = 0.0
        for q2 in range(wf.row_ptr[px], wf.row_ptr[px + 1]):
            acc += wf.row_val[q2] * wf.g_now[wf.row_ch[q2]]
        wf.surf[px] = acc


@noalloc_kernel
def _estimate_slot(j, slot, seed, sensor, wf, dropout):
    """:func:`_estimate` inside the slot loop: each pixel's reading (dropout and noise) hashed once per slot.

    The first channel of a slot that reads a pixel stores its dropout flag and its noisy height
    (``wf.h_stamp``, ``wf.h_drop``, ``wf.h_val``); the others read them. The same hashes and the same
    sums as :func:`_estimate`, bit for bit.
    """
    acc = 0.0
    for q in range(wf.ptr[j], wf.ptr[j + 1]):
        p = wf.pix[q]
        if wf.h_stamp[p] != slot:
            wf.h_stamp[p] = slot
            wf.h_drop[p] = 1 if dropout > 0.0 and _uniform(seed, slot, p + _PIXEL_DROP_KEY) < dropout else 0
            h = wf.surf[p]
            if sensor[0] > 0.0:
                h += sensor[0] * _normal(seed, slot, p + _PIXEL_KEY)
            wf.h_val[p] = h
        if wf.h_drop[p] != 0:
            return np.nan, False
        acc += wf.r_val[q] * (wf.h_val[p] - wf.goal[p])
    return acc, True


#: The control law and sensor, as ``_run_slots`` takes them: seed, ``POLICIES`` / ``RULES`` /
#: ``REVERSALS`` codes, gain ``lambda``, sign of mu on Q, the largest sector bound, the clamp
#: ``[lo, hi]`` (V), tolerance (nm), pulse limit, the sensor array (see ``_sense``), the capacitance
#: (F), the all-to-all crosstalk and the floor of ``reversal="rise"`` (the initial history's last minimum, V).
Law = namedtuple("Law", "seed policy rule aware lam sign slope_max lo hi tol max_pulses sensor cap_f c_all floor")
#: The mirror's wiring (``remnant.mirror.model.Mirror`` attributes of the same names): channels of each
#: segment, drivers of each segment, channels of each driver, the driver of each channel, and the
#: crosstalk rows (CSR).
Wiring = namedtuple("Wiring", "seg_ch_ptr seg_ch seg_drv_ptr drv_ch_ptr drv_ch driver_of xt_ptr xt_idx xt_val")
#: Scratch of the slot loop, per channel: input sum, touched flag, stack of touched channels, the
#: trace column of each channel (-1: not traced), and on the rows of ``stack`` the amplitudes and
#: remnants of the slot's engine pulses ((N, 1) each: the engine's ``W`` and ``out``).
Work = namedtuple("Work", "inp touched stack trace_of amps rems")
#: What ``_run_slots`` writes per slot: per (slot, driver) ``channel, w, measured, true, error``; per
#: (slot, segment) ``sum_e2, conv, max_e``; per (slot, traced channel) ``trace``; per (slot, segment) the
#: true errors' ``true_sum_e2, true_max_e`` (the wavefront sensor's runs; NaN with the remnant sensor).
SlotRecord = namedtuple("SlotRecord", "channel w measured true error sum_e2 conv max_e trace true_sum_e2 true_max_e")
#: The wavefront sensor as ``_run_slots`` takes it (``remnant.mirror.reconstructor``; ``Run.step`` passes
#: None for the remnant sensor, whose pack has ``on`` 0 and unused arrays): the influence matrix in CSC
#: (``ptr, pix, a_val``) with the reconstructor's rows on the same positions (``r_val``), the influence
#: matrix in CSR (``row_ptr, row_ch, row_val``: the channels each pixel sees), the segment of each
#: channel, the goal surface ``A r_d`` (P,), and two caches derived from the engine state (rebuilt at
#: the start and after a resume): the surface ``A r`` (P,) and each channel's remnant. (Only the serial
#: :func:`_run_segment` reads them: read through the tuple inside a parallel loop, numba 0.68 lost the
#: writes to ``g_now``.) Then each channel's noise gain ``||R[j, :]||_2`` (N,), for the re-entry margin
#: of :data:`REESTIMATE_SIGMAS`. Last, the slot loop's per-pixel scratch (P,), reset with the caches:
#: the moved pixels' slot stamp ``px_stamp`` and list ``moved`` (segment ``g``'s part from
#: ``px_ptr[g]``, (G + 1,)), and each read pixel's slot stamp ``h_stamp``, dropout flag ``h_drop`` and
#: noisy height ``h_val`` (see :func:`_move_surface`, :func:`_estimate_slot`).
Wavefront = namedtuple("Wavefront", "on ptr pix a_val r_val row_ptr row_ch row_val seg_of goal surf g_now noise_gain "
                                    "px_ptr px_stamp moved h_stamp h_drop h_val")


@parallel_kernel
def _run_slots(slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf):
    """Run ``nslots`` slots from ``slot0`` on every segment (parallel over segments).

    The arguments come in packs (namedtuples): ``law`` (:class:`Law`), ``wiring`` (:class:`Wiring`),
    ``target`` (the remnant targets ``gamma_d``, (N,)), ``ctrl`` (:data:`SchedulerPack`, the arrays
    of a :class:`SchedulerState`), ``work`` (:class:`Work`), ``grid`` (``ActuatorBank.kernel_grid()``),
    ``bank`` (:data:`~remnant.preisach.bank.BankPack`), ``gain``, ``offset`` (per actuator), ``rec``
    (:class:`SlotRecord`) and ``wf`` (:class:`Wavefront`, or None for the remnant sensor).

    A thin parallel shell: each segment runs in :func:`_run_segment`, one serial function compiled
    once and called (numba's parallel analysis of a large inlined body costs a cold first run most
    of its compile time). ``wf`` None and a :class:`Wavefront` are two type specialisations, so a
    remnant-sensor run never compiles the wavefront path. See :func:`_run_segment` for what is written.
    """
    nseg = wiring.seg_ch_ptr.shape[0] - 1
    for g_idx in prange(nseg):  # (an int64 index: the prange's own is typed twice, which compiles the body twice)
        _run_segment(np.int64(g_idx), slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf)


@kernel
def _run_slots_serial(slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf):
    """:func:`_run_slots` on the calling thread, segment after segment (the same results).

    For a mirror of one segment, or one thread, where the parallel shell has nothing to share out
    and would only cost a first run its compiling (see :func:`slot_kernel`).
    """
    for g_idx in range(wiring.seg_ch_ptr.shape[0] - 1):
        _run_segment(g_idx, slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf)


def _run_single(slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf):
    """:func:`_run_slots` for a mirror of one segment: :func:`_run_segment` called directly (no shell to compile)."""
    _run_segment(0, slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf)


def slot_kernel(segments: int, threads: int):
    """The slot-loop kernel for a mirror of ``segments`` segments run on ``threads`` threads.

    :func:`_run_slots` (parallel over segments) when both exceed 1, :func:`_run_single` for one
    segment, else :func:`_run_slots_serial`. All run :func:`_run_segment` per segment, and segments
    share nothing, so they give the same results bit for bit; only the kernel a run uses is compiled
    (a shell costs a cold first run about a second: the unboxing of its argument packs).
    """
    if segments == 1:
        return _run_single
    return _run_slots if threads > 1 else _run_slots_serial


@noalloc_kernel
def _run_segment(g_idx, slot0, nslots, law, wiring, target, ctrl, work, grid, bank, gain, offset, rec, wf):
    """Run ``nslots`` slots from ``slot0`` on segment ``g_idx`` (the arguments of :func:`_run_slots`).

    With the wavefront sensor (``wf`` not None), the slot's pulses all go through the engine first and
    move the surface; then every channel that was touched, or whose reconstructor row reads a pixel
    that moved, gets a fresh estimate (:func:`_estimate`) and the law's update as a reading. The
    tests ``wf is not None`` are resolved when numba compiles each specialisation (dead branches of a
    None argument are pruned before typing).

    Writes per slot and driver the pulsed channel (-1 when idle), ``w``, the
    measured and true remnant and the error; per slot and segment the sum of
    squared errors, the converged count and max ``|e|``; for traced channels
    (``trace_of[c] >= 0``) the amplitude they felt in each slot into
    ``rec.trace`` (which must come in zeroed). All state arrays of the segment are updated in
    place.
    """
    seed, policy, rule, aware = law.seed, law.policy, law.rule, law.aware
    lam, sign, slope_max, lo, hi = law.lam, law.sign, law.slope_max, law.lo, law.hi
    tol, max_pulses, sensor, cap_f, c_all = law.tol, law.max_pulses, law.sensor, law.cap_f, law.c_all
    floor = law.floor
    seg_ch_ptr, seg_ch, seg_drv_ptr = wiring.seg_ch_ptr, wiring.seg_ch, wiring.seg_drv_ptr
    drv_ch_ptr, drv_ch, driver_of = wiring.drv_ch_ptr, wiring.drv_ch, wiring.driver_of
    xt_ptr, xt_idx, xt_val = wiring.xt_ptr, wiring.xt_idx, wiring.xt_val
    w_next, w_last, w_prev, g_prev, boost = ctrl.w_next, ctrl.w_last, ctrl.w_prev, ctrl.g_prev, ctrl.boost
    kicks, e_meas, pulses, status = ctrl.kicks, ctrl.e_meas, ctrl.pulses, ctrl.status
    rr_ptr, drv_active = ctrl.rr_ptr, ctrl.drv_active
    seg_sum_e2, seg_conv, seg_maxe, seg_arg = ctrl.sum_e2, ctrl.conv, ctrl.max_e, ctrl.arg_e
    drv_energy, drv_xt_energy, seg_reentries = ctrl.energy_pulses_j, ctrl.energy_crosstalk_j, ctrl.reentries
    inp, touched, stack, trace_of, amps, rems = work.inp, work.touched, work.stack, work.trace_of, work.amps, work.rems
    T, u_min, u_max, inv_du, n = grid
    S, P, depth, last, drops = bank.stack, bank.psum, bank.depth, bank.last, bank.drops
    rec_ch, rec_w, rec_meas, rec_true, rec_err = rec.channel, rec.w, rec.measured, rec.true, rec.error
    rec_sum_e2, rec_conv_seg, rec_maxe_seg, rec_trace = rec.sum_e2, rec.conv, rec.max_e, rec.trace
    rec_true_sum, rec_true_max = rec.true_sum_e2, rec.true_max_e
    c0, c1 = seg_ch_ptr[g_idx], seg_ch_ptr[g_idx + 1]
    d0, d1 = seg_drv_ptr[g_idx], seg_drv_ptr[g_idx + 1]
    for s in range(nslots):
        slot = slot0 + s
        for d in range(d0, d1):
            rec_ch[s, d] = -1
            rec_w[s, d] = np.nan
            rec_meas[s, d] = np.nan
            rec_true[s, d] = np.nan
            rec_err[s, d] = np.nan
        busy = False
        dirty = False
        for d in range(d0, d1):
            if drv_active[d] > 0:
                busy = True
        if busy:
            sum_w = 0.0
            nt = 0  # touched channels, kept on this segment's slice of ``stack``
            if policy == 0:
                # prefetch (see remnant._jit.prefetch) what the picks will read: each busy driver's next
                # round-robin channel, then its crosstalk row, then its neighbours; each pass's loads overlap
                # across the drivers, where the picking loop below would wait out one miss after another
                # (the candidate is read as the picking loop reads it, so any ``rr_ptr`` stays in bounds)
                for d in range(d0, d1):
                    if drv_active[d] > 0:
                        c = drv_ch[drv_ch_ptr[d] + rr_ptr[d] % (drv_ch_ptr[d + 1] - drv_ch_ptr[d])]
                        prefetch(status, c)
                        prefetch(w_next, c)
                        prefetch(xt_ptr, c)
                        prefetch(touched, c)
                        prefetch(inp, c)
                for d in range(d0, d1):
                    if drv_active[d] > 0:
                        c = drv_ch[drv_ch_ptr[d] + rr_ptr[d] % (drv_ch_ptr[d + 1] - drv_ch_ptr[d])]
                        prefetch(xt_idx, xt_ptr[c])
                        prefetch(xt_val, xt_ptr[c])
                for d in range(d0, d1):
                    if drv_active[d] > 0:
                        c = drv_ch[drv_ch_ptr[d] + rr_ptr[d] % (drv_ch_ptr[d + 1] - drv_ch_ptr[d])]
                        for k in range(xt_ptr[c], xt_ptr[c + 1]):
                            prefetch(touched, xt_idx[k])
                            prefetch(inp, xt_idx[k])
            # 1. every driver picks a channel and pulses it; crosstalk spreads to others
            for d in range(d0, d1):
                if drv_active[d] == 0:
                    continue
                a, b = drv_ch_ptr[d], drv_ch_ptr[d + 1]
                m = b - a
                pick = -1
                if policy == 0:
                    for k in range(m):
                        pos = (rr_ptr[d] + k) % m
                        c = drv_ch[a + pos]
                        if status[c] == ACTIVE:
                            pick = c
                            rr_ptr[d] = (pos + 1) % m
                            break
                else:
                    # channels that have not had their first pulse come first (largest |e|
                    # first among them), then the active channel with the largest |e|
                    worst = -1.0
                    for k in range(a, b):
                        c = drv_ch[k]
                        if status[c] == ACTIVE:
                            x = abs(e_meas[c]) + (1e300 if pulses[c] == 0 else 0.0)
                            if x > worst:
                                worst = x
                                pick = c
                if pick < 0:
                    continue
                w = w_next[pick]
                reset = aware == 2 and w >= RESET_LEVEL * hi
                if reset:
                    # two resets whose crosstalk reaches one channel would lift it by twice a reset's share
                    # at once (2 x 70 V on hdm-64x64), which can push a converged deep neighbour out of
                    # tolerance, whose next pulse knocks both back below their targets (a livelock of three
                    # neighbours): a reset that reaches a channel an earlier reset of the slot reaches
                    # waits a slot (its driver idles; in round-robin it keeps its turn). ``touched = -2``
                    # marks, while the drivers pick, a channel that a reset's crosstalk reaches
                    clash = False
                    for k in range(xt_ptr[pick], xt_ptr[pick + 1]):
                        if touched[xt_idx[k]] == -2:
                            clash = True
                            break
                    if clash:
                        if policy == 0:
                            rr_ptr[d] = (rr_ptr[d] - 1 + m) % m
                        continue
                rec_ch[s, d] = pick
                rec_w[s, d] = w
                sum_w += w
                if touched[pick] == 0:
                    stack[c0 + nt] = pick
                    nt += 1
                touched[pick] = d + 2  # 0 untouched, 1 crosstalk only, d + 2 pulsed by driver d
                inp[pick] += w
                for k in range(xt_ptr[pick], xt_ptr[pick + 1]):
                    i = xt_idx[k]
                    if touched[i] == 0:
                        stack[c0 + nt] = i
                        nt += 1
                    if reset and touched[i] <= 1:
                        touched[i] = -2
                    elif touched[i] == 0:
                        touched[i] = 1
                    inp[i] += xt_val[k] * w
                drv_energy[d] += cap_f * w * w
            for k in range(nt):  # the marks of resets' crosstalk are for the picking only
                if touched[stack[c0 + k]] == -2:
                    touched[stack[c0 + k]] = 1
            if aware >= 2:
                # the drivers of a slot pulse at once, so a pulsed channel also feels the crosstalk
                # of the others (round-robin on interleaved drivers pulses row neighbours together:
                # 2 c w more on dm-32x32). The controller knows the matrix: it takes that crosstalk
                # off the channel's own amplitude (to first order in c) so that the channel reaches
                # the depth it aims at (``w_next``); the neighbours' share follows the change, and
                # COMPENSATE sweeps settle the chain (near beta2 the reset curve has ~6 nm/V).
                # A reset cannot be compensated (its driver is at alpha2 already), and a reset
                # held below alpha2 leaves relays off: a negative pulse next to a reset waits a slot.
                for d in range(d0, d1):
                    p = rec_ch[s, d]
                    if aware != 2 or p < 0 or w_next[p] < RESET_LEVEL * hi:
                        continue
                    for k in range(xt_ptr[p], xt_ptr[p + 1]):
                        q = xt_idx[k]
                        if touched[q] >= 2 and rec_w[s, touched[q] - 2] < 0.0:
                            dq = touched[q] - 2
                            wq = rec_w[s, dq]
                            inp[q] -= wq
                            for k2 in range(xt_ptr[q], xt_ptr[q + 1]):
                                inp[xt_idx[k2]] -= xt_val[k2] * wq
                            drv_energy[dq] -= cap_f * wq * wq
                            sum_w -= wq
                            rec_ch[s, dq] = -1
                            rec_w[s, dq] = np.nan
                            touched[q] = 1
                for d in range(COMPENSATE * (d1 - d0)):
                    d = d0 + d % (d1 - d0)
                    p = rec_ch[s, d]
                    if p < 0:
                        continue
                    w = rec_w[s, d]
                    dw = min(max(w + w_next[p] - inp[p], lo), hi) - w
                    if dw != 0.0:
                        inp[p] += dw
                        for k in range(xt_ptr[p], xt_ptr[p + 1]):
                            inp[xt_idx[k]] += xt_val[k] * dw
                        drv_energy[d] += cap_f * ((w + dw) * (w + dw) - w * w)
                        sum_w += dw
                        rec_w[s, d] = w + dw
            if c_all != 0.0:
                for k in range(c0, c1):
                    c = seg_ch[k]
                    own = rec_w[s, touched[c] - 2] if touched[c] >= 2 else 0.0
                    if touched[c] == 0:
                        touched[c] = 1
                        stack[c0 + nt] = c
                        nt += 1
                    inp[c] += c_all * (sum_w - own)
            # 2. the engine pulses every touched channel (its remnant waits in ``inp`` for the reading);
            # with the wavefront sensor the pixels it moves are listed, once each, and every channel whose
            # reconstructor row reads a moved pixel joins the touched ones; then each listed pixel is
            # summed again from its row (not incremented, so the surface stays the same function of the
            # remnants as after a resume)
            nt0 = nt
            # prefetch every per-channel line the engine pulse, the reading and the law will read for the
            # touched channels: a segment's state (2.8 MB on giant-1024) sits in L3, not L2, and the long body
            # below (calls to the engine, the sensor and the law) would wait out one miss after another
            for k in range(nt0):
                c = stack[c0 + k]
                prefetch(S, c)
                prefetch(P, c)
                prefetch(depth, c)
                prefetch(last, c)
                prefetch(gain, c)
                prefetch(offset, c)
                prefetch(drops, c)
                prefetch(target, c)
                prefetch(trace_of, c)
                prefetch(driver_of, c)
                prefetch(e_meas, c)
                prefetch(status, c)
                prefetch(pulses, c)
                prefetch(w_next, c)
                prefetch(w_prev, c)
                prefetch(g_prev, c)
                prefetch(w_last, c)
                prefetch(boost, c)
                prefetch(kicks, c)
            for k in range(nt0):
                c = stack[c0 + k]
                amp = inp[c]
                amps[c0 + k, 0] = amp
                if trace_of[c] >= 0:
                    rec_trace[s, trace_of[c]] = amp
                if touched[c] >= 2:
                    pulses[c] += 1
                else:  # reached only through crosstalk: C a^2 on its electrode, booked to its driver
                    drv_xt_energy[driver_of[c]] += cap_f * amp * amp
            # the engine's own serial pulse kernel (``ActuatorBank.pulse``) on rows c0 .. c0 + nt0 of the
            # segment's slice: channels ``stack``, amplitudes ``amps``, remnants into ``rems``
            _pulse_rows(c0, c0 + nt0, stack, amps, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset,
                        drops, rems)
            for k in range(nt0):
                inp[stack[c0 + k]] = rems[c0 + k, 0]
            if wf is not None:
                npx = 0
                for k in range(nt0):
                    c = stack[c0 + k]
                    if inp[c] != wf.g_now[c]:
                        nt, npx = _move_surface(c, inp[c], wf, g_idx, slot, touched, stack, c0, nt, npx)
                if npx > 0:
                    _sum_moved(wf, g_idx, npx)
            # 3. the sensor reads them: each one's remnant, or the wavefront sensor's estimate
            for k in range(nt):
                c = stack[c0 + k]
                pulsed_here = touched[c] - 2
                margin = 0.0
                if wf is not None and touched[c] < 0:  # the estimate's 3-sigma noise: sensor[0] x ||R[c, :]||_2
                    margin = REESTIMATE_SIGMAS * sensor[0] * wf.noise_gain[c]
                touched[c] = 0
                g = inp[c]
                inp[c] = 0.0
                if wf is not None:
                    g = wf.g_now[c]
                    x, ok = _estimate_slot(c, slot, seed, sensor, wf, sensor[1])
                    y = x + target[c]
                else:
                    y, ok = _sense(g, slot, seed, c, sensor, sensor[1])
                e, re, ok = _judge(c, y, ok, target, tol, max_pulses, e_meas, status, seg_sum_e2, seg_conv, g_idx,
                                   drv_active, driver_of, pulses, margin)
                seg_reentries[g_idx] += re
                if ok:  # keep the segment's max |e| without rescanning every slot
                    x = abs(e)
                    if x >= seg_maxe[g_idx]:
                        seg_maxe[g_idx] = x
                        seg_arg[g_idx] = c
                    elif c == seg_arg[g_idx]:
                        dirty = True
                if not ok:  # a dropout: no reading, so no update; the pulse still counts
                    if pulsed_here >= 0:
                        rec_true[s, pulsed_here] = g
                        if status[c] == ACTIVE and pulses[c] >= max_pulses:
                            status[c] = EXHAUSTED
                            drv_active[driver_of[c]] -= 1
                    continue
                if pulsed_here >= 0:
                    d = pulsed_here
                    rec_true[s, d] = g
                    rec_meas[s, d] = e + target[c]
                    rec_err[s, d] = e
                    wk = rec_w[s, d]
                    if aware >= 2:  # the one-sided approach: boost holds its slope estimate (nm/V), kicks
                        # its re-approaches in a row that overshot, (w_prev, g_prev) a point of its reset
                        # curve (rising branch), w_last the shallowest depth (lowest height) that overshot
                        w_next[c], boost[c], w_prev[c], g_prev[c], kicks[c], w_last[c] = _approach(
                            aware, wk, e, w_prev[c], g_prev[c], e + target[c], boost[c], kicks[c], w_last[c], lam,
                            sign, slope_max, lo, hi, floor, tol, S, c, depth[c])
                    else:
                        if aware and _weak(wk, w_prev[c], e + target[c], g_prev[c], target[c], sign):
                            boost[c] = min(2.0 * boost[c], MAX_BOOST)
                        else:
                            boost[c] = 1.0
                        w_next[c] = _next_amplitude(rule, wk, e, w_prev[c], g_prev[c], e + target[c], lam,
                                                    sign, slope_max, lo, hi, aware, S, c, depth[c], boost[c])
                        w_prev[c] = wk
                        g_prev[c] = e + target[c]
                        w_last[c] = wk
                    if status[c] == ACTIVE and pulses[c] >= max_pulses:
                        status[c] = EXHAUSTED
                        drv_active[driver_of[c]] -= 1
                elif pulses[c] > 0 and aware >= 2:
                    # disturbed by crosstalk, one-sided approach: a lift (positive crosstalk) is wiped
                    # out by the next pulse down to the deepest input, so the error that counts is
                    # the one after its own last pulse; a fall (crosstalk deeper than that) is real.
                    # The last pair stays: both points are still on the channel's reset curve.
                    # Right after its reset pulse (kicks < 0) it keeps its re-approach from the overshoot.
                    # (reversal="rise": mirrored, a fall is wiped out by the next pulse up, a lift is real)
                    if kicks[c] >= 0:
                        if aware == 3:
                            e_eff = max(e * sign, (g_prev[c] - target[c]) * sign) * sign
                        else:
                            e_eff = min(e * sign, (g_prev[c] - target[c]) * sign) * sign
                        w_next[c] = _approach(aware, w_prev[c], e_eff, np.nan, np.nan, e_eff + target[c],
                                              boost[c], kicks[c], w_last[c], lam, sign, slope_max, lo, hi, floor,
                                              tol, S, c, depth[c])[0]
                elif pulses[c] > 0:
                    # disturbed by crosstalk: the next pulse answers the new error, and the
                    # secant's last pair no longer describes this state. A channel not pulsed
                    # yet keeps its first guess, which overrides a small disturbance.
                    w_next[c] = _next_amplitude(np.int64(0), w_last[c], e, np.nan, np.nan, 0.0, lam, sign, slope_max,
                                                lo, hi, aware, S, c, depth[c], 1.0)
                    e_own = g_prev[c] - target[c]  # the error right after its last own pulse
                    knocked = aware != 0 and e_own * e < 0.0 and abs(e_own) > abs(e)
                    if w_prev[c] == w_prev[c]:  # the first disturbance since its own pulse
                        kicks[c] = kicks[c] + 1 if knocked else 0
                    if knocked and kicks[c] >= KICK_LOOP:
                        # caught in a loop: that pulse overshot, crosstalk knocks the channel back
                        # past its target before it can correct, and re-applying w_last restores
                        # the overshoot. Aim between the dead zone's edge and w_last instead, at
                        # the secant through both.
                        direction = -sign if e > 0.0 else sign
                        m_edge, M_edge = _dead_zone(S, c, depth[c])
                        edge = M_edge if direction > 0.0 else m_edge
                        if (w_last[c] - edge) * direction > 0.0:
                            w_next[c] = edge + (w_last[c] - edge) * abs(e) / (abs(e) + abs(e_own))
                    w_prev[c] = np.nan
                    boost[c] = 1.0
        # 4. per-slot summary of the segment (rescan for max |e| only when its holder fell)
        if dirty:
            maxe = -1.0
            for k in range(c0, c1):
                x = abs(e_meas[seg_ch[k]])
                if x > maxe:
                    maxe = x
                    seg_arg[g_idx] = seg_ch[k]
            seg_maxe[g_idx] = maxe
        rec_sum_e2[s, g_idx] = seg_sum_e2[g_idx]
        rec_conv_seg[s, g_idx] = seg_conv[g_idx]
        rec_maxe_seg[s, g_idx] = seg_maxe[g_idx]
        t2, tmax = np.nan, np.nan
        if wf is not None:  # the true errors beside the estimated ones (the cache holds every remnant)
            t2, tmax = 0.0, 0.0
            for k in range(c0, c1):
                c = seg_ch[k]
                x = wf.g_now[c] - target[c]
                t2 += x * x
                tmax = max(tmax, abs(x))
        rec_true_sum[s, g_idx] = t2
        rec_true_max[s, g_idx] = tmax


@dataclass
class SchedulerState:
    """Struct-of-arrays state of the controller and scheduler (everything a resume needs).

    Each array field declares its dtype, dims and units (:func:`remnant.declare.array_field`); the
    store layout, the checkpoints and the kernel's argument pack (:data:`SchedulerPack`) derive from
    these declarations. Per channel (N,): ``w_next`` (next amplitude), ``w_last`` (last driver pulse),
    ``w_prev``/``g_prev`` (the last pair, NaN when unusable; ``g_prev`` stays
    the remnant after the last own pulse), ``boost`` (step multiplier through
    a weak stretch), ``kicks`` (own pulses in a row whose overshoot crosstalk
    knocked back past the target), ``e_meas``
    (last measured error), ``pulses`` (driver pulses used), ``status`` (0 active,
    1 converged, 2 out of pulses). Per driver (D,): ``rr_ptr`` (round-robin
    position), ``drv_active`` (active channels), ``energy_pulses_j`` (``C w^2`` per pulse of the
    driver) and ``energy_crosstalk_j`` (``C a^2`` per slot on each of the driver's electrodes that a
    pulse reached only through crosstalk, ``a`` its amplitude). Per segment (G,): ``sum_e2``,
    ``conv``, ``max_e``/``arg_e`` (max ``|e|`` and who holds it), ``reentries``. ``slot`` is the next
    slot to run (not an array: it advances).
    """

    w_next: np.ndarray = array_field("float64", ("channel",), "V", "amplitude of the next pulse")
    w_last: np.ndarray = array_field("float64", ("channel",), "V", "amplitude of the last driver pulse")
    w_prev: np.ndarray = array_field("float64", ("channel",), "V", "amplitude of the last usable pair (NaN: none)")
    g_prev: np.ndarray = array_field("float64", ("channel",), "nm", "remnant after the last own pulse")
    boost: np.ndarray = array_field("float64", ("channel",), "1", "step multiplier through a weak stretch")
    kicks: np.ndarray = array_field("int64", ("channel",), "1", "own pulses in a row knocked back past the target")
    e_meas: np.ndarray = array_field("float64", ("channel",), "nm", "last measured error")
    pulses: np.ndarray = array_field("int64", ("channel",), "1", "driver pulses used")
    status: np.ndarray = array_field("int64", ("channel",), "1", "0 active, 1 converged, 2 out of pulses, 3 excluded")
    rr_ptr: np.ndarray = array_field("int64", ("driver",), "1", "round-robin position")
    drv_active: np.ndarray = array_field("int64", ("driver",), "1", "active channels of the driver")
    energy_pulses_j: np.ndarray = array_field("float64", ("driver",), "J",
                                              "energy of the driver's pulses, sum of C w^2")
    energy_crosstalk_j: np.ndarray = array_field(
        "float64", ("driver",), "J", "energy of the crosstalk charge on the driver's electrodes, sum of C a^2")
    sum_e2: np.ndarray = array_field("float64", ("segment",), "nm2", "sum of squared errors")
    conv: np.ndarray = array_field("int64", ("segment",), "1", "channels within tolerance")
    max_e: np.ndarray = array_field("float64", ("segment",), "nm", "max |e|")
    arg_e: np.ndarray = array_field("int64", ("segment",), "1", "the channel holding max |e|")
    reentries: np.ndarray = array_field("int64", ("segment",), "1", "converged channels pushed out again")
    slot: int = 0

    def copy(self) -> SchedulerState:
        return SchedulerState(**{f.name: (getattr(self, f.name).copy() if f.name != "slot" else self.slot)
                                 for f in fields(self)})

    def arrays(self) -> dict:
        return {k: getattr(self, k) for k in array_fields(self)}


#: the per-channel fields of SchedulerState (the others are per driver or per segment), as declared
CHANNEL_FIELDS = tuple(array_fields(SchedulerState, ("channel",)))
#: the kernel's argument pack of a SchedulerState, derived from its declaration
SchedulerPack = pack_type(SchedulerState, "SchedulerPack", module=__name__)
