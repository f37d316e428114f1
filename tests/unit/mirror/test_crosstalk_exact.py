"""Crosstalk goes through the Preisach engine exactly as the scheduler documents it.

A run's SlotBlocks say which channel every driver pulsed with which amplitude.
From them alone (and the mirror's crosstalk tables) the test rebuilds the
amplitude every channel felt in every slot: its own driver pulse, plus
``c_ij * w_j`` of the channels pulsed in the same slot, plus the all-to-all
``c_all * (sum of the segment's pulses - own)``. Replayed one channel at a time
through a fresh bank from the same reset, these must give the run's final
remnants and the remnants the run recorded after each driver pulse.
"""

import numpy as np
import pytest

from remnant.mirror.arrayfile import validate
from remnant.mirror.model import build_mirror
from remnant.preisach import ActuatorBank
from remnant.shaping import plan_run, start_run


def _spec(neighbour=0.0, all_to_all=0.0, segments=(2, 1), matrix=None):
    xt = {"neighbour": neighbour, "all_to_all": all_to_all}
    if matrix:
        xt["matrix"] = matrix
    return validate({
        "name": "xt",
        "geometry": {"nx": 4, "ny": 4, "pitch_mm": 1.0, "segments": list(segments)},
        "material": {"name": "paper", "gain_spread": 0.03, "seed": 4},
        "drivers": {"count": 3, "wiring": "interleaved"},
        "pulse": {"clamp_V": [-850.0, 1400.0]},
        "crosstalk": xt,
        "sensor": {"noise_nm": 0.2},
        "controller": {"max_pulses": 40, "policy": "round-robin", "tol_nm": 1.0},
    })


def _run(spec, target="Z4=60,Z2=30", chunk=5):
    m = build_mirror(spec)
    plan, bank = plan_run(m, target)
    reset = bank.output.copy()
    run = start_run(m, plan, bank, seed=3)
    blocks = []
    while not run.done and run.state.slot < run.slot_limit:
        block = run.step(chunk)[0]
        if len(block) == 0:
            break
        blocks.append(block)
    return m, run, reset, blocks


def _felt(m, channel_row, w_row, with_crosstalk=True):
    """{channel: amplitude} every touched channel felt in one slot (a pure-Python reference)."""
    seg_of = m.layout.segment_of
    drv_seg = np.repeat(np.arange(m.segments), np.diff(m.seg_drv_ptr))
    amp = {}
    busy_segments = set()
    sum_w = np.zeros(m.segments)
    own = {}
    for d, c in enumerate(channel_row):
        if c < 0:
            continue
        c, w = int(c), float(w_row[d])
        busy_segments.add(int(drv_seg[d]))
        sum_w[drv_seg[d]] += w
        own[c] = w
        amp[c] = amp.get(c, 0.0) + w
        if not with_crosstalk:
            continue
        for k in range(m.xt_ptr[c], m.xt_ptr[c + 1]):
            i = int(m.xt_idx[k])
            amp[i] = amp.get(i, 0.0) + float(m.xt_val[k]) * w
    if with_crosstalk and m.c_all != 0.0:
        for g in busy_segments:
            for c in np.flatnonzero(seg_of == g):
                c = int(c)
                amp[c] = amp.get(c, 0.0) + m.c_all * (sum_w[g] - own.get(c, 0.0))
    return amp


def _replay(m, blocks, with_crosstalk=True):
    """Pulse each channel on its own through a fresh bank; return final remnants and per-pulse remnants."""
    lo, hi = m.clamp
    bank = ActuatorBank(m.material, m.channels, initial="negative", gain=m.gain)
    bank.pulse(np.full(m.channels, hi))
    reset = bank.output.copy()
    true = []
    for block in blocks:
        t = np.full(block.channel.shape, np.nan)
        for s in range(len(block)):
            amp = _felt(m, block.channel[s], block.w[s], with_crosstalk)
            after = {}
            for c, a in amp.items():
                after[c] = float(bank.pulse(np.array([a]), channels=[c])[0])
            for d, c in enumerate(block.channel[s]):
                if c >= 0:
                    t[s, d] = after[int(c)]
        true.append(t)
    return reset, bank.output, true


@pytest.mark.parametrize("kind", ["neighbour", "all_to_all", "both"])
def test_replay_of_felt_amplitudes_matches_the_run(kind):
    xt = {"neighbour": {"neighbour": 0.08}, "all_to_all": {"all_to_all": 0.05},
          "both": {"neighbour": 0.06, "all_to_all": 0.03}}[kind]
    m, run, reset, blocks = _run(_spec(**xt))
    assert m.segments == 2 and m.drivers == 6
    if "neighbour" in xt:
        assert m.xt_idx.size > 0
    assert sum(len(b) for b in blocks) > 5
    # several drivers pulse in the same slot, so crosstalk from different sources adds up
    assert max(int((b.channel >= 0).sum(axis=1).max()) for b in blocks) >= 4
    rep_reset, final, true = _replay(m, blocks)
    np.testing.assert_array_equal(rep_reset, reset)
    np.testing.assert_allclose(final, run.bank.output, rtol=0, atol=1e-9)
    for block, t in zip(blocks, true, strict=True):
        on = block.channel >= 0
        np.testing.assert_array_equal(np.isnan(block.true), ~on)
        np.testing.assert_allclose(t[on], block.true[on], rtol=0, atol=1e-9)
    # the reference is sensitive: the same driver pulses without their crosstalk end elsewhere
    _, bare, _ = _replay(m, blocks, with_crosstalk=False)
    assert np.abs(bare - run.bank.output).max() > 1e-3


def test_crosstalk_matrix_file_is_replayed_too(tmp_path):
    import scipy.sparse as sp

    N = 32
    rng = np.random.default_rng(7)
    C = np.zeros((N, N))
    for g in range(2):  # random couplings inside each segment only
        idx = np.arange(16 * g, 16 * (g + 1))
        C[np.ix_(idx, idx)] = rng.uniform(-0.04, 0.06, (16, 16)) * (rng.random((16, 16)) < 0.3)
    np.fill_diagonal(C, 0.0)
    f = tmp_path / "xt.npz"
    sp.save_npz(f, sp.csr_matrix(C))
    m, run, _, blocks = _run(_spec(neighbour=0.02, matrix=str(f)))
    # the mirror's table is C plus the neighbour term, by source channel
    got = np.zeros((N, N))
    for j in range(N):
        for k in range(m.xt_ptr[j], m.xt_ptr[j + 1]):
            got[m.xt_idx[k], j] += m.xt_val[k]
    rows, cols = m.layout.neighbours()
    want = C.copy()
    want[rows, cols] += 0.02
    np.testing.assert_allclose(got, want, atol=1e-15)
    _, final, _ = _replay(m, blocks)
    np.testing.assert_allclose(final, run.bank.output, rtol=0, atol=1e-9)


def test_crosstalk_changes_the_run():
    """With crosstalk 0 the same array ends elsewhere, so the replay above can fail."""
    _, run0, _, blocks0 = _run(_spec())
    _, run1, _, blocks1 = _run(_spec(neighbour=0.08, all_to_all=0.05))
    assert np.abs(run0.bank.output - run1.bank.output).max() > 1e-3
    assert (sum(len(b) for b in blocks0), int(run0.state.pulses.sum())) != \
        (sum(len(b) for b in blocks1), int(run1.state.pulses.sum()))
    # and with no crosstalk the replay is the plain per-channel pulse sequence
    m0 = build_mirror(_spec())
    assert m0.xt_idx.size == 0 and m0.c_all == 0.0
    _, final, _ = _replay(m0, blocks0)
    np.testing.assert_allclose(final, run0.bank.output, rtol=0, atol=1e-9)
