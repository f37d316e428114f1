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
    tol, noise = spec.controller["tol_nm"], spec.sensor["noise_nm"]
    # every channel within tolerance as measured (targets beyond reach are clamped to it and reported),
    # so within tol plus three sigma of the sensor noise in truth
    assert r.converged and np.abs(r.error).max() <= tol + 3 * noise, (r.max_abs_error_nm, r.pulse_count)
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


# -- the controller's model of the material, separate from the plant's ---------------------------------


def test_controller_model_is_separate_from_the_plant():
    from remnant.mirror.model import build_mirror, controller_model, remnant_curve
    from remnant.run.plan import first_amplitudes, plan_run

    spec = load_array("hdm-5x5")
    m = build_mirror(spec)
    mat, gain = controller_model(m)
    assert mat is m.material and gain == spec.controller["model_gain"] == 1.05  # the shipped mismatch
    plan, _ = plan_run(m, "Z5=20")
    w, g = remnant_curve(m)
    np.testing.assert_allclose(plan.curve_gamma, 1.05 * g)  # the model's curve, not the plant's
    m2 = build_mirror(spec.with_changes(controller={"model": "pnzt", "model_gain": 1.0}))
    plan2, _ = plan_run(m2, "Z5=20")
    assert m2.material.__class__ is m.material.__class__ and np.allclose(plan2.reachable, plan.reachable)
    assert np.abs(plan2.curve_gamma - g).max() > 10.0  # pnzt's remnant curve from I0, not paper's
    w0 = first_amplitudes(m, plan.remnant_target, plan.curve_w, plan.curve_gamma)
    w2 = first_amplitudes(m2, plan2.remnant_target, plan2.curve_w, plan2.curve_gamma)
    assert np.abs(w0 - w2).max() > 20.0


def test_hdm5x5_converges_with_a_pnzt_model_of_a_paper_plant():
    spec = load_array("hdm-5x5").with_changes(controller={"model": "pnzt", "model_gain": 1.0})
    r = shape(spec, f"Z5={PV100['Z5']:.4f}", seed=0)
    assert r.converged and r.residual_rms_nm <= r.fit_rms_nm + 1.0


@pytest.mark.parametrize("change, fragment", [
    ({"model": "steel"}, "controller.model must be one of 'paper', 'classical', 'butterfly', 'pnzt' or a material"),
    ({"model": "missing.npz"}, "controller.model: file"),
    ({"model_gain": 0.0}, "controller.model_gain must be > 0"),
])
def test_bad_controller_model(change, fragment):
    with pytest.raises(InputError) as err:
        load_array("hdm-5x5").with_changes(controller=change)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_controller_model_outside_the_clamps():
    from remnant.mirror.model import build_mirror
    from remnant.run.plan import plan_run

    m = build_mirror(load_array("hdm-5x5").with_changes(controller={"model": "classical"}))
    with pytest.raises(InputError, match="does not cover pulse.clamp_V"):
        plan_run(m, "Z4=10")
