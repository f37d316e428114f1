"""The traced u(t), y(t) have a strictly increasing time axis that ends each pulse at its slot's time."""

import numpy as np

from remnant.io.observers import CollectingObserver
from remnant.mirror.arrayfile import validate
from remnant.shaping import shape

SPEC = {"name": "t", "geometry": {"layout": "square", "nx": 3, "ny": 3, "pitch_mm": 1.0},
        "material": {"name": "paper"}, "drivers": {"count": 1},
        "pulse": {"clamp_V": [-850.0, 1400.0], "samples_per_pulse": 8, "tau_s": 0.001},
        "crosstalk": {"neighbour": 0.05}, "sensor": {"noise_nm": 0.0}, "controller": {"max_pulses": 20}}


def test_trace_time_increases_strictly():
    obs = CollectingObserver()
    shape(validate(SPEC), "remnant=200", observer=obs, traced=[0, 4])
    t = np.concatenate([tr.t_s for tr in obs.trace_list])
    assert t.size > 0 and np.all(np.diff(t) > 0), "time goes backwards"
    slots = np.concatenate([b.slot for b in obs.blocks])
    m = t.size // slots.size  # samples per pulse; the last one sits at its slot's time, (slot + 1) tau
    assert m * slots.size == t.size
    np.testing.assert_allclose(t[m - 1::m], (slots + 1) * 0.001)
