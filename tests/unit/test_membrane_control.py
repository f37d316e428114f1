"""The controller on the membrane demonstrator hdm-5x5: the rising one-sided approach from the paper's I0."""

import numpy as np
import pytest

from remnant.errors import InputError
from remnant.mirror.arrayfile import load_array
from remnant.preisach import ActuatorBank, Interface, materials
from remnant.shaping import shape

# 100 nm PV over the pupil: Z4 = sqrt(3)(2 rho^2 - 1), Z5 = sqrt(6) rho^2 sin 2t, Z7 = sqrt(8)(3 rho^3 - 2 rho) sin t
PV100 = {"Z4": 100 / (2 * np.sqrt(3)), "Z5": 100 / (2 * np.sqrt(6)), "Z7": 100 / (2 * np.sqrt(8))}


def test_a_pulse_to_the_last_minimum_returns_to_i0():
    """What ``reversal="rise"`` relies on: from I0 = [1400, -800, 0], any history above -800 is wiped out
    by one pulse to -800 (Prop. 3.1), exactly."""
    mat = materials.paper()
    bank = ActuatorBank(mat, 3, initial=Interface([1400.0, -800.0, 0.0]))
    g0 = bank.output.copy()
    bank.pulse(np.array([900.0, 600.0, 1200.0]))
    bank.pulse(np.array([-300.0, 0.0, 700.0]))
    assert np.all(np.abs(bank.output - g0) > 1.0)
    bank.pulse(np.full(3, -800.0))
    np.testing.assert_allclose(bank.output, g0, atol=1e-9)


@pytest.mark.parametrize("mode", ["Z4", "Z5", "Z7"])
@pytest.mark.parametrize("policy", ["round-robin", "worst-first"])
def test_hdm5x5_converges_on_zernike_modes_of_100nm_pv(mode, policy):
    spec = load_array("hdm-5x5").with_changes(controller={"policy": policy})
    r = shape(spec, f"{mode}={PV100[mode]:.4f}", seed=0)
    tol = spec.controller["tol_nm"]
    # every channel within tolerance (targets beyond reach are clamped to it and reported)
    assert r.converged and np.abs(r.error).max() <= tol, (r.max_abs_error_nm, r.pulse_count)
    assert r.unreachable <= 6
    # the surface within 1 nm RMS of the bounded-fit limit
    assert r.residual_rms_nm <= r.fit_rms_nm + 1.0
    # the target is the 100 nm PV mode over the pupil
    assert 80 <= np.nanmax(r.target_surface) - np.nanmin(r.target_surface) <= 105


def test_rise_needs_an_initial_history_on_a_rising_branch():
    spec = load_array("hdm-5x5")
    with pytest.raises(InputError) as err:
        spec.with_changes(controller={"initial": "reset", "reversal": "rise"})
    assert "controller.reversal = 'rise'" in str(err.value) and "\n" not in str(err.value)
