"""The shaping benchmark replays exactly the pulses of the run, in both orders.

`remnant bench shaping` times the engine alone on every pulse of a run: once as a
train per channel, once slot by slot (the order the closed loop pulses in). Both are
built from the run's records alone, so they must reproduce the remnants the run
recorded after each driver pulse, and end in the same state as each other.
"""

import numpy as np
import pytest

from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.scale.bench import _by_channel, _by_slot, _replay, _run_pulses, _same_state
from remnant.shaping import plan_run, start_run


def _spec(neighbour, all_to_all):
    return validate({
        "name": "replay",
        "geometry": {"nx": 6, "ny": 4, "pitch_mm": 1.0, "segments": [2, 1]},
        "material": {"name": "paper", "gain_spread": 0.03, "seed": 5},
        "drivers": {"count": 3, "wiring": "interleaved"},
        "pulse": {"clamp_V": [-850.0, 1400.0]},
        "crosstalk": {"neighbour": neighbour, "all_to_all": all_to_all},
        "sensor": {"noise_nm": 0.2},
        "controller": {"max_pulses": 40, "policy": "round-robin", "tol_nm": 1.0},
    })


@pytest.mark.parametrize("neighbour, all_to_all", [(0.05, 0.0), (0.06, 0.03)])
def test_both_replays_reproduce_the_run(neighbour, all_to_all):
    m = build_mirror(_spec(neighbour, all_to_all))
    plan, bank = plan_run(m, "Z4=60,Z2=30")
    reset = bank.copy()
    run = start_run(m, plan, bank, seed=2)
    blocks = []
    while not run.done and run.state.slot < run.slot_limit:
        block = run.step(7)[0]
        if len(block) == 0:
            break
        blocks.append(block)
    slot, chan, amp = _run_pulses(m, [(b.channel, b.w) for b in blocks])
    per_slot = _by_slot(slot, chan, amp)
    trains = _by_channel(slot, chan, amp, m.channels)
    assert sum(W.size for _, W, _ in per_slot) == sum(W.size for _, W, _ in trains) == amp.size
    assert all(np.all(np.diff(idx) > 0) for idx, _, _ in per_slot)  # one call per slot: distinct channels
    _, by_slot = _replay(reset, per_slot)
    _, by_channel = _replay(reset, trains)
    np.testing.assert_array_equal(by_slot.output, by_channel.output)
    assert _same_state(by_slot.state, by_channel.state) and not _same_state(by_slot.state, reset.state)
    np.testing.assert_allclose(by_slot.output, run.bank.output, rtol=0, atol=1e-9)
    # each driver pulse's remnant, as the run recorded it, from the slot-by-slot replay's outputs
    busy = np.unique(slot)
    assert busy.size == len(per_slot) and busy.size > 5
    rows = {int(s): k for k, s in enumerate(busy)}
    s0 = 0
    checked = 0
    for b in blocks:
        for s in range(len(b)):
            for d, c in enumerate(b.channel[s]):
                if c < 0:
                    continue
                idx, _, out = per_slot[rows[s0 + s]]
                got = out[np.searchsorted(idx, c), 0]
                np.testing.assert_allclose(got, b.true[s, d], rtol=0, atol=1e-9)
                checked += 1
        s0 += len(b)
    assert checked == int(sum((b.channel >= 0).sum() for b in blocks))


def test_a_driver_pulse_of_zero_amplitude_is_replayed():
    """The law can send w = 0 (a re-approach clamped at 0 V); the loop pulses and reads that channel, so
    the replay keeps the pulse, although its amplitude sums to 0 and a sparse sum drops it."""
    m = build_mirror(_spec(0.05, 0.0))
    ch = np.full((2, m.drivers), -1)
    w = np.full((2, m.drivers), np.nan)
    ch[0, 0], w[0, 0] = 0, 0.0
    ch[1, 0], w[1, 0] = 0, 100.0
    slot, chan, amp = _run_pulses(m, [(ch, w)])
    first = slot == 0
    assert chan[first].tolist() == [0] and amp[first].tolist() == [0.0]
    assert sorted(chan[~first].tolist()) == sorted([0, *m.xt_idx[m.xt_ptr[0]:m.xt_ptr[1]].tolist()])
    per_slot = _by_slot(slot, chan, amp)
    assert [idx.tolist() for idx, _, _ in per_slot][0] == [0]
