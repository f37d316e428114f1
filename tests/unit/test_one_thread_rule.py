"""A default run's trace replay runs the serial sampled kernel, whatever its size and thread count.

The replay samples a few traced channels over a whole chunk of slots: enough work to go to threads by
size alone, though it takes well under a millisecond. On the calling thread, a cold first run never
compiles the parallel sampled kernel for it (2-3 s of compiling).
"""

import types

import numba
import numpy as np
import pytest

from remnant._jit import set_threads
from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.preisach import kernels as K
from remnant.preisach.bank import _SERIAL_WORK, _threaded
from remnant.shaping import plan_run, start_run


def _refuse(*_args):
    raise AssertionError("the parallel kernel was called")


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads to tell the flavours apart")
def test_the_trace_replay_stays_on_the_calling_thread():
    spec = validate({"name": "t", "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
                     "material": {"name": "paper"}, "drivers": {"count": 1},
                     "pulse": {"clamp_V": [-850.0, 1400.0], "samples_per_pulse": 200},
                     "sensor": {"noise_nm": 0.2}, "controller": {"max_pulses": 40}})
    m = build_mirror(spec)
    plan, bank = plan_run(m, "remnant=250")
    run = start_run(m, plan, bank, 0, traced=np.arange(4))
    ref = run.trace_bank.copy()
    serial_only = types.SimpleNamespace(**{k: getattr(K, k) for k in dir(K) if k.startswith("_")})
    serial_only._apply = _refuse
    run.trace_bank._kernels = serial_only
    saved = set_threads(None)
    try:
        set_threads(2)
        _, traces = run.step(256)  # 4 traced channels x 200 samples per slot: over _SERIAL_WORK
    finally:
        set_threads(saved)
    assert traces.u.size >= _SERIAL_WORK and _threaded(traces.u.size)
    np.testing.assert_array_equal(traces.y, ref.apply(traces.u))  # the same samples as the public apply
