"""Fault injection: dead channels, failed drivers, sensor dropouts and outliers."""

import numpy as np
import pytest

from remnant.mirror.arrayfile import load_array, validate
from remnant.shaping import shape

SMALL = {
    "name": "faulty", "geometry": {"layout": "square", "nx": 8, "ny": 8, "pitch_mm": 1.0},
    "material": {"name": "paper", "gain_spread": 0.02, "seed": 1}, "drivers": {"count": 4},
    "pulse": {"clamp_V": [-850.0, 1400.0]}, "crosstalk": {"neighbour": 0.03},
    "sensor": {"noise_nm": 0.2}, "controller": {"tol_nm": 1.0, "max_pulses": 80},
}


def small(**sections):
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in SMALL.items()}
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return validate(data)


def test_dm32_with_dead_channels_and_noisy_sensor_reports_and_reaches_best_surface():
    base = load_array("dm-32x32")
    spec = base.with_changes(faults={"dead_fraction": 0.01, "seed": 4}, sensor={"noise_nm": 5.0},
                             controller={"tol_nm": 15.0})
    res = shape(spec, "Z4=100", seed=2)
    dead = np.array(res.faults["dead"])
    assert dead.size == round(0.01 * res.channels)
    assert np.all(res.pulse_count[dead] == 0)                 # a stuck actuator is never driven
    assert res.converged                                         # every healthy channel within 15 nm
    healthy = np.setdiff1d(np.arange(res.channels), dead)
    assert np.all(np.abs(res.error[healthy]) <= 15.0 + 5 * 5.0)
    # the residual is the re-solved fitting error plus what the noisy sensor leaves
    assert res.residual_rms_nm <= res.fit_rms_nm + 10.0
    clean = shape(base, "Z4=100", seed=2)
    assert res.residual_rms_nm > clean.residual_rms_nm          # the faults do cost something
    print(f"\n1% dead + 5 nm noise: residual {res.residual_rms_nm:.2f} nm (fitting {res.fit_rms_nm:.2f}, "
          f"control {res.control_rms_nm:.2f}); fault-free {clean.residual_rms_nm:.2f} nm; dead {dead.tolist()}")


def test_failed_driver_rewired_or_left_unpulsed():
    rewired = shape(small(faults={"failed_drivers": [1]}), "Z4=40", seed=0)
    assert rewired.converged and rewired.faults["rewired"] == 16 and not rewired.faults["orphaned"]
    stranded = shape(small(faults={"failed_drivers": [1], "rewire": False}), "Z4=40", seed=0)
    orphans = np.array(stranded.faults["orphaned"])
    assert orphans.size == 16 and np.all(stranded.pulse_count[orphans] == 0)
    # the run completes and reports them; the healthy channels next to a stranded row, asked for
    # remnants close to the reset value, are the hard ones (not asserted to converge)
    assert stranded.slots > 0 and "16 left unpulsed" in " ".join(stranded.notes)


def test_dropouts_and_outliers():
    """A 40 nm outlier costs pulses, not the run: it may make a depth look past the target, and the law
    then forgets that overshoot once the sector bound rules it out (``laws.FALSE_OVERSHOOT``).

    Before that rule, on these seeds 0-7 with the Box-Muller noise of ede4ece: with dropouts and the
    median of three, seeds 2 and 5 left a channel 20-34 nm off (seeds 2, 3 and 5 with the ziggurat's
    noise); with one reading and no dropouts, 7 of 8 runs failed, up to 499 nm off.
    """
    spec = small(sensor={"dropout": 0.1, "outliers": 0.05, "outlier_nm": 40.0, "readings": 3})
    for seed in range(8):
        res = shape(spec, "Z4=40", seed=seed)
        assert res.converged and res.max_abs_error_nm < 2.0, seed
    # one reading, or the median of three (which rejects single outliers), without dropouts
    runs = {r: [shape(small(sensor={"outliers": 0.05, "outlier_nm": 40.0, "readings": r}), "Z4=40", seed=seed)
                for seed in range(8)] for r in (1, 3)}
    assert all(x.converged and x.max_abs_error_nm < 2.0 for x in runs[1] + runs[3])
    assert sum(x.pulses for x in runs[3]) < 0.95 * sum(x.pulses for x in runs[1])


@pytest.mark.parametrize("faults, match", [({"dead_channels": [999]}, "out of range"),
                                           ({"failed_drivers": [7]}, "out of range"),
                                           ({"dead_fraction": 0.7}, "<= 0.5"),
                                           ({"rewire": "yes"}, "true or false")])
def test_bad_fault_settings(faults, match):
    with pytest.raises(ValueError, match=match):
        shape(small(faults=faults), "Z4=40")
