import numpy as np
import pytest

from remnant import Material
from remnant.preisach.material import everett_table


def brute_everett(mu, p, q):
    """Weight of cells with q <= j <= i < p, by a double loop."""
    total = 0.0
    for i in range(mu.shape[0]):
        for j in range(i + 1):
            if q <= j and i < p:
                total += mu[i, j]
    return total


def test_everett_table_matches_double_loop():
    rng = np.random.default_rng(3)
    mu = np.tril(rng.normal(size=(7, 7)))
    T = everett_table(mu)
    for p in range(8):
        for q in range(8):
            want = brute_everett(mu, p, q) if p > q else -brute_everett(mu, q, p) if p < q else 0.0
            assert T[p, q] == pytest.approx(want, abs=1e-12)


def test_upper_triangle_is_ignored_and_totals():
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(5, 5))
    m = Material.from_weights(mu, -2.0, 3.0)
    assert np.all(np.triu(m.mu, 1) == 0)
    assert m.total_weight == pytest.approx(np.tril(mu).sum())
    assert m.n == 5 and m.du == pytest.approx(1.0)
    np.testing.assert_allclose(m.nodes, [-2, -1, 0, 1, 2, 3])
    np.testing.assert_allclose(m.levels, [-1.5, -0.5, 0.5, 1.5, 2.5])


def test_everett_is_continuous_and_zero_on_diagonal():
    rng = np.random.default_rng(1)
    m = Material.from_weights(rng.normal(size=(6, 6)), 0.0, 6.0)
    x = np.linspace(0, 6, 301)
    np.testing.assert_allclose(m.everett_at(x, x), 0.0, atol=1e-12)
    # continuity in a across a node, with b fixed
    e_lo = m.everett_at(3.0 - 1e-9, 1.3)
    e_hi = m.everett_at(3.0 + 1e-9, 1.3)
    assert abs(e_hi - e_lo) < 1e-7


def test_from_function_matches_density():
    m = Material.from_function(lambda a, b: np.ones_like(a), -1.0, 1.0, 10)
    # a constant unit density over the half square of side 2 weighs 2
    assert m.total_weight == pytest.approx(2.0)
    assert m.density[5, 2] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "mu, lo, hi, match",
    [
        (np.zeros((3, 4)), 0, 1, "square"),
        (np.zeros((1, 1)), 0, 1, "n >= 2"),
        (np.array([[1.0, 0], [np.nan, 1.0]]), 0, 1, r"mu\[1, 0\] is nan"),
        (np.zeros((3, 3)), 1, 1, "below u_max"),
        (np.zeros((3, 3)), 0, np.inf, "finite"),
        (np.zeros((3, 3), dtype=complex), 0, 1, "real numbers"),
    ],
)
def test_from_weights_rejects_bad_input(mu, lo, hi, match):
    with pytest.raises(ValueError, match=match):
        Material.from_weights(mu, lo, hi)


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    m = Material.from_weights(rng.normal(size=(4, 4)), -1.0, 1.0, name="x")
    path = m.save(tmp_path / "m.npz")
    back = Material.load(path)
    np.testing.assert_array_equal(back.mu, m.mu)
    assert (back.u_min, back.u_max, back.name) == (-1.0, 1.0, "x")
    with pytest.raises(ValueError, match="does not exist"):
        Material.load(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="is not a .npz archive"):
        Material.load(tmp_path / "bad.npz")
    import zipfile
    with zipfile.ZipFile(tmp_path / "odd.npz", "w") as z:  # a zip, but its member is not an array
        z.writestr("mu.npy", b"not an array")
    with pytest.raises(ValueError, match="is not a remnant material file"):
        Material.load(tmp_path / "odd.npz")
