"""The wavefront sensor inside the slot loop: honest pixel noise through R, refreshed estimates, resume."""

import numpy as np
import pytest

from remnant.control.scheduler import _PIXEL_DROP_KEY, _PIXEL_KEY, _normal, _uniform
from remnant.mirror.arrayfile import load_array, validate
from remnant.mirror.model import build_mirror
from remnant.run.plan import plan_run
from remnant.run.resume import checkpoint_of, restore_state
from remnant.run.step import start_run
from remnant.shaping import shape

SPEC = {
    "name": "wf", "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
    "material": {"name": "paper", "gain_spread": 0.03, "seed": 2},
    "drivers": {"count": 3}, "pulse": {"clamp_V": [-850.0, 1400.0]},
    "crosstalk": {"neighbour": 0.05}, "sensor": {"kind": "wavefront", "noise_nm": 0.0},
    "controller": {"tol_nm": 1.0, "max_pulses": 60},
}

WF_TOML = """\
name = "wf"
[geometry]
nx = 6
ny = 6
pitch_mm = 1.0
[material]
name = "paper"
gain_spread = 0.03
seed = 2
[drivers]
count = 3
[pulse]
clamp_V = [-850.0, 1400.0]
[crosstalk]
neighbour = 0.05
[sensor]
kind = "wavefront"
noise_nm = 0.2
dropout = 0.002
"""


def _start(seed=0, **sensor):
    spec = validate({**SPEC, "sensor": {**SPEC["sensor"], **sensor}})
    m = build_mirror(spec)
    plan, bank = plan_run(m, "Z4=60")
    return m, plan, bank, start_run(m, plan, bank, seed)


def _pixel_noise(seed, slot, P, sigma, dropout=0.0):
    n = np.array([sigma * _normal(seed, slot, p + _PIXEL_KEY) for p in range(P)])
    kept = np.array([not (dropout > 0 and _uniform(seed, slot, p + _PIXEL_DROP_KEY) < dropout) for p in range(P)])
    return n, kept


def test_first_estimates_are_R_applied_to_hashed_pixel_noise():
    """At slot 0 every estimate is R[j] (A g + n - A r_d), with n hashed per (seed, slot, pixel)."""
    m, plan, bank, run = _start(seed=5, noise_nm=0.7)
    R = run.reconstructor.matrix()
    A = m.influence
    n, _ = _pixel_noise(5, 0, A.shape[0], 0.7)
    np.testing.assert_allclose(run.state.e_meas, R @ (A @ bank.output + n - A @ plan.remnant_target),
                               rtol=1e-10, atol=1e-9)
    # the noise is the pixels' through R (correlated between neighbours), not one number per channel
    est_noise = R @ n
    assert np.abs(est_noise).max() > 0.05
    C = np.corrcoef(np.stack([R @ _pixel_noise(5, s, A.shape[0], 1.0)[0] for s in range(200)]).T)
    assert abs(C[0, 1]) > 0.1  # neighbours 0 and 1 share pixels


def test_a_slot_refreshes_the_moved_channels_and_a_dropped_pixel_holds_its_readers():
    m, plan, bank, run = _start(seed=2, noise_nm=0.4, dropout=0.03)
    R = run.reconstructor.matrix().tocsr()
    A = m.influence.tocsc()
    before, g0 = run.state.e_meas.copy(), bank.output
    block, _ = run.step(1)
    g1 = bank.output
    n, kept = _pixel_noise(2, 1, A.shape[0], 0.4, 0.03)
    assert not kept.all()
    moved = np.unique(A[:, np.flatnonzero(g1 != g0)].nonzero()[0])
    touched = set(np.flatnonzero(g1 != g0)) | set(block.channel[block.channel >= 0])
    readers = set(A.tocsr()[moved].nonzero()[1]) | touched
    fresh = R @ (A @ g1 + n - A @ plan.remnant_target)
    held = 0
    for j in range(m.channels):
        row = R[j].indices
        if j in readers and kept[row].all():
            assert run.state.e_meas[j] == pytest.approx(fresh[j], abs=1e-9)
        else:  # not moved, or it reads a dropped pixel: its last estimate stays
            assert run.state.e_meas[j] == before[j]
            held += j in readers
    assert held > 0 and len(readers) > held


def test_every_estimate_stays_fresh_through_the_slots():
    """Noise-free, after each chunk every channel's estimate equals R (A g - A r_d) for the true
    remnants g: each channel whose pixels moved was refreshed, and the kernel's surface is A g."""
    m, plan, bank, run = _start()
    R = run.reconstructor.matrix()
    A = m.influence
    checked = 0
    while not run.done and checked < 6:
        block, _ = run.step(7)
        g = bank.output
        np.testing.assert_allclose(run.wavefront.surf, A @ g, atol=1e-9)
        np.testing.assert_allclose(run.state.e_meas, R @ (A @ g - A @ plan.remnant_target), atol=1e-9)
        pulsed = block.channel >= 0
        # side by side: the estimated remnant (measured) and the true one of each pulse
        assert not np.allclose(block.measured[pulsed], block.true[pulsed])
        checked += 1
    assert checked == 6


def test_resume_continues_bit_for_bit():
    """A run restored from a checkpoint (its surface cache rebuilt) continues as the uninterrupted one."""
    m, plan, bank, run = _start(seed=3, noise_nm=0.3)
    run.step(10)
    ck = checkpoint_of(run, 0, 10, 40)
    ck = {k: ({f: np.array(v) for f, v in x.items()} if isinstance(x, dict) else x) for k, x in ck.items()}
    ck["meta"] = {"slot": ck["slot"]}
    a = [run.step(10)[0] for _ in range(3)]
    m2, plan2, bank2, run2 = _start(seed=3, noise_nm=0.3)
    restore_state(run2, ck, "test")
    b = [run2.step(10)[0] for _ in range(3)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.channel, y.channel)
        np.testing.assert_array_equal(x.measured, y.measured)
    np.testing.assert_array_equal(run.state.e_meas, run2.state.e_meas)


def test_converges_with_the_wavefront_sensor():
    spec = validate({**SPEC, "sensor": {"kind": "wavefront", "noise_nm": 0.2}})
    r = shape(spec, "Z4=60", seed=1)
    assert r.converged and r.surface_converged and r.sensor == "wavefront"
    # what the controller believes: within tol at the last slot that reached each channel, and since
    # then no re-estimate beyond tol by more than its 3-sigma noise (REESTIMATE_SIGMAS)
    assert r.estimated_max_abs_error_nm <= 1.0 + 3.0 * 0.2 * r.reconstructor["noise_gain_max"]
    assert r.max_abs_error_nm < 2.0  # the truth, through R A's leak and the noise
    assert r.surface_max_nm <= r.surface_tol_nm
    assert r.reconstructor["nnz"] > 0 and 0 < r.reconstructor["leak"] < 1


def test_true_errors_beside_the_estimates():
    m, plan, bank, run = _start(noise_nm=0.3)
    block, _ = run.step(9)
    t = bank.output - plan.remnant_target
    assert block.true_rms_error[-1] == pytest.approx(np.sqrt(np.mean(t * t)), rel=1e-12)
    assert block.true_max_abs_error[-1] == pytest.approx(np.abs(t).max(), rel=1e-12)
    # the estimated ones are the sensor's, not the truth
    assert block.rms_error[-1] != pytest.approx(block.true_rms_error[-1], rel=1e-6)
    m, plan, bank, run = _start(kind="remnant")
    assert run.step(3)[0].true_rms_error is None


class _Killed(BaseException):
    pass


def test_store_resume_equals_uninterrupted(tmp_path):
    """Killed after some chunks and resumed, a wavefront run writes the store an uninterrupted one does,
    the true errors beside the estimated ones included."""
    from remnant.io.record import ZarrRecorder, open_run
    from remnant.shaping import resume_run
    from resume_helpers import assert_same_store

    class Quiet(ZarrRecorder):
        def fail(self, reason):
            pass

        def close(self):
            pass

    (tmp_path / "wf.toml").write_text(WF_TOML)
    spec = load_array(tmp_path / "wf.toml")

    def run(path, rec_cls=ZarrRecorder, progress=None):
        rec = rec_cls(str(path), overwrite=True, chunk_slots=8, shard_slots=32)
        return shape(spec, "Z4=60", seed=4, observer=rec, chunk=8, snapshot_every=40, progress=progress)

    ref = run(tmp_path / "ref.zarr")
    calls = []

    def kill(run_, block):
        calls.append(1)
        if len(calls) == 7:
            raise _Killed

    with pytest.raises(_Killed):
        run(tmp_path / "k.zarr", Quiet, kill)
    res = resume_run(str(tmp_path / "k.zarr"))
    assert res.slots == ref.slots and np.array_equal(res.remnant, ref.remnant)
    assert_same_store(str(tmp_path / "ref.zarr"), str(tmp_path / "k.zarr"))
    st = open_run(tmp_path / "ref.zarr")
    true, est = st.array("true_rms_error"), st.array("rms_error")
    assert true.shape == est.shape == (ref.slots,) and np.isfinite(true).all()
    assert true[-1] == pytest.approx(np.sqrt(np.mean(ref.error ** 2)), rel=1e-9)


def test_viewer_shows_true_beside_estimated(tmp_path, monkeypatch):
    pytest.importorskip("datafusion", reason="reading .rrd files needs rerun-sdk[catalog]")
    from rerun.chunk import RrdReader

    from remnant.io.observers import Broadcast
    from remnant.io.record import ZarrRecorder, open_run
    from remnant.io.viewer import RerunViewer, replay

    monkeypatch.delenv("RERUN", raising=False)
    spec = validate({**SPEC, "sensor": {"kind": "wavefront", "noise_nm": 0.2}})
    store = str(tmp_path / "wf.zarr")
    with Broadcast([ZarrRecorder(store), RerunViewer(rrd=tmp_path / "wf.rrd")]) as obs:
        shape(spec, "Z4=60", seed=1, observer=obs)
    want = open_run(store).array("true_rms_error")
    v = RerunViewer(rrd=tmp_path / "replay.rrd")
    replay(store, v)
    v.close()
    for rrd in ("wf.rrd", "replay.rrd"):
        st = RrdReader(str(tmp_path / rrd)).stream().collect()
        assert {"/residual/true_rms", "/residual/true_max_abs", "/residual/rms"} <= set(st.schema().entity_paths())
        df = st.reader("slot", contents="/residual/true_rms").to_pandas()
        col = "/residual/true_rms:Scalars:scalars"
        got = np.array([np.asarray(x, dtype=float)[0] for x in df[df[col].notna()].sort_values("slot")[col]])
        np.testing.assert_allclose(got, want)


def test_a_mirror_without_pixels_has_no_wavefront_sensor():
    from remnant.errors import InputError
    from remnant.run.parts import sub_mirror
    from remnant.run.sensing import reconstructor_of

    spec = validate({**SPEC, "geometry": {**SPEC["geometry"], "segments": [2, 1]}})
    part, _, _ = sub_mirror(spec, 0, 1)  # a part of a segmented run: no pixel grid
    with pytest.raises(InputError, match="needs a mirror with a pixel grid"):
        reconstructor_of(part)


def test_a_converged_channel_only_re_estimated_re_enters_beyond_the_estimates_noise():
    """A converged channel that no pulse or crosstalk of a slot reached (its remnant cannot have moved;
    it is only re-estimated because a pixel it reads moved) re-enters only when its new estimate is
    beyond ``tol + 3 noise_nm ||R[j, :]||_2``; a nearer estimate keeps it converged. A channel that
    crosstalk reached re-enters as soon as it is out of tolerance."""
    from remnant.control.scheduler import CONVERGED, REESTIMATE_SIGMAS

    noise, tol = 0.5, 1.0
    m, plan, bank, run = _start(seed=4, noise_nm=noise)
    margin = REESTIMATE_SIGMAS * noise * run.reconstructor.noise_gain
    kept = reached_out = 0
    for _ in range(150):
        if run.done:
            break
        status0, g0 = run.state.status.copy(), bank.output.copy()
        block, _ = run.step(1)
        pulsed = block.channel[block.channel >= 0]
        reached = set(pulsed.tolist())
        for p in pulsed:
            reached |= set(m.xt_idx[m.xt_ptr[p]:m.xt_ptr[p + 1]].tolist())
        np.testing.assert_array_equal(bank.output[sorted(set(range(m.channels)) - reached)],
                                      g0[sorted(set(range(m.channels)) - reached)])
        e = np.abs(run.state.e_meas)
        for j in np.flatnonzero(status0 == CONVERGED):
            if j in reached:
                reached_out += e[j] > tol
                assert (run.state.status[j] == CONVERGED) == (e[j] <= tol)
            else:
                assert (run.state.status[j] == CONVERGED) == (e[j] <= tol + margin[j])
                kept += tol < e[j] <= tol + margin[j]
    assert kept > 0 and reached_out > 0  # both cases happened
