"""Today's engine kernels against the frozen b60b5c0 engine, bit for bit.

Every speed change to the pulse and apply paths must leave stacks, partial
sums, depths, last inputs, drop counts and outputs exactly as the engine of
2026-12-15 (``remnant.scale._engine_b60b5c0``) leaves them; the frozen engine
itself is checked against the relay-by-relay reference elsewhere.
"""

import numpy as np
import pytest

from remnant import ActuatorBank, Material
from remnant.scale.bench import BaselineBank


def _material(rng, lo, hi, n):
    return Material.from_weights(rng.normal(size=(n, n)), lo, hi)


def _same(a: ActuatorBank, b: ActuatorBank):
    for name in ("stack", "psum", "depth", "last", "drops"):
        x, y = getattr(a.state, name), getattr(b.state, name)
        if name in ("stack", "psum"):  # slots above the top are free; compare the used ones
            used = np.arange(x.shape[1])[None, :] <= a.state.depth[:, None]
            x, y = np.where(used, x, 0.0), np.where(used, y, 0.0)
        assert np.array_equal(x.view(np.int64) if x.dtype == float else x,
                              y.view(np.int64) if y.dtype == float else y), name


def _amplitudes(rng, m, shape):
    """Random amplitudes with node values, exact zeros and clipped values mixed in."""
    w = rng.uniform(m.u_min * 1.1, m.u_max * 1.1, size=shape)
    pick = rng.uniform(size=shape)
    w[pick < 0.15] = rng.choice(m.nodes, size=int((pick < 0.15).sum()))
    w[(pick >= 0.15) & (pick < 0.2)] = 0.0
    return w


# (u_min, u_max): zero inside, zero on a bound, zero outside the range
RANGES = [(-1.0, 1.0), (-3.0, 0.5), (0.0, 2.0), (-2.0, 0.0), (0.5, 2.0)]


@pytest.fixture(params=["serial", "parallel"])
def path(request, monkeypatch):
    """Every call through the serial compilation of a kernel (``_pulse_rows``...), or every one through the
    parallel one: both come from one source and must give the same bits."""
    import remnant.preisach.bank as bank

    monkeypatch.setattr(bank, "_SERIAL_WORK", 1 << 62 if request.param == "serial" else 0)
    return request.param


@pytest.mark.parametrize("lo, hi", RANGES)
@pytest.mark.parametrize("capacity", [4, 7, 32])
def test_pulses_bit_identical_to_b60b5c0(lo, hi, capacity, path):
    rng = np.random.default_rng(int(1000 * (hi - lo)) + capacity)
    m = _material(rng, lo, hi, 9)
    count = 300
    new, old = ActuatorBank(m, count, capacity=capacity), BaselineBank(m, count, capacity=capacity)
    start = rng.uniform(lo, hi, size=(count, 3))  # not at rest: the first pulse moves to zero first
    new.apply(start), old.apply(start)
    for _ in range(3):  # one pulse per call over all actuators, then a subset, then trains
        w = _amplitudes(rng, m, count)
        assert np.array_equal(new.pulse(w), old.pulse(w))
        ch = rng.permutation(count)[: count // 3]
        w = _amplitudes(rng, m, ch.size)
        assert np.array_equal(new.pulse(w, ch), old.pulse(w, ch))
        W = _amplitudes(rng, m, (count, 40))
        assert np.array_equal(new.pulse_train(W), old.pulse_train(W))
        _same(new, old)
    if lo < 0.0 < hi and capacity < 32:  # the small stacks did overflow (the drop path ran)
        assert old.stats["drops"] > 0


@pytest.mark.parametrize("lo, hi", RANGES[:3])
@pytest.mark.parametrize("capacity", [4, 32])
def test_apply_bit_identical_to_b60b5c0(lo, hi, capacity, path):
    rng = np.random.default_rng(int(100 * (hi - lo)) + capacity)
    m = _material(rng, lo, hi, 9)
    count, steps = 64, 257
    new, old = ActuatorBank(m, count, capacity=capacity), BaselineBank(m, count, capacity=capacity)
    # random walks, triangles, node inputs, repeats and clipped stretches
    walk = np.cumsum(rng.normal(scale=0.1 * (hi - lo), size=(count, steps)), axis=1)
    tri = np.abs(((np.arange(steps) / 23.0) % 2.0) - 1.0)[None, :] * rng.uniform(lo, hi, size=(count, 1))
    U = np.where(rng.uniform(size=(count, 1)) < 0.5, walk, tri)
    nodes = rng.uniform(size=U.shape) < 0.1
    U[nodes] = rng.choice(m.nodes, size=int(nodes.sum()))
    U[:, 100:110] = U[:, 99:100]
    for part in (U[:, :1], U[:, 1:100], U[:, 100:]):  # split calls change nothing
        part = np.ascontiguousarray(part)
        assert np.array_equal(new.apply(part), old.apply(part))
    _same(new, old)
    assert np.array_equal(new.output, old.output)
