"""The sensor's noise: the hashed ziggurat of ``scheduler._normal`` draws an exact standard normal.

Every check is deterministic (the draws are hashes of fixed seeds), with thresholds that a correct
sampler passes by a wide margin and a wrong table or a wrong wedge or tail would not.
"""

import math

import numpy as np
import pytest
from scipy import stats

from remnant.control import scheduler
from remnant.control.scheduler import _ZIG_F, _ZIG_IN, _ZIG_R, _ZIG_X, _normal, _sense_many, _ziggurat

N = 4_000_000


def _draws(seed, slot, n=N):
    """``n`` deviates of one slot, one per channel, through the sensor's own kernel (noise 1, no outliers)."""
    out = np.empty(n)
    _sense_many(seed, slot, np.zeros(n), np.array([1.0, 0.0, 0.0, 0.0, 1.0]), out)
    return out


@pytest.fixture(scope="module")
def draws():
    return np.concatenate([_draws(7, 0), _draws(7, 1), _draws(123, 40)])


def test_layers_have_equal_area_and_the_published_r():
    x, f, r = _ziggurat()
    assert abs(r - 3.442619855899) < 1e-11  # Marsaglia and Tsang (2000)
    v = r * f[1] + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
    assert abs(v - 9.91256303526217e-3) < 1e-12
    assert x[0] * f[1] == pytest.approx(v, rel=1e-14)  # the base's equivalent box
    boxes = x[1:-1] * (f[2:] - f[1:-1])  # box i = 1 .. 127: width x_i, from f(x_i) up to f(x_{i+1})
    np.testing.assert_allclose(boxes, v, rtol=1e-12)
    assert x[-1] == 0.0 and f[-1] == 1.0 and np.all(np.diff(x) < 0.0)
    np.testing.assert_array_equal(_ZIG_X, x)
    np.testing.assert_array_equal(_ZIG_F, f)
    assert _ZIG_R == r and _ZIG_IN.shape == (128,)


def _failed_checks(draws):
    """The names of the distribution checks that ``draws`` fail (5-sigma bounds, p > 1e-3)."""
    n, a = draws.size, np.abs(draws)
    failed = []

    def check(name, ok):
        if not ok:
            failed.append(name)

    check("mean", abs(draws.mean()) < 5.0 / math.sqrt(n))
    check("variance", abs(draws.var() - 1.0) < 5.0 * math.sqrt(2.0 / n))
    check("skewness", abs(stats.skew(draws)) < 5.0 * math.sqrt(6.0 / n))
    check("kurtosis", abs(stats.kurtosis(draws)) < 5.0 * math.sqrt(24.0 / n))
    check("ks", stats.kstest(draws, "norm").pvalue > 1e-3)
    # 400 equiprobable bins: a chi-square test sees a layer or a wedge off by a fraction of a percent
    counts = np.histogram(draws, stats.norm.ppf(np.linspace(0.0, 1.0, 401)))[0]
    check("chi-square", stats.chisquare(counts).pvalue > 1e-3)
    # beyond the fast path: the tail beyond r, its shape P(|x| > t | |x| > r), its symmetry
    tail = a[a > _ZIG_R]
    p = math.erfc(_ZIG_R / math.sqrt(2.0))
    check("tail mass", abs(tail.size - n * p) < 5.0 * math.sqrt(n * p))
    check("tail shape", tail.size > 0 and stats.kstest(
        tail, lambda t: 1.0 - stats.norm.sf(t) / stats.norm.sf(_ZIG_R)).pvalue > 1e-3)
    check("tail sides", abs(np.count_nonzero(draws > _ZIG_R) - np.count_nonzero(draws < -_ZIG_R))
          < 5.0 * math.sqrt(max(tail.size, 1)))
    # the draws below x_127: the top layer has no fast path (every one of its draws goes through the wedge
    # test), so this count checks that test where it decides most
    q = 2.0 * stats.norm.cdf(_ZIG_X[127]) - 1.0
    check("top layer", abs(np.count_nonzero(a < _ZIG_X[127]) - n * q) < 5.0 * math.sqrt(n * q))
    return failed


def test_the_draws_are_standard_normal(draws):
    assert _failed_checks(draws) == []


def test_the_same_numbers_from_python_and_from_the_kernels():
    out = _draws(3, 9, 2000)
    np.testing.assert_array_equal(out, [_normal(3, 9, c) for c in range(2000)])
    assert np.array_equal(_draws(3, 9, 50), _draws(3, 9, 50))
    assert not np.array_equal(_draws(3, 9, 50), _draws(3, 10, 50))


M1, M2, M3 = (np.uint64(m) for m in (scheduler.NOISE_M1, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB))


def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * M2
    z = (z ^ (z >> np.uint64(27))) * M3
    return z ^ (z >> np.uint64(31))


def _reference(seed, slot, n, wedges=True):
    """The ziggurat in NumPy, from the same hashes: the fast path on arrays, the rest draw by draw.

    ``wedges=False`` is the classic bug: a draw of a layer outside the next box up taken as it is.
    """
    with np.errstate(over="ignore"):
        h = _mix(np.uint64(seed) * M1 + np.uint64(slot) * M2 + np.arange(n, dtype=np.uint64) + M1)
        i = (h & np.uint64(127)).astype(np.int64)
        u = ((h >> np.uint64(12)).astype(np.float64) - 2.0**51 + 0.5) / 2.0**51
        out = u * _ZIG_X[i]
        if not wedges:
            return out
        for c in np.flatnonzero(np.abs(u) >= _ZIG_IN[i]):
            hc, ic, uc = np.array([h[c]]), i[c], u[c]
            while True:
                hc = _mix(hc + M1)
                if ic == 0:
                    while True:
                        a = -math.log((float(hc[0] >> np.uint64(12)) + 0.5) / 2.0**52) / _ZIG_R
                        hc = _mix(hc + M1)
                        b = -math.log((float(hc[0] >> np.uint64(12)) + 0.5) / 2.0**52)
                        hc = _mix(hc + M1)
                        if b + b >= a * a:
                            break
                    out[c] = _ZIG_R + a if uc > 0.0 else -(_ZIG_R + a)
                    break
                x = uc * _ZIG_X[ic]
                y = _ZIG_F[ic] + (float(hc[0] >> np.uint64(12)) + 0.5) / 2.0**52 * (_ZIG_F[ic + 1] - _ZIG_F[ic])
                if y < math.exp(-0.5 * x * x):
                    out[c] = x
                    break
                hc = _mix(hc + M1)
                ic = int(hc[0] & np.uint64(127))
                uc = (float(hc[0] >> np.uint64(12)) - 2.0**51 + 0.5) / 2.0**51
                if abs(uc) < _ZIG_IN[ic]:
                    out[c] = uc * _ZIG_X[ic]
                    break
    return out


def test_the_kernel_is_the_reference_and_a_classic_bug_is_seen():
    """The compiled draws equal the NumPy ziggurat's (bit for bit on the fast path, to 1e-13 off it);
    without the wedge test the same checks as above fail."""
    n = 400_000
    got, ref = _draws(11, 5, n), _reference(11, 5, n)
    with np.errstate(over="ignore"):
        h = _mix(np.uint64(11) * M1 + np.uint64(5) * M2 + np.arange(n, dtype=np.uint64) + M1)
    i = (h & np.uint64(127)).astype(np.int64)
    u = ((h >> np.uint64(12)).astype(np.float64) - 2.0**51 + 0.5) / 2.0**51
    fast = np.abs(u) < _ZIG_IN[i]
    # the fast path takes mean(x_{i+1} / x_i) = 97.2 % of draws; the rest go to _normal_edge
    assert abs(fast.mean() - _ZIG_IN.mean()) < 5.0 * math.sqrt(0.03 / n)
    np.testing.assert_array_equal(got[fast], ref[fast])
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=0.0)
    assert set(_failed_checks(_reference(7, 0, N, wedges=False))) >= {"ks", "chi-square", "tail shape"}
