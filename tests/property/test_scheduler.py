"""Properties of the multiplexed scheduler over random small arrays.

Wiring: every channel has exactly one driver, of its own segment. Slots: a
driver pulses at most one channel per slot, no channel is pulsed by two
drivers, and a channel is only ever pulsed by its own driver. A run ends only
when every channel is within tolerance or out of pulses.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from remnant.control.scheduler import ACTIVE, CONVERGED, EXHAUSTED
from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.shaping import plan_run, shape, start_run


@st.composite
def arrays(draw):
    layout = draw(st.sampled_from(["square", "hex"]))
    nx, ny = draw(st.integers(2, 6)), draw(st.integers(2, 6))
    segments = draw(st.sampled_from([[1, 1], [2, 1], [1, 2]]))
    drivers = draw(st.integers(1, min(4, nx * ny)))
    data = {
        "name": "prop",
        "geometry": {"layout": layout, "nx": nx, "ny": ny, "pitch_mm": 1.0, "segments": segments},
        "material": {"name": "paper", "gain_spread": draw(st.sampled_from([0.0, 0.03])), "seed": 1},
        "drivers": {"count": drivers, "wiring": draw(st.sampled_from(["interleaved", "blocks"]))},
        "pulse": {"clamp_V": [-850.0, 1400.0]},
        "crosstalk": {"neighbour": draw(st.floats(0.0, 0.1)),
                      "all_to_all": draw(st.sampled_from([0.0, 0.0, 0.02, 0.05]))},
        "sensor": {"noise_nm": draw(st.sampled_from([0.0, 0.2]))},
        "controller": {"policy": draw(st.sampled_from(["round-robin", "worst-first"])),
                       "rule": draw(st.sampled_from(["fixed", "secant"])),
                       "max_pulses": draw(st.integers(2, 12))},
    }
    target = draw(st.sampled_from(["Z4=60", "Z2=40,Z6=-20", "remnant=150"]))
    return validate(data), target, draw(st.integers(0, 3)), draw(st.sampled_from([1, 7, 64]))


def _check_wiring(m):
    N, D, G = m.channels, m.drivers, m.segments
    seg = m.layout.segment_of
    # (a) the driver CSR lists every channel exactly once, each under its driver_of
    assert np.array_equal(np.sort(m.drv_ch), np.arange(N))
    for d in range(D):
        ch = m.drv_ch[m.drv_ch_ptr[d]:m.drv_ch_ptr[d + 1]]
        assert ch.size >= 1
        assert np.all(m.driver_of[ch] == d)
    # a driver's channels all lie in its segment, and segment g owns drivers seg_drv_ptr[g]..
    for g in range(G):
        ch = m.seg_ch[m.seg_ch_ptr[g]:m.seg_ch_ptr[g + 1]]
        assert np.all(seg[ch] == g)
        drv = np.arange(m.seg_drv_ptr[g], m.seg_drv_ptr[g + 1])
        assert set(np.unique(m.driver_of[ch]).tolist()) == set(drv.tolist())
    assert np.array_equal(np.sort(m.seg_ch), np.arange(N))
    # crosstalk never leaves a segment
    src = np.repeat(np.arange(N), np.diff(m.xt_ptr))
    assert np.all(seg[src] == seg[m.xt_idx])


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arrays())
def test_scheduler_pulses_only_own_channels_once_per_slot(case):
    spec, target, seed, chunk = case
    m = build_mirror(spec)
    _check_wiring(m)
    plan, bank = plan_run(m, target)
    run = start_run(m, plan, bank, seed)
    drv_seg = np.repeat(np.arange(m.segments), np.diff(m.seg_drv_ptr))
    slots, pulses = [], np.zeros(m.channels, dtype=np.int64)
    while not run.done and run.state.slot < run.slot_limit:
        block = run.step(chunk)[0]
        if len(block) == 0:
            break
        slots.append(block.slot)
        ch = block.channel
        assert ch.shape == (len(block), m.drivers)
        for s in range(len(block)):
            row = ch[s]
            on = row >= 0
            # (b) no channel pulsed by two drivers in one slot (a column holds one channel by construction)
            assert np.unique(row[on]).size == int(on.sum())
            # (c) each pulsed channel belongs to the driver that pulsed it, in that driver's segment
            d = np.flatnonzero(on)
            assert np.array_equal(m.driver_of[row[on]], d)
            assert np.array_equal(m.layout.segment_of[row[on]], drv_seg[d])
            # idle drivers record nothing
            assert np.all(np.isnan(block.w[s, ~on])) and np.all(np.isnan(block.true[s, ~on]))
            assert np.all(np.isfinite(block.w[s, on]))
            assert np.all((block.w[s, on] >= m.clamp[0]) & (block.w[s, on] <= m.clamp[1]))
        np.add.at(pulses, ch[ch >= 0], 1)
    # slots are consecutive from 1, and the recorded pulses are the ones the state counted
    if slots:
        allslots = np.concatenate(slots)
        assert np.array_equal(allslots, np.arange(1, allslots.size + 1))
    assert np.array_equal(pulses, run.state.pulses)
    assert pulses.max(initial=0) <= run.max_pulses
    _check_finished(run)


def _check_finished(run):
    """Every channel ended converged, or exhausted with its whole pulse budget used."""
    st = run.state
    assert run.done
    assert not np.any(st.status == ACTIVE)
    assert np.all(st.pulses[st.status == EXHAUSTED] == run.max_pulses)
    assert np.all(np.abs(st.e_meas[st.status == CONVERGED]) <= run.tol)
    assert int(st.drv_active.sum()) == 0


# Runs the old slot limit (busiest driver's channels x max_pulses) cut short with channels
# still active: one driver idles while crosstalk from the others re-activates its channels.
CUT_SHORT = [
    ({"nx": 2, "ny": 4}, 4, 0.034, 4, "worst-first", "secant", "Z2=40,Z6=-20"),
    ({"nx": 4, "ny": 6}, 4, 0.095, 8, "round-robin", "fixed", "Z2=40,Z6=-20"),
    ({"nx": 4, "ny": 3}, 3, 0.048, 4, "round-robin", "secant", "Z2=40,Z6=-20"),
]


def test_run_is_not_cut_short_by_the_slot_limit():
    for geo, drivers, nb, max_pulses, policy, rule, target in CUT_SHORT:
        spec = validate({
            "name": "cut", "geometry": {**geo, "pitch_mm": 1.0},
            "material": {"name": "paper", "gain_spread": 0.03},
            "drivers": {"count": drivers, "wiring": "interleaved"}, "pulse": {"clamp_V": [-850.0, 1400.0]},
            "crosstalk": {"neighbour": nb, "all_to_all": 0.05}, "sensor": {"noise_nm": 0.2},
            "controller": {"max_pulses": max_pulses, "policy": policy, "rule": rule}})
        m = build_mirror(spec)
        plan, bank = plan_run(m, target)
        run = start_run(m, plan, bank, 0)
        while not run.done and run.state.slot < run.slot_limit:
            if len(run.step(64)[0]) == 0:
                break
        _check_finished(run)
        res = shape(spec, target, seed=0)
        assert not np.any(res.status == ACTIVE)
        assert np.array_equal(res.pulse_count, run.state.pulses)
