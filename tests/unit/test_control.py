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


def test_a_false_overshoot_is_forgotten_when_no_curve_within_the_bound_can_have_made_it():
    """An outlier that made a depth look past the target must not pin the channel short of it for good.

    The trap of ``tests/unit/test_faults.py::test_dropouts_and_outliers`` (seed 3, channel 62): a reading
    at -767.87 V came 40 nm low, so -767.87 V counted as an overshoot; the channel then sat at
    -767.82 V, 33 nm above its target, its steps halving towards -767.87 V until its pulses ran out.
    """
    from remnant.control.laws import APPROACH, FALSE_OVERSHOOT, _one_sided, _rising

    lo, hi, lam, slope_max, tol = -850.0, 1400.0, 0.2, 6.0, 1.0
    S = np.zeros((1, 4))
    S[0, :3] = [0.0, hi, -767.82]  # reset to alpha2, then down to -767.82 V (stack top at index 2)
    law = dict(w_prev=-767.78, g_prev=6.67, g=6.55, slope=4.0, kicks=0, lam=lam, sign=1.0, slope_max=slope_max,
               lo=lo, hi=hi, tol=tol, S=S, i=0, K=2)
    # 33 nm still to go, 0.05 V short of the recorded overshoot: 640 nm/V, beyond 100 x 6 nm/V
    nxt, *_, w_over = _one_sided(-767.82, 33.0, w_over=-767.87, **law)
    assert w_over == lo and nxt == pytest.approx(-767.82 - (1.0 - APPROACH) * 33.0 / 4.0)
    # the same 33 nm, 0.1 V short: a curve that steep is within the factor, so the overshoot is believed
    # and the step stops halfway to it
    nxt, *_, w_over = _one_sided(-767.82, 33.0, w_over=-767.92, **law)
    assert w_over == -767.92 and nxt == pytest.approx(-767.87)
    # the boundary: |e| - tol against FALSE_OVERSHOOT slope_max gap
    gap = 0.02
    e_edge = tol + FALSE_OVERSHOOT * slope_max * gap
    assert _one_sided(-767.82, e_edge * 0.99, w_over=-767.82 - gap, **law)[-1] == -767.82 - gap
    assert _one_sided(-767.82, e_edge * 1.01, w_over=-767.82 - gap, **law)[-1] == lo
    # reversal="rise", the mirror image: approached from below (e < 0), w_over the lowest height that overshot
    S2 = np.zeros((1, 4))
    S2[0, :3] = [0.0, -800.0, 700.0]
    rise = dict(w_prev=699.9, g_prev=-40.0, g=-39.0, slope=4.0, kicks=0, lam=lam, sign=1.0, slope_max=slope_max,
                lo=lo, hi=hi, floor=-800.0, tol=tol, S=S2, i=0, K=2)
    nxt, *_, w_over = _rising(700.0, -33.0, w_over=700.05, **rise)
    assert w_over == hi and nxt == pytest.approx(700.0 + (1.0 - APPROACH) * 33.0 / 4.0)
    assert _rising(700.0, -33.0, w_over=700.1, **rise)[-1] == 700.1
    e_rise = tol + FALSE_OVERSHOOT * slope_max * gap
    assert _rising(700.0, -e_rise * 0.99, w_over=700.0 + gap, **rise)[-1] == 700.0 + gap
    assert _rising(700.0, -e_rise * 1.01, w_over=700.0 + gap, **rise)[-1] == hi
    # mu < 0 on Q (sign -1): the remnant rises as the pulses go deeper, so the own side is e < -tol
    neg = dict(law, slope=-4.0, sign=-1.0, g_prev=-6.67, g=-6.55)
    nxt, *_, w_over = _one_sided(-767.82, -33.0, w_over=-767.87, **neg)
    assert w_over == lo and nxt == pytest.approx(-767.82 - (1.0 - APPROACH) * 33.0 / 4.0)
    assert _one_sided(-767.82, -33.0, w_over=-767.92, **neg)[-1] == -767.92
    # the gap is the deepest input's: a stack deeper than w_over (crosstalk went there) forgets it too
    S[0, 2] = -767.95
    assert _one_sided(-767.82, 2.0, w_over=-767.87, **law)[-1] == lo
