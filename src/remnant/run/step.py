"""The slot loop: a run's state packed for the kernel and stepped in chunks; its result."""

from __future__ import annotations

import numba
import numpy as np

from ..control.laws import REVERSALS, RULES
from ..control.scheduler import (
    ACTIVE,
    CONVERGED,
    EXCLUDED,
    POLICIES,
    Law,
    SchedulerState,
    SlotRecord,
    Wiring,
    Work,
    _estimate_many,
    _sense_many,
    slot_kernel,
)
from ..declare import pack
from ..errors import InputError
from ..io.observers import SlotBlock, Traces
from ..mirror.model import Mirror, initial_interface
from ..mirror.targets import rms
from ..preisach import ActuatorBank
from ..preisach.signals import triangle_phase, triangle_train
from .plan import first_amplitudes, sensor_params
from .sensing import reconstructor_of, sensor_kind, sync_wavefront, wavefront_pack
from .state import Plan, ShapingResult

__all__ = ["DEFAULT_CHUNK", "Run", "start_run", "default_traced", "build_result"]

DEFAULT_CHUNK = 256


class Run:
    """A shaping run in progress: the mirror, the bank, the scheduler state; stepped in chunks."""

    def __init__(self, mirror: Mirror, plan: Plan, bank: ActuatorBank, state: SchedulerState, seed: int,
                 rule: str, policy: str, tol: float, max_pulses: int, sensor: np.ndarray, reversal: str = "edge",
                 traced=None, wavefront=None, reconstructor=None):
        self.mirror, self.plan, self.bank, self.state = mirror, plan, bank, state
        self.seed, self.rule, self.policy, self.reversal = int(seed), rule, policy, reversal
        self.tol, self.max_pulses, self.sensor = float(tol), int(max_pulses), sensor
        N = mirror.channels
        self.traced = default_traced(mirror) if traced is None else _traced(traced, N)
        trace_of = np.full(N, -1, dtype=np.int64)
        trace_of[self.traced] = np.arange(self.traced.size)
        self._work = Work(np.zeros(N), np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64), trace_of,
                          np.zeros((N, 1)), np.zeros((N, 1)))
        self.trace_bank = bank.subset(self.traced)
        self.timing: dict = {}  # build_s, plan_s, loop_s: wall seconds of the stages, for the result
        # the wavefront sensor's pack (off for the remnant sensor); its caches follow the engine state,
        # which a resume replaces after this: they are rebuilt before the first step
        self.wavefront = wavefront_pack(mirror, plan.remnant_target, bank.output, None) if wavefront is None \
            else wavefront
        self.reconstructor = reconstructor
        self._synced = False

    @property
    def done(self) -> bool:
        return int(self.state.drv_active.sum()) == 0

    @property
    def slot_limit(self) -> int:
        """One past the last slot a run can need: the largest segment's channels times the pulse limit.

        A segment is busy in a slot only if one of its drivers pulses, and it never becomes busy
        again once idle (only its own pulses re-activate its channels), so it has at most
        ``channels * max_pulses`` busy slots. The busiest driver's share is not a bound: while
        one driver idles, crosstalk from the others can re-activate its channels later.
        """
        per_segment = np.diff(self.mirror.seg_ch_ptr).max()
        return int(per_segment * self.max_pulses) + 1

    def step(self, nslots: int) -> tuple[SlotBlock, Traces]:
        """Run up to ``nslots`` slots (one compiled call); return what they did.

        Returns the per-slot block and the sampled u(t), y(t) of the traced
        channels over those slots (replayed through a copy of their actuators).
        """
        m, st, b = self.mirror, self.state, self.bank
        nslots = int(max(1, min(nslots, self.slot_limit - st.slot)))
        D, G = m.drivers, m.segments
        rec_ch = np.empty((nslots, D), dtype=np.int64)
        rec = [np.empty((nslots, D)) for _ in range(4)]
        sum_e2 = np.empty((nslots, G))
        conv = np.empty((nslots, G), dtype=np.int64)
        maxe = np.empty((nslots, G))
        amp = np.zeros((nslots, self.traced.size))
        true_sum, true_max = np.empty((nslots, G)), np.empty((nslots, G))
        lo, hi = m.clamp
        cap_f = float(m.spec.pulse["capacitance_nF"]) * 1e-9
        law = Law(self.seed, POLICIES[self.policy], RULES[self.rule], REVERSALS[self.reversal], self.plan.lam,
                  float(self.plan.sign), self.plan.slope_max, lo, hi, self.tol, self.max_pulses, self.sensor, cap_f,
                  m.c_all, rise_floor(m, self.reversal))
        wiring = Wiring(m.seg_ch_ptr, m.seg_ch, m.seg_drv_ptr, m.drv_ch_ptr, m.drv_ch, m.driver_of, m.xt_ptr,
                        m.xt_idx, m.xt_val)
        rec_ = SlotRecord(rec_ch, *rec, sum_e2, conv, maxe, amp, true_sum, true_max)
        if not self._synced:
            sync_wavefront(self.wavefront, b.output)
            self._synced = True
        kern = slot_kernel(m.segments, numba.get_num_threads())
        kern(st.slot, nslots, law, wiring, self.plan.remnant_target, pack(st), self._work, b.kernel_grid(),
             pack(b.state), b.gain, b.offset, rec_, self.wavefront if self.wavefront.on else None)
        # slots after every segment finished did nothing: drop them
        busy = np.flatnonzero((rec_ch >= 0).any(axis=1))
        used = int(busy[-1]) + 1 if busy.size else 0
        slots = np.arange(st.slot, st.slot + used, dtype=np.int64)
        st.slot += used
        # per segment and slot, for runs split over segments (remnant.scale.distributed)
        self.last_segment_rows = (sum_e2[:used], conv[:used], maxe[:used])
        N = m.channels
        block = SlotBlock(slot=slots, channel=rec_ch[:used], w=rec[0][:used], measured=rec[1][:used],
                          true=rec[2][:used], error=rec[3][:used],
                          rms_error=np.sqrt(np.maximum(sum_e2[:used].sum(axis=1), 0.0) / N),
                          max_abs_error=maxe[:used].max(axis=1), converged=conv[:used].sum(axis=1),
                          **({} if not self.wavefront.on else {
                              "true_rms_error": np.sqrt(true_sum[:used].sum(axis=1) / N),
                              "true_max_abs_error": true_max[:used].max(axis=1)}))
        return block, self._traces(slots, amp[:used])

    def _traces(self, slots: np.ndarray, amp: np.ndarray) -> Traces:
        spp = int(self.mirror.spec.pulse["samples_per_pulse"])
        tau = float(self.mirror.spec.pulse["tau_s"])
        m = triangle_phase(spp).size
        u = np.ascontiguousarray(triangle_train(amp.T, spp)) if amp.size else np.zeros((self.traced.size, 0))
        # a probe of a few channels (finite amplitudes of this run), on the calling thread: a run then never
        # compiles the parallel sampled kernel for it (2-3 s of a cold first run); threads would save < 1 ms
        y = np.empty(u.shape)
        if u.shape[1]:
            self.trace_bank._run_apply(u, y, serial=True)
        # sample k of the pulse in slot s is at (s + (k + 1) / m) tau: strictly increasing, the last one at the
        # slot's end, (s + 1) tau, the time the store and the viewer give that slot's per-slot values
        t = (slots[:, None] + (np.arange(1, m + 1) / m)[None, :]).ravel() * tau
        return Traces(channels=self.traced.copy(), t_s=t, u=u, y=y)

    def result(self, wall_s: float) -> ShapingResult:
        """The run's outcome so far (see :func:`build_result`)."""
        st = self.state
        rec = self.reconstructor
        info = {} if rec is None else {"build_s": rec.build_s, "nnz": int(rec.r_val.size),
                                       "megabytes": rec.nbytes / 1e6, "leak": rec.leak,
                                       "noise_gain_max": float(rec.noise_gain.max())}
        return build_result(self.mirror, self.plan, st.status, st.pulses, (st.energy_pulses_j, st.energy_crosstalk_j),
                            st.reentries, st.slot, self.bank.output, int(self.bank.stats["drops"]), wall_s,
                            timing=self.timing, e_meas=st.e_meas, reconstructor=info)


def _traced(channels, N: int) -> np.ndarray:
    idx = np.unique(np.asarray(channels, dtype=np.int64).ravel())
    if idx.size and (idx[0] < 0 or idx[-1] >= N):
        bad = idx[(idx < 0) | (idx >= N)][0]
        raise InputError(f"traced channel {bad} is out of range 0..{N - 1}")
    return idx


def rise_floor(mirror: Mirror, reversal: str) -> float:
    """``reversal="rise"``: the last minimum of ``controller.initial`` (V), where a pulse returns a channel to it;
    the bottom clamp for the other reversals (unused)."""
    init = mirror.spec.controller["initial"]
    return float(init[-2]) if reversal == "rise" and init != "reset" else float(mirror.clamp[0])


def start_run(mirror: Mirror, plan: Plan, bank: ActuatorBank, seed: int = 0, traced=None) -> Run:
    """Initial scheduler state: measure every channel after the reset, first guesses from the curve."""
    c = mirror.spec.controller
    N = mirror.channels
    tol = float(c["tol_nm"])
    sensor = sensor_params(mirror.spec)
    w0 = first_amplitudes(mirror, plan.remnant_target, plan.curve_w, plan.curve_gamma)  # controller.first
    y0 = np.empty(N)
    rec = reconstructor_of(mirror) if sensor_kind(mirror) == "wavefront" else None
    wf = wavefront_pack(mirror, plan.remnant_target, bank.output, rec)
    if rec is None:
        _sense_many(seed, 0, bank.output, sensor, y0)  # the same sensor as in the slots, at slot 0
    else:
        _estimate_many(seed, 0, sensor, wf, y0)  # the reconstructor's error estimates at slot 0
        y0 += plan.remnant_target
    e0 = y0 - plan.remnant_target
    status = np.where(np.abs(e0) <= tol, CONVERGED, ACTIVE).astype(np.int64)
    status[mirror.excluded] = EXCLUDED
    drv_active = np.bincount(mirror.driver_of[status == ACTIVE], minlength=mirror.drivers).astype(np.int64)
    seg_of = mirror.layout.segment_of
    G = mirror.segments
    st = SchedulerState(
        w_next=np.ascontiguousarray(w0, dtype=np.float64), w_last=np.zeros(N), w_prev=np.full(N, np.nan),
        g_prev=np.full(N, np.nan), boost=np.ones(N), kicks=np.zeros(N, dtype=np.int64), e_meas=e0,
        pulses=np.zeros(N, dtype=np.int64), status=status,
        rr_ptr=np.zeros(mirror.drivers, dtype=np.int64), drv_active=drv_active,
        sum_e2=np.bincount(seg_of, weights=e0 * e0, minlength=G).astype(np.float64),
        conv=np.bincount(seg_of[status == CONVERGED], minlength=G).astype(np.int64),
        max_e=np.zeros(G), arg_e=np.zeros(G, dtype=np.int64),
        energy_pulses_j=np.zeros(mirror.drivers), energy_crosstalk_j=np.zeros(mirror.drivers),
        reentries=np.zeros(G, dtype=np.int64), slot=1)
    if c["reversal"] == "reset":  # the last pulse was the reset: the first point of the reset curve (laws._one_sided)
        st.w_prev[:], st.g_prev[:], st.boost[:], st.w_last[:] = mirror.clamp[1], y0, 0.0, mirror.clamp[0]
    elif c["reversal"] == "rise":  # at I0: the return point of the rising branch (laws._rising), no pair yet
        st.w_prev[:], st.g_prev[:], st.boost[:], st.w_last[:] = rise_floor(mirror, "rise"), y0, 0.0, mirror.clamp[1]
    ptr, chans = mirror.seg_ch_ptr, mirror.seg_ch
    for g in range(G):  # once per segment, at the start
        ch = chans[ptr[g]:ptr[g + 1]]
        k = int(np.argmax(np.abs(e0[ch])))
        st.max_e[g], st.arg_e[g] = abs(e0[ch[k]]), ch[k]
    return Run(mirror, plan, bank, st, seed, c["rule"], c["policy"], tol, int(c["max_pulses"]), sensor,
               c["reversal"], traced, wavefront=wf, reconstructor=rec)


def default_traced(mirror: Mirror, count: int = 4) -> np.ndarray:
    """Channels whose u(t), y(t) are sampled: the most central one and a few towards the edge."""
    pos = mirror.layout.positions_mm - mirror.layout.segment_centres_mm[mirror.layout.segment_of]
    r = np.hypot(pos[:, 0], pos[:, 1])
    order = np.argsort(r, kind="stable")
    picks = order[np.linspace(0, order.size - 1, min(count, order.size)).astype(int)]
    return np.unique(picks).astype(np.int64)


def reset_energy_by_driver(mirror: Mirror) -> np.ndarray:
    """Energy (J) of the initial state on each driver's channels, shape (D,).

    Every channel is brought to ``controller.initial`` by its driver: the reset pulse to
    ``alpha2``, or the input history (e.g. the paper's ``I0 = [1400, -800, 0]``). Each turning
    point ``v_k`` of that history costs ``C v_k^2``, as a driver pulse to ``w`` costs ``C w^2``
    (``C`` the electrode capacitance): ``E_reset = C sum_k v_k^2`` per channel, so ``C alpha2^2``
    after the reset (``hdm-5x5``: 25 x 20 nF x (1400 V)^2 = 0.98 J).
    """
    cap_f = float(mirror.spec.pulse["capacitance_nF"]) * 1e-9
    v = np.asarray(initial_interface(mirror).extrema, dtype=np.float64)
    per_channel = cap_f * float(np.dot(v, v))
    return per_channel * np.bincount(mirror.driver_of, minlength=mirror.drivers).astype(np.float64)


def build_result(mirror: Mirror, plan: Plan, status: np.ndarray, pulses: np.ndarray, energy: tuple,
                 reentries: np.ndarray, slot: int, remnant: np.ndarray, drops: int, wall_s: float,
                 timing: dict | None = None, e_meas: np.ndarray | None = None,
                 reconstructor: dict | None = None) -> ShapingResult:
    """The :class:`ShapingResult` of a run from its final state: per channel ``status``, ``pulses`` and
    ``remnant``, per driver ``energy = (energy_pulses_j, energy_crosstalk_j)``, per segment
    ``reentries``, the next ``slot``, the dropped inner loops, and optionally the sensor's last
    errors ``e_meas`` and the reconstructor's numbers. The reset energy is
    :func:`reset_energy_by_driver`; ``energy_j`` is the sum of the three parts.

    The surface test (:attr:`ShapingResult.surface_converged`): the piston-free max of ``A r - A r_d``
    over the pupil within ``controller.surface_tol`` of the target surface's PV. With the wavefront
    sensor, ``converged`` needs it as well as every channel's estimate within tolerance.

    One builder for a threaded run (:meth:`Run.result`) and the parts of a segmented one assembled.
    """
    m = mirror
    surf = m.surface(remnant)
    notes = []
    goal = m.surface(plan.remnant_target)  # what the remnant targets would give
    ctrl = surf - goal
    control_rms = rms(ctrl - ctrl.mean()) if ctrl.size else 0.0
    pupil = m.grid.in_pupil  # target, residual, target RMS and the surface test: over the optical pupil
    if plan.target_surface is not None:
        diff = surf[pupil] - plan.target_surface[pupil]
        diff = diff - diff.mean()
        t = plan.target_surface[pupil] - plan.target_surface[pupil].mean()
        target_rms, res_rms, res_pv = rms(t), rms(diff), float(np.ptp(diff))
        fit, grid_fit = plan.solution.bounded_rms_nm, plan.solution.fit_rms_nm
        tgt_img = m.grid.image(np.where(pupil, plan.target_surface, np.nan))
    else:
        diff = ctrl - ctrl.mean()
        target_rms, res_rms, res_pv, fit, grid_fit = rms(goal - goal.mean()), rms(diff), float(np.ptp(diff)), 0.0, 0.0
        tgt_img = None
    err = remnant - plan.remnant_target
    healthy = ~m.excluded
    faults = {"dead": np.flatnonzero(m.dead).tolist(), "orphaned": np.flatnonzero(m.orphaned).tolist(),
              "failed_drivers": list(m.failed_drivers), "rewired": int(m.rewired)}
    if m.excluded.any() or m.failed_drivers:
        notes.append(f"faults: {len(faults['dead'])} dead channels, {len(faults['failed_drivers'])} failed "
                     f"drivers ({faults['rewired']} channels rewired, {len(faults['orphaned'])} left unpulsed); "
                     "targets re-solved without them")
    if drops:
        notes.append(f"{drops} inner loops dropped on full memory stacks")
    if reconstructor and reconstructor.get("leak", 0.0) >= 0.5:
        notes.append(f"the reconstructor's leak is {reconstructor['leak']:.2f} (R A is far from the identity, "
                     "so each estimate mixes in its neighbours' errors); raise surface.pixels_per_pitch")
    slots_used = int(slot) - 1
    e_reset = reset_energy_by_driver(m)
    e_pulses, e_xt = (np.asarray(a, dtype=np.float64).copy() for a in energy)
    kind = m.spec.sensor["kind"]
    on = ctrl[pupil]
    surf_max = float(np.abs(on - on.mean()).max()) if on.size else 0.0
    pv_of = (plan.target_surface if plan.target_surface is not None else goal)[pupil]
    surf_tol = float(m.spec.controller["surface_tol"]) * (float(np.ptp(pv_of)) if pv_of.size else 0.0)
    surf_ok = surf_max <= surf_tol
    converged = bool(np.all(status[healthy] == CONVERGED))
    if kind == "wavefront":
        converged = converged and surf_ok
    est = (float(np.abs(e_meas[healthy]).max()) if healthy.any() else 0.0) if e_meas is not None else None
    return ShapingResult(
        converged=converged, sensor=kind, surface_max_nm=surf_max, surface_tol_nm=surf_tol,
        surface_converged=bool(surf_ok), estimated_max_abs_error_nm=est, reconstructor=dict(reconstructor or {}),
        channels=m.channels, drivers=m.drivers,
        slots=slots_used, pulses=int(pulses.sum()), mirror_time_s=slots_used * float(m.spec.pulse["tau_s"]),
        surface=m.grid.image(surf), target_surface=tgt_img, target_rms_nm=target_rms, residual_rms_nm=res_rms,
        residual_pv_nm=res_pv, fit_rms_nm=fit, grid_fit_rms_nm=grid_fit, control_rms_nm=control_rms,
        remnant_target=plan.remnant_target.copy(), remnant=remnant,
        error=err, pulse_count=pulses.copy(), status=status.copy(),
        max_abs_error_nm=float(np.abs(err[healthy]).max()) if healthy.any() else 0.0,
        unreachable=int(plan.unreachable.sum()), faults=faults,
        energy_j=float(e_reset.sum() + e_pulses.sum() + e_xt.sum()), energy_reset_j=float(e_reset.sum()),
        energy_pulses_j=float(e_pulses.sum()), energy_crosstalk_j=float(e_xt.sum()),
        energy_by_driver={"energy_reset_j": e_reset, "energy_pulses_j": e_pulses, "energy_crosstalk_j": e_xt},
        reentries=int(reentries.sum()), wall_s=wall_s, notes=notes,
        **(timing or {}))
