"""The recursive remnant laws on single actuators (the compiled per-channel loop)."""

import numpy as np
import pytest

from remnant import ActuatorBank, Interface, Material, materials
from remnant.control import RemnantController, run_control
from remnant.preisach.theory import lambda_bound, sector_bounds


def peaked(sign=1.0, n=24):
    def f(a, b):
        return np.exp(-((a - 0.4) ** 2 + (b + 0.3) ** 2) / 0.1) + 0.2
    m = Material.from_function(f, -1.0, 1.0, n)
    return Material.from_weights(sign * m.mu, -1.0, 1.0)


def test_fixed_gain_converges_and_matches_python_loop():
    m = peaked()
    I0 = Interface([1.0, -0.75, 0.0])
    b = sector_bounds(m, alpha2=1.0, beta2=-0.75)
    lam = 0.5 * lambda_bound(b)
    bank = ActuatorBank(m, 1, initial=I0)
    tr = run_control(bank, 0.1, 0.2, lam=lam, clamp=(-0.75, 1.0), max_pulses=30)
    # the same law by hand, pulse by pulse
    ref = ActuatorBank(m, 1, initial=I0)
    w = 0.2
    for k in range(30):
        g = ref.pulse(np.array([w]))[0]
        assert tr.w[0, k] == pytest.approx(w, abs=1e-12)
        assert tr.remnant[0, k + 1] == pytest.approx(g, abs=1e-12)
        w = float(np.clip(w - lam * (g - 0.1), -0.75, 1.0))
    assert abs(tr.error[0, -1]) < 1e-3


def test_negative_mu_flips_the_step():
    m = peaked(sign=-1.0)
    I0 = Interface([1.0, -0.75, 0.0])
    start = ActuatorBank(m, 1, initial=I0).output[0]
    goal = start + 0.5 * (ActuatorBank(m, 1, initial=I0).pulse(np.array([1.0]))[0] - start)
    lam = 0.5 * lambda_bound(sector_bounds(m, alpha2=1.0, beta2=-0.75), sign=-1)
    up = run_control(ActuatorBank(m, 1, initial=I0), goal, 0.2, lam=lam, clamp=(-0.75, 1.0), sign=-1,
                     max_pulses=60, tol=1e-3)
    assert up.converged[0]
    wrong = run_control(ActuatorBank(m, 1, initial=I0), goal, 0.2, lam=lam, clamp=(-0.75, 1.0), sign=1,
                        max_pulses=60, tol=1e-3)
    assert not wrong.converged[0]


def test_stops_at_tolerance_and_clamps():
    m = peaked()
    tr = run_control(ActuatorBank(m, 3, initial=Interface([1.0, -0.75, 0.0])), [0.0, 0.1, 0.2], 5.0,
                     lam=0.05, clamp=(-0.75, 1.0), tol=0.01, max_pulses=200)
    assert np.all(tr.w[~np.isnan(tr.w)] <= 1.0) and np.all(tr.converged)
    assert np.all(tr.pulses < 200)
    for c in range(3):
        assert np.all(np.isnan(tr.w[c, tr.pulses[c]:]))


def test_gain_warning_and_bad_arguments():
    ctrl = RemnantController(alpha2=1400, beta2=-850, lam=0.3, lambda_bound=0.29)
    assert "at or above" in ctrl.gain_warning
    bank = ActuatorBank(materials.paper(), 1, initial=materials.PAPER_I0)
    for kw, match in [({"lam": -1}, "positive"), ({"rule": "newton"}, "rule"), ({"clamp": (1, -1)}, "clamp"),
                      ({"max_pulses": 0}, "max_pulses"), ({"reversal": "sideways"}, "reversal")]:
        args = {"lam": 0.28, "clamp": (-850, 1400)} | kw
        with pytest.raises(ValueError, match=match):
            run_control(bank, 250, 500, **args)
    with pytest.raises(ValueError, match="gamma_d"):
        run_control(bank, np.nan, 500, lam=0.28, clamp=(-850, 1400))


def test_reset_reversal_approaches_from_above_and_resets_on_overshoot():
    """reversal="reset" on the paper material: an overshoot gets one pulse to alpha2, which restores
    the reset remnant exactly; the channel then re-approaches from above and converges."""
    mat = materials.paper()
    bank = ActuatorBank(mat, 2, initial="negative")
    bank.pulse(np.full(2, 1400.0))
    g_reset = bank.output.copy()
    # channel 0 starts too deep (its first pulse overshoots), channel 1 too shallow
    tr = run_control(bank, [200.0, 200.0], [-600.0, -200.0], lam=2.0, clamp=(-850.0, 1400.0), tol=1.0,
                     max_pulses=30, reversal="reset")
    assert tr.converged.all()
    assert tr.error[0, 1] < -1.0 and tr.w[0, 1] == 1400.0          # overshot, so reset
    assert tr.remnant[0, 2] == g_reset[0]                          # the reset state, exactly
    for c, start in ((0, 3), (1, 1)):  # channel 0: from its re-approach after the reset on
        w = tr.w[c, :tr.pulses[c]]
        assert np.all((w <= 0.0) | (w == 1400.0))                  # no upward correction but the reset
        assert np.all(tr.error[c, start:tr.pulses[c]] > 1.0)       # approached from above: no overshoot
    assert tr.pulses[1] <= 4 and 1400.0 not in tr.w[1]             # from above: no reset needed


def test_reset_reversal_needs_the_reset_state():
    from remnant.mirror.arrayfile import validate

    base = {"name": "x", "geometry": {"layout": "square", "nx": 4, "ny": 4, "pitch_mm": 1.0},
            "material": {"name": "paper"}, "drivers": {"count": 1}, "pulse": {"clamp_V": [-850.0, 1400.0]}}
    assert validate(base).controller["reversal"] == "reset"
    with_i0 = dict(base, controller={"initial": [1400.0, -800.0, 0.0]})
    assert validate(with_i0).controller["reversal"] == "edge"
    with pytest.raises(ValueError, match="reversal = 'reset'"):
        validate(dict(base, controller={"initial": [1400.0, -800.0, 0.0], "reversal": "reset"}))
