"""The wavefront sensor inside the slot loop: honest pixel noise through R, refreshed estimates, resume."""

import numpy as np
import pytest

from remnant.control.scheduler import _PIXEL_DROP_KEY, _PIXEL_KEY, _normal, _uniform
from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.run.plan import plan_run
from remnant.run.resume import checkpoint_of, restore_state
from remnant.run.step import start_run
from remnant.shaping import shape

SPEC = {
    "name": "wf", "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
    "material": {"name": "paper", "gain_spread": 0.03, "seed": 2},
    "drivers": {"count": 3}, "pulse": {"clamp_V": [-850.0, 1400.0]},
    "crosstalk": {"neighbour": 0.05}, "sensor": {"kind": "wavefront", "noise_nm": 0.0},
    "controller": {"tol_nm": 1.0, "max_pulses": 60},
}


def _start(seed=0, **sensor):
    spec = validate({**SPEC, "sensor": {**SPEC["sensor"], **sensor}})
    m = build_mirror(spec)
    plan, bank = plan_run(m, "Z4=60")
    return m, plan, bank, start_run(m, plan, bank, seed)


def _pixel_noise(seed, slot, P, sigma, dropout=0.0):
    n = np.array([sigma * _normal(seed, slot, p + _PIXEL_KEY) for p in range(P)])
    kept = np.array([not (dropout > 0 and _uniform(seed, slot, p + _PIXEL_DROP_KEY) < dropout) for p in range(P)])
    return n, kept


@pytest.mark.parametrize("dropout", [0.0, 0.2])
def test_first_estimates_are_R_applied_to_hashed_pixel_noise(dropout):
    """At slot 0 every estimate is R[j] (A g + n - A r_d) over the kept pixels, with n hashed per pixel."""
    m, plan, bank, run = _start(seed=5, noise_nm=0.7, dropout=dropout)
    R = run.reconstructor.matrix()
    A = m.influence
    n, kept = _pixel_noise(5, 0, A.shape[0], 0.7, dropout)
    resid = (A @ bank.output + n - A @ plan.remnant_target) * kept
    np.testing.assert_allclose(run.state.e_meas, R @ resid, rtol=1e-10, atol=1e-9)
    if dropout:
        assert not kept.all()
    # the noise is the pixels' through R (correlated between neighbours), not one number per channel
    est_noise = R @ (n * kept)
    assert np.abs(est_noise).max() > 0.05


def test_every_estimate_stays_fresh_through_the_slots():
    """Noise-free, after each chunk every channel's estimate equals R (A g - A r_d) for the true
    remnants g: each channel whose pixels moved was refreshed, and the kernel's surface is A g."""
    m, plan, bank, run = _start()
    R = run.reconstructor.matrix()
    A = m.influence
    checked = 0
    while not run.done and checked < 6:
        block, _ = run.step(7)
        g = bank.output
        np.testing.assert_allclose(run.wavefront.surf, A @ g, atol=1e-9)
        np.testing.assert_allclose(run.state.e_meas, R @ (A @ g - A @ plan.remnant_target), atol=1e-9)
        pulsed = block.channel >= 0
        # side by side: the estimated remnant (measured) and the true one of each pulse
        assert not np.allclose(block.measured[pulsed], block.true[pulsed])
        checked += 1
    assert checked == 6


def test_resume_continues_bit_for_bit():
    """A run restored from a checkpoint (its surface cache rebuilt) continues as the uninterrupted one."""
    m, plan, bank, run = _start(seed=3, noise_nm=0.3)
    run.step(10)
    ck = checkpoint_of(run, 0, 10, 40)
    ck = {k: ({f: np.array(v) for f, v in x.items()} if isinstance(x, dict) else x) for k, x in ck.items()}
    ck["meta"] = {"slot": ck["slot"]}
    a = [run.step(10)[0] for _ in range(3)]
    m2, plan2, bank2, run2 = _start(seed=3, noise_nm=0.3)
    restore_state(run2, ck, "test")
    b = [run2.step(10)[0] for _ in range(3)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.channel, y.channel)
        np.testing.assert_array_equal(x.measured, y.measured)
    np.testing.assert_array_equal(run.state.e_meas, run2.state.e_meas)


def test_converges_with_the_wavefront_sensor():
    spec = validate({**SPEC, "sensor": {"kind": "wavefront", "noise_nm": 0.2}})
    r = shape(spec, "Z4=60", seed=1)
    assert r.converged and r.surface_converged and r.sensor == "wavefront"
    assert r.estimated_max_abs_error_nm <= 1.0  # what the controller believes
    assert r.max_abs_error_nm < 2.0  # the truth, through R A's leak and the noise
    assert r.surface_max_nm <= r.surface_tol_nm
    assert r.reconstructor["nnz"] > 0 and 0 < r.reconstructor["leak"] < 1
