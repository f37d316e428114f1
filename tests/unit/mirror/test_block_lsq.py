"""The per-segment bounded least squares against the global lsq_linear reference."""

import numpy as np
import pytest
import scipy.sparse as sp

from remnant.mirror.geometry import make_layout
from remnant.mirror.influence import gaussian_influence
from remnant.mirror.lsq import BlockData, active_sets, influence_blocks, solve_block_sets, solve_blocks
from remnant.mirror.targets import parse_target, pixel_grid, solve_remnants, solve_remnants_lsq

REF_TOL = 1e-14  # the reference at its tightest: at its default 1e-10 it stops ~1e-5 short on bounded cases


def mirror(nx=6, segments=(3, 2), ppp=2.0, aperture=None):
    lay = make_layout("square", nx, nx, 1.0, aperture, segments)
    grid = pixel_grid(lay, ppp)
    A = gaussian_influence(lay.positions_mm, grid.x_mm, grid.y_mm, 1.0, 0.15, 2.5, grid.index)
    return lay, grid, A


def rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def cost(A, r, p, s):
    return float(np.sum((A @ r + p - s) ** 2))


@pytest.fixture(scope="module")
def segmented():
    return mirror()


def test_blocks_are_the_segments_and_share_no_pixel(segmented):
    lay, grid, A = segmented
    for labels in (lay.segment_of, None):  # from the labels, and from A's connectivity alone
        bl = influence_blocks(A, labels)
        assert bl.count == lay.segments
        block_of = np.empty(lay.count, dtype=int)
        for b in range(bl.count):
            block_of[bl.cols[bl.col_ptr[b]:bl.col_ptr[b + 1]]] = b
        coo = A.tocoo()
        row_block = np.full(A.shape[0], -1)
        row_block[bl.rows] = np.repeat(np.arange(bl.count), np.diff(bl.row_ptr))
        assert np.array_equal(row_block[coo.row], block_of[coo.col])
        # each block is one segment
        assert all(np.unique(lay.segment_of[bl.cols[bl.col_ptr[b]:bl.col_ptr[b + 1]]]).size == 1
                   for b in range(bl.count))


def test_labels_coupled_by_a_pixel_are_merged(segmented):
    lay, grid, A = segmented
    A = A.tolil()
    c0 = np.flatnonzero(lay.segment_of == 0)[0]
    c4 = np.flatnonzero(lay.segment_of == 4)[0]
    row = A.getcol(c0).nonzero()[0][0]
    A[row, c4] = 0.3  # a pixel that sees segments 0 and 4
    bl = influence_blocks(A.tocsr(), lay.segment_of)
    assert bl.count == lay.segments - 1
    first = bl.cols[bl.col_ptr[0]:bl.col_ptr[1]]
    assert set(np.unique(lay.segment_of[first])) == {0, 4}


def test_free_solution_matches_reference(segmented):
    lay, grid, A = segmented
    t = parse_target("Z4=60,Z7=-20", grid, lay.count)
    lo, hi = np.full(lay.count, -1e4), np.full(lay.count, 1e4)
    ref = solve_remnants_lsq(A, t.surface, lo, hi, tol=REF_TOL)
    new = solve_remnants(A, t.surface, lo, hi, labels=lay.segment_of)
    assert not ref.at_bound.any() and not new.at_bound.any()
    assert rel(new.remnant, ref.remnant) < 1e-6
    assert new.piston == pytest.approx(ref.piston, rel=1e-6, abs=1e-9)
    assert new.fit_rms_nm == pytest.approx(ref.fit_rms_nm, rel=1e-6)


@pytest.mark.parametrize("half, binds", [(300.0, False), (60.0, True), (15.0, True)])
def test_bounded_solution_matches_reference(segmented, half, binds):
    lay, grid, A = segmented
    t = parse_target("Z4=60,Z8=30", grid, lay.count)
    rng = np.random.default_rng(3)
    lo = -half * rng.uniform(0.8, 1.2, lay.count)
    hi = half * rng.uniform(0.8, 1.2, lay.count)
    ref = solve_remnants_lsq(A, t.surface, lo, hi, tol=REF_TOL)
    free = solve_remnants_lsq(A, t.surface, np.full(lay.count, -1e6), np.full(lay.count, 1e6), tol=REF_TOL)
    # the cases are what they say: the unbounded fit (-85 .. 175 nm) leaves the bounds or not
    assert binds == (not np.all((free.remnant >= lo) & (free.remnant <= hi)))
    new = solve_remnants(A, t.surface, lo, hi, labels=lay.segment_of, workers=2)
    assert np.all(new.remnant >= lo) and np.all(new.remnant <= hi)
    assert rel(new.remnant, ref.remnant) < 1e-6
    assert new.piston == pytest.approx(ref.piston, rel=1e-6, abs=1e-6)
    assert np.array_equal(new.at_bound, ref.at_bound)
    if binds:
        assert new.at_bound.sum() > 0
        assert new.bounded_rms_nm > new.fit_rms_nm
    # never worse than the reference (it is the exact optimum of the final active sets)
    assert cost(A, new.remnant, new.piston, t.surface) <= cost(A, ref.remnant, ref.piston, t.surface) * (1 + 1e-9)


@pytest.mark.parametrize("method", ["auto", "cg", "lu"])
def test_inner_solvers_agree(method):
    lay, grid, A = mirror(nx=7, segments=(2, 2), ppp=1.0)  # square blocks: "auto" factorises A itself
    t = parse_target("Z4=80", grid, lay.count)
    lo, hi = np.full(lay.count, -30.0), np.full(lay.count, 30.0)
    ref = solve_remnants_lsq(A, t.surface, lo, hi, tol=REF_TOL)
    r_free, p_free, r, p, stats = solve_blocks(A, t.surface, lo, hi, labels=lay.segment_of, method=method)
    assert stats.blocks == 4 and stats.bounded_blocks > 0 and not stats.fallback
    assert rel(r, ref.remnant) < 1e-6
    assert p == pytest.approx(ref.piston, rel=1e-6)


def test_one_monolithic_mirror_with_an_aperture():
    lay, grid, A = mirror(nx=12, segments=(1, 1), ppp=2.0, aperture=5.5)
    t = parse_target("Z4=100", grid, lay.count)
    lo, hi = np.full(lay.count, -60.0), np.full(lay.count, 60.0)
    ref = solve_remnants_lsq(A, t.surface, lo, hi, tol=REF_TOL)
    new = solve_remnants(A, t.surface, lo, hi)
    assert new.at_bound.any()
    assert rel(new.remnant, ref.remnant) < 1e-6


def test_piston_in_the_range_takes_the_least_norm():
    # one pixel per actuator: every piston fits exactly, and LSMR's answer is the least-norm one
    lay, grid, A = mirror(nx=6, segments=(2, 1), ppp=1.0)
    assert A.shape[0] == A.shape[1]
    t = parse_target("Z4=40", grid, lay.count)
    lo, hi = np.full(lay.count, -1e4), np.full(lay.count, 1e4)
    ref = solve_remnants_lsq(A, t.surface, lo, hi, tol=REF_TOL)
    new = solve_remnants(A, t.surface, lo, hi, labels=lay.segment_of)
    assert new.bounded_rms_nm < 1e-8
    assert rel(new.remnant, ref.remnant) < 1e-6
    assert new.piston == pytest.approx(ref.piston, rel=1e-6)


def test_answer_does_not_depend_on_threads_and_progress_counts_blocks(segmented):
    lay, grid, A = segmented
    t = parse_target("Z4=60,Z8=30", grid, lay.count)
    lo, hi = np.full(lay.count, -20.0), np.full(lay.count, 20.0)
    seen = []
    one = solve_remnants(A, t.surface, lo, hi, labels=lay.segment_of, workers=1)
    two = solve_remnants(A, t.surface, lo, hi, labels=lay.segment_of, workers=3,
                         progress=lambda done, total, stage: seen.append((done, total, stage)))
    assert np.array_equal(one.remnant, two.remnant) and one.piston == two.piston
    fit = [d for d, tot, st in seen if st == "fit"]
    assert fit == list(range(lay.segments + 1))
    assert any(st.startswith("bounds") for _, _, st in seen)
    assert all(0 <= d <= tot for d, tot, _ in seen)


def test_block_functions_are_pure_and_satisfy_kkt():
    lay, grid, A = mirror(nx=8, segments=(1, 1), ppp=2.0)
    t = parse_target("Z4=60", grid, lay.count)
    A = sp.csr_matrix(A)
    data = BlockData(A=A, At=A.T.tocsr(), s=t.surface.copy(), lo=np.full(lay.count, -20.0),
                     hi=np.full(lay.count, 20.0))
    s0 = data.s.copy()
    sol = solve_block_sets(data)
    p = 5.0
    lower, upper = active_sets(data, sol, p)
    for _ in range(50):  # the active-set iteration of one block at a fixed piston
        sol = solve_block_sets(data, lower, upper, start=sol)
        nl, nu = active_sets(data, sol, p)
        if np.array_equal(nl, lower) and np.array_equal(nu, upper):
            break
        lower, upper = nl, nu
    assert np.array_equal(data.s, s0)
    r = sol.at(p)
    mu = A.T @ (A @ r + p - data.s)
    scale = np.abs(A.T @ data.s).max()
    assert np.all(r >= data.lo - 1e-9) and np.all(r <= data.hi + 1e-9)
    assert lower.any() and upper.any()
    assert np.all(mu[lower] >= -1e-8 * scale) and np.all(mu[upper] <= 1e-8 * scale)
    free = ~(lower | upper)
    assert np.abs(mu[free]).max() <= 1e-8 * scale


@pytest.mark.parametrize("ppp", [1.0, 2.0])
def test_segments_share_one_factorisation_and_keep_their_own_answer(ppp):
    from remnant.mirror.lsq import BlockFactor, block_data, block_templates

    lay, grid, A = mirror(nx=6, segments=(3, 1), ppp=ppp)
    t = parse_target("Z4=60,Z7=-20", grid, lay.count)
    blocks = influence_blocks(A, lay.segment_of)
    big = np.full(lay.count, 1e4)
    data = block_data(A, t.surface, -big, big, blocks)
    templates = block_templates(data)
    assert all(f is templates[0] for f in templates) and templates[0].square == (ppp == 1.0)
    for d in data:  # every segment: the shared factorisation gives its own solution (its own LU and CG agree)
        own = solve_block_sets(d, method="lu")
        shared = solve_block_sets(d, template=templates[0])
        assert shared.direct and rel(shared.x, own.x) < 1e-10 and rel(shared.y, own.y) < 1e-10
    # a block of another geometry, or one the template does not approximate, is not solved by it
    other = mirror(nx=5, segments=(1, 1), ppp=ppp)[2]
    od = block_data(other, np.ones(other.shape[0]), -big[:25], big[:25], influence_blocks(other))[0]
    assert templates[0].solve(od, od.s, np.zeros((25, 2))) is None
    far = BlockData(A=data[1].A * 3.0, At=data[1].At * 3.0, s=data[1].s, lo=data[1].lo, hi=data[1].hi)
    assert templates[0].solve(far, far.s, np.stack([far.At @ far.s, far.At @ np.ones(far.s.size)], axis=1)) is None
    assert BlockFactor.of(far) is not None
