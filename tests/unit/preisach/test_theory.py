"""The paper's theory (remnant.preisach.theory) against independent brute-force computations."""

import numpy as np
import pytest
from scipy import integrate

from reference import RelayGrid
from remnant import ActuatorBank, Interface, Material
from remnant.preisach import theory as T

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def brute_bounds(mat, a_hi, b_lo, per_cell=7):
    """Gammas by a double loop over cells, with the free end point sampled finely (nodes included)."""
    x, d = mat.nodes, mat.density
    n = mat.n

    def row_int(i, b1):  # int_{b1}^0 of row i, off-diagonal cells only
        s = 0.0
        for j in range(n):
            if j >= i:
                continue
            lo, hi = max(x[j], b1), min(x[j + 1], 0.0)
            if hi > lo:
                s += d[i, j] * (hi - lo)
        return s

    def col_int(j, a1):  # int_0^{a1} of column j
        s = 0.0
        for i in range(n):
            if i <= j:
                continue
            lo, hi = max(x[i], 0.0), min(x[i + 1], a1)
            if hi > lo:
                s += d[i, j] * (hi - lo)
        return s

    bs = np.unique(np.concatenate([np.linspace(b_lo, 0, per_cell * n + 1), x[(x >= b_lo) & (x <= 0)]]))
    as_ = np.unique(np.concatenate([np.linspace(0, a_hi, per_cell * n + 1), x[(x >= 0) & (x <= a_hi)]]))
    rows = [i for i in range(n) if x[i + 1] > 0 and x[i] < a_hi]
    cols = [j for j in range(n) if x[j + 1] > b_lo and x[j] < 0]
    R = np.array([[row_int(i, b) for b in bs] for i in rows])
    C = np.array([[col_int(j, a) for a in as_] for j in cols])
    return 2 * R.min(), 2 * R.max(), 2 * C.max(), 2 * C.min()


def wavy(a, b):
    return np.sin(3 * a + 1) * np.cos(2 * b) + 0.3 * a - 0.2 * b


@pytest.mark.parametrize("lo, hi, n, box", [
    (-1.0, 1.0, 12, None),
    (-1.0, 1.0, 12, (0.55, -0.62)),       # box edges inside cells
    (-0.93, 1.31, 11, (1.0, -0.4)),       # 0 is not a node
    (-2.0, 1.0, 9, (1.0, -2.0)),          # box = whole range
])
def test_gammas_match_double_loop(lo, hi, n, box):
    mat = Material.from_function(wavy, lo, hi, n)
    b = T.sector_bounds(mat, *(box or (None, None)))
    a_hi, b_lo = box if box else (hi, lo)
    want = brute_bounds(mat, a_hi, b_lo)
    got = (b.gamma1_plus, b.gamma2_plus, b.gamma1_minus, b.gamma2_minus)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert b.gamma1_plus <= 0 <= b.gamma2_plus and b.gamma2_minus <= 0 <= b.gamma1_minus
    assert (b.alpha2, b.beta2) == ((None, None) if box is None else box)
    assert mat.sector_bounds(*(box or (None, None))) == b


def test_gammas_are_density_line_integrals_scipy():
    """A positive smooth density: Gamma_2+ = 2 max_alpha int_{beta2}^0 f d beta (scipy.quad), in output/input."""
    f = lambda a, b: np.exp(-((a - 0.4) ** 2 + (b + 0.3) ** 2) / 0.08) + 0.1  # noqa: E731
    lo, hi, n = -1.0, 1.0, 200
    mat = Material.from_function(f, lo, hi, n)
    a2, b2 = 0.8, -0.6
    bd = T.sector_bounds(mat, a2, b2)
    alphas = mat.levels[(mat.levels > 0) & (mat.levels < a2)]
    rows = [integrate.quad(lambda b, a=a: f(a, b), b2, 0.0)[0] for a in alphas]
    betas = mat.levels[(mat.levels < 0) & (mat.levels > b2)]
    cols = [integrate.quad(lambda a, b=b: f(a, b), 0.0, a2)[0] for b in betas]
    assert bd.gamma2_plus == pytest.approx(2 * max(rows), rel=2e-3)
    assert bd.gamma1_minus == pytest.approx(2 * max(cols), rel=2e-3)
    assert bd.gamma1_plus == 0.0 and bd.gamma2_minus == 0.0
    # units: a uniform density d on a grid of width du gives row integral d * length, whatever n is
    for nn in (20, 40):
        m1 = Material.from_function(lambda a, b: np.full_like(a, 0.5), -1.0, 1.0, nn)
        assert T.sector_bounds(m1, 1.0, -0.5).gamma2_plus == pytest.approx(2 * 0.5 * 0.5)
        assert T.sector_bounds(m1, 1.0, -0.5).gamma1_minus == pytest.approx(2 * 0.5 * 1.0)


def relay_remnant(mat, history):
    g = RelayGrid.of_material(mat)
    g.run(history)
    return g.step(0.0)


def test_remnant_range_matches_relay_grid():
    rng = np.random.default_rng(5)
    mat = Material.from_weights(rng.normal(size=(20, 20)) + 0.3, -1.0, 1.0)
    I0 = Interface([1.0, -0.4, 0.0])   # all on nodes (du = 0.1)
    rr = T.remnant_range(mat, I0, 0.8, -0.5)
    assert rr.gamma_I0 == pytest.approx(relay_remnant(mat, [1.0, -0.4, 0.0]), abs=1e-9)
    assert rr.gamma_max == pytest.approx(relay_remnant(mat, [1.0, -0.4, 0.0, 0.8, 0.0]), abs=1e-9)
    assert rr.gamma_min == pytest.approx(relay_remnant(mat, [1.0, -0.4, 0.0, -0.5, 0.0]), abs=1e-9)


def test_lemma_4_1_extremes_for_positive_q():
    mat = Material.from_function(lambda a, b: 1.0 + np.sin(5 * a) ** 2 - 0.0 * b, -1.0, 1.0, 24)
    I0 = Interface([1.0, -0.5, 0.0])
    rr = T.remnant_range(mat, I0, 1.0, -0.5)
    bank = ActuatorBank(mat, 41, initial=I0)
    g = bank.pulse(np.linspace(-0.5, 1.0, 41))
    assert rr.gamma_max == pytest.approx(g.max()) and rr.gamma_min == pytest.approx(g.min())
    assert rr.gamma_min <= rr.gamma_I0 <= rr.gamma_max and 0.0 in T.RemnantRange(-1, 1, 0)


def test_lambda_bound_and_signs():
    pos = Material.from_function(lambda a, b: 1.0 + a - b, -1.0, 1.0, 10)
    b = T.sector_bounds(pos, 1.0, -1.0)
    assert T.lambda_bound(b) == pytest.approx(2 / max(b.gamma2_plus, b.gamma1_minus))
    neg = Material.from_weights(-pos.mu, -1.0, 1.0)
    bn = T.sector_bounds(neg, 1.0, -1.0)
    assert bn.gamma2_plus == 0.0 and bn.gamma1_minus == 0.0
    assert T.lambda_bound(bn) == pytest.approx(2 / max(abs(bn.gamma2_minus), abs(bn.gamma1_plus)))
    assert T.lambda_bound(bn) == pytest.approx(T.lambda_bound(b))
    mixed = Material.from_function(wavy, -1.0, 1.0, 12)
    with pytest.raises(ValueError, match="sign-indefinite"):
        T.lambda_bound(T.sector_bounds(mixed))
    with pytest.raises(ValueError, match="SectorBounds"):
        T.lambda_bound((1, 2, 3, 4))
    with pytest.raises(ValueError, match="sign"):
        T.lambda_bound(b, sign=2)


def test_check_conditions_names_failures():
    good = Material.from_function(lambda a, b: 1.0 + 0 * a, -1.0, 1.0, 20)
    rep = T.check_conditions(good, Interface([1.0, -0.5, 0.0]), 1.0, -0.5, gamma_d=0.5, w0=0.3, gain=0.1)
    assert rep.ok and rep.sign == 1 and rep.failures == [] and rep.conditioning == ()
    assert rep.lambda_max == pytest.approx(T.lambda_bound(rep.bounds))

    # a negative cell inside Q is named by its alpha and beta
    mu = np.array(good.mu)
    mu[14, 7] = -0.5        # alpha cell centre 0.45, beta cell centre -0.25
    bad = Material.from_weights(mu, -1.0, 1.0)
    rep = T.check_conditions(bad, Interface([1.0, -0.5, 0.0]), 1.0, -0.5)
    assert not rep.ok and rep.sign == 0
    assert any("mu < 0 on Q at alpha=0.45, beta=-0.25" in f for f in rep.failures)

    # I0 with a vertex inside {alpha > alpha2, beta2 < beta <= 0}: a pulse to beta2 fixes it
    rep = T.check_conditions(good, Interface([0.9, -0.2, 0.0]), 0.6, -0.5)
    assert not rep.ok and rep.sign == 1
    assert any("vertex at (alpha=0.9, beta=-0.2) inside {alpha > 0.6, -0.5 < beta <= 0}" in f for f in rep.failures)
    assert rep.conditioning == (-0.5,)
    fix = T.conditioning_pulse(good, Interface([0.9, -0.2, 0.0]), 0.6, -0.5)
    assert fix.amplitudes == (-0.5,) and fix.interface == Interface([0.9, -0.5, 0.0])
    assert T.check_conditions(good, fix.interface, 0.6, -0.5).ok

    # I0 inside {beta < beta2, 0 <= alpha < alpha2}: a pulse to alpha2 fixes it
    I0 = Interface([-0.8, 0.3, 0.0], start="positive")
    rep = T.check_conditions(good, I0, 0.6, -0.5)
    assert any("inside {beta < -0.5, 0 <= alpha < 0.6}" in f for f in rep.failures) and rep.conditioning == (0.6,)
    fix = T.conditioning_pulse(good, I0, 0.6, -0.5)
    assert T.check_conditions(good, fix.interface, 0.6, -0.5).ok

    # not in I_gamma; Prop. 4.2 extras
    rep = T.check_conditions(good, Interface([1.0, -0.5, 0.2]), 1.0, -0.5)
    assert any("not in I_gamma" in f for f in rep.failures) and rep.remnant_range is None
    rep = T.check_conditions(good, Interface([1.0, -0.5, 0.0]), 1.0, -0.5, gamma_d=1e9, w0=-0.9, gain=10.0)
    text = " | ".join(rep.failures)
    assert "gamma_d" in text and "w0 = -0.9" in text and "gain = 10" in text

    # a negative Q: sign -1
    rep = T.check_conditions(Material.from_weights(-good.mu, -1, 1), Interface([1.0, -0.5, 0.0]), 1.0, -0.5)
    assert rep.sign == -1 and rep.ok


def test_conditioning_matches_engine():
    rng = np.random.default_rng(2)
    mat = Material.from_weights(rng.normal(size=(16, 16)), -1.0, 1.0)
    I0 = Interface([1.0, -0.75, 0.5, -0.25, 0.0])
    after = T.interface_after_pulses(mat, I0, [0.625, -0.5, 0.25])
    bank = ActuatorBank(mat, 1, initial=I0)
    for w in (0.625, -0.5, 0.25):
        bank.pulse(np.array([w]))
    assert ActuatorBank(mat, 1, initial=after).output[0] == pytest.approx(bank.output[0], abs=1e-12)
    assert after == Interface([1.0, -0.75, 0.625, -0.5, 0.25, 0.0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha2=0.5), "both"),
    (dict(alpha2=-0.1, beta2=-0.5), "alpha2 must be > 0"),
    (dict(alpha2=0.5, beta2=0.1), "beta2 must be < 0"),
    (dict(alpha2=1.5, beta2=-0.5), "exceeds the material's u_max"),
    (dict(alpha2=0.5, beta2=-1.5), "below the material's u_min"),
    (dict(alpha2=float("nan"), beta2=-0.5), "finite"),
])
def test_bad_boxes_raise(kwargs, match):
    mat = Material.from_function(wavy, -1.0, 1.0, 8)
    with pytest.raises(ValueError, match=match):
        T.sector_bounds(mat, **kwargs)


def test_bad_inputs_raise():
    mat = Material.from_function(wavy, -1.0, 1.0, 8)
    with pytest.raises(ValueError, match="must contain 0"):
        T.sector_bounds(Material.from_function(wavy, 0.1, 1.0, 8))
    with pytest.raises(ValueError, match="Interface"):
        T.remnant_range(mat, [1, -0.5, 0], 0.5, -0.5)
    with pytest.raises(ValueError, match="zero input"):
        T.remnant_range(mat, Interface([1.0, -0.5]), 0.5, -0.5)
    with pytest.raises(ValueError, match="not a valid interface"):
        T.check_conditions(mat, Interface([0.5, -0.5, 0.8, 0.0]), 0.5, -0.5)
    with pytest.raises(ValueError, match="Material"):
        T.sector_bounds("paper")
