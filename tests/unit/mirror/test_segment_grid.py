"""Pixel grids per segment: every segment meets its pixels at the same offset."""

import numpy as np
import pytest

from remnant.mirror.geometry import make_layout
from remnant.mirror.influence import gaussian_influence, gaussian_sigma
from remnant.mirror.targets import pixel_grid, segment_pixel_axes


def test_one_segment_keeps_its_regular_grid():
    lay = make_layout("square", 7, 5, 1.0, aperture_radius_mm=3.1)
    step = 0.5
    x, y = segment_pixel_axes(lay, step)
    lo = np.minimum(lay.positions_mm.min(axis=0) - 0.5, -lay.aperture_radius_mm)
    hi = np.maximum(lay.positions_mm.max(axis=0) + 0.5, lay.aperture_radius_mm)
    assert np.array_equal(x, np.arange(lo[0] + step / 2, hi[0], step))
    assert np.array_equal(y, np.arange(lo[1] + step / 2, hi[1], step))


@pytest.mark.parametrize("kind, aperture, ppp", [("square", None, 1.0), ("hex", 2.3, 2.0), ("square", 2.6, 1.5)])
def test_every_segment_sees_the_same_pixels_and_block(kind, aperture, ppp):
    # a spacing that is no multiple of the pixel step: one global grid would shift from segment to segment
    lay = make_layout(kind, 6, 5, 0.7, aperture, segments=(3, 2))
    grid = pixel_grid(lay, ppp)
    assert np.all(np.diff(grid.x_mm) > 0) and np.all(np.diff(grid.y_mm) > 0)
    X, Y = np.meshgrid(grid.x_mm, grid.y_mm)
    cen = lay.segment_centres_mm
    local0 = None
    for g in range(lay.segments):
        on = grid.segment == g
        local = np.stack([X[grid.mask][on] - cen[g, 0], Y[grid.mask][on] - cen[g, 1]], axis=1)
        if local0 is None:
            local0 = local
        np.testing.assert_allclose(local, local0, atol=1e-12)
    A = gaussian_influence(lay.positions_mm, grid.x_mm, grid.y_mm, 0.7, 0.15, 2.5, grid.index).tocsr()
    blocks = [A[np.flatnonzero(grid.segment == g)][:, np.flatnonzero(lay.segment_of == g)].toarray()
              for g in range(lay.segments)]
    assert np.linalg.cond(blocks[0]) < 1e3
    for blk in blocks[1:]:
        np.testing.assert_allclose(blk, blocks[0], atol=1e-12)


def test_gaussian_influence_on_uneven_axes_matches_brute_force():
    rng = np.random.default_rng(1)
    px = np.cumsum(rng.uniform(0.1, 0.9, 40))
    py = np.cumsum(rng.uniform(0.1, 0.9, 30))
    index = np.full((py.size, px.size), -1)
    inside = rng.random(index.shape) < 0.8
    index[inside] = np.arange(int(inside.sum()))
    pos = np.stack([rng.uniform(px[0], px[-1], 25), rng.uniform(py[0], py[-1], 25)], axis=1)
    pitch, coupling, cutoff = 1.0, 0.2, 2.0
    A = gaussian_influence(pos, px, py, pitch, coupling, cutoff, index).toarray()
    X, Y = np.meshgrid(px, py)
    d2 = (X[inside][:, None] - pos[None, :, 0]) ** 2 + (Y[inside][:, None] - pos[None, :, 1]) ** 2
    sigma = gaussian_sigma(pitch, coupling)
    ref = np.where(d2 <= (cutoff * pitch) ** 2, np.exp(-d2 / (2 * sigma**2)), 0.0)
    np.testing.assert_allclose(A, ref, rtol=1e-14, atol=0)


def test_height_map_on_a_segmented_mirror_follows_the_positions(tmp_path):
    from remnant.mirror.targets import parse_target

    lay = make_layout("square", 6, 5, 0.7, None, segments=(3, 2))
    grid = pixel_grid(lay, 2.0)
    # a tilt in x across the whole map: the pixels must see it by their position, gaps included
    img = np.tile(np.linspace(-100.0, 100.0, 50), (40, 1))
    np.save(tmp_path / "tilt.npy", img)
    surf = parse_target(str(tmp_path / "tilt.npy"), grid, lay.count).surface
    X = np.meshgrid(grid.x_mm, grid.y_mm)[0][grid.mask]
    expect = -100.0 + 200.0 * (X - grid.x_mm[0]) / (grid.x_mm[-1] - grid.x_mm[0])
    np.testing.assert_allclose(surf, expect, atol=1e-9)
