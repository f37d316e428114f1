"""The slot loop's kernels: the serial and parallel shells agree, the per-slot pixel caches change nothing."""

import os

import numba
import numpy as np
import pytest

from remnant._jit import set_threads
from remnant.control import scheduler as S
from remnant.mirror.arrayfile import load_array, validate
from remnant.mirror.model import build_mirror
from remnant.run.plan import plan_run
from remnant.run.step import start_run

SEG = os.path.join(os.path.dirname(__file__), "scale", "seg-2x2.toml")


def test_slot_kernel_picks_the_parallel_shell_only_where_it_can_share_out():
    assert S.slot_kernel(4, 2) is S._run_slots
    assert S.slot_kernel(1, 2) is S._run_single
    assert S.slot_kernel(4, 1) is S._run_slots_serial


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_serial_and_parallel_slot_loops_agree_bit_for_bit():
    m = build_mirror(load_array(SEG))
    assert m.segments > 1
    runs = []
    saved = set_threads(None)
    try:
        for threads in (2, 1):  # 2: _run_slots over the segments; 1: _run_slots_serial
            set_threads(threads)
            plan, bank = plan_run(m, "Z4=60")
            run = start_run(m, plan, bank, 3)
            blocks = [run.step(40)[0] for _ in range(3)]
            runs.append((run, blocks))
    finally:
        set_threads(saved)
    (a, ba), (b, bb) = runs
    assert a.state.slot == b.state.slot > 1
    for k, v in a.state.arrays().items():
        np.testing.assert_array_equal(v, getattr(b.state, k), err_msg=k)
    np.testing.assert_array_equal(a.bank.output, b.bank.output)
    for x, y in zip(ba, bb, strict=True):
        for f in ("channel", "w", "measured", "true", "error", "rms_error", "max_abs_error", "converged"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f), err_msg=f)


def test_slot_estimates_hash_each_pixel_once_and_equal_the_plain_estimate():
    """``_estimate_slot`` (pixel dropout and noise cached per slot) gives ``_estimate``'s values bit for bit,
    whatever order the channels read in, and draws afresh in the next slot."""
    spec = validate({
        "name": "wf", "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
        "material": {"name": "paper", "gain_spread": 0.03, "seed": 2}, "drivers": {"count": 3},
        "pulse": {"clamp_V": [-850.0, 1400.0]}, "crosstalk": {"neighbour": 0.05},
        "sensor": {"kind": "wavefront", "noise_nm": 0.5, "dropout": 0.05}, "controller": {"tol_nm": 1.0}})
    m = build_mirror(spec)
    plan, bank = plan_run(m, "Z4=60")
    run = start_run(m, plan, bank, 7)
    wf, sensor = run.wavefront, run.sensor
    order = np.random.default_rng(0).permutation(m.channels)
    dropped = 0
    for slot in (5, 6):
        plain = [S._estimate(j, slot, 7, sensor, wf, sensor[1]) for j in range(m.channels)]
        cached = {j: S._estimate_slot(j, slot, 7, sensor, wf, sensor[1]) for j in order}
        for j in range(m.channels):
            assert cached[j][1] == plain[j][1]
            if plain[j][1]:
                assert cached[j][0] == plain[j][0]  # bit for bit
        dropped += sum(not ok for _, ok in plain)
        # drawn in this slot: every pixel a channel read, up to its first dropped one (then it stops)
        drop = np.array([S._uniform(7, slot, p + S._PIXEL_DROP_KEY) < sensor[1] for p in range(wf.surf.size)])
        read = np.zeros(wf.surf.size, dtype=bool)
        for j in range(m.channels):
            row = wf.pix[wf.ptr[j]:wf.ptr[j + 1]]
            stop = np.flatnonzero(drop[row])
            read[row[:stop[0] + 1] if stop.size else row] = True
        np.testing.assert_array_equal(wf.h_stamp == slot, read)
        np.testing.assert_array_equal(wf.h_drop[read] == 1, drop[read])
    assert dropped > 0


def test_two_resets_that_reach_one_channel_go_in_different_slots():
    """reversal="reset": two resets whose crosstalk reaches one channel would lift it by twice a reset's
    share at once (on hdm-64x64, worst-first, seed 0, that kept three neighbours in a livelock until two
    ran out of pulses); the second waits a slot, unpulsed and uncounted."""
    spec = validate({
        "name": "line", "geometry": {"layout": "square", "nx": 3, "ny": 1, "pitch_mm": 1.0},
        "material": {"name": "paper", "gain_spread": 0.0, "seed": 1}, "drivers": {"count": 3},
        "pulse": {"clamp_V": [-850.0, 1400.0]}, "crosstalk": {"neighbour": 0.05},
        "sensor": {"noise_nm": 0.0}, "controller": {"tol_nm": 1.0, "initial": "reset", "reversal": "reset"}})
    m = build_mirror(spec)
    assert len({int(d) for d in m.driver_of}) == 3  # one channel per driver: 0 and 2 can pulse together
    plan, bank = plan_run(m, "remnant=200")
    run = start_run(m, plan, bank, 0)
    st = run.state
    hi = m.clamp[1]
    st.w_next[[0, 2]] = hi  # both ends reset; channel 1, between them, is converged and is reached by both
    st.status[:] = S.CONVERGED
    st.status[[0, 2]] = S.ACTIVE
    st.drv_active[:] = np.bincount(m.driver_of[st.status == S.ACTIVE], minlength=m.drivers)
    st.conv[:] = 1
    st.pulses[:] = [3, 3, 3]
    first = run.step(1)[0]
    second = run.step(1)[0]
    pulsed = [sorted(int(c) for c in b.channel[0] if c >= 0) for b in (first, second)]
    assert pulsed[0] == [0] and 2 in pulsed[1]  # channel 2's reset waits a slot, then goes
    assert np.all(first.w[0][first.channel[0] >= 0] == hi)
    assert st.pulses[2] == 4  # the waiting slot cost no pulse
