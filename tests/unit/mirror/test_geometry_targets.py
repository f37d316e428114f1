"""Layouts, Zernike modes, influence functions, bounded remnant targets and target parsing."""

import numpy as np
import pytest

from remnant.mirror import zernike
from remnant.mirror.geometry import make_layout
from remnant.mirror.influence import gaussian_influence, gaussian_sigma
from remnant.mirror.targets import parse_target, pixel_grid, solve_remnants

# -- layouts --------------------------------------------------------------------------------


def _pairs(layout):
    rows, cols = layout.neighbours()
    return set(zip(rows.tolist(), cols.tolist(), strict=True))


def test_square_layout_counts_and_neighbours():
    lay = make_layout("square", 6, 4, 1.5)
    assert lay.count == 24 and lay.segments == 1
    assert np.all(lay.segment_of == 0)
    # centred on the origin, on a 1.5 mm pitch
    np.testing.assert_allclose(lay.positions_mm.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.unique(np.round(lay.positions_mm[:, 0], 9)), (np.arange(6) - 2.5) * 1.5)
    np.testing.assert_allclose(np.unique(np.round(lay.positions_mm[:, 1], 9)), (np.arange(4) - 1.5) * 1.5)
    pairs = _pairs(lay)
    # 4-neighbours of a 6 x 4 grid: 4 * 5 horizontal + 3 * 6 vertical pairs, both directions
    assert len(pairs) == 2 * (4 * 5 + 3 * 6)
    for i, j in pairs:
        assert (j, i) in pairs and i != j
        assert np.isclose(np.hypot(*(lay.positions_mm[i] - lay.positions_mm[j])), 1.5)


def test_hex_layout_counts_and_neighbours():
    nx, ny = 6, 6
    lay = make_layout("hex", nx, ny, 1.0)
    assert lay.count == nx * ny
    pairs = _pairs(lay)
    # rows are offset by half a pitch and sqrt(3)/2 apart: 6 equal neighbours inside
    assert len(pairs) == 2 * (ny * (nx - 1) + (ny - 1) * (2 * nx - 1))
    d = [np.hypot(*(lay.positions_mm[i] - lay.positions_mm[j])) for i, j in pairs]
    np.testing.assert_allclose(d, 1.0, atol=1e-9)
    deg = np.bincount(lay.neighbours()[0], minlength=lay.count)
    assert deg.max() == 6
    dy = np.diff(np.unique(np.round(lay.positions_mm[:, 1], 9)))
    np.testing.assert_allclose(dy, np.sqrt(3) / 2)


@pytest.mark.parametrize("kind", ["square", "hex"])
def test_aperture_cut(kind):
    full = make_layout(kind, 8, 8, 1.0)
    r = 2.6
    cut = make_layout(kind, 8, 8, 1.0, aperture_radius_mm=r)
    inside = np.hypot(full.positions_mm[:, 0], full.positions_mm[:, 1]) <= r
    assert cut.count == int(inside.sum()) < full.count
    assert np.all(np.hypot(cut.positions_mm[:, 0], cut.positions_mm[:, 1]) <= r + 1e-9)
    assert cut.aperture_radius_mm == r
    with pytest.raises(ValueError, match="holds no actuator"):
        make_layout(kind, 8, 8, 1.0, aperture_radius_mm=0.1)


def test_segments_keep_their_channels_and_neighbours_stay_inside():
    one = make_layout("square", 5, 4, 1.0, aperture_radius_mm=2.3)
    lay = make_layout("square", 5, 4, 1.0, aperture_radius_mm=2.3, segments=(3, 2))
    G = 6
    assert lay.segments == G and lay.count == G * one.count
    counts = np.bincount(lay.segment_of, minlength=G)
    assert np.all(counts == one.count)
    for g in range(G):
        sel = lay.segment_of == g
        # the same actuator pattern, shifted to the segment's centre
        np.testing.assert_allclose(lay.positions_mm[sel] - lay.segment_centres_mm[g], one.positions_mm, atol=1e-12)
        np.testing.assert_array_equal(lay.grid[sel], one.grid)
        # every actuator is nearest its own segment's centre
        d = np.linalg.norm(lay.positions_mm[sel, None, :] - lay.segment_centres_mm[None], axis=-1)
        assert np.all(np.argmin(d, axis=1) == g)
    rows, cols = lay.neighbours(radius_pitches=10.0)  # would reach across segments without the rule
    assert rows.size > 0
    assert np.all(lay.segment_of[rows] == lay.segment_of[cols])
    # and inside each segment the neighbour graph is the single segment's one
    assert rows.size == G * one.neighbours(radius_pitches=10.0)[0].size


def test_layout_errors():
    with pytest.raises(ValueError, match="geometry.nx"):
        make_layout("square", 0, 3, 1.0)
    with pytest.raises(ValueError, match="geometry.pitch_mm"):
        make_layout("square", 3, 3, 0.0)
    with pytest.raises(ValueError, match="geometry.segments"):
        make_layout("square", 3, 3, 1.0, segments=(0, 1))
    with pytest.raises(ValueError, match="square' or 'hex"):
        make_layout("triangle", 3, 3, 1.0)


# -- Zernike ---------------------------------------------------------------------------------

NOLL = {1: (0, 0), 2: (1, 1), 3: (1, -1), 4: (2, 0), 5: (2, -2), 6: (2, 2), 7: (3, -1), 8: (3, 1),
        9: (3, -3), 10: (3, 3), 11: (4, 0)}


@pytest.mark.parametrize("j", sorted(NOLL))
def test_noll_table(j):
    assert zernike.noll_to_nm(j) == NOLL[j]


def test_noll_covers_every_mode_once():
    seen = [zernike.noll_to_nm(j) for j in range(1, 67)]  # radial orders 0..10
    assert len(set(seen)) == len(seen)
    for n in range(11):
        ms = sorted(m for nn, m in seen if nn == n)
        assert ms == sorted(range(-n, n + 1, 2))


def test_zernike_orthonormal_on_unit_disk():
    # midpoint rule in r (weight r) and uniform in theta: accurate to ~1e-4 here
    nr, nt = 400, 256
    r = (np.arange(nr) + 0.5) / nr
    t = np.arange(nt) * 2 * np.pi / nt
    R, T = np.meshgrid(r, t, indexing="ij")
    w = (R / nr) * (2 * np.pi / nt) / np.pi  # area element over the disk's area
    J = 15
    Z = np.stack([zernike.zernike(j, R, T).ravel() for j in range(1, J + 1)])
    G = (Z * w.ravel()) @ Z.T
    np.testing.assert_allclose(G, np.eye(J), atol=1e-2)


@pytest.mark.parametrize("spec, fragment", [
    ("Z0=10", "unknown Zernike index Z0"),
    ("Z1001=10", "unknown Zernike index Z1001"),
    ("Z4", "cannot read Zernike term 'Z4'"),
    ("Q4=10", "cannot read Zernike term"),
    ("Z=10", "cannot read Zernike term"),
    ("Z4.5=10", "cannot read Zernike term"),
    ("Z4=abc", "amplitude of Z4 must be a number"),
    ("Z4=nan", "must be finite"),
    ("Z4=10,Z7", "cannot read Zernike term 'Z7'"),
    ("", "empty Zernike target"),
    (" , ", "empty Zernike target"),
])
def test_parse_modes_errors(spec, fragment):
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        zernike.parse_modes(spec)


def test_parse_modes_ok():
    assert zernike.parse_modes("Z4=120, z7=-30,Z4=5") == {4: 125.0, 7: -30.0}
    assert zernike.parse_modes("Z1000=1") == {1000: 1.0}


# -- influence --------------------------------------------------------------------------------


@pytest.mark.parametrize("coupling", [0.05, 0.15, 0.4])
def test_gaussian_influence_coupling_and_cutoff(coupling):
    pitch, cutoff = 2.0, 2.5
    step = pitch / 4
    px = np.arange(-16, 17) * step  # pixel centres on multiples of a quarter pitch
    py = px.copy()
    index = np.arange(px.size * py.size).reshape(py.size, px.size)
    pos = np.array([[0.0, 0.0]])
    A = gaussian_influence(pos, px, py, pitch, coupling, cutoff, index).toarray()[:, 0]
    X, Y = np.meshgrid(px, py)
    d = np.hypot(X, Y).ravel()
    assert A[np.argmin(np.abs(X.ravel() - pitch) + np.abs(Y.ravel()))] == pytest.approx(coupling, rel=1e-12)
    assert A[np.argmin(d)] == pytest.approx(1.0)
    assert np.all(A[d > cutoff * pitch + 1e-9] == 0.0)
    assert np.all(A[d <= cutoff * pitch - 1e-9] > 0.0)
    sig = gaussian_sigma(pitch, coupling)
    inside = d <= cutoff * pitch - 1e-9
    np.testing.assert_allclose(A[inside], np.exp(-d[inside] ** 2 / (2 * sig * sig)))


def test_gaussian_sigma_errors():
    for c in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="influence.coupling"):
            gaussian_sigma(1.0, c)


# -- bounded least-squares remnants --------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    lay = make_layout("square", 5, 5, 1.0)
    grid = pixel_grid(lay, 3.0)
    A = gaussian_influence(lay.positions_mm, grid.x_mm, grid.y_mm, 1.0, 0.15, 2.5, grid.index)
    return lay, grid, A


def test_solve_recovers_remnants_within_bounds(small):
    lay, grid, A = small
    rng = np.random.default_rng(0)
    N = lay.count
    r_true = rng.uniform(50, 450, N)
    surf = A @ r_true + 17.0
    lo, hi = np.full(N, 0.0), np.full(N, 500.0)
    sol = solve_remnants(A, surf, lo, hi)
    np.testing.assert_allclose(sol.remnant, r_true, atol=1e-3)
    assert sol.piston == pytest.approx(17.0, abs=1e-3)
    assert not sol.at_bound.any()
    assert sol.fit_rms_nm < 1e-4 and sol.bounded_rms_nm < 1e-4


def test_solve_respects_bounds_and_reports_at_bound(small):
    lay, grid, A = small
    N = lay.count
    r_want = np.full(N, 200.0)
    big = np.arange(N) % 4 == 0
    r_want[big] = 2000.0  # far beyond reach
    surf = A @ r_want
    lo, hi = np.full(N, -100.0), np.full(N, 500.0)
    sol = solve_remnants(A, surf, lo, hi)
    assert np.all(sol.remnant >= lo) and np.all(sol.remnant <= hi)
    assert sol.at_bound[big].all()
    np.testing.assert_allclose(sol.remnant[sol.at_bound], np.where(
        np.abs(sol.remnant[sol.at_bound] - hi[sol.at_bound]) < 1, hi[sol.at_bound], lo[sol.at_bound]))
    assert sol.bounded_rms_nm > sol.fit_rms_nm
    assert sol.fit_rms_nm < 1e-3  # unbounded, the grid could make it


def test_solve_shape_error(small):
    lay, grid, A = small
    with pytest.raises(ValueError, match="pixels"):
        solve_remnants(A, np.zeros(A.shape[0] + 1), np.zeros(lay.count), np.ones(lay.count))


# -- target parsing -------------------------------------------------------------------------------


def test_target_remnant_value(small):
    lay, grid, _ = small
    t = parse_target("remnant=250", grid, lay.count)
    assert t.surface is None and np.all(t.remnant == 250.0)
    assert parse_target(" Remnant=-3.5 ", grid, 4).remnant.tolist() == [-3.5] * 4
    with pytest.raises(ValueError, match="remnant=NM"):
        parse_target("remnant=lots", grid, lay.count)
    with pytest.raises(ValueError, match="finite"):
        parse_target("remnant=inf", grid, lay.count)


def test_target_zernike_surface(small):
    lay, grid, _ = small
    t = parse_target("Z4=100", grid, lay.count)
    assert t.remnant is None and t.surface.shape == (grid.pixels,)
    X, Y = np.meshgrid(grid.x_mm, grid.y_mm)
    rho = np.hypot(X[grid.mask], Y[grid.mask]) / grid.radius_mm
    np.testing.assert_allclose(t.surface, 100 * np.sqrt(3) * (2 * rho ** 2 - 1))


def test_target_height_map_npy(small, tmp_path):
    lay, grid, _ = small
    f = tmp_path / "flat.npy"
    np.save(f, np.full((7, 9), 42.0))
    t = parse_target(str(f), grid, lay.count)
    assert t.remnant is None and t.surface.shape == (grid.pixels,)
    np.testing.assert_allclose(t.surface, 42.0)
    # a ramp in x stays a ramp in x, inside the map's values (the map spans the whole pixel box)
    ramp = np.tile(np.linspace(0, 100, 11), (5, 1))
    g = tmp_path / "ramp.npy"
    np.save(g, ramp)
    s = grid.image(parse_target(str(g), grid, lay.count).surface)
    row = s[s.shape[0] // 2]
    assert np.all(np.diff(row[np.isfinite(row)]) > 0)
    assert 0.0 <= np.nanmin(s) < 50.0 < np.nanmax(s) <= 100.0
    bad = tmp_path / "bad.npy"
    np.save(bad, np.array([[1.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN or inf"):
        parse_target(str(bad), grid, lay.count)
    one = tmp_path / "one.npy"
    np.save(one, np.zeros(5))
    with pytest.raises(ValueError, match="2-D array"):
        parse_target(str(one), grid, lay.count)


def _csv(path, rows, header="channel,remnant_nm"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return str(path)


def test_target_channel_csv(small, tmp_path):
    lay, grid, _ = small
    N = lay.count
    vals = np.linspace(-50, 300, N)
    order = np.random.default_rng(1).permutation(N)  # any row order
    f = _csv(tmp_path / "t.csv", [f"{c},{float(vals[c])!r}" for c in order] + [""])
    t = parse_target(f, grid, N)
    assert t.surface is None
    np.testing.assert_array_equal(t.remnant, vals)


@pytest.mark.parametrize("rows, fragment", [
    (["0,1", "1,2"], "no remnant for channel 2"),
    (["0,1", "99,2"], "channel 99 is out of range 0..3"),
    (["0,1", "-1,2"], "out of range"),
    (["0,1", "1,nan", "2,3", "3,4"], "remnant of channel 1 is nan"),
    (["0,1", "one,2"], "expected 'channel,remnant_nm'"),
    (["0,1", "1"], ":3: expected 'channel,remnant_nm'"),
])
def test_target_channel_csv_errors(small, tmp_path, rows, fragment):
    _, grid, _ = small
    f = _csv(tmp_path / "t.csv", rows)
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        parse_target(f, grid, 4)


def test_target_other_errors(small, tmp_path):
    lay, grid, _ = small
    with pytest.raises(ValueError, match="neither Zernike terms"):
        parse_target(str(tmp_path / "missing.npy"), grid, lay.count)
    with pytest.raises(ValueError, match="unknown Zernike index Z0"):
        parse_target("Z0=5", grid, lay.count)
    txt = tmp_path / "map.txt"
    txt.write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match=r"\.npy, \.csv or \.png"):
        parse_target(str(txt), grid, lay.count)
