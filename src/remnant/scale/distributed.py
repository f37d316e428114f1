"""Runs that outgrow one process, on Dask distributed: the parts of a segmented run, and sweeps.

A segmented run is a set of parts over ranges of segments (:mod:`remnant.run.parts`); here each
part is a Dask task (:func:`shape_dask`). Sweeps live in :mod:`remnant.scale.sweep`; both are
re-exported here under the names this module always had.

Threads
-------
``local:N`` starts ``LocalCluster(n_workers=N, threads_per_worker=1,
processes=True)``; worker processes are spawned (dask's default; numba's
OpenMP layer kills forked children) with ``NUMBA_NUM_THREADS = max(1, cores //
N)`` set before they start (``distributed.nanny.pre-spawn-environ``), so
workers x threads = cores. Each task sets numba's thread count in its own
thread. For an existing scheduler (``tcp://HOST:PORT``) set
``NUMBA_NUM_THREADS`` in the workers' environment.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from dataclasses import replace

from ..errors import InputError
from ..io.observers import RunSummary, Snapshot
from ..io.paths import check_store_target
from ..mirror.arrayfile import ArraySpec
from ..mirror.lsq import solve_blocks_dask
from ..mirror.model import build_mirror
from ..run.drive import run_info, scenario_of
from ..run.parts import (
    GroupTask,
    SegmentedRecorder,
    assemble,
    default_group_size,
    noise_seed,
    part_tasks,
    run_segment_group,
    segment_groups,
    shape_segments,
    sub_mirror,
)
from ..run.plan import plan_run
from ..run.step import DEFAULT_CHUNK, start_run
from .sweep import SWEEP_KEYS, SWEEP_METRICS, load_sweep, plot_sweep, run_sweep, sweep_point, write_sweep_table

__all__ = ["noise_seed", "sub_mirror", "segment_groups", "run_segment_group", "shape_segments",
           "shape_dask", "dask_client", "parse_dask", "SegmentedRecorder", "load_sweep", "run_sweep", "GroupTask",
           "default_group_size", "sweep_point", "write_sweep_table", "plot_sweep", "SWEEP_KEYS", "SWEEP_METRICS"]

_assemble = assemble  # the name the tests use

def parse_dask(address: str) -> tuple[str, object]:
    """``local:N`` -> ("local", N); ``tcp://HOST:PORT`` (or another scheme) -> ("address", text)."""
    a = str(address).strip()
    if a.startswith("local"):
        rest = a[len("local"):].lstrip(":")
        try:
            n = int(rest) if rest else (os.cpu_count() or 1)
        except ValueError:
            raise InputError(f"--dask local:N needs a whole number of workers, got {address!r}") from None
        if n < 1:
            raise InputError(f"--dask local:N needs N >= 1, got {address!r}")
        return "local", n
    if "://" in a:
        return "address", a
    raise InputError(f"--dask must be local:N or a scheduler address like tcp://HOST:8786, got {address!r}")


@contextlib.contextmanager
def dask_client(address: str):
    """A Dask client: ``local:N`` starts a LocalCluster of N spawned worker processes, else connects.

    Local workers get ``NUMBA_NUM_THREADS = max(1, cores // N)`` before they start.
    """
    import dask
    from distributed import Client, LocalCluster

    kind, value = parse_dask(address)
    if kind == "address":
        with Client(value) as client:
            yield client
        return
    n = int(value)
    threads = max(1, (os.cpu_count() or 1) // n)
    # ``pre-spawn-environ`` is set before the worker process starts (``env=`` of the Nanny comes
    # after the worker has imported numba). The Nanny sets it in this process's os.environ
    # too, right before spawning; numba here would then refuse its next compile
    # ("Cannot set NUMBA_NUM_THREADS to a different value"), so it is put back once the
    # workers are up.
    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    env["NUMBA_NUM_THREADS"] = str(threads)
    before = {k: os.environ.get(k) for k in env}
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env,
                              "distributed.worker.multiprocessing-method": "spawn"}):
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=40) as cluster, Client(cluster) as client:
                client.wait_for_workers(n)
                _restore_env(before)
                yield client
    finally:
        _restore_env(before)


def _restore_env(before: dict) -> None:
    for k, v in before.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _workers(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def shape_dask(spec: ArraySpec, target: str, seed: int = 0, dask: str | None = "local:2", client=None,
               store=None, overwrite: bool = False, group_segments: int | None = None,
               chunk: int = DEFAULT_CHUNK, clamp_target: bool = True, threads: int | None = None,
               timings: dict | None = None, shard_slots: int | None = None, chunk_slots: int | None = None):
    """Shape a segmented mirror with one Dask task per group of segments.

    Parameters
    ----------
    dask : str
        ``local:N`` or a scheduler address (ignored when ``client`` is given).
    store : path, optional
        A run store, written by the tasks in shard-aligned regions (see :class:`SegmentedRecorder`).
    group_segments : int, optional
        Segments per task (default: about two tasks per worker).
    threads : int, optional
        numba threads per task (default: the worker's ``NUMBA_NUM_THREADS``).
    timings : dict, optional
        Filled with the wall time of each phase (plan, submit+run, assemble) and per-task times.

    Each task gets its part of the mirror cut from the whole one built here
    (:func:`~remnant.run.parts.part_of`), scattered straight to the workers.

    Returns the :class:`~remnant.shaping.ShapingResult`, equal bit for bit to
    :func:`remnant.shaping.shape` with the same seed (its ``wall_s`` and ``notes`` aside).
    """
    if client is None:
        with dask_client(dask or "local:2") as c:
            return shape_dask(spec, target, seed, client=c, store=store, overwrite=overwrite,
                              group_segments=group_segments, chunk=chunk, clamp_target=clamp_target,
                              threads=threads, timings=timings, shard_slots=shard_slots,
                              chunk_slots=chunk_slots)
    t0 = time.perf_counter()
    tm = timings if timings is not None else {}
    rec = None
    if store is not None:
        check_store_target(os.fspath(store), overwrite)
    mirror = build_mirror(spec)
    t_build = time.perf_counter()
    tm["build_s"] = t_build - t0
    plan, bank = plan_run(mirror, target, clamp_target=clamp_target,
                          blocks_solver=functools.partial(solve_blocks_dask, client))  # planning as tasks too
    tm["plan_run_s"] = time.perf_counter() - t_build
    G = mirror.segments
    per = int(group_segments) if group_segments else default_group_size(G, _workers(client))
    groups = segment_groups(G, per)
    task_shard = 0
    if store is not None:
        run0 = start_run(mirror, plan, bank, seed)
        n_seg = mirror.channels // G
        drv_seg = mirror.drivers // G
        rec = SegmentedRecorder(store, driver_chunk=per * drv_seg, overwrite=overwrite, channel_chunk=per * n_seg,
                                chunk_slots=chunk_slots, shard_slots=shard_slots)
        rec.start(run_info(run0, scenario_of(spec, target, seed)))
        rec.snapshot(Snapshot(slot=0, remnant=bank.output, surface=mirror.grid.image(mirror.surface(bank.output))))
        rec.prepare(run0.slot_limit, bank.capacity)
        task_shard = rec.shard_slots
        del run0
    tm["plan_s"] = time.perf_counter() - t0
    # each task carries its part of the mirror, cut here from the whole (slices: 15x cheaper than
    # rebuilding it from the spec on the worker)
    tasks = part_tasks(mirror, plan, spec, seed, groups, chunk, os.path.abspath(store) if store else None,
                       task_shard, threads, cut=True)
    t1 = time.perf_counter()
    try:
        # the tasks (their plan slices: 26 MB on giant-1024) go straight to the workers, not into the graph
        futures = client.map(run_segment_group, client.scatter(tasks, hash=False), pure=False)
        parts = client.gather(futures)
    except BaseException as exc:
        if rec is not None:
            rec.fail(f"{type(exc).__name__}: {exc}")
        raise
    tm["tasks_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    result, totals = assemble(mirror, plan, parts, time.perf_counter() - t0)
    info = {"tasks": len(groups), "segments_per_task": per, "workers": _workers(client),
            "task_pids": sorted({p["pid"] for p in parts}), "threads_per_task": sorted({p["threads"] for p in parts})}
    # the stages as a threaded run reports them; the loop is the tasks (each sets up its part, then loops)
    result = replace(result, wall_s=time.perf_counter() - t0, build_s=tm["build_s"], plan_s=tm["plan_run_s"],
                     loop_s=tm["tasks_s"],
                     notes=list(result.notes) + [f"dask: {info['tasks']} tasks of {per} segments on "
                                                 f"{info['workers']} workers"])
    if rec is not None:
        final = Snapshot(slot=result.slots, remnant=result.remnant, surface=result.surface)
        rec.finish_parts(result.slots, totals, final, RunSummary.of(result), info)
    tm["assemble_s"] = time.perf_counter() - t2
    tm["task_setup_s"] = [p["setup_s"] for p in parts]
    tm["task_prepare_s"] = [p["setup_stages_s"]["sub_mirror_s"] + p["setup_stages_s"]["bank_s"] for p in parts]
    tm["task_run_s"] = [p["run_s"] for p in parts]
    tm["task_wall_s"] = [p["wall_s"] for p in parts]
    tm.update(info)
    return result
