"""Hypothesis properties of the engine: the Preisach memory rules and API invariants."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from reference import RelayGrid
from remnant import ActuatorBank, Material

N = 9
SETTINGS = settings(max_examples=40, deadline=None)


@st.composite
def materials(draw, signed=None):
    seed = draw(st.integers(0, 2**32 - 1))
    signed = draw(st.booleans()) if signed is None else signed
    rng = np.random.default_rng(seed)
    mu = rng.normal(size=(N, N)) if signed else rng.exponential(size=(N, N))
    return Material.from_weights(mu, -1.0, 1.0)


def node_inputs(min_size=1, max_size=60):
    nodes = np.linspace(-1.0, 1.0, N + 1)
    return st.lists(st.sampled_from(list(nodes)), min_size=min_size, max_size=max_size)


def reals(min_size=1, max_size=40):
    return st.lists(st.floats(-1.2, 1.2, allow_nan=False), min_size=min_size, max_size=max_size)


@SETTINGS
@given(materials(), node_inputs(), st.sampled_from(["negative", "positive"]))
def test_exact_against_brute_force_relays(m, seq, initial):
    y = ActuatorBank(m, 1, initial=initial, capacity=N + 4).apply(np.array([seq]))[0]
    ref = RelayGrid.of_material(m, initial).run(seq)
    scale = max(np.abs(ref).max(), 1e-12)
    assert np.max(np.abs(y - ref)) <= 1e-9 * scale


@SETTINGS
@given(materials(), reals(), st.lists(st.floats(-0.9, 0.9), min_size=1, max_size=8), reals(max_size=20))
def test_wiping_out(m, history, inner, future):
    """Excursions inside (b, M] are wiped out by reaching M: later outputs forget them."""
    b = min(history[-1], 0.9)
    top = max(inner + [b]) + 0.05
    top = min(top, 1.0)
    inner = [b + (x - b) * 0.0 if x <= b else x for x in inner]
    inner = [min(max(x, b), top) for x in inner]
    with_loops = np.array([history + [b] + inner + [top] + future])
    without = np.array([history + [b, top] + future])
    ya = ActuatorBank(m, 1).apply(with_loops)[0]
    yb = ActuatorBank(m, 1).apply(without)[0]
    k = len(future) + 1
    np.testing.assert_allclose(ya[-k:], yb[-k:], atol=1e-9)


@SETTINGS
@given(materials(), reals(), st.floats(0.0, 1.0), st.floats(-1.0, 0.0),
       st.lists(st.floats(0.0, 1.0), min_size=1, max_size=10))
def test_return_point_memory(m, history, hi, lo, fractions):
    """After M -> m, any inner excursion that comes back to M returns to the output at M."""
    M, mn = max(hi, lo), min(hi, lo)
    c = max(-1.0, mn - 0.1)  # M is reached rising from c < mn, so M is a maximum turning point
    inner = [mn + f * (M - mn) for f in fractions]
    seq = np.array([history + [c, M, mn] + inner + [M]])
    y = ActuatorBank(m, 1).apply(seq)[0]
    at_first_M = y[len(history) + 1]
    # the output at M after the inner loops equals the output the branch from mn reaches at M
    branch = ActuatorBank(m, 1).apply(np.array([history + [c, M, mn, M]]))[0][-1]
    np.testing.assert_allclose(y[-1], branch, atol=1e-9)
    # and closing the major loop M -> mn -> M returns to the first M exactly (wiping both)
    np.testing.assert_allclose(y[-1], at_first_M, atol=1e-9)


@SETTINGS
@given(materials(), reals(max_size=15), st.lists(st.floats(-1.1, 1.1), min_size=1, max_size=10),
       st.integers(2, 12))
def test_pulse_equals_sampled_triangle(m, history, amps, half):
    a = ActuatorBank(m, 1)
    a.apply(np.array([history + [0.0]]))
    b = a.copy()
    rem = a.pulse_train(np.array([amps]))[0]
    ramp = np.concatenate([np.arange(1, half + 1) / half, np.arange(half - 1, -1, -1) / half])
    samples = np.concatenate([w * ramp for w in amps])
    y = b.apply(samples[None])[0]
    np.testing.assert_allclose(rem, y[2 * half - 1::2 * half], atol=1e-9)
    np.testing.assert_allclose(a.output, b.output, atol=1e-9)


@SETTINGS
@given(materials(), reals(min_size=2, max_size=60), st.data())
def test_split_apply_changes_nothing(m, seq, data):
    cut = data.draw(st.integers(0, len(seq)))
    whole = ActuatorBank(m, 1).apply(np.array([seq]))
    parts = ActuatorBank(m, 1)
    y1 = parts.apply(np.array([seq[:cut]]))
    y2 = parts.apply(np.array([seq[cut:]]))
    np.testing.assert_array_equal(np.concatenate([y1, y2], axis=1), whole)


@SETTINGS
@given(materials(), reals(), reals())
def test_copy_is_independent(m, first, second):
    a = ActuatorBank(m, 2)
    a.apply(np.array([first, first]))
    b = a.copy()
    out_b = b.output
    a.apply(np.array([second, second]))
    a.gain[:] = 5.0
    np.testing.assert_array_equal(b.output, out_b)
    # and b evolves exactly as a did
    c = b.copy()
    np.testing.assert_array_equal(b.apply(np.array([second, second])),
                                  c.apply(np.array([second, second])))
