"""Membrane influence (clamped membrane + a spring per electrode), the optical pupil, amplitudes over it."""

import numpy as np
import pytest

from remnant.errors import InputError
from remnant.mirror.arrayfile import load_array
from remnant.mirror.geometry import make_layout
from remnant.mirror.membrane import membrane_influence
from remnant.mirror.model import build_mirror, membrane_clamp_radius
from remnant.mirror.targets import parse_target, pixel_grid, rms


def _membrane(nx=5, ppp=5, window=None, **kw):
    p = dict(spring=43.0, drive=0.25, fill=0.73)
    p.update(kw)
    lay = make_layout("square", nx, nx, 2.0)
    grid = pixel_grid(lay, ppp)
    clamp = membrane_clamp_radius(lay.positions_mm, 2.0, {"clamp_radius_mm": None, "fill": p["fill"]})
    A = membrane_influence(lay.positions_mm, 2.0, grid.x_mm, grid.y_mm, grid.index, p["spring"], p["drive"],
                           p["fill"], clamp, window)
    return lay, grid, A


def _profile(lay, grid, A, j):
    X, Y = np.meshgrid(grid.x_mm, grid.y_mm)
    d = np.hypot(X[grid.mask] - lay.positions_mm[j, 0], Y[grid.mask] - lay.positions_mm[j, 1]) / lay.pitch_mm
    return d, A[:, j].toarray().ravel()


def test_membrane_shape_negative_ring_and_centre_coupling():
    lay, grid, A = _membrane()
    j = 12  # the centre electrode of 5 x 5
    d, z = _profile(lay, grid, A, j)
    centre = z[np.argmin(d)]
    # the published shape: about 0.24 nm of surface per nm of remnant at the centre ...
    assert 0.22 <= centre <= 0.26, centre
    # ... and a negative ring at about 1.3 pitches
    k = np.argmin(z)
    assert z[k] < -0.02 * centre, z[k]
    assert 1.1 <= d[k] <= 1.5, d[k]
    # positive inside one pitch, near zero far away (the springs screen the membrane)
    assert np.all(z[d < 0.8] > 0)
    assert np.abs(z[d > 2.5]).max() < 0.02 * centre


def test_membrane_linear_in_drive_and_no_ring_without_averaged_spring():
    lay, grid, A = _membrane(nx=3, ppp=3, drive=0.5)
    _, _, B = _membrane(nx=3, ppp=3, drive=0.25)
    np.testing.assert_allclose(A.toarray(), 2 * B.toarray(), rtol=1e-6, atol=1e-12)
    # a soft spring hardly screens the membrane: no ring, a wide positive bump
    lay, grid, S = _membrane(nx=3, ppp=3, spring=1.0, drive=1.0)
    d, z = _profile(lay, grid, S, 4)
    assert z.min() > -1e-6 * z.max()


def test_membrane_window_matches_whole_membrane():
    lay, grid, A0 = _membrane(nx=7, ppp=2)
    _, _, A1 = _membrane(nx=7, ppp=2, window=5.0)
    err = np.abs((A1 - A0).toarray()).max()
    assert err < 0.03 * A0.max(), err


@pytest.mark.parametrize("kw, fragment", [
    ({"spring": -1.0}, "influence.spring must be a positive number"),
    ({"drive": 1.5}, "influence.drive must lie in (0, 1]"),
    ({"fill": 0.0}, "influence.fill must lie in (0, 1]"),
])
def test_membrane_bad_parameters(kw, fragment):
    with pytest.raises(InputError) as err:
        _membrane(nx=2, ppp=2, **kw)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_membrane_clamp_inside_electrodes_is_refused():
    lay = make_layout("square", 3, 3, 2.0)
    grid = pixel_grid(lay, 2)
    with pytest.raises(InputError, match="clamp_radius_mm = 2 must exceed the electrodes' extent"):
        membrane_influence(lay.positions_mm, 2.0, grid.x_mm, grid.y_mm, grid.index, 43.0, 0.25, 0.73, 2.0)


def test_hdm5x5_is_the_membrane_demonstrator():
    spec = load_array("hdm-5x5")
    assert spec.influence["kind"] == "membrane" and spec.crosstalk["all_to_all"] == 0.35
    assert spec.drivers["count"] == 1 and spec.controller["initial"] == [1400.0, -800.0, 0.0]
    m = build_mirror(spec)
    assert m.influence.min() < 0  # the negative ring
    # the pupil lies inside the electrodes: the corner electrodes are outside it
    assert m.grid.pupil is not None and 0 < m.grid.pupil.sum() < m.grid.pixels


# -- the optical pupil and amplitudes over it -----------------------------------------------------------


def test_pupil_mask_and_largest_pupil():
    lay = make_layout("square", 8, 8, 1.0, 4.0)
    grid = pixel_grid(lay, 2, pupil_radius_mm=3.0)
    X, Y = np.meshgrid(grid.x_mm, grid.y_mm)
    r = np.hypot(X[grid.mask], Y[grid.mask])
    np.testing.assert_array_equal(grid.pupil, r <= 3.0)
    assert grid.radius_mm == 3.0
    assert pixel_grid(lay, 2).pupil is None and pixel_grid(lay, 2).in_pupil.all()
    with pytest.raises(InputError) as err:
        pixel_grid(lay, 2, pupil_radius_mm=4.5)
    msg = str(err.value)
    assert "surface.pupil_radius_mm = 4.5 is larger than the actuator grid" in msg and "\n" not in msg
    # a square grid without an aperture cut holds a pupil up to its edge
    sq = make_layout("square", 5, 5, 2.0)
    pixel_grid(sq, 5, pupil_radius_mm=5.0)
    with pytest.raises(InputError, match=r"largest pupil 5.14 mm"):
        pixel_grid(sq, 5, pupil_radius_mm=5.2)


@pytest.mark.parametrize("mode", ["Z4", "Z5", "Z7"])
def test_zernike_amplitude_is_nm_rms_over_the_pupil(mode):
    m = build_mirror(load_array("hdm-5x5"))
    t = parse_target(f"{mode}=20", m.grid, m.channels)
    s = t.surface[m.grid.in_pupil]
    assert rms(s - s.mean()) == pytest.approx(20.0, rel=0.03)
    # decimal amplitudes read as Zernike terms too
    t2 = parse_target(f"{mode}=20.5", m.grid, m.channels)
    np.testing.assert_allclose(t2.surface, t.surface * 20.5 / 20)


def test_dm32_pupil_fit_within_five_percent():
    from remnant.run.plan import plan_run

    m = build_mirror(load_array("dm-32x32"))
    assert m.grid.pupil is not None
    plan, _ = plan_run(m, "Z4=100")
    ts = plan.target_surface[m.grid.pupil]
    assert plan.solution.bounded_rms_nm <= 0.05 * rms(ts - ts.mean())
