"""The wavefront sensor's local sparse reconstructor (remnant.mirror.reconstructor) and its bad input."""

import numpy as np
import pytest
import scipy.sparse as sp

from remnant.errors import InputError
from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.mirror.reconstructor import build_reconstructor
from remnant.run.sensing import reconstructor_of


def _spec(nx=6, ppp=2.0, **sensor):
    return validate({"name": "t", "geometry": {"nx": nx, "ny": nx, "pitch_mm": 1.0},
                     "material": {"name": "paper"}, "drivers": {"count": 2}, "pulse": {"clamp_V": [-850.0, 1400.0]},
                     "surface": {"pixels_per_pitch": ppp}, "sensor": {"kind": "wavefront", **sensor}})


@pytest.fixture(scope="module")
def mirror():
    return build_mirror(_spec())


def test_rows_are_the_local_regularised_least_squares(mirror):
    """Each row equals e_j^T (B^T B + eps I)^-1 B^T with B = A[S_j, J_j], solved densely here."""
    rec = reconstructor_of(mirror)
    A = mirror.influence.toarray()
    pos = mirror.layout.positions_mm
    reach = mirror.spec.sensor["reach_pitches"] * mirror.layout.pitch_mm
    R = rec.matrix().toarray()
    for j in (0, 7, 14, 35):
        S = np.flatnonzero(A[:, j])
        d = np.hypot(*(pos - pos[j]).T)
        J = [j] + [k for k in np.flatnonzero(d <= reach * (1 + 1e-9)) if k != j]
        B = A[np.ix_(S, J)]
        row = np.linalg.solve(B.T @ B + rec.eps * np.eye(len(J)), B.T)[0]
        np.testing.assert_allclose(R[j, S], row, rtol=1e-9, atol=1e-12)
        assert np.count_nonzero(R[j]) <= S.size  # the sparsity of A^T, nothing more
    # R A is the identity on each row's unknowns up to eps, and the leak it reports is its distance
    RA = R @ A
    assert rec.leak == pytest.approx(np.abs(RA - np.eye(A.shape[1])).sum(axis=1).max())
    assert rec.leak < 0.2
    np.testing.assert_allclose(rec.noise_gain, np.linalg.norm(R, axis=1))


def test_estimates_converge_on_the_errors(mirror):
    """e_hat = R A e: a leak below 1 makes R A invertible, so e_hat = 0 only for e = 0."""
    rec = reconstructor_of(mirror)
    rng = np.random.default_rng(1)
    e = rng.normal(0, 10, mirror.channels)
    est = rec.estimate(mirror.influence @ e)
    assert np.abs(est - e).max() <= rec.leak * np.abs(e).max() + 1e-9
    assert np.abs(est - e).max() > 1e-6  # it is an estimate, not the truth
    M = (rec.matrix() @ mirror.influence).toarray()
    assert np.linalg.svd(M, compute_uv=False).min() > 1 - rec.leak - 1e-9


def test_bad_reconstructors_are_input_errors():
    m = build_mirror(_spec(ppp=0.5))  # 9 pixels for 36 channels
    with pytest.raises(InputError, match="too few to reconstruct"):
        reconstructor_of(m)
    m = build_mirror(_spec(nx=4))
    A = m.influence.tolil()
    A[:, 3] = 0.0
    with pytest.raises(InputError, match="channel 3 moves no surface pixel"):
        build_reconstructor(A.tocsr(), m.layout.positions_mm, m.layout.segment_of, m.grid.segment, 1.0)
    # two channels the pixels cannot tell apart: singular without regularisation, fine with it
    A = m.influence.tolil()
    A[:, 1] = A[:, 0]
    args = (A.tocsr(), m.layout.positions_mm, m.layout.segment_of, m.grid.segment, 1.0, 3.0)
    with pytest.raises(InputError, match="singular at channel 0"):
        build_reconstructor(*args, regularisation=0.0)
    assert build_reconstructor(*args, regularisation=1e-3).leak > 0
    with pytest.raises(InputError, match="needs surface pixels"):
        build_reconstructor(sp.csr_matrix((0, 16)), m.layout.positions_mm, m.layout.segment_of,
                            np.zeros(0, dtype=np.int64), 1.0)


def test_sensor_kind_is_validated():
    with pytest.raises(InputError, match="sensor.kind must be one of 'remnant', 'wavefront', 'slopes', got 'eyes'"):
        _spec(kind="eyes")
    with pytest.raises(InputError, match="'slopes'.*not implemented"):
        _spec(kind="slopes")
    with pytest.raises(InputError, match="remnant sensor only"):
        _spec(outliers=0.1)
    assert _spec().sensor["kind"] == "wavefront"
