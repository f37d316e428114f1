"""A frozen copy of the engine kernels as of commit b60b5c0 (2026-12-15), the speed baseline.

``remnant bench engine`` times these against today's :mod:`remnant.preisach.kernels`
in the same run and on the same state layout, so that its new/old ratios do
not depend on a second checkout. Nothing else may import this module; it is
not maintained except to keep it compiling. The model is described in
:mod:`remnant.preisach.kernels`.
"""

from __future__ import annotations

import numpy as np

from .._jit import inline_kernel, parallel_kernel, prange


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


@inline_kernel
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


@inline_kernel
def _move(S, P, i, K, last, u, T, u_min, inv_du, n, drops):
    """Advance actuator ``i`` from input ``last`` to ``u`` (one monotone move).

    Handles a reversal at ``last`` and every wipe-out that ``u`` causes.
    Returns the new stack depth.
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


@inline_kernel
def _threshold(S, i, K):
    """The input at which the current segment starts to wipe out a pair."""
    if K & 1 == 1:
        return S[i, K - 1] if K >= 3 else np.inf
    return S[i, K - 1] if K >= 2 else -np.inf


@inline_kernel
def _clip(x, u_min, u_max):
    if x < u_min:
        return u_min
    if x > u_max:
        return u_max
    return x


@parallel_kernel
def _apply(U, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops, Y):
    """Stream the samples ``U[i, :]`` through actuator ``i``; write ``Y[i, :]``.

    One pass per row. Along a monotone segment that wipes nothing out, the
    segment start ``S[K]`` (its cell), the cached sum and the wipe-out
    threshold are fixed, so an ordinary sample costs one branch-free test and
    one bilinear interpolation. The test is sign-normalised: with
    ``sg = +1`` on an ascending and ``-1`` on a descending segment, a sample
    ``u`` is an event (a turning point at the previous input, or a wipe-out)
    exactly when ``sg*u < sg*last`` or ``sg*u >= sg*threshold``. Only events
    touch the stack (:func:`_move`) and reload the segment constants; they are
    a few per cent of the samples of typical inputs, so the branch is well
    predicted.
    """
    count, steps = U.shape
    for i in prange(count):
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
                K = _move(S, P, i, K, up, u, T, u_min, inv_du, n, drops)
                Y[i, t] = g * (P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, u, S[i, K])) + off
                sg = 1.0 if K & 1 == 1 else -1.0
                sthr = sg * _threshold(S, i, K)
                pb, fb = _cell(S[i, K], u_min, inv_du, n)
                base = g * P[i, K] + off
                su = sg * u
            else:
                pa, fa = _cell(u, u_min, inv_du, n)
                Y[i, t] = base + g2 * _interp(T, pa, fa, pb, fb)
            up = u
            sup = su
        depth[i] = K
        last[i] = up


@parallel_kernel
def _pulse(idx, W, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops, out):
    """Triangular pulses ``0 -> W[r, k] -> 0`` on actuator ``idx[r]``, for k in order.

    Only the turning points are processed (the operator is rate independent,
    and a monotone move is handled exactly in one step). ``out[r, k]`` is the
    remnant, the output back at zero input, after pulse ``k``. The entries of
    ``idx`` must be distinct.

    The two moves ``0 -> w`` and ``w -> 0`` are :func:`_move` specialised to a
    start at zero and written sign-normalised (``s = +1`` on an ascending
    segment, ``-1`` on a descending one), so the ascending and descending
    cases share one code path; the cell of zero is computed once and that of
    ``w`` once per pulse. Stack, sums and drop counts come out exactly as two
    :func:`_move` calls leave them.
    """
    rows, pulses = W.shape
    zero = _clip(0.0, u_min, u_max)
    pz, fz = _cell(zero, u_min, inv_du, n)
    for r in prange(rows):
        i = idx[r]
        K = depth[i]
        up = last[i]
        g = gain[i]
        off = offset[i]
        if up != zero:
            K = _move(S, P, i, K, up, zero, T, u_min, inv_du, n, drops)
        for k in range(pulses):
            w = _clip(W[r, k], u_min, u_max)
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
            pb, fb = _cell(S[i, K], u_min, inv_du, n)
            y = P[i, K] + 2.0 * _interp(T, pz, fz, pb, fb)
            out[r, k] = g * y + off
        depth[i] = K
        last[i] = zero
