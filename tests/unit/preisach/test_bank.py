import numpy as np
import pytest

from reference import RelayGrid
from remnant import ActuatorBank, BankState, Interface, Material


def random_material(rng, n=10, signed=True, lo=-1.0, hi=1.0):
    mu = rng.normal(size=(n, n)) if signed else rng.uniform(0.0, 1.0, size=(n, n))
    return Material.from_weights(mu, lo, hi)


def relative(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("initial", ["negative", "positive"])
def test_apply_equals_relay_reference_at_nodes(signed, initial):
    rng = np.random.default_rng(10 + signed)
    m = random_material(rng, n=11, signed=signed)
    U = rng.choice(m.nodes, size=(4, 400))
    bank = ActuatorBank(m, 4, initial=initial, capacity=m.n + 4)
    Y = bank.apply(U)
    for i in range(4):
        ref = RelayGrid.of_material(m, initial).run(U[i])
        assert relative(Y[i], ref) < 1e-9
    assert bank.stats["drops"] == 0


def test_between_nodes_equals_refined_relay_model():
    rng = np.random.default_rng(5)
    m = random_material(rng, n=7)
    r = 4
    fine = m.u_min + np.arange(m.n * r + 1) * m.du / r
    U = rng.choice(fine, size=(3, 300))
    Y = ActuatorBank(m, 3, capacity=m.n * r + 4).apply(U)
    for i in range(3):
        assert relative(Y[i], RelayGrid.refined(m, r).run(U[i])) < 1e-9


def test_pulse_train_equals_relay_reference():
    rng = np.random.default_rng(6)
    m = random_material(rng, n=12, lo=-3.0, hi=3.0)
    W = rng.choice(m.nodes, size=(3, 40))
    bank = ActuatorBank(m, 3, capacity=m.n + 4)
    R = bank.pulse_train(W)
    for i in range(3):
        grid = RelayGrid.of_material(m)
        want = [grid.run([0.0, w, 0.0])[-1] for w in W[i]]
        assert relative(R[i], np.array(want)) < 1e-9


def test_saturated_outputs_and_clipping():
    rng = np.random.default_rng(7)
    m = random_material(rng)
    neg = ActuatorBank(m, 2)
    assert neg.output == pytest.approx([-m.total_weight] * 2)
    pos = ActuatorBank(m, 2, initial="positive")
    assert pos.output == pytest.approx([m.total_weight] * 2)
    # beyond the range saturates exactly like the bound
    a, b = ActuatorBank(m, 1), ActuatorBank(m, 1)
    ya = a.apply([[5.0, -0.3, 9.0, -7.0, 0.2]])
    yb = b.apply([[1.0, -0.3, 1.0, -1.0, 0.2]])
    np.testing.assert_array_equal(ya, yb)


def test_interface_equals_its_history():
    rng = np.random.default_rng(8)
    m = random_material(rng, n=14, lo=-1400, hi=1400)
    I0 = Interface([1400, -800, 0])
    a = ActuatorBank(m, 2, initial=I0)
    b = ActuatorBank(m, 2)
    b.apply(np.tile([[1400.0, -800.0, 0.0]], (2, 1)))
    np.testing.assert_allclose(a.output, b.output, rtol=0, atol=1e-9)
    w = np.array([300.0, -500.0])
    np.testing.assert_allclose(a.pulse(w), b.pulse(w), atol=1e-9)


def test_one_interface_per_actuator():
    rng = np.random.default_rng(9)
    m = random_material(rng)
    itfs = [Interface([0.5]), Interface([0.9, -0.2]), Interface([-0.4], start="positive")]
    bank = ActuatorBank(m, 3, initial=itfs)
    for k, itf in enumerate(itfs):
        single = ActuatorBank(m, 1, initial=itf)
        assert bank.output[k] == pytest.approx(single.output[0], abs=1e-12)


@pytest.mark.parametrize(
    "extrema, start, match",
    [
        ([0.5, 0.7], "negative", r"extrema\[1\] = 0.7 must fall"),
        ([0.5, -0.5, 0.8], "negative", "exceeds the earlier maximum"),
        ([0.5, -0.5, 0.2, -0.7], "negative", "below the earlier minimum"),
        ([2.0], "negative", "outside the input range"),
        ([np.nan], "negative", "finite"),
        ([1.0], "positive", "must fall below"),
    ],
)
def test_invalid_interfaces_are_named(extrema, start, match):
    rng = np.random.default_rng(0)
    m = random_material(rng)
    with pytest.raises(ValueError, match=match):
        ActuatorBank(m, 2, initial=Interface(extrema, start=start))


def test_bad_inputs_name_actuator_and_sample_and_leave_state():
    rng = np.random.default_rng(11)
    m = random_material(rng)
    bank = ActuatorBank(m, 3)
    bank.apply(rng.uniform(-1, 1, size=(3, 20)))
    before = bank.state.copy()
    U = rng.uniform(-1, 1, size=(3, 10))
    U[2, 7] = np.nan
    with pytest.raises(ValueError, match="actuator 2, sample 7"):
        bank.apply(U)
    U[2, 7] = np.inf
    with pytest.raises(ValueError, match="inf at actuator 2, sample 7"):
        bank.apply(U)
    with pytest.raises(ValueError, match="shape"):
        bank.apply(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="real numbers"):
        bank.apply(np.zeros((3, 5), dtype=complex))
    with pytest.raises(ValueError, match="out must be"):
        bank.apply(np.zeros((3, 5)), out=np.zeros((3, 5), dtype=np.float32))
    with pytest.raises(ValueError, match="actuator 1"):
        bank.pulse([0.1, np.nan, 0.2])
    with pytest.raises(ValueError, match="distinct"):
        bank.pulse([0.1, 0.2], channels=[1, 1])
    with pytest.raises(ValueError, match="out of range"):
        bank.pulse([0.1], channels=[3])
    for name in ("stack", "psum", "depth", "last", "drops"):
        np.testing.assert_array_equal(getattr(bank.state, name), getattr(before, name))


def test_constructor_errors():
    rng = np.random.default_rng(12)
    m = random_material(rng)
    for kwargs, match in [({"count": 0}, "positive integer"), ({"count": 2, "capacity": 3}, ">= 4"),
                          ({"count": 2, "initial": "sideways"}, "initial must be"),
                          ({"count": 2, "gain": [1.0, np.nan]}, "gain holds nan"),
                          ({"count": 2, "initial": [Interface([0.1])]}, "1 interfaces for 2")]:
        with pytest.raises(ValueError, match=match):
            ActuatorBank(m, **kwargs)
    with pytest.raises(ValueError, match="remnant.Material"):
        ActuatorBank("paper", 3)


def test_gain_and_offset():
    rng = np.random.default_rng(13)
    m = random_material(rng)
    U = rng.uniform(-1, 1, size=(2, 30))
    plain = ActuatorBank(m, 2).apply(U)
    spread = ActuatorBank(m, 2, gain=[1.0, 2.0], offset=[0.0, -3.0]).apply(U)
    np.testing.assert_allclose(spread[0], plain[0])
    np.testing.assert_allclose(spread[1], 2.0 * plain[1] - 3.0)


def test_pulse_subset_leaves_others_alone():
    rng = np.random.default_rng(14)
    m = random_material(rng)
    bank = ActuatorBank(m, 5)
    out0 = bank.output
    r = bank.pulse([0.6, -0.4], channels=[3, 1])
    full = ActuatorBank(m, 5).pulse([0, -0.4, 0, 0.6, 0])
    assert r == pytest.approx([full[3], full[1]])
    after = bank.output
    assert after[[0, 2, 4]] == pytest.approx(out0[[0, 2, 4]])


def test_pulse_into_a_given_output_gives_the_same_bits_and_returns_it():
    from remnant.errors import InputError

    rng = np.random.default_rng(16)
    m = random_material(rng)
    W = rng.uniform(-1.2, 1.2, size=(6, 7))
    a, b = ActuatorBank(m, 7), ActuatorBank(m, 7)
    out = np.full(7, np.nan)
    for w in W:
        ref = a.pulse(w)
        got = b.pulse(w, out=out)
        assert got is out and np.array_equal(got, ref)
    assert np.array_equal(a.state.stack, b.state.stack) and np.array_equal(a.state.psum, b.state.psum)
    sub = np.empty(2)
    assert b.pulse([0.3, -0.2], channels=[4, 0], out=sub) is sub
    assert np.array_equal(sub, a.pulse([0.3, -0.2], channels=[4, 0]))
    frozen = np.empty(7)
    frozen.flags.writeable = False
    for bad in (np.empty(6), np.empty(7, dtype=np.float32), np.empty((7, 1)), np.empty(14)[::2], [0.0] * 7, frozen):
        with pytest.raises(InputError, match="out must be"):
            b.pulse(W[0], out=bad)
    with pytest.raises(InputError, match="out must be"):  # one per pulsed channel, not per actuator
        b.pulse([0.3, -0.2], channels=[4, 0], out=np.empty(7))
    with pytest.raises(InputError, match="1-D"):
        b.pulse(W[0].reshape(-1, 1), out=out)


def test_full_stack_drops_innermost_loop_and_counts():
    rng = np.random.default_rng(15)
    m = random_material(rng, n=40, signed=False)
    # a shrinking alternating sequence needs one slot per turning point
    seq = np.array([(-1) ** k * (0.95 - 0.04 * k) for k in range(20)])
    small = ActuatorBank(m, 1, capacity=6)
    big = ActuatorBank(m, 1, capacity=64)
    ys, yb = small.apply(seq[None]), big.apply(seq[None])
    assert small.stats["drops"] > 0 and big.stats["drops"] == 0
    assert small.stats["max_depth"] <= 5
    # early samples (before the stack filled) agree; later ones differ only a little
    np.testing.assert_allclose(ys[0, :5], yb[0, :5], atol=1e-12)
    assert np.all(np.isfinite(ys))
    # sweeping to saturation wipes everything: both agree again exactly
    np.testing.assert_allclose(small.apply([[1.0]]), big.apply([[1.0]]), atol=1e-12)


def test_state_round_trip_and_bytes():
    rng = np.random.default_rng(16)
    m = random_material(rng)
    bank = ActuatorBank(m, 4, gain=[1, 2, 3, 4])
    bank.apply(rng.uniform(-1, 1, size=(4, 50)))
    st = bank.state.copy()
    clone = ActuatorBank.from_state(m, st, gain=bank.gain, offset=bank.offset)
    U = rng.uniform(-1, 1, size=(4, 50))
    np.testing.assert_array_equal(bank.apply(U), clone.apply(U))
    assert isinstance(st, BankState) and st.nbytes_per_actuator > 0
    bad = st.copy()
    bad.depth[0] = 99
    with pytest.raises(ValueError, match="depth"):
        ActuatorBank.from_state(m, bad)
