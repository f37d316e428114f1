"""Runs that outgrow one process, on Dask distributed: segments of a segmented mirror, sweeps.

Units of work
-------------
* The segments of a segmented array: each segment has its own drivers and no
  crosstalk crosses segments, so a contiguous range of segments is a task
  (:func:`run_segment_group`). The channels of segments ``g0 .. g1-1`` are the
  contiguous range ``g0 * n .. g1 * n - 1`` (``n`` channels per segment) and
  their drivers ``g0 * d .. g1 * d - 1``. A task builds only its own part of
  the mirror (no pixel grid, no influence matrix: :func:`sub_mirror`), so its
  memory and set-up time scale with its segments, not with the mirror.
* The points of a parameter sweep (:func:`run_sweep`): one :func:`remnant.shaping.shape` per point.

Bit-equality
------------
The slot kernel is per-segment independent and deterministic, and its sensor
noise is a hash of ``(seed, slot, channel)`` with the *global* channel index.
A task indexes its channels locally (``c_local = c - c0``); it passes the
kernel the seed ``seed'`` with ``seed' * M1 = seed * M1 + c0 (mod 2^64)``
(:func:`noise_seed`; ``M1`` is odd, so invertible), which makes the hash input,
and so every noise sample, identical to the single-process run's. The plan
(bounded least squares of the target, one free piston for the whole mirror)
is solved once on the client exactly as :func:`remnant.shaping.plan_run` does,
and each task gets its slice of the per-channel remnant targets. The results
(per channel and per slot) then equal :func:`remnant.shaping.shape`'s bit for
bit with the same seed; ``tests/unit/scale/test_distributed.py`` checks it.

Store
-----
:class:`SegmentedRecorder` lays out the same run store as
:class:`~remnant.io.record.ZarrRecorder`, but the per-slot ``(slot, driver)``
arrays are sharded ``(shard_slots, drivers of one task)`` and the channel-dim
arrays chunked by the channels of one task. The client creates the store
(metadata, static arrays, the slot-0 snapshot) and sizes the per-slot arrays to
the slot limit; each task then writes its own driver columns as whole shards
(the last one partial, but a shard no other process touches) and its own
channel range of the final arrays and engine/controller state. The client
finally writes the per-slot totals (``slot``, ``rms_error``, ``max_abs_error``,
``converged``: sums over segments), trims the per-slot arrays to the slots
run, writes the final snapshot and the summary, consolidates and marks the
store complete. Differences from a single-process store: only the slot-0 and
final snapshots (no intermediate ones) and no sampled u(t)/y(t) traces.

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
import os
import time
from dataclasses import dataclass, fields, replace
from types import SimpleNamespace

import numpy as np

from ..control.scheduler import CHANNEL_FIELDS, SchedulerState
from ..declare import layout
from ..io.observers import ENGINE_STATE_FIELDS, RunSummary, Snapshot
from ..io.record import ZarrRecorder, _jsonable, _now, default_chunk_slots
from ..mirror.arrayfile import ArraySpec
from ..mirror.geometry import Layout, make_layout
from ..mirror.model import Mirror, _crosstalk, _wiring, build_mirror, material_and_gain
from ..preisach import ActuatorBank
from ..preisach.bank import BankState
from ..shaping import DEFAULT_CHUNK, Plan, Run, plan_run, run_info, scenario_of, start_run
from ..errors import InputError

__all__ = ["noise_seed", "sub_mirror", "segment_groups", "run_segment_group", "shape_segments",
           "shape_dask", "dask_client", "SegmentedRecorder", "load_sweep", "run_sweep"]

_M1 = 0x9E3779B97F4A7C15
_MASK = (1 << 64) - 1
_M1_INV = pow(_M1, -1, 1 << 64)
_SLOT_2D_NAMES = ("pulsed_channel", "w", "measured", "true", "error")
_SLOT_2D_FIELDS = ("channel", "w", "measured", "true", "error")
_CONTROLLER_FIELDS = CHANNEL_FIELDS


def noise_seed(seed: int, c0: int) -> int:
    """The seed that makes local channel ``c`` draw the noise of global channel ``c + c0``.

    The kernel hashes ``seed * M1 + slot * M2 + channel + M1`` (uint64); returns
    ``seed'`` (as a signed 64-bit int) with ``seed' * M1 = seed * M1 + c0 (mod 2^64)``.
    """
    s = (int(seed) + int(c0) * _M1_INV) & _MASK
    return s - (1 << 64) if s >= 1 << 63 else s


def segment_groups(segments: int, per_group: int) -> list[tuple[int, int]]:
    """Contiguous ranges ``(g0, g1)`` of ``per_group`` segments (the last may be shorter)."""
    per_group = max(1, int(per_group))
    return [(g, min(g + per_group, segments)) for g in range(0, segments, per_group)]


def default_group_size(segments: int, workers: int) -> int:
    """Segments per task: about two tasks per worker (load balance), at least one segment."""
    return max(1, -(-segments // max(1, 2 * workers)))


def _full_layout(spec: ArraySpec) -> Layout:
    geo = spec.geometry
    return make_layout(geo["layout"], geo["nx"], geo["ny"], geo["pitch_mm"], geo["aperture_radius_mm"],
                       tuple(geo["segments"]))


def sub_mirror(spec: ArraySpec, g0: int, g1: int) -> tuple[Mirror, int, int]:
    """The part of the mirror made of segments ``g0 .. g1-1``, indexed locally.

    Returns ``(mirror, c0, d0)``: channel ``c`` and driver ``d`` of the part are
    global channel ``c + c0`` and driver ``d + d0``. Gains, wiring and
    crosstalk equal the whole mirror's restricted to the part; the part has no
    pixel grid and no influence matrix (``grid`` and ``influence`` are None).
    """
    full = _full_layout(spec)
    G = full.segments
    if not 0 <= g0 < g1 <= G:
        raise InputError(f"segments {g0}..{g1 - 1} are outside 0..{G - 1}")
    n = full.count // G
    c0, c1 = g0 * n, g1 * n
    if not np.array_equal(full.segment_of[c0:c1], np.repeat(np.arange(g0, g1), n)):
        raise InputError("the layout's segments are not contiguous, equal-sized channel ranges")
    lay = Layout(kind=full.kind, pitch_mm=full.pitch_mm, positions_mm=full.positions_mm[c0:c1],
                 grid=full.grid[c0:c1], segment_of=full.segment_of[c0:c1] - g0,
                 segment_centres_mm=full.segment_centres_mm[g0:g1], aperture_radius_mm=full.aperture_radius_mm)
    material, gain = material_and_gain(spec, full.count)
    gain = gain[c0:c1].copy()
    lo, hi = spec.pulse["clamp_V"]
    drivers = int(spec.drivers["count"])
    d0, d1 = g0 * drivers, g1 * drivers
    # wiring and faults of the whole mirror (cheap: no pixels), then our part of them
    driver_all, *_ = _wiring(full, drivers, spec.drivers["wiring"])
    extra = {}
    names = {f.name for f in fields(Mirror)}
    if "dead" in names:
        from ..mirror.model import _faults

        dead, orphaned, failed, rewired, driver_all = _faults(spec, full, driver_all, drivers)
        extra = {"dead": dead[c0:c1].copy(), "orphaned": orphaned[c0:c1].copy(),
                 "failed_drivers": tuple(d - d0 for d in failed if d0 <= d < d1),
                 "rewired": int(np.count_nonzero(driver_all[c0:c1] != _wiring(full, drivers,
                                                                             spec.drivers["wiring"])[0][c0:c1]))}
    _, seg_ch_ptr, seg_ch, seg_drv_ptr, _, _ = _wiring(lay, drivers, spec.drivers["wiring"])
    driver_of = (driver_all[c0:c1] - d0).astype(np.int64)
    drv_ch = np.argsort(driver_of, kind="stable").astype(np.int64)
    counts = np.bincount(driver_of, minlength=d1 - d0)
    drv_ch_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if spec.crosstalk["matrix"]:
        # a user matrix: build it whole, keep our rows, and check it stays inside the part
        ptr, idx, val = _crosstalk(spec, full)
        a, b = ptr[c0], ptr[c1]
        xt_idx = idx[a:b] - c0
        if xt_idx.size and (xt_idx.min() < 0 or xt_idx.max() >= c1 - c0):
            raise InputError("crosstalk.matrix couples different segments; segments cannot run apart")
        xt_ptr, xt_val = ptr[c0:c1 + 1] - a, val[a:b].copy()
        xt_idx = np.ascontiguousarray(xt_idx)
    else:
        xt_ptr, xt_idx, xt_val = _crosstalk(spec, lay)
    mirror = Mirror(spec=spec, layout=lay, material=material, gain=gain, driver_of=driver_of, seg_ch_ptr=seg_ch_ptr,
                    seg_ch=seg_ch, seg_drv_ptr=seg_drv_ptr, drv_ch_ptr=drv_ch_ptr, drv_ch=drv_ch, xt_ptr=xt_ptr,
                    xt_idx=xt_idx, xt_val=xt_val, c_all=float(spec.crosstalk["all_to_all"]), grid=None,
                    influence=None, clamp=(float(lo), float(hi)), **extra)
    return mirror, c0, d0


@dataclass(frozen=True)
class GroupTask:
    """What one task needs: the spec, its segments, its slice of the plan, and where to write."""

    spec: ArraySpec
    g0: int
    g1: int
    seed: int
    remnant_target: np.ndarray
    reachable: np.ndarray
    unreachable: np.ndarray
    curve_w: np.ndarray
    curve_gamma: np.ndarray
    lam: float
    slope_max: float
    sign: int
    chunk: int = DEFAULT_CHUNK
    store: str | None = None
    shard_slots: int = 0
    threads: int | None = None


def _set_task_threads(threads: int | None) -> int:
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    n = top if threads is None else max(1, min(int(threads), top))
    numba.set_num_threads(n)
    return n


class _ShardWriter:
    """Buffers a task's per-slot columns and writes them as whole shards of the store."""

    def __init__(self, path: str, c0: int, d0: int, d1: int, shard_slots: int):
        import zarr

        self.g = zarr.open_group(path, mode="r+")
        self.arrays = [self.g[name] for name in _SLOT_2D_NAMES]
        self.c0, self.d0, self.d1, self.ss = int(c0), d0, d1, int(shard_slots)
        self.buf: list = []
        self.buffered = 0
        self.row = 0  # next store row to write (slot - 1)
        self.writes = 0

    def add(self, block) -> None:
        data = [np.asarray(getattr(block, f)) for f in _SLOT_2D_FIELDS]
        data[0] = np.where(data[0] >= 0, data[0] + self.c0, -1)  # local -> global channel
        self.buf.append(data)
        self.buffered += len(block)
        if self.buffered >= self.ss:
            self.flush(whole_only=True)

    def flush(self, whole_only: bool) -> None:
        if not self.buf:
            return
        cat = [np.concatenate([b[k] for b in self.buf], axis=0) for k in range(len(_SLOT_2D_FIELDS))]
        k = (self.buffered // self.ss) * self.ss if whole_only else self.buffered
        if k == 0:
            return
        r0 = self.row
        for arr, data in zip(self.arrays, cat):
            arr[r0:r0 + k, self.d0:self.d1] = data[:k]
        self.writes += 1
        self.row += k
        rest = [c[k:] for c in cat]
        self.buffered -= k
        self.buf = [rest] if self.buffered else []


def run_segment_group(task: GroupTask) -> dict:
    """Run segments ``task.g0 .. task.g1-1`` to the end (a Dask task, or a plain call).

    Returns plain arrays: ``c0, c1, d0, d1, slots`` (slots this part ran),
    per channel ``remnant, pulses, status``, per segment ``energy_j,
    reentries`` and the per-slot, per-segment ``sum_e2, conv, maxe`` rows
    with their final values (``final_sum_e2`` ...), ``drops`` and timings.
    With ``task.store`` set, it also writes its shard-aligned regions of the store.
    """
    t0 = time.perf_counter()
    threads = _set_task_threads(task.threads)
    mirror, c0, d0 = sub_mirror(task.spec, task.g0, task.g1)
    n, D = mirror.channels, mirror.drivers
    c1, d1 = c0 + n, d0 + D
    plan = Plan(target=None, target_surface=None,
                remnant_target=np.ascontiguousarray(task.remnant_target, dtype=np.float64),
                reachable=task.reachable, solution=None, unreachable=task.unreachable, curve_w=task.curve_w,
                curve_gamma=task.curve_gamma, lam=float(task.lam), slope_max=float(task.slope_max),
                sign=int(task.sign))
    bank = ActuatorBank(mirror.material, n, initial="negative", gain=mirror.gain)
    bank.pulse(np.full(n, mirror.clamp[1]))  # the reset of plan_run
    run = start_run(mirror, plan, bank, seed=noise_seed(task.seed, c0))
    t_setup = time.perf_counter() - t0
    writer = _ShardWriter(task.store, c0, d0, d1, task.shard_slots) if task.store else None
    rows = [[], [], []]
    while not run.done and run.state.slot < run.slot_limit:
        block, _ = run.step(task.chunk)
        if block.slot.size == 0:
            break
        for k, r in enumerate(run.last_segment_rows):
            rows[k].append(r)
        if writer is not None:
            writer.add(block)
    t_run = time.perf_counter() - t0 - t_setup
    st = run.state
    remnant = bank.output
    seg_local = mirror.layout.segment_of
    G = mirror.segments
    final_maxe = np.zeros(G)
    np.maximum.at(final_maxe, seg_local, np.abs(st.e_meas))
    out = {
        "g0": task.g0, "g1": task.g1, "c0": c0, "c1": c1, "d0": d0, "d1": d1, "slots": int(st.slot) - 1,
        "remnant": remnant, "pulses": st.pulses.copy(), "status": st.status.copy(),
        "energy_j": st.energy_j.copy(), "reentries": st.reentries.copy(), "drops": int(bank.stats["drops"]),
        "sum_e2": np.concatenate(rows[0]) if rows[0] else np.zeros((0, G)),
        "conv": np.concatenate(rows[1]) if rows[1] else np.zeros((0, G), dtype=np.int64),
        "maxe": np.concatenate(rows[2]) if rows[2] else np.zeros((0, G)),
        "final_sum_e2": st.sum_e2.copy(), "final_conv": st.conv.copy(), "final_maxe": final_maxe,
        "threads": threads, "pid": os.getpid(), "setup_s": t_setup, "run_s": t_run,
    }
    if writer is not None:
        writer.flush(whole_only=False)
        g = writer.g
        err = remnant - plan.remnant_target
        g["final_remnant"][c0:c1] = remnant
        g["final_error"][c0:c1] = err
        g["pulse_count"][c0:c1] = st.pulses
        g["final_converged"][c0:c1] = st.status == 1
        s = bank.state
        for key in ENGINE_STATE_FIELDS:
            g[f"engine_state/{key}"][c0:c1] = getattr(s, key)
        for key in _CONTROLLER_FIELDS:
            g[f"controller_state/{key}"][c0:c1] = getattr(st, key)
        out["shard_writes"] = writer.writes
    out["wall_s"] = time.perf_counter() - t0
    return out


# -- the store ---------------------------------------------------------------------------------
class SegmentedRecorder(ZarrRecorder):
    """A :class:`ZarrRecorder` whose per-slot arrays are sharded by driver ranges of ``driver_chunk``.

    Written in parts (see the module docstring): the client calls ``start`` and
    ``snapshot``, then :meth:`prepare`, the tasks write their regions, and the
    client calls :meth:`finish_parts`.
    """

    def __init__(self, path, driver_chunk: int, overwrite: bool = False, channel_chunk: int | None = None,
                 chunk_slots: int | None = None, shard_slots: int | None = None):
        chunk_slots = chunk_slots or (default_chunk_slots(driver_chunk) if shard_slots is None else None)
        super().__init__(path, overwrite=overwrite, shard_slots=shard_slots, chunk_slots=chunk_slots,
                         channel_chunk=channel_chunk)
        self.driver_chunk = int(driver_chunk)

    def _array(self, name, shape, dtype, dims, chunks=None, shards=None, *args, **kw):
        if tuple(dims) == ("slot", "driver"):
            dc = min(self.driver_chunk, max(int(shape[1]), 1))
            chunks, shards = (self.chunk_slots, dc), (self.shard_slots, dc)
        return super()._array(name, shape, dtype, dims, chunks, shards, *args, **kw)

    def prepare(self, slot_limit: int, capacity: int) -> None:
        """Size the per-slot arrays to ``slot_limit`` rows; create the state arrays the tasks fill."""
        g, n, cc = self._group, int(self._info.channels), self.channel_chunk
        for name in _SLOT_2D_NAMES:
            g[name].resize((int(slot_limit), int(self._info.drivers)))
        # shapes, dtypes and dims from the declarations of BankState and SchedulerState (as the
        # threaded store's, which writes the live arrays)
        sizes = {"channel": n, "stack_slot": capacity}
        for name, decl in (("engine_state", layout(BankState, sizes)),
                           ("controller_state", layout(SchedulerState, sizes, dims=("channel",)))):
            grp = g.create_group(name, attributes={"fields": list(decl)})
            for key, a in decl.items():
                self._array(key, a.shape, a.dtype, a.dims, (cc,) + a.shape[1:],
                            fill=np.nan if a.dtype == "float64" else None, group=grp)

    def finish_parts(self, slots: int, totals: dict, final: Snapshot, summary, extra: dict) -> None:
        """Write the per-slot totals, trim to ``slots`` rows, the final snapshot and summary; complete."""
        g = self._group
        d = int(self._info.drivers)
        for name in _SLOT_2D_NAMES:
            g[name].resize((int(slots), d))
        if slots:
            g["slot"].append(np.arange(1, slots + 1, dtype=np.int64), axis=0)
            for name, values in totals.items():
                g[name].append(values, axis=0)
        self._written = int(slots)
        self.snapshot(final)
        g.attrs.update(_jsonable({"summary": summary.scalars(), "slots_written": self._written,
                                  "snapshots": self._snapshots, "finished_at": _now(), "distributed": extra}))
        self._end(summary.status, summary.reason or "")

    def close(self) -> None:
        self.closed = True  # nothing is buffered here: the tasks wrote their own slots


# -- the client --------------------------------------------------------------------------------
def _tasks(mirror: Mirror, plan: Plan, spec: ArraySpec, seed: int, groups, chunk: int, store, shard_slots: int,
           threads) -> list[GroupTask]:
    n = mirror.channels // mirror.segments
    out = []
    for g0, g1 in groups:
        c0, c1 = g0 * n, g1 * n
        out.append(GroupTask(spec=spec, g0=g0, g1=g1, seed=int(seed),
                             remnant_target=plan.remnant_target[c0:c1].copy(),
                             reachable=plan.reachable[c0:c1].copy(), unreachable=plan.unreachable[c0:c1].copy(),
                             curve_w=plan.curve_w, curve_gamma=plan.curve_gamma, lam=plan.lam,
                             slope_max=plan.slope_max, sign=plan.sign, chunk=int(chunk), store=store,
                             shard_slots=int(shard_slots), threads=threads))
    return out


def _assemble(mirror: Mirror, plan: Plan, parts: list[dict], wall_s: float):
    """The :class:`ShapingResult` and per-slot totals of the whole mirror from its parts."""
    parts = sorted(parts, key=lambda p: p["g0"])
    N = mirror.channels
    S = max(p["slots"] for p in parts)

    def padded(key):
        cols = []
        for p in parts:
            rows = p[key]
            pad = np.broadcast_to(p["final_" + key], (S - rows.shape[0], rows.shape[1]))
            cols.append(np.concatenate([rows, pad], axis=0) if pad.shape[0] else rows)
        return np.ascontiguousarray(np.concatenate(cols, axis=1))

    sum_e2, conv, maxe = padded("sum_e2"), padded("conv"), padded("maxe")
    totals = {"rms_error": np.sqrt(np.maximum(sum_e2.sum(axis=1), 0.0) / N),
              "max_abs_error": maxe.max(axis=1), "converged": conv.sum(axis=1).astype(np.int64)}
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("remnant", "pulses", "status", "energy_j",
                                                               "reentries")}
    state = SimpleNamespace(slot=S + 1, status=cat["status"], pulses=cat["pulses"], energy_j=cat["energy_j"],
                            reentries=cat["reentries"])
    bank = SimpleNamespace(output=cat["remnant"], stats={"drops": sum(p["drops"] for p in parts)})
    result = Run.result(SimpleNamespace(mirror=mirror, state=state, plan=plan, bank=bank), wall_s)
    return result, totals


def shape_segments(spec: ArraySpec, target: str, seed: int = 0, segments=None, chunk: int = DEFAULT_CHUNK,
                   clamp_target: bool = True, mirror: Mirror | None = None, plan: Plan | None = None) -> dict:
    """Run only some segments of a segmented mirror, in this process.

    ``segments`` is a range ``(g0, g1)`` (default: all). The plan is the whole
    mirror's (pass ``mirror`` and ``plan`` to reuse them). Returns the dict of
    :func:`run_segment_group`: per-channel arrays of channels ``c0 .. c1-1``,
    per-segment rows; they equal the single-process run's restricted to
    those segments, bit for bit.
    """
    if mirror is None:
        mirror = build_mirror(spec)
    if plan is None:
        plan, _ = plan_run(mirror, target, clamp_target=clamp_target)
    g0, g1 = (0, mirror.segments) if segments is None else (int(segments[0]), int(segments[1]))
    (task,) = _tasks(mirror, plan, spec, seed, [(g0, g1)], chunk, None, 0, None)
    return run_segment_group(task)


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
        from ..io.record import _check_target

        _check_target(os.fspath(store), overwrite)
    mirror = build_mirror(spec)
    plan, bank = plan_run(mirror, target, clamp_target=clamp_target)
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
    tasks = _tasks(mirror, plan, spec, seed, groups, chunk, os.path.abspath(store) if store else None,
                   task_shard, threads)
    t1 = time.perf_counter()
    try:
        futures = client.map(run_segment_group, tasks, pure=False)
        parts = client.gather(futures)
    except BaseException as exc:
        if rec is not None:
            rec.fail(f"{type(exc).__name__}: {exc}")
        raise
    tm["tasks_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    result, totals = _assemble(mirror, plan, parts, time.perf_counter() - t0)
    info = {"tasks": len(groups), "segments_per_task": per, "workers": _workers(client),
            "task_pids": sorted({p["pid"] for p in parts}), "threads_per_task": sorted({p["threads"] for p in parts})}
    result = replace(result, wall_s=time.perf_counter() - t0,
                     notes=list(result.notes) + [f"dask: {info['tasks']} tasks of {per} segments on "
                                                 f"{info['workers']} workers"])
    if rec is not None:
        final = Snapshot(slot=result.slots, remnant=result.remnant, surface=result.surface)
        rec.finish_parts(result.slots, totals, final, RunSummary.of(result), info)
    tm["assemble_s"] = time.perf_counter() - t2
    tm["task_setup_s"] = [p["setup_s"] for p in parts]
    tm["task_run_s"] = [p["run_s"] for p in parts]
    tm["task_wall_s"] = [p["wall_s"] for p in parts]
    tm.update(info)
    return result


# -- sweeps ------------------------------------------------------------------------------------
SWEEP_KEYS = {"lambda": ("controller", "lambda"), "drivers": ("drivers", "count"),
              "policy": ("controller", "policy"), "crosstalk": ("crosstalk", "neighbour"),
              "rule": ("controller", "rule"), "tol": ("controller", "tol_nm"),
              "max_pulses": ("controller", "max_pulses"), "noise": ("sensor", "noise_nm")}
SWEEP_METRICS = ("converged", "slots", "pulses", "mirror_time_s", "residual_rms_nm", "control_rms_nm",
                 "fit_rms_nm", "max_abs_error_nm", "energy_j", "reentries", "unreachable", "wall_s")


def load_sweep(path) -> dict:
    """Read a sweep file: ``array``, ``target``, ``seed`` and a ``[grid]`` of parameter lists.

    Grid keys are short names (``lambda``, ``drivers``, ``policy``, ``crosstalk``, ``rule``,
    ``tol``, ``max_pulses``, ``noise``) or ``section.key`` of the array file. The points are the
    Cartesian product of the lists, in file order (the last key varies fastest).
    """
    import itertools
    import tomllib

    from ..mirror.arrayfile import load_array

    p = os.fspath(path)
    if not os.path.isfile(p):
        raise InputError(f"sweep file {p} does not exist")
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: malformed TOML: {exc}") from None
    unknown = set(data) - {"array", "target", "seed", "grid", "name"}
    if unknown:
        raise InputError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}; allowed: name, array, target, seed, grid")
    if "array" not in data:
        raise InputError(f"{p}: missing required key array")
    arr = str(data["array"])
    cand = os.path.join(os.path.dirname(os.path.abspath(p)), arr)
    spec = load_array(cand if os.path.isfile(cand) else arr)
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not grid:
        raise InputError(f"{p}: [grid] must hold at least one parameter list, e.g. lambda = [0.1, 0.2]")
    keys, where = [], []
    for k, v in grid.items():
        if k in SWEEP_KEYS:
            sec_key = SWEEP_KEYS[k]
        elif "." in k:
            sec_key = tuple(k.split(".", 1))
        else:
            raise InputError(f"{p}: unknown grid key {k!r}; use one of {', '.join(SWEEP_KEYS)} or section.key")
        if not isinstance(v, list) or not v:
            raise InputError(f"{p}: grid.{k} must be a non-empty list, got {v!r}")
        keys.append(k)
        where.append(sec_key)
    points = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        changes: dict = {}
        for (sec, key), value in zip(where, combo):
            changes.setdefault(sec, {})[key] = value
        spec.with_changes(**changes)  # validate every point before any work
        points.append(dict(zip(keys, combo)))
    return {"name": str(data.get("name", os.path.splitext(os.path.basename(p))[0])), "spec": spec,
            "target": str(data.get("target", "Z4=100")), "seed": int(data.get("seed", 0)), "keys": keys,
            "where": where, "points": points}


def sweep_point(spec: ArraySpec, where, point: dict, target: str, seed: int, threads: int | None = None) -> dict:
    """One sweep point: ``shape`` with the point's changes; its summary metrics."""
    from ..shaping import shape

    _set_task_threads(threads)
    changes: dict = {}
    for (sec, key), value in zip(where, point.values()):
        changes.setdefault(sec, {})[key] = value
    res = shape(spec.with_changes(**changes), target, seed=seed)
    js = res.as_json()
    return {k: js[k] for k in SWEEP_METRICS}


def run_sweep(sweep: dict, client=None, out=None, overwrite: bool = False, plot=None) -> list[dict]:
    """Run every point of a sweep (one Dask task each, or in this process with no client).

    Writes ``out`` (a Zarr group: one array per parameter and metric along ``point``)
    and ``plot`` (PNG) when given; returns one row per point.
    """
    args = [(sweep["spec"], sweep["where"], pt, sweep["target"], sweep["seed"]) for pt in sweep["points"]]
    if out is not None:
        from ..io.record import _check_target

        _check_target(os.fspath(out), overwrite)
    if client is None:
        metrics = [sweep_point(*a) for a in args]
    else:
        futures = [client.submit(sweep_point, *a, pure=False) for a in args]
        metrics = client.gather(futures)
    rows = [{**pt, **m} for pt, m in zip(sweep["points"], metrics)]
    if out is not None:
        write_sweep_table(out, sweep, rows)
    if plot is not None:
        plot_sweep(plot, sweep, rows)
    return rows


def write_sweep_table(path, sweep: dict, rows: list[dict]) -> None:
    """One Zarr group: per parameter and metric an array along ``point`` (strings for text values)."""
    import zarr

    g = zarr.open_group(os.fspath(path), mode="w", zarr_format=3)
    g.attrs.update(_jsonable({"format": "remnant-sweep", "name": sweep["name"], "target": sweep["target"],
                              "seed": sweep["seed"], "parameters": sweep["keys"], "metrics": list(SWEEP_METRICS),
                              "array_name": sweep["spec"].name}))
    n = len(rows)
    for col in list(sweep["keys"]) + list(SWEEP_METRICS):
        vals = [r[col] for r in rows]
        if all(isinstance(v, bool) for v in vals):
            data = np.array(vals, dtype=bool)
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            data = np.array(vals, dtype=np.float64 if any(isinstance(v, float) for v in vals) else np.int64)
        else:
            data = np.array([str(v) for v in vals], dtype=str)
        arr = g.create_array(col, shape=(n,), dtype=data.dtype if data.dtype.kind != "U" else str,
                             chunks=(max(n, 1),), dimension_names=("point",))
        if n:
            arr[...] = data
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(os.fspath(path), zarr_format=3)


def plot_sweep(path, sweep: dict, rows: list[dict]) -> None:
    """Residual RMS and slots against the first parameter, one line per value of the others."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sweep["keys"]
    first, rest = keys[0], keys[1:]
    xs = list(dict.fromkeys(r[first] for r in rows))
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)
    pos = {x: (x if numeric else i) for i, x in enumerate(xs)}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    lines: dict = {}
    for r in rows:
        lines.setdefault(tuple(r[k] for k in rest), []).append(r)
    for label, rs in lines.items():
        name = ", ".join(f"{k}={v}" for k, v in zip(rest, label)) or sweep["name"]
        x = [pos[r[first]] for r in rs]
        axes[0].plot(x, [r["residual_rms_nm"] for r in rs], "o-", label=name)
        axes[1].plot(x, [r["slots"] for r in rs], "o-", label=name)
    for ax, yl in zip(axes, ("residual RMS (nm)", "slots to finish")):
        ax.set_xlabel(first)
        ax.set_ylabel(yl)
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"sweep {sweep['name']}: {sweep['spec'].name}, target {sweep['target']}, {len(rows)} points")
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)
