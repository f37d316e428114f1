"""The same seed gives the same shaping run, bit for bit, on 1 and on 2 numba threads."""

import numba
import numpy as np
import pytest

from remnant.io.record import ZarrRecorder
from remnant.mirror.arrayfile import validate
from remnant.shaping import shape
from resume_helpers import assert_same_store

SPEC = {
    "name": "det", "geometry": {"layout": "square", "nx": 8, "ny": 8, "pitch_mm": 1.0, "segments": [2, 1]},
    "material": {"name": "paper", "gain_spread": 0.03, "seed": 2},
    "drivers": {"count": 3}, "pulse": {"clamp_V": [-850.0, 1400.0]},
    "crosstalk": {"neighbour": 0.05}, "sensor": {"noise_nm": 0.3},
    "controller": {"tol_nm": 1.0, "max_pulses": 60},
}


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_thread_count_does_not_change_the_run(tmp_path):
    spec = validate(SPEC)
    saved = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = shape(spec, "Z4=60,Z5=20", seed=7, observer=ZarrRecorder(tmp_path / "one.zarr"))
        numba.set_num_threads(2)
        two = shape(spec, "Z4=60,Z5=20", seed=7, observer=ZarrRecorder(tmp_path / "two.zarr"))
    finally:
        numba.set_num_threads(saved)
    # bit-identical stores (every array; summaries but for wall time)
    assert assert_same_store(str(tmp_path / "one.zarr"), str(tmp_path / "two.zarr")) > 20
    assert one.slots == two.slots and one.pulses == two.pulses
    np.testing.assert_array_equal(one.remnant, two.remnant)
    np.testing.assert_array_equal(one.pulse_count, two.pulse_count)
    other = shape(spec, "Z4=60,Z5=20", seed=8)
    assert not np.array_equal(other.remnant, one.remnant)  # the seed matters, so the check can fail
