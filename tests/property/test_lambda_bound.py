"""Prop. 4.2 as a property: the gain bound 2 / max(Gamma2+^Q, Gamma1-^Q) separates convergence from growth.

What is checked, for random materials that are positive on Q (random sign outside Q) and have
one strongly peaked row inside Q, so that the actual remnant slope reaches Gamma2+^Q there:

* below the bound, for lambda = f * lambda_bound with f in (0, 1): |e_k| never grows (the
  contraction of Prop. 4.2) over 60 / f pulses; and for f <= 1/2 (no overshoot: 1 - lambda*slope
  >= 0 for every slope in the sector), |e_k| also goes to (numerically) zero. For 1/2 < f < 1
  an overshoot can land in the Preisach dead zone (a pulse below the last maximum changes
  nothing), where e_k stays constant while w_k walks back: |e_k| still never grows, but
  reaching zero can take arbitrarily many pulses, so only the non-growth is asserted there;
* above the bound, lambda = 1.2 * lambda_bound, started inside the peaked row just below the
  fixed point: the slope there equals Gamma2+^Q, so |e_1| = |1 - lambda Gamma| |e_0| > |e_0|.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from remnant import ActuatorBank, Interface, Material
from remnant.preisach import theory as T

pytestmark = pytest.mark.usefixtures("one_numba_thread")


@st.composite
def scenarios(draw):
    n = draw(st.sampled_from([16, 18, 20, 22, 24]))          # on [-1, 1]: 0 is a node
    half = n // 2
    p = draw(st.integers(half + 4, n))                       # alpha2 = node p
    q = draw(st.integers(0, half - 3))                       # beta2 = node q (>= 3 columns in Q)
    peak = draw(st.integers(half + 1, p - 2))                # the peaked row, strictly inside Q
    seed = draw(st.integers(0, 2**32 - 1))
    frac = draw(st.floats(0.05, 0.95))                       # where w0 sits below the fixed point
    return n, p, q, peak, seed, frac


def build(n, p, q, peak, seed):
    rng = np.random.default_rng(seed)
    mu = rng.normal(size=(n, n))                             # any sign outside Q
    rows, cols = np.arange(n // 2, p), np.arange(q, n // 2)
    mu[np.ix_(rows, cols)] = rng.uniform(0.05, 1.0, size=(rows.size, cols.size))
    mu[peak, cols] *= 40.0                                   # strongly peaked row
    mat = Material.from_weights(mu, -1.0, 1.0)
    return mat, mat.nodes[p], mat.nodes[q]


def run(mat, I0, w0, lam, gamma_d, steps):
    bank = ActuatorBank(mat, 1, initial=I0)
    w, errs = w0, []
    for _ in range(steps):
        e = bank.pulse(np.array([w]))[0] - gamma_d
        errs.append(e)
        w = w - lam * e
    return np.abs(errs)


@settings(max_examples=25, deadline=None)
@given(scenarios(), st.floats(0.02, 0.98))
def test_gain_bound_separates_convergence_from_growth(scn, f):
    n, p, q, peak, seed, frac = scn
    mat, a2, b2 = build(n, p, q, peak, seed)
    I0 = Interface([1.0, b2, 0.0]) if b2 > -1.0 else Interface([1.0, -1.0, 0.0])
    rep = T.check_conditions(mat, I0, a2, b2)
    assert rep.ok and rep.sign == 1, rep.failures
    bound = rep.lambda_max
    bounds = rep.bounds
    du = mat.du
    w_star = mat.levels[peak]                                 # fixed point: centre of the peaked row
    gamma_d = ActuatorBank(mat, 1, initial=I0).pulse(np.array([w_star]))[0]
    # the peaked row carries the bound: the slope there is exactly Gamma2+^Q
    assert bounds.gamma2_plus >= bounds.gamma1_minus

    lam = f * bound
    w0 = frac * w_star
    e = run(mat, I0, w0, lam, gamma_d, int(60 / f))          # more pulses for smaller gains
    scale = abs(rep.remnant_range.gamma_max - rep.remnant_range.gamma_min)
    assert np.all(np.diff(e) <= 1e-9 * scale), "|e_k| grew below the bound"
    if f <= 0.5:
        assert e[-1] <= 1e-6 * scale, "no convergence below the bound"

    # above the bound: start 0.2 cells below the fixed point, inside the peaked row
    e_hi = run(mat, I0, w_star - 0.2 * du, 1.2 * bound, gamma_d, 2)
    assert e_hi[1] > 1.3 * e_hi[0], "|e_k| should grow above the bound"
