"""Which flavour an engine call runs: one thread never runs (so never compiles) a parallel kernel.

A default run's trace replay (a few channels over a whole chunk of slots) is large enough to
go to threads by work alone; it runs on the calling thread, so a cold first run does not compile
the parallel sampled kernel for it.
"""

import types

import numpy as np

from remnant._jit import set_threads
from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.preisach import ActuatorBank
from remnant.preisach import kernels as K
from remnant.preisach.bank import _SERIAL_WORK, _threaded
from remnant.preisach.materials import paper
from remnant.shaping import plan_run, start_run


def _refuse(*_args):
    raise AssertionError("the parallel kernel was called")


def _serial_only():
    """The engine's kernels with the parallel flavours replaced by a refusal."""
    ns = types.SimpleNamespace(**{k: getattr(K, k) for k in dir(K) if k.startswith("_")})
    ns._apply = ns._pulse = _refuse
    return ns


def test_one_thread_runs_the_serial_flavour():
    saved = set_threads(None)
    try:
        set_threads(1)
        assert not _threaded(10 * _SERIAL_WORK)
        bank = ActuatorBank(paper(), 64)
        bank._kernels = _serial_only()
        u = np.linspace(0.0, 900.0, 4 * _SERIAL_WORK // 64).reshape(1, -1).repeat(64, axis=0)
        bank.apply(u)  # work 4 x _SERIAL_WORK: threads by size, but one thread is set
        bank.pulse_train(np.full((64, 3 * _SERIAL_WORK // 64), -300.0))
    finally:
        set_threads(saved)
    if saved > 1:
        assert _threaded(10 * _SERIAL_WORK)


def test_the_trace_replay_stays_on_the_calling_thread():
    spec = validate({"name": "t", "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
                     "material": {"name": "paper"}, "drivers": {"count": 1},
                     "pulse": {"clamp_V": [-850.0, 1400.0], "samples_per_pulse": 200},
                     "sensor": {"noise_nm": 0.2}, "controller": {"max_pulses": 40}})
    m = build_mirror(spec)
    plan, bank = plan_run(m, "remnant=250")
    run = start_run(m, plan, bank, 0, traced=np.arange(4))
    run.trace_bank._kernels = _serial_only()
    block, traces = run.step(256)  # 4 traced channels x 200 samples per slot: over _SERIAL_WORK
    assert traces.u.size >= _SERIAL_WORK and traces.y.shape == traces.u.shape
    assert np.isfinite(traces.y).all()
