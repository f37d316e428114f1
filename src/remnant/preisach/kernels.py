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

from .._jit import inline_kernel, parallel_kernel, prange


@inline_kernel
def _cell(x, u_min, inv_du, n):
    """Cell index and fraction of ``x`` on the node grid (``x`` already clipped)."""
    t = (x - u_min) * inv_du
    p = int(t)
    if p > n - 1:
        p = n - 1
    elif p < 0:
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

    Each row is cut into runs of samples that stay on one monotone segment
    without wiping anything out. A cheap scan finds where a run ends; the
    outputs of the run are then computed in a branch-free loop that the
    compiler vectorises, since the segment start ``S[K]``, its Everett column
    and its cached sum are fixed along it. Only the sample that ends a run
    (a turning point or a wipe-out) touches the stack.
    """
    count, steps = U.shape
    for i in prange(count):
        K = depth[i]
        up = last[i]
        g = gain[i]
        off = offset[i]
        t = 0
        while t < steps:
            s_k = S[i, K]
            base = g * P[i, K] + off
            g2 = 2.0 * g
            pb, fb = _cell(s_k, u_min, inv_du, n)
            thr = _threshold(S, i, K)
            t1 = t
            if K & 1 == 1:
                while t1 < steps:
                    u = _clip(U[i, t1], u_min, u_max)
                    if u < up or u >= thr:
                        break
                    up = u
                    t1 += 1
            else:
                while t1 < steps:
                    u = _clip(U[i, t1], u_min, u_max)
                    if u > up or u <= thr:
                        break
                    up = u
                    t1 += 1
            for tt in range(t, t1):
                pa, fa = _cell(_clip(U[i, tt], u_min, u_max), u_min, inv_du, n)
                Y[i, tt] = base + g2 * _interp(T, pa, fa, pb, fb)
            if t1 < steps:
                u = _clip(U[i, t1], u_min, u_max)
                K = _move(S, P, i, K, up, u, T, u_min, inv_du, n, drops)
                Y[i, t1] = g * (P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, u, S[i, K])) + off
                up = u
            t = t1 + 1
        depth[i] = K
        last[i] = up


@parallel_kernel
def _pulse(idx, W, T, u_min, u_max, inv_du, n, S, P, depth, last, gain, offset, drops, out):
    """Triangular pulses ``0 -> W[r, k] -> 0`` on actuator ``idx[r]``, for k in order.

    Only the turning points are processed (the operator is rate independent,
    and a monotone move is handled exactly in one step). ``out[r, k]`` is the
    remnant, the output back at zero input, after pulse ``k``. The entries of
    ``idx`` must be distinct.
    """
    rows, pulses = W.shape
    zero = _clip(0.0, u_min, u_max)
    for r in prange(rows):
        i = idx[r]
        K = depth[i]
        up = last[i]
        if up != zero:
            K = _move(S, P, i, K, up, zero, T, u_min, inv_du, n, drops)
            up = zero
        for k in range(pulses):
            w = _clip(W[r, k], u_min, u_max)
            K = _move(S, P, i, K, up, w, T, u_min, inv_du, n, drops)
            K = _move(S, P, i, K, w, zero, T, u_min, inv_du, n, drops)
            up = zero
            y = P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, zero, S[i, K])
            out[r, k] = gain[i] * y + offset[i]
        depth[i] = K
        last[i] = up


@parallel_kernel
def _output(T, u_min, inv_du, n, S, P, depth, last, gain, offset, out):
    """The output of every actuator at its current input."""
    for i in prange(depth.shape[0]):
        K = depth[i]
        y = P[i, K] + 2.0 * _everett(T, u_min, inv_du, n, last[i], S[i, K])
        out[i] = gain[i] * y + offset[i]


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
