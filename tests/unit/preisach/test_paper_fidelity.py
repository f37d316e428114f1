"""materials.paper() against the paper's published evidence, number by number, on two grids.

Every published number has its own test: the four constants of Sec. V (within 5 %), each point
e_k, w_k of Fig. 3 as digitised in NOTES-paper.md (remnant.paper.FIG3_*: 25 nm, 30 V), the
sign of mu on Q, and the butterfly of Fig. 1. Each runs on the shipped grid n and on 2n.
"""

import numpy as np
import pytest

from remnant import ActuatorBank
from remnant import materials as M
from remnant.paper import (
    FIG3_E,
    FIG3_E_TOL,
    FIG3_W_HI,
    FIG3_W_LO,
    FIG3_W_TOL,
    PAPER_CONSTANTS,
    PAPER_CONSTANTS_RTOL,
    PaperScenario,
    fig3_amplitudes,
    fig3_misfit,
    run_paper,
)
from remnant.preisach import theory as T

pytestmark = pytest.mark.usefixtures("one_numba_thread")

GRIDS = (M.PAPER_N, 2 * M.PAPER_N)


def paper_trace(material, pulses=20):
    """The paper's fixed-gain law by hand from I0: w_0..w_pulses (the last one not applied), e_0..e_pulses."""
    bank = ActuatorBank(material, 1, initial=M.PAPER_I0)
    e = [float(bank.output[0]) - M.PAPER_GAMMA_D]
    w = [M.PAPER_W0]
    for _ in range(pulses):
        r = float(bank.pulse(np.array([w[-1]]))[0])
        e.append(r - M.PAPER_GAMMA_D)                  # e_{k+1}: the error after pulse k
        w.append(w[-1] - M.PAPER_LAMBDA * e[-1])       # w_{k+1} = w_k - lambda e_{k+1}
    return np.array(w), np.array(e)


@pytest.fixture(scope="module", params=GRIDS, ids=lambda n: f"n={n}")
def grid(request):
    mat = M.paper(request.param)
    b = T.sector_bounds(mat, M.PAPER_ALPHA2, M.PAPER_BETA2)
    rr = T.remnant_range(mat, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2)
    w, e = paper_trace(mat)
    return dict(material=mat, constants={"gamma_2plus": b.gamma2_plus, "gamma_1minus": b.gamma1_minus,
                                         "gamma_max": rr.gamma_max, "gamma_min": rr.gamma_min},
                gamma_I0=rr.gamma_I0, w=w, e=e)


@pytest.mark.parametrize("name", list(PAPER_CONSTANTS))
def test_published_constant_within_5_percent(grid, name):
    assert grid["constants"][name] == pytest.approx(PAPER_CONSTANTS[name], rel=PAPER_CONSTANTS_RTOL)


@pytest.mark.parametrize("k", range(FIG3_E.size))
def test_fig3_error_point(grid, k):
    assert abs(grid["e"][k] - FIG3_E[k]) <= FIG3_E_TOL, (k, grid["e"][k], FIG3_E[k])


@pytest.mark.parametrize("k", range(FIG3_E.size))
def test_fig3_amplitude_point(grid, k):
    lo, hi = FIG3_W_LO[k] - FIG3_W_TOL, FIG3_W_HI[k] + FIG3_W_TOL
    assert lo <= grid["w"][k] <= hi, (k, grid["w"][k], FIG3_W_LO[k], FIG3_W_HI[k])


def test_fig3_misfit_helper_agrees_with_the_points(grid):
    de, dw = fig3_misfit(grid["w"][:-1], grid["e"], M.PAPER_LAMBDA)
    assert np.allclose(de, grid["e"] - FIG3_E)
    assert np.allclose(fig3_amplitudes(grid["w"][:-1], grid["e"], M.PAPER_LAMBDA), grid["w"])
    assert np.abs(de).max() <= FIG3_E_TOL and np.abs(dw).max() <= FIG3_W_TOL


def test_mu_is_non_negative_on_q_and_the_conditions_hold(grid):
    mat = grid["material"]
    rep = T.check_conditions(mat, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2,
                             gamma_d=M.PAPER_GAMMA_D, w0=M.PAPER_W0, gain=M.PAPER_LAMBDA)
    assert rep.ok, rep.failures
    assert rep.sign == 1
    q = mat.mu[np.ix_((mat.levels > 0), (mat.levels > -850) & (mat.levels < 0))]
    assert q.min() >= 0.0
    assert (mat.mu < 0).any()        # a butterfly: negative weights outside Q
    assert grid["constants"]["gamma_min"] <= grid["gamma_I0"]   # the strip [-850, -800) holds no negative weight


def test_major_loop_is_a_butterfly_like_fig1(grid):
    """Fig. 1, as NOTES-paper.md reads it: about -230 nm near -900 V, about 980 nm at +1400 V, a second
    lobe up to about 350 nm near -1300 V, branches crossing near (-350 V, 180 nm). The figure gives
    these only roughly: 50 nm and 150 V."""
    mat = grid["material"]
    x, yd, ya = mat.major_loop()
    inner = x > x[0] + 1e-9      # the lowest cell holds the offset-like corner relays
    assert yd[-1] == pytest.approx(980, abs=50)
    k = np.argmin(np.where(inner & (x < 0), yd, np.inf))
    assert yd[k] == pytest.approx(-230, abs=50) and x[k] == pytest.approx(-900, abs=150)
    lobe = inner & (x <= -1000)
    j = np.argmax(np.where(lobe, yd, -np.inf))
    assert yd[j] == pytest.approx(350, abs=50) and x[j] == pytest.approx(-1300, abs=150)
    assert ya[inner].min() >= -230 - 50   # the loop stays above about -230 nm
    d = yd - ya
    c = np.flatnonzero((x >= -800) & (x < 0) & (np.sign(d) != np.sign(np.roll(d, -1))))
    assert c.size == 1
    assert x[c[0]] == pytest.approx(-350, abs=150) and yd[c[0]] == pytest.approx(180, abs=50)
    # both branches are non-monotone (the butterfly's two minima)
    for y in (yd[inner], ya[inner]):
        assert (np.diff(y) > 1e-9).any() and (np.diff(y) < -1e-9).any()


@pytest.mark.parametrize("w", [0.35, 1.0, 5.0])
def test_small_pulse_barely_moves_the_remnant(grid, w):
    """Fig. 3's remnant curve from I0 is gentle: 27 nm over the first 500 V and about 0.2 nm/V at most
    below 700 V, so a pulse of w V from I0 may move the remnant by at most 0.2 w nm (the old origin
    ridge moved it by 2.4 nm at 0.35 V and 6.8 nm at 1 V)."""
    bank = ActuatorBank(grid["material"], 1, initial=M.PAPER_I0)
    g0 = float(bank.output[0])
    d = float(bank.pulse(np.array([w]))[0]) - g0
    assert 0.0 <= d <= 0.2 * w


def test_gamma_features_sit_above_the_trace(grid):
    """The steep rows behind Gamma_2+^Q lie above every amplitude of Fig. 3; below them the remnant
    slope 2 int mu d beta stays near Fig. 3's steepest stretch (about 1 nm/V)."""
    mat = grid["material"]
    q = (mat.levels > -850) & (mat.levels < 0)
    rows = 2.0 * mat.mu[:, q].sum(axis=1) / mat.du
    alpha = mat.levels
    top = alpha[np.argmax(np.where(alpha > 0, rows, -np.inf))]
    assert top > FIG3_W_HI.max()
    assert rows[(alpha > 0) & (alpha < FIG3_W_HI.max())].max() <= 1.5


def test_the_two_grids_agree():
    a, b = (M.paper(n) for n in GRIDS)
    wa, ea = paper_trace(a)
    wb, eb = paper_trace(b)
    assert np.abs(ea - eb).max() <= 1.0 and np.abs(wa - wb).max() <= 1.0
    for f in (lambda m: T.sector_bounds(m, M.PAPER_ALPHA2, M.PAPER_BETA2).gamma2_plus,
              lambda m: T.sector_bounds(m, M.PAPER_ALPHA2, M.PAPER_BETA2).gamma1_minus,
              lambda m: T.remnant_range(m, M.PAPER_I0, M.PAPER_ALPHA2, M.PAPER_BETA2).gamma_max):
        assert f(a) == pytest.approx(f(b), rel=0.025)


def test_run_paper_is_the_hand_written_recursion():
    res = run_paper(PaperScenario())
    w, e = paper_trace(M.paper())
    assert np.allclose(res.error, e) and np.allclose(res.w, w[:-1])
