"""One mirror-shaping run: array file + target -> reset -> multiplexed remnant control -> result.

:func:`shape` is a plain function over plain data (an :class:`ArraySpec`, a
target text, a seed), so a test, a resume or a Dask worker can call it with no
CLI. Observers (run store, viewer, progress bar) see it as it goes; the run
never imports them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .control.laws import REVERSALS, RULES
from .control.scheduler import (ACTIVE, CHANNEL_FIELDS, CONVERGED, EXCLUDED, POLICIES, SchedulerState, _run_slots,
                                 _sense_many)
from .io.observers import ENGINE_STATE_FIELDS, Broadcast, RunInfo, RunSummary, SlotBlock, Snapshot, Traces
from .mirror.arrayfile import ArraySpec
from .mirror.model import Mirror, build_mirror, first_amplitudes, initial_bank, initial_interface, remnant_curve
from .mirror.targets import RemnantSolution, Target, parse_target, rms, solve_remnants
from .preisach import ActuatorBank
from .preisach.signals import triangle_phase, triangle_train
from .preisach.theory import check_conditions, sector_bounds

DEFAULT_CHUNK = 256
REACH_MARGIN = 0.02  # targets stay this fraction of the remnant range inside [gamma_min, gamma_max]


@dataclass(frozen=True)
class Plan:
    """What the run aims at, decided before the first pulse.

    Attributes
    ----------
    target : Target
    target_surface : ndarray (P,) or None
        Desired surface over the aperture pixels (nm), piston included.
    remnant_target : ndarray, shape (N,)
        Per-channel remnant targets ``gamma_d`` (nm).
    reachable : ndarray, shape (N, 2)
        Per-channel ``[gamma_min, gamma_max]`` from the reset state, each end
        brought in by ``REACH_MARGIN`` of the range (the curve is flat there).
    solution : RemnantSolution or None
        The bounded least-squares fit (for surface targets).
    unreachable : ndarray of bool, shape (N,)
        Channels whose target was clamped to the reachable range.
    curve_w, curve_gamma : ndarray
        The nominal remnant curve ``gamma(w)`` from the reset state, for first guesses.
    lam, slope_max : float
        Gain and the largest sector bound ``max(Gamma2+^Q, Gamma1-^Q)``.
    sign : int
        Sign of mu on Q.
    """

    target: Target
    target_surface: np.ndarray | None
    remnant_target: np.ndarray
    reachable: np.ndarray
    solution: RemnantSolution | None
    unreachable: np.ndarray
    curve_w: np.ndarray
    curve_gamma: np.ndarray
    lam: float
    slope_max: float
    sign: int


@dataclass(frozen=True)
class ShapingResult:
    """The outcome of a shaping run.

    Attributes
    ----------
    converged : bool
        Every channel ended within tolerance.
    channels, drivers, slots, pulses : int
        ``pulses`` counts driver pulses (crosstalk pulses are not counted).
    mirror_time_s : float
        ``slots * tau``.
    surface : ndarray, shape (H, W)
        Final surface on the pixel grid (nm, NaN outside the aperture).
    target_surface : ndarray, shape (H, W) or None
    target_rms_nm, residual_rms_nm, residual_pv_nm : float
        Piston-free RMS of the target, and RMS/PV of final minus target surface.
    fit_rms_nm : float
        Fitting error: RMS of the best reachable surface (bounded least squares)
        against the target. No control can do better.
    grid_fit_rms_nm : float
        The actuator grid's fitting error with no bounds on the remnants.
    control_rms_nm : float
        RMS of the final surface against the surface of the remnant targets:
        the part of the residual the control leaves.
    remnant_target, remnant, error : ndarray, shape (N,)
        ``error`` is the true final remnant minus its target.
    pulse_count : ndarray of int, shape (N,)
    status : ndarray of int, shape (N,)
        0 active, 1 converged, 2 out of pulses.
    max_abs_error_nm : float
        Over the healthy channels.
    unreachable : int
        Channels whose targets were clamped into reach.
    energy_j : float
        Sum of ``C w^2`` over the driver pulses.
    reentries : int
        Times crosstalk pushed a converged channel out of tolerance.
    wall_s : float
    faults : dict
        ``dead`` and ``orphaned`` channel lists, ``failed_drivers``, and how
        many channels were ``rewired``. ``converged`` counts healthy channels only.
    """

    converged: bool
    channels: int
    drivers: int
    slots: int
    pulses: int
    mirror_time_s: float
    surface: np.ndarray
    target_surface: np.ndarray | None
    target_rms_nm: float
    residual_rms_nm: float
    residual_pv_nm: float
    fit_rms_nm: float
    grid_fit_rms_nm: float
    control_rms_nm: float
    remnant_target: np.ndarray
    remnant: np.ndarray
    error: np.ndarray
    pulse_count: np.ndarray
    status: np.ndarray
    max_abs_error_nm: float
    unreachable: int
    energy_j: float
    reentries: int
    wall_s: float
    faults: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def as_json(self) -> dict:
        return {
            "converged": bool(self.converged), "channels": self.channels, "drivers": self.drivers,
            "slots": self.slots, "pulses": self.pulses, "mirror_time_s": self.mirror_time_s,
            "target_rms_nm": self.target_rms_nm, "residual_rms_nm": self.residual_rms_nm,
            "residual_pv_nm": self.residual_pv_nm, "fit_rms_nm": self.fit_rms_nm,
            "grid_fit_rms_nm": self.grid_fit_rms_nm, "control_rms_nm": self.control_rms_nm,
            "max_abs_error_nm": self.max_abs_error_nm, "unreachable": self.unreachable,
            "energy_j": self.energy_j, "reentries": self.reentries, "wall_s": self.wall_s,
            "faulty_channels": len(self.faults.get("dead", [])) + len(self.faults.get("orphaned", [])),
            "faults": self.faults,
            "notes": list(self.notes),
        }


class Run:
    """A shaping run in progress: the mirror, the bank, the scheduler state; stepped in chunks."""

    def __init__(self, mirror: Mirror, plan: Plan, bank: ActuatorBank, state: SchedulerState, seed: int,
                 rule: str, policy: str, tol: float, max_pulses: int, sensor: np.ndarray, reversal: str = "edge",
                 traced=None):
        self.mirror, self.plan, self.bank, self.state = mirror, plan, bank, state
        self.seed, self.rule, self.policy, self.reversal = int(seed), rule, policy, reversal
        self.tol, self.max_pulses, self.sensor = float(tol), int(max_pulses), sensor
        N = mirror.channels
        self._inp = np.zeros(N)
        self._touched = np.zeros(N, dtype=np.int64)
        self._stack = np.zeros(N, dtype=np.int64)
        self.traced = default_traced(mirror) if traced is None else _traced(traced, N)
        self._trace_of = np.full(N, -1, dtype=np.int64)
        self._trace_of[self.traced] = np.arange(self.traced.size)
        self.trace_bank = bank.subset(self.traced)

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
        T, u_min, u_max, inv, n = b._grid()
        s = b.state
        lo, hi = m.clamp
        cap_f = float(m.spec.pulse["capacitance_nF"]) * 1e-9
        _run_slots(st.slot, nslots, self.seed, POLICIES[self.policy], RULES[self.rule],
                   REVERSALS[self.reversal], self.plan.lam,
                   float(self.plan.sign), self.plan.slope_max, lo, hi, self.tol, self.max_pulses, self.sensor,
                   cap_f, m.c_all, m.seg_ch_ptr, m.seg_ch, m.seg_drv_ptr, m.drv_ch_ptr, m.drv_ch, m.driver_of,
                   m.xt_ptr, m.xt_idx, m.xt_val, self.plan.remnant_target, st.w_next, st.w_last, st.w_prev,
                   st.g_prev, st.boost, st.kicks, st.e_meas, st.pulses, st.status, st.rr_ptr, st.drv_active, st.sum_e2, st.conv, st.max_e, st.arg_e,
                   st.energy_j, st.reentries, self._inp, self._touched, self._stack, self._trace_of,
                   T, u_min, u_max, inv, n, s.stack, s.psum, s.depth, s.last, b.gain, b.offset, s.drops,
                   rec_ch, *rec, sum_e2, conv, maxe, amp)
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
                          max_abs_error=maxe[:used].max(axis=1), converged=conv[:used].sum(axis=1))
        return block, self._traces(slots, amp[:used])

    def _traces(self, slots: np.ndarray, amp: np.ndarray) -> Traces:
        spp = int(self.mirror.spec.pulse["samples_per_pulse"])
        tau = float(self.mirror.spec.pulse["tau_s"])
        phase = triangle_phase(spp)
        u = np.ascontiguousarray(triangle_train(amp.T, spp)) if amp.size else np.zeros((self.traced.size, 0))
        y = self.trace_bank.apply(u) if u.shape[1] else u.copy()
        t = ((slots[:, None] - 1) + phase[None, :]).ravel() * tau
        return Traces(channels=self.traced.copy(), t_s=t, u=u, y=y)

    def result(self, wall_s: float) -> ShapingResult:
        m, st, plan = self.mirror, self.state, self.plan
        remnant = self.bank.output
        surf = m.surface(remnant)
        notes = []
        goal = m.surface(plan.remnant_target)  # what the remnant targets would give
        ctrl = surf - goal
        control_rms = rms(ctrl - ctrl.mean()) if ctrl.size else 0.0
        if plan.target_surface is not None:
            diff = surf - plan.target_surface
            diff = diff - diff.mean()
            t = plan.target_surface - plan.target_surface.mean()
            target_rms, res_rms, res_pv = rms(t), rms(diff), float(np.ptp(diff))
            fit, grid_fit = plan.solution.bounded_rms_nm, plan.solution.fit_rms_nm
            tgt_img = m.grid.image(plan.target_surface)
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
        if self.bank.stats["drops"]:
            notes.append(f"{self.bank.stats['drops']} inner loops dropped on full memory stacks")
        slots_used = int(st.slot) - 1
        return ShapingResult(
            converged=bool(np.all(st.status[healthy] == CONVERGED)), channels=m.channels, drivers=m.drivers,
            slots=slots_used, pulses=int(st.pulses.sum()), mirror_time_s=slots_used * float(m.spec.pulse["tau_s"]),
            surface=m.grid.image(surf), target_surface=tgt_img, target_rms_nm=target_rms, residual_rms_nm=res_rms,
            residual_pv_nm=res_pv, fit_rms_nm=fit, grid_fit_rms_nm=grid_fit, control_rms_nm=control_rms,
            remnant_target=plan.remnant_target.copy(), remnant=remnant,
            error=err, pulse_count=st.pulses.copy(), status=st.status.copy(),
            max_abs_error_nm=float(np.abs(err[healthy]).max()) if healthy.any() else 0.0,
            unreachable=int(plan.unreachable.sum()), faults=faults,
            energy_j=float(st.energy_j.sum()), reentries=int(st.reentries.sum()), wall_s=wall_s, notes=notes)


def plan_run(mirror: Mirror, target_spec: str, clamp_target: bool = True) -> tuple[Plan, ActuatorBank]:
    """Reset the mirror and decide the per-channel remnant targets.

    The reset is one saturating pulse to ``alpha2`` on every channel at once:
    whatever came before, every relay of ``Q = [0, alpha2] x [beta2, 0]`` is
    then +1 and the interface meets the conditions of Prop. 3.3 (the paper's
    remark), so the remnant starts at ``gamma_max`` and pulses in
    ``[beta2, alpha2]`` reach every value down to ``gamma_min``. Returns the
    plan and the bank in its reset state.
    """
    mat = mirror.material
    lo, hi = mirror.clamp
    N = mirror.channels
    bank = initial_bank(mirror)  # controller.initial: the reset pulse, or the array's I0
    if mirror.dead.any():  # a stuck actuator keeps its reset remnant whatever it is sent
        stuck = bank.output
        bank.gain[mirror.dead] = 0.0
        bank.offset[mirror.dead] = stuck[mirror.dead]
    # the nominal remnant curve from the initial state (gain 1); after the reset: flat for w >= 0
    curve_w, curve_g = remnant_curve(mirror)
    g_lo, g_hi = float(curve_g.min()), float(curve_g.max())
    # the remnant curve flattens at its ends (near beta2 almost nothing is left to switch),
    # where a fixed gain crawls: aim a small margin inside them
    margin = REACH_MARGIN * (g_hi - g_lo)
    reachable = np.stack([mirror.gain * (g_lo + margin), mirror.gain * (g_hi - margin)], axis=1)
    report = check_conditions(mat, initial_interface(mirror), hi, lo)
    sign = report.sign if report.sign else (1 if curve_g[-1] >= curve_g[0] else -1)
    bounds = sector_bounds(mat, alpha2=hi, beta2=lo)
    slope_max = max(abs(bounds.gamma2_plus), abs(bounds.gamma1_minus), abs(bounds.gamma1_plus),
                    abs(bounds.gamma2_minus)) * float(mirror.gain.max())
    lam_spec = mirror.spec.controller["lambda"]
    lam = 1.0 / slope_max if lam_spec == "auto" else float(lam_spec)
    target = parse_target(target_spec, mirror.grid, N)
    solution = None
    excluded = mirror.excluded
    if target.surface is not None:
        # channels the controller cannot set keep their reset remnant: re-solve without them
        fixed = bank.output
        ok = ~excluded
        A = mirror.influence
        rest = target.surface - (A[:, excluded] @ fixed[excluded] if excluded.any() else 0.0)
        solution = solve_remnants(A[:, ok] if excluded.any() else A, rest, reachable[ok, 0], reachable[ok, 1])
        gd = fixed.copy()
        gd[ok] = solution.remnant
        unreachable = np.zeros(N, dtype=bool)
        unreachable[ok] = solution.at_bound
        tsurf = target.surface
    else:
        gd = target.remnant.copy()
        unreachable = ((gd < reachable[:, 0]) | (gd > reachable[:, 1])) & ~excluded
        if unreachable.any() and not clamp_target:
            c = int(np.flatnonzero(unreachable)[0])
            raise ValueError(f"target remnant of channel {c} ({gd[c]:.2f} nm) is outside its reachable range "
                             f"[{reachable[c, 0]:.2f}, {reachable[c, 1]:.2f}] nm; pass --clamp to clamp "
                             f"({int(unreachable.sum())} channels out of reach)")
        gd = np.clip(gd, reachable[:, 0], reachable[:, 1])
        tsurf = None
    return Plan(target=target, target_surface=tsurf, remnant_target=np.ascontiguousarray(gd, dtype=np.float64),
                reachable=reachable, solution=solution, unreachable=unreachable, curve_w=curve_w,
                curve_gamma=curve_g, lam=lam, slope_max=slope_max, sign=int(sign)), bank


def sensor_params(spec: ArraySpec) -> np.ndarray:
    """The sensor as the kernel takes it: ``[noise_nm, dropout, outliers, outlier_nm, readings]``."""
    se = spec.sensor
    return np.array([se["noise_nm"], se["dropout"], se["outliers"], se["outlier_nm"], se["readings"]], dtype=float)


def _traced(channels, N: int) -> np.ndarray:
    idx = np.unique(np.asarray(channels, dtype=np.int64).ravel())
    if idx.size and (idx[0] < 0 or idx[-1] >= N):
        bad = idx[(idx < 0) | (idx >= N)][0]
        raise ValueError(f"traced channel {bad} is out of range 0..{N - 1}")
    return idx


def start_run(mirror: Mirror, plan: Plan, bank: ActuatorBank, seed: int = 0, traced=None) -> Run:
    """Initial scheduler state: measure every channel after the reset, first guesses from the curve."""
    c = mirror.spec.controller
    N = mirror.channels
    tol = float(c["tol_nm"])
    sensor = sensor_params(mirror.spec)
    w0 = first_amplitudes(mirror, plan.remnant_target, plan.curve_w, plan.curve_gamma)  # controller.first
    y0 = np.empty(N)
    _sense_many(seed, 0, bank.output, sensor, y0)  # the same sensor as in the slots, at slot 0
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
        energy_j=np.zeros(G), reentries=np.zeros(G, dtype=np.int64), slot=1)
    if c["reversal"] == "reset":  # the last pulse was the reset: the first point of the reset curve (laws._one_sided)
        st.w_prev[:], st.g_prev[:], st.boost[:], st.w_last[:] = mirror.clamp[1], y0, 0.0, mirror.clamp[0]
    ptr, chans = mirror.seg_ch_ptr, mirror.seg_ch
    for g in range(G):  # once per segment, at the start
        ch = chans[ptr[g]:ptr[g + 1]]
        k = int(np.argmax(np.abs(e0[ch])))
        st.max_e[g], st.arg_e[g] = abs(e0[ch[k]]), ch[k]
    return Run(mirror, plan, bank, st, seed, c["rule"], c["policy"], tol, int(c["max_pulses"]), sensor,
               c["reversal"], traced)


def default_traced(mirror: Mirror, count: int = 4) -> np.ndarray:
    """Channels whose u(t), y(t) are sampled: the most central one and a few towards the edge."""
    pos = mirror.layout.positions_mm - mirror.layout.segment_centres_mm[mirror.layout.segment_of]
    r = np.hypot(pos[:, 0], pos[:, 1])
    order = np.argsort(r, kind="stable")
    picks = order[np.linspace(0, order.size - 1, min(count, order.size)).astype(int)]
    return np.unique(picks).astype(np.int64)


def _versions() -> dict:
    from importlib import metadata

    out = {}
    for pkg in ("remnant", "numpy", "numba", "scipy", "zarr", "rerun-sdk"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def run_info(run: Run, scenario: dict) -> RunInfo:
    m, plan = run.mirror, run.plan
    tsurf = m.grid.image(plan.target_surface if plan.target_surface is not None
                         else m.surface(plan.remnant_target))
    return RunInfo(array_name=m.spec.name, array_toml=m.spec.text, scenario=scenario, seed=run.seed,
                   channels=m.channels, drivers=m.drivers, tau_s=float(m.spec.pulse["tau_s"]),
                   positions_mm=m.layout.positions_mm, driver_of=m.driver_of, segment_of=m.layout.segment_of,
                   target_remnant=plan.remnant_target, reachable=plan.reachable, pixel_x_mm=m.grid.x_mm,
                   pixel_y_mm=m.grid.y_mm, aperture_mask=m.grid.mask, target_surface=tsurf,
                   traced_channels=run.traced, versions=_versions())


def run_summary(run: Run, result: ShapingResult) -> RunSummary:
    s = run.bank.state
    return RunSummary(status="complete", reason="", converged=result.converged, slots=result.slots,
                      pulses=result.pulses, mirror_time_s=result.mirror_time_s, target_rms_nm=result.target_rms_nm,
                      residual_rms_nm=result.residual_rms_nm, residual_pv_nm=result.residual_pv_nm,
                      max_abs_error_nm=result.max_abs_error_nm, energy_j=result.energy_j, wall_s=result.wall_s,
                      reentries=result.reentries, unreachable=result.unreachable, final_remnant=result.remnant,
                      error=result.error, pulse_count=result.pulse_count,
                      converged_flag=result.status == CONVERGED,
                      engine_state={"stack": s.stack, "psum": s.psum, "depth": s.depth, "last": s.last,
                                    "drops": s.drops},
                      controller_state={k: getattr(run.state, k) for k in CHANNEL_FIELDS})


def scenario_of(spec: ArraySpec, target: str, seed: int) -> dict:
    """The JSON-able scenario of a run, as the store keeps it."""
    c = spec.controller
    return {"target": target, "seed": int(seed), "rule": c["rule"], "policy": c["policy"], "lambda": c["lambda"],
            "tol_nm": c["tol_nm"], "max_pulses": c["max_pulses"], "reversal": c["reversal"],
            "noise_nm": spec.sensor["noise_nm"], "sensor": dict(spec.sensor), "faults": dict(spec.faults),
            "array_file": str(spec.source.resolve()) if spec.source is not None else None}


def shape(spec: ArraySpec, target: str, seed: int = 0, observer=None, chunk: int = DEFAULT_CHUNK,
          progress=None, clamp_target: bool = True, snapshot_every: int = 4 * DEFAULT_CHUNK,
          traced=None) -> ShapingResult:
    """Shape a mirror: build it, reset, solve targets, run the multiplexed control to the end.

    Parameters
    ----------
    spec : ArraySpec
        A validated array file.
    target : str
        Zernike terms ``"Z4=100"``, ``"remnant=NM"``, a height map file, or a per-channel CSV.
    seed : int
        Sensor noise seed; the same seed gives the same run, bit for bit.
    observer : Observer, optional
        Sees ``start``, ``slots`` (one block per chunk), ``snapshot``, ``traces``
        and ``finish`` (or ``fail`` when the run dies).
    chunk : int
        Slots per compiled call.
    progress : callable, optional
        ``progress(run, block)`` after every chunk.
    snapshot_every : int
        Slots between surface snapshots (one more is taken at the end).
    traced : sequence of int, optional
        Channels whose u(t), y(t) are sampled (default: the central one and a
        few towards the edge).
    """
    t0 = time.perf_counter()
    mirror = build_mirror(spec)
    plan, bank = plan_run(mirror, target, clamp_target=clamp_target)
    run = start_run(mirror, plan, bank, seed, traced)
    obs = observer
    if obs is not None:
        obs.start(run_info(run, scenario_of(spec, target, seed)))
        obs.snapshot(Snapshot(slot=0, remnant=bank.output, surface=mirror.grid.image(mirror.surface(bank.output))))
    return _drive(run, obs, chunk, snapshot_every, snapshot_every, progress, t0, first_checkpoint=True)


def _drive(run: Run, obs, chunk: int, snapshot_every: int, next_snap: int, progress, t0: float,
           first_checkpoint: bool = False) -> ShapingResult:
    """The run loop of :func:`shape` and :func:`resume_run`: chunks, observer events, checkpoints, finish.

    After every chunk the observers are offered a checkpoint (the recorder writes one when it is
    due), so a resume from it continues with the same chunk boundaries and snapshot slots.
    """
    mirror, bank = run.mirror, run.bank
    try:
        if obs is not None and first_checkpoint:
            _offer_checkpoint(obs, run, next_snap, chunk, snapshot_every, force=True)
        while not run.done and run.state.slot < run.slot_limit:
            block, traces = run.step(chunk)
            if block.slot.size == 0:
                break
            if obs is not None:
                obs.slots(block)
                obs.traces(traces)
                last = int(block.slot[-1])
                if last >= next_snap:
                    rem = bank.output
                    obs.snapshot(Snapshot(slot=last, remnant=rem, surface=mirror.grid.image(mirror.surface(rem))))
                    next_snap = last + snapshot_every
                _offer_checkpoint(obs, run, next_snap, chunk, snapshot_every)
            if progress is not None:
                progress(run, block)
        result = run.result(time.perf_counter() - t0)
        if obs is not None:
            obs.snapshot(Snapshot(slot=result.slots, remnant=result.remnant, surface=result.surface))
            obs.finish(run_summary(run, result))
    except BaseException as exc:
        if obs is not None and hasattr(obs, "fail"):
            reason = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"{type(exc).__name__}: {exc}"
            obs.fail(reason)
        raise
    return result


def _offer_checkpoint(obs, run: Run, next_snap: int, chunk: int, snapshot_every: int, force: bool = False) -> None:
    """Hand the run's state to every observer that takes checkpoints (the recorder), through Broadcasts."""
    targets = list(getattr(obs, "observers", None) or ()) if isinstance(obs, Broadcast) else [obs]
    takers = [o for o in targets if isinstance(o, Broadcast) or callable(getattr(o, "checkpoint", None))]
    if not takers:
        return
    s, t = run.bank.state, run.trace_bank.state
    ck = {"slot": int(run.state.slot), "next_snap": int(next_snap), "chunk": int(chunk),
          "snapshot_every": int(snapshot_every), "traced": run.traced,
          "engine": {f: getattr(s, f) for f in ENGINE_STATE_FIELDS},
          "trace_engine": {f: getattr(t, f) for f in ENGINE_STATE_FIELDS},
          "scheduler": run.state.arrays()}
    for o in takers:
        if isinstance(o, Broadcast):
            _offer_checkpoint(o, run, next_snap, chunk, snapshot_every, force)
        else:
            o.checkpoint(ck, force=force)


def spec_from_store(store) -> ArraySpec:
    """The array spec of a run store: its TOML text with the scenario's overrides applied.

    Files the array names resolve against the array file's folder when the scenario recorded
    it (``array_file``).
    """
    import tomllib
    from pathlib import Path

    from .mirror.arrayfile import validate

    sc = store.scenario
    text = store.array_toml
    if not text:
        raise ValueError(f"run store {store.path} keeps no array file text (array_toml); it cannot be resumed")
    src = sc.get("array_file")
    spec = validate(tomllib.loads(text), source=Path(src) if src else None, text=text)
    controller = {k: sc[k] for k in ("rule", "policy", "lambda", "tol_nm", "max_pulses", "reversal") if k in sc}
    return spec.with_changes(controller=controller, sensor=dict(sc.get("sensor", {})),
                             faults=dict(sc.get("faults", {})))


def resume_run(path, observers=(), progress=None) -> ShapingResult | None:
    """Continue the run store at ``path`` from its last checkpoint to the end of the run.

    The mirror is rebuilt from the stored array text and scenario, the plan re-made (it is
    deterministic) and checked against the stored targets, the engine, trace and scheduler state
    restored, and the run loop continues with the checkpoint's chunk size and snapshot position,
    appending to the store. The final store equals the one an uninterrupted run writes. Extra
    ``observers`` (a viewer) see the resumed part only. Returns the result, or None when the
    store had been killed inside ``finish`` and only needed its final status written.
    ``ValueError`` when the store is complete, has no checkpoint, or does not match the rebuild.
    """
    from .io.record import ZarrRecorder, open_run

    t0 = time.perf_counter()
    store = open_run(path)
    rec = ZarrRecorder.resume_from(path)
    if rec.finalize_only:
        rec.finalize()
        return None
    ck = rec.resume_state
    meta = ck["meta"]
    sc = store.scenario
    spec = spec_from_store(store)
    mirror = build_mirror(spec)
    plan, bank = plan_run(mirror, sc["target"], clamp_target=True)
    if not np.array_equal(plan.remnant_target, store.array("target_remnant")):
        raise ValueError(f"cannot resume {store.path}: re-planning target {sc['target']!r} gives other remnant "
                         f"targets than the store's (a target file changed, or is read from another folder)")
    run = start_run(mirror, plan, bank, int(sc.get("seed", store.seed)), ck["traced"])
    for name, src_dict, dst in (("engine", ck["engine"], run.bank.state),
                                ("trace_engine", ck["trace_engine"], run.trace_bank.state)):
        for f in ENGINE_STATE_FIELDS:
            _restore(dst, f, src_dict[f], f"{name}.{f}", store.path)
    for f in run.state.arrays():
        if f not in ck["scheduler"]:
            raise ValueError(f"cannot resume {store.path}: its checkpoint lacks scheduler.{f}")
        _restore(run.state, f, ck["scheduler"][f], f"scheduler.{f}", store.path)
    run.state.slot = int(meta["slot"])
    obs = Broadcast([rec, *observers])
    with obs:
        obs.start(run_info(run, sc))
        return _drive(run, obs, int(meta["chunk"]), int(meta["snapshot_every"]), int(meta["next_snap"]),
                      progress, t0)


def _restore(obj, name: str, value, label: str, path) -> None:
    """Copy a saved array into the live one in place (same shape and dtype, so bit for bit)."""
    dst = getattr(obj, name)
    src = np.asarray(value)
    if src.shape != dst.shape:
        raise ValueError(f"cannot resume {path}: checkpoint {label} has shape {src.shape}, the rebuilt run "
                         f"{dst.shape}")
    dst[...] = src.astype(dst.dtype, copy=False)
