"""A whole run: :func:`shape` from an array file and a target, :func:`resume_run` from a store.

Both are plain functions over plain data (an :class:`ArraySpec`, a target text, a seed), so a test,
a resume or a Dask worker can call them with no CLI. Observers (run store, viewer, progress bar)
see the run as it goes; the run never imports them.
"""

from __future__ import annotations

import time

import numpy as np

from ..control.scheduler import CHANNEL_FIELDS
from ..errors import InputError
from ..io.observers import ENGINE_STATE_FIELDS, Broadcast, RunInfo, RunSummary, Snapshot
from ..mirror.arrayfile import ArraySpec
from ..mirror.model import build_mirror
from .plan import plan_run
from .resume import offer_checkpoint, restore_state, spec_from_store
from .state import Scenario, ShapingResult
from .step import DEFAULT_CHUNK, Run, start_run

__all__ = ["shape", "resume_run", "run_info", "run_summary", "scenario_of", "drive"]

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
    # a surface target is defined over the optical pupil (NaN outside it)
    tsurf = m.grid.image(np.where(m.grid.in_pupil, plan.target_surface, np.nan) if plan.target_surface is not None
                         else m.surface(plan.remnant_target))
    return RunInfo(array_name=m.spec.name, array_toml=m.spec.text, scenario=scenario, seed=run.seed,
                   channels=m.channels, drivers=m.drivers, tau_s=float(m.spec.pulse["tau_s"]),
                   positions_mm=m.layout.positions_mm, driver_of=m.driver_of, segment_of=m.layout.segment_of,
                   target_remnant=plan.remnant_target, reachable=plan.reachable, pixel_x_mm=m.grid.x_mm,
                   pixel_y_mm=m.grid.y_mm, aperture_mask=m.grid.mask, target_surface=tsurf,
                   traced_channels=run.traced, versions=_versions())


def run_summary(run: Run, result: ShapingResult) -> RunSummary:
    """The run's summary with its final engine and controller state (see :meth:`RunSummary.of`)."""
    s = run.bank.state
    return RunSummary.of(result, engine_state={k: getattr(s, k) for k in ENGINE_STATE_FIELDS},
                         controller_state={k: getattr(run.state, k) for k in CHANNEL_FIELDS})


def scenario_of(spec: ArraySpec, target: str, seed: int) -> dict:
    """The JSON-able scenario of a run, as the store keeps it (:meth:`Scenario.as_dict`)."""
    return Scenario.of(spec, target, seed).as_dict()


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
    t1 = time.perf_counter()
    # a progress object with a ``planning(done, total, stage)`` method sees the plan's block solves
    plan, bank = plan_run(mirror, target, clamp_target=clamp_target, progress=getattr(progress, "planning", None))
    run = start_run(mirror, plan, bank, seed, traced)
    run.timing.update(build_s=t1 - t0, plan_s=time.perf_counter() - t1)
    obs = observer
    if obs is not None:
        try:  # an interruption while the store is created marks it failed, as one in the loop does
            obs.start(run_info(run, scenario_of(spec, target, seed)))
            obs.snapshot(Snapshot(slot=0, remnant=bank.output, surface=mirror.grid.image(mirror.surface(bank.output))))
        except BaseException as exc:
            _fail(obs, exc)
            raise
    return drive(run, obs, chunk, snapshot_every, snapshot_every, progress, t0, first_checkpoint=True)


def drive(run: Run, obs, chunk: int, snapshot_every: int, next_snap: int, progress, t0: float,
           first_checkpoint: bool = False) -> ShapingResult:
    """The run loop of :func:`shape` and :func:`resume_run`: chunks, observer events, checkpoints, finish.

    After every chunk the observers are offered a checkpoint (the recorder writes one when it is
    due), so a resume from it continues with the same chunk boundaries and snapshot slots.
    """
    mirror, bank = run.mirror, run.bank
    t_loop = time.perf_counter()
    try:
        if obs is not None and first_checkpoint:
            offer_checkpoint(obs, run, next_snap, chunk, snapshot_every, force=True)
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
                offer_checkpoint(obs, run, next_snap, chunk, snapshot_every)
            if progress is not None:
                progress(run, block)
        run.timing["loop_s"] = time.perf_counter() - t_loop
        result = run.result(time.perf_counter() - t0)
        if obs is not None:
            obs.snapshot(Snapshot(slot=result.slots, remnant=result.remnant, surface=result.surface))
            obs.finish(run_summary(run, result))
    except BaseException as exc:
        if obs is not None:
            _fail(obs, exc)
        raise
    return result


def _fail(obs, exc: BaseException) -> None:
    """Tell the observers the run failed, with the signal's name for an interruption."""
    if not hasattr(obs, "fail"):
        return
    if isinstance(exc, KeyboardInterrupt):
        from .._signals import signal_name

        reason = f"interrupted ({signal_name(getattr(exc, 'signum', 2))})"
    else:
        reason = f"{type(exc).__name__}: {exc}"
    obs.fail(reason)


def resume_run(path, observers=(), progress=None, force: bool = False,
               checkpoint_seconds=...) -> ShapingResult | None:
    """Continue the run store at ``path`` from its last checkpoint to the end of the run.

    The mirror is rebuilt from the stored array text and scenario, the plan re-made (it is
    deterministic) and checked against the stored targets, the engine, trace and scheduler state
    restored, and the run loop continues with the checkpoint's chunk size and snapshot position,
    appending to the store. The final store equals the one an uninterrupted run writes. Extra
    ``observers`` (a viewer) see the resumed part only. Returns the result, or None when the
    store had been killed inside ``finish`` and only needed its final status written.
    The checkpoint is verified first (a damaged one raises
    :class:`~remnant.io.integrity.StoreDamagedError`); ``force`` resumes a store marked complete
    that still holds a checkpoint, or passes over a damaged last checkpoint for the previous one.
    ``checkpoint_seconds`` overrides the stored wall-time checkpoint interval.
    ``ValueError`` when the store is complete, has no checkpoint, or does not match the rebuild.
    """
    from ..io.record import ZarrRecorder, open_run

    t0 = time.perf_counter()
    store = open_run(path)
    rec = ZarrRecorder.resume_from(path, force=force, checkpoint_seconds=checkpoint_seconds)
    if rec.finalize_only:
        rec.finalize()
        return None
    ck = rec.resume_state
    meta = ck["meta"]
    sc = store.scenario
    spec = spec_from_store(store)
    t1 = time.perf_counter()
    mirror = build_mirror(spec)
    t2 = time.perf_counter()
    plan, bank = plan_run(mirror, sc["target"], clamp_target=True, progress=getattr(progress, "planning", None))
    t3 = time.perf_counter()
    if not np.array_equal(plan.remnant_target, store.array("target_remnant")):
        raise InputError(f"cannot resume {store.path}: re-planning target {sc['target']!r} gives other remnant "
                         f"targets than the store's (a target file changed, or is read from another folder)")
    run = start_run(mirror, plan, bank, int(sc.get("seed", store.seed)), ck["traced"])
    run.timing.update(build_s=t2 - t1, plan_s=t3 - t2)
    restore_state(run, ck, store.path)
    obs = Broadcast([rec, *observers])
    with obs:
        obs.start(run_info(run, sc))
        return drive(run, obs, int(meta["chunk"]), int(meta["snapshot_every"]), int(meta["next_snap"]),
                      progress, t0)

