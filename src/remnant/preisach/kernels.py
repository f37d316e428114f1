"""Private numba kernels of the Preisach engine.

They work on plain arrays and write into preallocated outputs; they never
allocate, validate or raise. The public wrappers in :mod:`remnant.preisach.bank`
check shapes and dtypes before calling them.

The discrete model
------------------
The input range ``[u_min, u_max]`` is cut into ``n`` cells of width ``du`` by
the ``n + 1`` nodes ``x_p = u_min + p * du``. The weight ``m[i, j]`` (``j <= i``)
belongs to the relays with alpha in cell ``i`` and beta in cell ``j``: spread
uniformly over the cell when ``i > j``, and along the diagonal
``alpha = beta`` inside the cell when ``i == j``. For that measure the Everett
function ``E(a, b)`` (the weight of ``{b <= beta <= alpha <= a}``) is *exactly*
the bilinear interpolation of its node table, once the table is extended
antisymmetrically (``E(b, a) = -E(a, b)``). At node inputs the model is the
relay-by-relay sum over relays placed at cell centres.

Memory
------
Each actuator keeps a stack ``S[0..K]`` of alternating dominant extrema, with
``S[0] = u_max`` always at the bottom, so even slots hold maxima and odd slots
minima, and the current input ``last`` moves on the segment that starts at
``S[K]`` (ascending when ``K`` is odd). ``P[k]`` caches the partial sum
``+E_tot + 2 * sum_{j=1..k} E(S[j], S[j-1])`` and the output is
``P[K] + 2 * E(u, S[K])``. Negative saturation is ``S = [u_max, u_min]``,
positive saturation ``S = [u_max, u_min, u_max]``. Wiping-out pops a pair;
popping never recomputes a sum, so there is no drift.

When a push would overflow the capacity, the innermost closed pair
``(S[K-1], S[K])`` (the smallest inner loop) is dropped first and counted.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline_kernel, kernel, parallel_kernel, prange, prefetch2


@inline_kernel
def _cell(x, u_min, inv_du, n):
    """Cell index and fraction of ``x`` on the node grid (``x`` already clipped)."""
    t = (x - u_min) * inv_du
    p = int(t)
    if p > n - 1:
        p = n - 1
    if p < 0:  # last, so the compiler knows p >= 0 and drops negative-index wraparound
        p = 0
    return p, t - p


@inline_kernel
def _interp(T, pa, fa, pb, fb):
    """Bilinear interpolation of the antisymmetric Everett table."""
    lo = T[pa, pb] + fb * (T[pa, pb + 1] - T[pa, pb])
    hi = T[pa + 1, pb] + fb * (T[pa + 1, pb + 1] - T[pa + 1, pb])
    return lo + fa * (hi - lo)


@inline_kernel
def _interp_rows(T, pa, fa, pb, fb):
    """:func:`_interp` read along rows ``pb`` and ``pb + 1`` (bit for bit the same value).

    The table is antisymmetric, ``T[p, q] = -T[q, p]`` exactly, so the four
    corners can be read as ``-T[pb, pa]`` and so on. Along a monotone segment
    ``pb`` is fixed and ``pa`` moves by a cell or so per sample, so these reads
    stay in two rows of the table (a few cache lines) instead of walking
    down two columns.
    """
    x00 = -T[pb, pa]
    x01 = -T[pb + 1, pa]
    x10 = -T[pb, pa + 1]
    x11 = -T[pb + 1, pa + 1]
    lo = x00 + fb * (x01 - x00)
    hi = x10 + fb * (x11 - x10)
    return lo + fa * (hi - lo)


@inline_kernel
def _everett(T, u_min, inv_du, n, a, b):
    """``E(a, b)``: weight of relays with ``b <= beta <= alpha <= a`` (antisymmetric)."""
    pa, fa = _cell(a, u_min, inv_du, n)
    pb, fb = _cell(b, u_min, inv_du, n)
    return _interp(T, pa, fa, pb, fb)


@inline_kernel
def _push(S, P, i, K, x, T, u_min, inv_du, n, drops):
    """Push the turning point ``x`` on actuator ``i``'s stack; return the new depth."""
    cap = S.shape[1]
    if K + 1 >= cap:
        K -= 2
        drops[i] += 1
    K += 1
    S[i, K] = x
    P[i, K] = P[i, K - 1] + 2.0 * _everett(T, u_min, inv_du, n, x, S[i, K - 1])
    return K


@kernel
def _push_cell(S, P, i, K, x, px, fx, T, u_min, inv_du, n, drops):
    """:func:`_push` for an ``x`` whose cell ``(px, fx)`` is already known (same arithmetic)."""
    cap = S.shape[1]
    if K + 1 >= cap:
        K -= 2
        drops[i] += 1
    K += 1
    pb, fb = _cell(S[i, K - 1], u_min, inv_du, n)
    S[i, K] = x
    P[i, K] = P[i, K - 1] + 2.0 * _interp(T, px, fx, pb, fb)
    return K


def _move_py(S, P, i, K, last, u, T, u_min, inv_du, n, drops):
    """Advance actuator ``i`` from input ``last`` to ``u`` (one monotone move).

    Handles a reversal at ``last`` and every wipe-out that ``u`` causes.
    Returns the new stack depth. The engine's hot paths write it specialised
    (the events of :func:`_apply`, the fast path of :func:`_pulse`); the rare
    moves of a pulse on an actuator not at rest call :func:`_move`, and the
    single-channel controller (``laws._control``) inlines :func:`_move_inline`.
    """
    if K & 1 == 1:  # ascending segment from the minimum S[K]
        if u < last:  # reversal: ``last`` is a new maximum
            if last > S[i, K]:
                K = _push(S, P, i, K, last, T, u_min, inv_du, n, drops)
            else:  # the ascent had zero length: still descending from S[K-1]
                K -= 1
            while K >= 2 and u <= S[i, K - 1]:
                K -= 2
        else:
            while K >= 3 and u >= S[i, K - 1]:
                K -= 2
    else:  # descending segment from the maximum S[K]
        if u > last:  # reversal: ``last`` is a new minimum
            if last < S[i, K] or K == 0:
                K = _push(S, P, i, K, last, T, u_min, inv_du, n, drops)
            else:
                K -= 1
            while K >= 3 and u >= S[i, K - 1]:
                K -= 2
        else:
            while K >= 2 and u <= S[i, K - 1]:
                K -= 2
    return K


# One source, two compilations: called (the rare moves of the pulse kernel, which need not cost it
# compile time), and inlined for ``laws._control``, where a call per move costs throughput.
_move = kernel(_move_py)
_move_inline = inline_kernel(_move_py)


@inline_kernel
def _threshold(S, i, K):
    """The input at which the current segment starts to wipe out a pair."""
    if K & 1 == 1:
        return S[i, K - 1] if K >= 3 else np.inf
    return S[i, K - 1] if K >= 2 else -np.inf


@inline_kernel
def _clamp(x, u_min, u_max):
    """:func:`_clip` written as two selects, so that it compiles to min/max instead of branches.

    The same value for every finite ``x`` (only the sign of a zero may differ, which no pulse
    can see: a zero amplitude leaves the stack alone).
    """
    y = u_min if x < u_min else x
    return u_max if y > u_max else y


@inline_kernel
def _clip(x, u_min, u_max):
    if x < u_min:
        return u_min
    if x > u_max:
        return u_max
    return x


def _apply_py(r0, r1, U, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops, Y):
    """Stream the samples ``U[i, :]`` through actuator ``i`` for ``r0 <= i < r1``; write ``Y[i, :]``.

    Compiled twice from this one source: :func:`_apply` (parallel, rows on threads) and
    :func:`_apply_rows` (serial: numba reads ``prange`` as ``range``), which small calls use,
    so a run whose engine calls are all small never compiles the parallel kernel. The same
    code, so the same bits.

    One pass per row. Along a monotone segment that wipes nothing out, the
    segment start ``S[K]`` (its cell), the cached sum and the wipe-out
    threshold are fixed, so an ordinary sample costs one branch-free test and
    one bilinear interpolation. The test is sign-normalised: with
    ``sg = +1`` on an ascending and ``-1`` on a descending segment, a sample
    ``u`` is an event (a turning point at the previous input, or a wipe-out)
    exactly when ``sg*u < sg*last`` or ``sg*u >= sg*threshold``. Only events
    touch the stack and reload the segment constants; they are a few per cent
    of the samples of typical inputs, so the branch is well predicted. An
    event is :func:`_move` written sign-normalised too (a turning point flips
    ``sg``; the wipe-out loop is then the same for both directions), which
    saves the mispredicted choice of direction: stack, sums, drops and
    outputs are bit for bit those of :func:`_move`.
    """
    steps = U.shape[1]
    for i in prange(r0, r1):
        K = depth[i]
        up = last[i]
        g = gain[i]
        off = offset[i]
        g2 = 2.0 * g
        sg = 1.0 if K & 1 == 1 else -1.0
        sthr = sg * _threshold(S, i, K)
        pb, fb = _cell(S[i, K], u_min, inv_du, n)
        base = g * P[i, K] + off
        sup = sg * up
        for t in range(steps):
            u = _clip(U[i, t], u_min, u_max)
            su = sg * u
            if (su < sup) | (su >= sthr):
                # :func:`_move` from ``up`` to ``u``, sign-normalised (one path for both directions)
                if su < sup:  # a turning point at ``up``
                    if (sup > sg * S[i, K]) | (K == 0):
                        K = _push(S, P, i, K, up, T, u_min, inv_du, n, drops)
                    else:  # the segment had zero length: back on the previous one
                        K -= 1
                    sg = -sg
                    su = -su
                while K >= 2 and su >= sg * S[i, K - 1]:  # wipe-out
                    K -= 2
                pb, fb = _cell(S[i, K], u_min, inv_du, n)
                pa, fa = _cell(u, u_min, inv_du, n)
                pk = P[i, K]
                Y[i, t] = g * (pk + 2.0 * _interp_rows(T, pa, fa, pb, fb)) + off
                sthr = sg * S[i, K - 1] if K >= 2 else np.inf
                base = g * pk + off
            else:
                pa, fa = _cell(u, u_min, inv_du, n)
                Y[i, t] = base + g2 * _interp_rows(T, pa, fa, pb, fb)
            up = u
            sup = su
        depth[i] = K
        last[i] = up


_apply = parallel_kernel(_apply_py)
_apply_rows = kernel(_apply_py)


@kernel
def _pulse_general(S, P, i, K, up, w, zero, pz, fz, T, u_min, inv_du, n, drops):
    """One pulse ``zero -> w -> zero`` on actuator ``i`` (at input ``up``) in full generality; return the new depth.

    An actuator not at rest (``up != zero``) first moves to zero (:func:`_move`).

    The two moves ``0 -> w`` and ``w -> 0`` are :func:`_move` specialised to a
    start at zero and written sign-normalised (``s = +1`` on an ascending
    segment, ``-1`` on a descending one), so the ascending and descending
    cases share one code path. Stack, sums and drop counts come out exactly
    as two :func:`_move` calls leave them.
    """
    if up != zero:
        K = _move(S, P, i, K, up, zero, T, u_min, inv_du, n, drops)
    s = 1.0 if K & 1 == 1 else -1.0
    zs = s * zero
    ws = s * w
    if ws >= zs:  # 0 -> w continues the current segment
        while K >= 2 and ws >= s * S[i, K - 1]:
            K -= 2
        if zs < ws:  # turning point at w
            if ws > s * S[i, K] or K == 0:
                pw, fw = _cell(w, u_min, inv_du, n)
                K = _push_cell(S, P, i, K, w, pw, fw, T, u_min, inv_du, n, drops)
            else:
                K -= 1
            while K >= 2 and zs <= s * S[i, K - 1]:
                K -= 2
        else:  # w == 0: no move
            while K >= 2 and zs >= s * S[i, K - 1]:
                K -= 2
    else:  # turning points at 0 and at w
        if zs > s * S[i, K] or K == 0:
            K = _push_cell(S, P, i, K, zero, pz, fz, T, u_min, inv_du, n, drops)
        else:
            K -= 1
        while K >= 2 and ws <= s * S[i, K - 1]:
            K -= 2
        if ws < s * S[i, K] or K == 0:
            pw, fw = _cell(w, u_min, inv_du, n)
            K = _push_cell(S, P, i, K, w, pw, fw, T, u_min, inv_du, n, drops)
        else:
            K -= 1
        while K >= 2 and zs >= s * S[i, K - 1]:
            K -= 2
    return K


_AHEAD = 8  # rows of prefetch distance in :func:`_pulse`


def _pulse_py(r0, r1, idx, W, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops, out):
    """Triangular pulses ``0 -> W[r, k] -> 0`` on actuator ``idx[r]`` for ``r0 <= r < r1``, k in order.

    Compiled twice, as :func:`_pulse` (parallel) and :func:`_pulse_rows` (serial, for small
    calls), like :func:`_apply_py`.

    Only the turning points are processed (the operator is rate independent,
    and a monotone move is handled exactly in one step). ``out[r, k]`` is the
    remnant, the output back at zero input, after pulse ``k``. The entries of
    ``idx`` must be distinct.

    Fast path. At rest at zero the top ``t = S[K]`` of the stack is the last
    dominant pulse. With ``sg`` the sign of ``w`` and everything multiplied
    by ``sg`` (so the pulse rises), a pulse with ``t`` on its own side and
    ``|w| < |t|`` is a closed minor loop and changes nothing; otherwise the
    pulse wipes out ``t`` (when on its side) and every further pair whose
    maximum it reaches, and ``w`` becomes the new top: one Everett value for
    its partial sum and one for the remnant ``P[K] + 2 E(0, w)``, both with
    the cell of ``w``. The two cases share one branch-free path (a minor
    loop rewrites the top it keeps), so the only data-dependent branch left
    is the wipe-out loop. Whenever a precondition of this reasoning fails (zero not strictly
    inside the input range, ``w`` or ``t`` exactly at zero, a stack within
    two slots of its capacity, a saturating pulse from ``K = 0``, an
    actuator not at rest before its first pulse), the pulse goes through
    :func:`_pulse_general`. Both give the same stack, sums, drop counts and
    remnants bit for bit (and as the frozen engine of b60b5c0).

    Memory. A call of one pulse over many actuators reads a stack row and a
    partial-sum row per actuator, more than fits in L2 for tens of thousands
    of actuators; the lines of the stack top ``_AHEAD`` rows on are
    prefetched, so that their misses overlap with the work on this one.
    """
    pulses = W.shape[1]
    cap = S.shape[1]
    zero = _clip(0.0, u_min, u_max)
    pz, fz = _cell(zero, u_min, inv_du, n)
    inside = (u_min < 0.0) & (0.0 < u_max)
    for r in prange(r0, r1):
        ra = r + _AHEAD
        if ra < r1:  # ask for the stack top and partial sums of an actuator further on (of this call's rows:
            # the slot loop calls it on one segment's slice of its touched list while other threads fill theirs)
            ia = idx[ra]
            if ia < 0:  # never (see below)
                ia = 0
            ka = depth[ia]
            prefetch2(S, ia, ka)
            prefetch2(P, ia, ka)
        i = idx[r]
        if i < 0:  # never (the wrapper checks idx); lets the compiler drop negative-index wraparound
            i = 0
        K = depth[i]
        if K < 0:  # never (depth >= 0); as for i
            K = 0
        up = last[i]
        g = gain[i]
        off = offset[i]
        for k in range(pulses):
            w = _clamp(W[r, k], u_min, u_max)
            t = S[i, K]
            sg = 1.0 if w > 0.0 else -1.0
            sw = sg * w
            st = sg * t
            same = st > 0.0
            noop = same & (sw < st)  # a closed minor loop: nothing changes
            Kb = K - 1 if same else K
            while Kb >= 2 and sw >= sg * S[i, Kb - 1]:
                Kb -= 2
            sb = S[i, Kb if Kb >= 0 else 0]
            fast = (inside & (up == zero) & (w != 0.0) & (t != 0.0) & (K + 2 < cap) & (Kb >= 0)
                    & (sg * sb < 0.0))
            if fast:
                top = t if noop else w
                pw, fw = _cell(top, u_min, inv_du, n)
                pb, fb = _cell(sb, u_min, inv_du, n)
                pn = P[i, Kb] + 2.0 * _interp(T, pw, fw, pb, fb)
                K = Kb + 1
                pk = P[i, K]  # read unconditionally, so that the choice below is a select, not a branch
                pk = pk if noop else pn
                S[i, K] = top
                P[i, K] = pk
                y = pk + 2.0 * _interp(T, pz, fz, pw, fw)
            else:
                K = _pulse_general(S, P, i, K, up, w, zero, pz, fz, T, u_min, inv_du, n, drops)
                if K < 0:  # never
                    K = 0
                pb, fb = _cell(S[i, K], u_min, inv_du, n)
                y = P[i, K] + 2.0 * _interp(T, pz, fz, pb, fb)
            out[r, k] = g * y + off
            up = zero
        depth[i] = K
        last[i] = zero


_pulse = parallel_kernel(_pulse_py)
_pulse_rows = kernel(_pulse_py)


def _output_py(r0, r1, T, u_min, inv_du, n, S, P, depth, last, gain, offset, out):
    """The output of actuators ``r0 <= i < r1`` at their current input (:func:`_output`, :func:`_output_rows`)."""
    for i in prange(r0, r1):
        K = depth[i]
        y = P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, last[i], S[i, K])
        out[i] = gain[i] * y + offset[i]


_output = parallel_kernel(_output_py)
_output_rows = kernel(_output_py)


@parallel_kernel
def _first_nonfinite(U, out):
    """``out[i]`` = index of the first non-finite sample in ``U[i]``, or -1."""
    count, steps = U.shape
    for i in prange(count):
        bad = -1
        for t in range(steps):
            x = U[i, t]
            if not (x - x == 0.0):  # false for nan and +-inf
                bad = t
                break
        out[i] = bad
