"""The material library: classical, butterfly, and the calibrated paper() material."""

import numpy as np
import pytest

import remnant
from remnant import materials as M

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def branches(mat):
    """Descending and ascending branches of the major loop at the nodes."""
    return mat.major_loop()[1:]


def test_exported():
    assert remnant.materials is M and M.PAPER_I0 == remnant.Interface([1400, -800, 0])
    assert (M.PAPER_ALPHA2, M.PAPER_BETA2) == (1400.0, -850.0)


# the paper material against the published numbers: test_paper_fidelity.py


def test_paper_nodes_and_density_parts():
    m = M.paper()
    for v in (0.0, -800.0, -850.0):
        assert np.isclose(m.nodes, v).any()
    # A is the row integral of the Q' part: int_{-800}^0 mu(alpha, beta) d beta = A(alpha)
    beta = np.linspace(-800, 0, 16001)
    for alpha in (100.0, 700.0, 1100.0, 1390.0):
        row = M.paper_density(alpha, beta)
        integral = float(np.sum(0.5 * (row[1:] + row[:-1]) * np.diff(beta)))
        assert integral == pytest.approx(float(M.paper_row_integral(alpha)), rel=1e-3)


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


def test_shipped_tables_are_re_exported():
    from remnant.preisach import shipped

    assert M.pnzt is shipped.pnzt
