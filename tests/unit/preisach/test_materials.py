"""The material library: classical, butterfly, and the calibrated paper() material."""

import numpy as np
import pytest

import remnant
from remnant import ActuatorBank, materials as M
from remnant.preisach import theory as T


pytestmark = pytest.mark.usefixtures("one_numba_thread")


def branches(mat):
    """Descending and ascending branches of the major loop at the nodes."""
    Tb, W = mat.everett, mat.total_weight
    return W - 2.0 * Tb[mat.n, :], -W + 2.0 * Tb[:, 0]


@pytest.fixture(scope="module")
def paper():
    return M.paper()


def test_exported():
    assert remnant.materials is M and M.PAPER_I0 == remnant.Interface([1400, -800, 0])
    assert (M.PAPER_ALPHA2, M.PAPER_BETA2) == (1400.0, -850.0)


def test_paper_meets_the_four_constants(paper):
    b = T.sector_bounds(paper, M.PAPER_ALPHA2, M.PAPER_BETA2)
    rr = T.remnant_range(paper, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    assert b.gamma2_plus == pytest.approx(6.83, rel=0.05)
    assert b.gamma1_minus == pytest.approx(5.50, rel=0.05)
    assert rr.gamma_max == pytest.approx(433.83, rel=0.05)
    assert rr.gamma_min == pytest.approx(-141.96, rel=0.05)
    assert rr.gamma_min < rr.gamma_I0 < rr.gamma_min + 5   # I0 sits just above gamma_min
    for v in (0.0, -800.0, -850.0):
        assert np.isclose(paper.nodes, v).any()


def test_paper_is_positive_on_q_and_meets_the_conditions(paper):
    rep = T.check_conditions(paper, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2,
                             gamma_d=M.PAPER_GAMMA_D, w0=M.PAPER_W0, gain=M.PAPER_LAMBDA)
    assert rep.ok, rep.failures
    assert rep.sign == 1
    q = paper.mu[np.ix_((paper.levels > 0), (paper.levels > -850) & (paper.levels < 0))]
    assert q.min() >= 0.0
    assert (paper.mu < 0).any()        # a butterfly: negative weights outside Q


def test_paper_controller_run(paper):
    bank = ActuatorBank(paper, 1, initial=M.PAPER_I0)
    e = [bank.output[0] - M.PAPER_GAMMA_D]
    w, ws = M.PAPER_W0, []
    for _ in range(20):
        ws.append(w)
        r = bank.pulse(np.array([w]))[0]
        e.append(r - M.PAPER_GAMMA_D)
        w -= M.PAPER_LAMBDA * (r - M.PAPER_GAMMA_D)
    e = np.abs(e)
    assert 380 <= e[0] <= 410
    assert np.all(np.diff(e) <= 1e-9)
    assert e[-1] <= 2.0
    assert ws[-1] == pytest.approx(1130, abs=30)


def test_paper_major_loop_is_the_papers_butterfly(paper):
    yd, ya = branches(paper)
    x = paper.nodes
    inner = x > x[0] + 1e-9      # the lowest cell holds the offset-like corner relays
    assert paper.total_weight == pytest.approx(980, rel=0.05)
    k = np.argmin(np.where(inner, yd, np.inf))
    assert yd[k] == pytest.approx(-230, abs=25) and -1100 <= x[k] <= -850
    assert ya[inner].min() >= -250
    lobe = inner & (x <= -1000)
    assert yd[lobe].max() == pytest.approx(350, abs=40)
    d = yd - ya
    k = np.flatnonzero((x >= -800) & (x < 0) & (np.sign(d) != np.sign(np.roll(d, -1))))[0]
    assert x[k] == pytest.approx(-350, abs=100) and yd[k] == pytest.approx(180, abs=40)


def test_paper_rejects_bad_n():
    with pytest.raises(ValueError, match="multiple of 56"):
        M.paper(n=100)


def test_butterfly_is_sign_indefinite_and_its_loop_non_monotone():
    m = M.butterfly(u_max=2.0, n=48)
    lower = m.mu[np.tril_indices(m.n)]
    assert (lower > 0).any() and (lower < 0).any()
    yd, ya = branches(m)
    for y in (yd, ya):
        d = np.diff(y)
        assert (d > 1e-9).any() and (d < -1e-9).any()
    # minima near -c (descending) and +c (ascending)
    assert m.nodes[np.argmin(yd)] == pytest.approx(-1.0, abs=0.2)
    assert m.nodes[np.argmin(ya)] == pytest.approx(1.0, abs=0.2)


@pytest.mark.parametrize("kind", ["gaussian", "lorentzian"])
def test_classical_is_positive_with_a_monotone_loop(kind):
    m = M.classical(u_max=3.0, n=40, kind=kind, saturation=2.0)
    assert (m.mu[np.tril_indices(m.n)] > 0).all()
    assert m.total_weight == pytest.approx(2.0)
    yd, ya = branches(m)
    assert (np.diff(yd) >= 0).all() and (np.diff(ya) >= 0).all()
    assert (yd >= ya - 1e-12).all()


@pytest.mark.parametrize("call, match", [
    (lambda: M.classical(kind="cauchy"), "kind"),
    (lambda: M.classical(spread=0), "spread"),
    (lambda: M.butterfly(coercive=1.2), "coercive"),
    (lambda: M.butterfly(positive=0, negative=0), "not both 0"),
])
def test_bad_parameters_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_pnzt_is_re_exported():
    from remnant.preisach import pnzt

    assert M.pnzt is pnzt.pnzt
