"""A run as parts over ranges of segments: a threaded run is one part, a Dask run many.

Each segment of a segmented array has its own drivers and no crosstalk crosses segments, so a
contiguous range of segments is a part (:func:`run_segment_group`). The channels of segments
``g0 .. g1-1`` are the contiguous range ``g0 * n .. g1 * n - 1`` (``n`` channels per segment) and
their drivers ``g0 * d .. g1 * d - 1``. A part has only its own piece of the mirror (no pixel
grid, no influence matrix), built from the spec (:func:`sub_mirror`) or cut from the whole mirror
by a client that has it (:func:`part_of`, the same arrays), and its slice of the plan (:meth:`Plan.part`).

Bit-equality: the slot kernel is per-segment independent and deterministic, and its sensor noise
is a hash of ``(seed, slot, channel)`` with the *global* channel index. A part indexes its
channels locally (``c_local = c - c0``) and passes the kernel the seed ``seed'`` with
``seed' * M1 = seed * M1 + c0 (mod 2^64)`` (:func:`noise_seed`; ``M1`` is odd, so invertible),
which makes every noise sample identical to the single-process run's.

Store: :class:`SegmentedRecorder` lays out the same run store as
:class:`~remnant.io.record.ZarrRecorder` (the state arrays from the same declarations), but the
per-slot ``(slot, driver)`` arrays are sharded by the drivers of one part and the channel-dim
arrays chunked by its channels, so that each part writes whole shards no other process touches.
See :mod:`remnant.scale.distributed` for running the parts on Dask.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from ..control.scheduler import CHANNEL_FIELDS, NOISE_M1, SchedulerState
from ..declare import layout
from ..errors import InputError
from ..io.layout import SLOT_2D
from ..io.observers import ENGINE_STATE_FIELDS, Snapshot
from ..io.record import ZarrRecorder, default_chunk_slots, jsonable, utc_now
from ..mirror.arrayfile import ArraySpec
from ..mirror.geometry import Layout, make_layout
from ..mirror.model import (
    Mirror,
    build_mirror,
    crosstalk_of,
    driver_table,
    faults_of,
    initial_bank,
    material_and_gain,
    wiring_of,
)
from ..preisach.bank import BankState
from .plan import plan_run
from .state import Plan
from .step import DEFAULT_CHUNK, build_result, start_run

__all__ = ["noise_seed", "sub_mirror", "segment_groups", "default_group_size", "GroupTask", "run_segment_group",
           "part_of",
           "SegmentedRecorder", "part_tasks", "assemble", "shape_segments", "set_task_threads"]

_MASK = (1 << 64) - 1
_M1_INV = pow(NOISE_M1, -1, 1 << 64)

#: the per-slot (slot, driver) arrays of the store and the SlotBlock fields they hold (io.layout's table)
_SLOT_2D_NAMES = tuple(SLOT_2D)
_SLOT_2D_FIELDS = tuple(f for f, *_ in SLOT_2D.values())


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
    wired, *_ = wiring_of(full, drivers, spec.drivers["wiring"])
    dead, orphaned, failed, rewired, driver_all = faults_of(spec, full, wired, drivers)
    extra = {"dead": dead[c0:c1].copy(), "orphaned": orphaned[c0:c1].copy(),
             "failed_drivers": tuple(d - d0 for d in failed if d0 <= d < d1),
             "rewired": int(np.count_nonzero(driver_all[c0:c1] != wired[c0:c1]))}
    _, seg_ch_ptr, seg_ch, seg_drv_ptr, _, _ = wiring_of(lay, drivers, spec.drivers["wiring"])
    driver_of = (driver_all[c0:c1] - d0).astype(np.int64)
    drv_ch_ptr, drv_ch = driver_table(driver_of, d1 - d0)
    if spec.crosstalk["matrix"]:
        # a user matrix: build it whole, keep our rows, and check it stays inside the part
        ptr, idx, val = crosstalk_of(spec, full)
        a, b = ptr[c0], ptr[c1]
        xt_idx = idx[a:b] - c0
        if xt_idx.size and (xt_idx.min() < 0 or xt_idx.max() >= c1 - c0):
            raise InputError("crosstalk.matrix couples different segments; segments cannot run apart")
        xt_ptr, xt_val = ptr[c0:c1 + 1] - a, val[a:b].copy()
        xt_idx = np.ascontiguousarray(xt_idx)
    else:
        xt_ptr, xt_idx, xt_val = crosstalk_of(spec, lay)
    mirror = Mirror(spec=spec, layout=lay, material=material, gain=gain, driver_of=driver_of, seg_ch_ptr=seg_ch_ptr,
                    seg_ch=seg_ch, seg_drv_ptr=seg_drv_ptr, drv_ch_ptr=drv_ch_ptr, drv_ch=drv_ch, xt_ptr=xt_ptr,
                    xt_idx=xt_idx, xt_val=xt_val, c_all=float(spec.crosstalk["all_to_all"]), grid=None,
                    influence=None, clamp=(float(lo), float(hi)), **extra)
    return mirror, c0, d0


@dataclass(frozen=True)
class GroupTask:
    """What one part needs: the spec, its segments ``g0 .. g1-1``, its slice of the plan, and where to write."""

    spec: ArraySpec
    g0: int
    g1: int
    seed: int
    plan: Plan
    chunk: int = DEFAULT_CHUNK
    store: str | None = None
    shard_slots: int = 0
    threads: int | None = None
    part: tuple | None = None  # (mirror, c0, d0) of part_of, cut by the client; None: the task makes it


def set_task_threads(threads: int | None) -> int:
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
        for arr, data in zip(self.arrays, cat, strict=True):
            arr[r0:r0 + k, self.d0:self.d1] = data[:k]
        self.writes += 1
        self.row += k
        rest = [c[k:] for c in cat]
        self.buffered -= k
        self.buf = [rest] if self.buffered else []


def part_of(mirror: Mirror, g0: int, g1: int) -> tuple[Mirror, int, int] | None:
    """:func:`sub_mirror` cut from the whole ``mirror`` already built: slices, no recomputation.

    The same part, array for array (layout, gains, wiring, faults and crosstalk of
    segments ``g0 .. g1-1``), for a client that has the whole mirror. Returns None
    when drivers were rewired around faults (the part's count of rewired
    channels needs the original wiring; use :func:`sub_mirror`).
    """
    spec, full = mirror.spec, mirror.layout
    G = mirror.segments
    if mirror.rewired or not 0 <= g0 < g1 <= G:
        return None
    n = mirror.channels // G
    c0, c1 = g0 * n, g1 * n
    if not np.array_equal(full.segment_of[c0:c1], np.repeat(np.arange(g0, g1), n)):
        return None
    lay = Layout(kind=full.kind, pitch_mm=full.pitch_mm, positions_mm=full.positions_mm[c0:c1].copy(),
                 grid=full.grid[c0:c1].copy(), segment_of=full.segment_of[c0:c1] - g0,
                 segment_centres_mm=full.segment_centres_mm[g0:g1].copy(),
                 aperture_radius_mm=full.aperture_radius_mm)
    drivers = int(spec.drivers["count"])
    d0, d1 = g0 * drivers, g1 * drivers
    _, seg_ch_ptr, seg_ch, seg_drv_ptr, _, _ = wiring_of(lay, drivers, spec.drivers["wiring"])
    driver_of = (mirror.driver_of[c0:c1] - d0).astype(np.int64)
    drv_ch_ptr, drv_ch = driver_table(driver_of, d1 - d0)
    a, b = int(mirror.xt_ptr[c0]), int(mirror.xt_ptr[c1])
    xt_idx = mirror.xt_idx[a:b] - c0
    if xt_idx.size and (xt_idx.min() < 0 or xt_idx.max() >= c1 - c0):
        raise InputError("crosstalk couples different segments; segments cannot run apart")
    part = Mirror(spec=spec, layout=lay, material=mirror.material, gain=mirror.gain[c0:c1].copy(),
                  driver_of=driver_of, seg_ch_ptr=seg_ch_ptr, seg_ch=seg_ch, seg_drv_ptr=seg_drv_ptr,
                  drv_ch_ptr=drv_ch_ptr, drv_ch=drv_ch, xt_ptr=mirror.xt_ptr[c0:c1 + 1] - a,
                  xt_idx=np.ascontiguousarray(xt_idx), xt_val=mirror.xt_val[a:b].copy(), c_all=mirror.c_all,
                  grid=None, influence=None, clamp=mirror.clamp, dead=mirror.dead[c0:c1].copy(),
                  orphaned=mirror.orphaned[c0:c1].copy(),
                  failed_drivers=tuple(d - d0 for d in mirror.failed_drivers if d0 <= d < d1), rewired=0)
    return part, c0, d0


def run_segment_group(task: GroupTask) -> dict:
    """Run segments ``task.g0 .. task.g1-1`` to the end (a Dask task, or a plain call).

    Returns plain arrays: ``c0, c1, d0, d1, slots`` (slots this part ran),
    per channel ``remnant, pulses, status``, per driver ``energy_pulses_j, energy_crosstalk_j``,
    per segment ``reentries`` and the per-slot, per-segment ``sum_e2, conv, maxe`` rows
    with their final values (``final_sum_e2`` ...), ``drops`` and timings.
    With ``task.store`` set, it also writes its shard-aligned regions of the store.
    The part's mirror is ``task.part`` (cut by the client, :func:`part_of`) or else made
    here (:func:`sub_mirror`); ``setup_stages_s`` times the set-up's stages.
    """
    t0 = time.perf_counter()
    threads = set_task_threads(task.threads)
    mirror, c0, d0 = task.part if task.part is not None else sub_mirror(task.spec, task.g0, task.g1)
    t_sub = time.perf_counter() - t0
    n, D = mirror.channels, mirror.drivers
    c1, d1 = c0 + n, d0 + D
    plan = task.plan
    bank = initial_bank(mirror)  # the initial state of plan_run (controller.initial)
    t_bank = time.perf_counter() - t0 - t_sub
    run = start_run(mirror, plan, bank, seed=noise_seed(task.seed, c0))
    t_setup = time.perf_counter() - t0
    stages = {"sub_mirror_s": t_sub, "bank_s": t_bank, "start_s": t_setup - t_sub - t_bank,
              "cut_by_client": task.part is not None}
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
        "energy_pulses_j": st.energy_pulses_j.copy(), "energy_crosstalk_j": st.energy_crosstalk_j.copy(),
        "reentries": st.reentries.copy(), "drops": int(bank.stats["drops"]),
        "sum_e2": np.concatenate(rows[0]) if rows[0] else np.zeros((0, G)),
        "conv": np.concatenate(rows[1]) if rows[1] else np.zeros((0, G), dtype=np.int64),
        "maxe": np.concatenate(rows[2]) if rows[2] else np.zeros((0, G)),
        "final_sum_e2": st.sum_e2.copy(), "final_conv": st.conv.copy(), "final_maxe": final_maxe,
        "threads": threads, "pid": os.getpid(), "setup_s": t_setup, "run_s": t_run,
        "setup_stages_s": stages,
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
        for key in CHANNEL_FIELDS:
            g[f"controller_state/{key}"][c0:c1] = getattr(st, key)
        out["shard_writes"] = writer.writes
    out["wall_s"] = time.perf_counter() - t0
    return out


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
                            fill=np.nan if a.dtype == "float64" else None, group=grp, spec=a)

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
        self._write_driver_final(summary)
        g.update_attributes(jsonable({"summary": summary.scalars(), "slots_written": self._written,
                                      "snapshots": self._snapshots, "finished_at": utc_now(),
                                      "distributed": extra}))
        self._end(summary.status, summary.reason or "")

    def close(self) -> None:
        self.closed = True  # nothing is buffered here: the tasks wrote their own slots


def part_tasks(mirror: Mirror, plan: Plan, spec: ArraySpec, seed: int, groups, chunk: int, store,
               shard_slots: int, threads, cut: bool = False) -> list[GroupTask]:
    """One :class:`GroupTask` per range ``(g0, g1)`` of ``groups``, each with its :meth:`Plan.part`.

    With ``cut``, each task also carries its part of ``mirror`` (:func:`part_of`), so
    that the task does not rebuild it from the spec.
    """
    n = mirror.channels // mirror.segments
    return [GroupTask(spec=spec, g0=g0, g1=g1, seed=int(seed), plan=plan.part(g0 * n, g1 * n), chunk=int(chunk),
                      store=store, shard_slots=int(shard_slots), threads=threads,
                      part=part_of(mirror, g0, g1) if cut else None) for g0, g1 in groups]


def assemble(mirror: Mirror, plan: Plan, parts: list[dict], wall_s: float):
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
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("remnant", "pulses", "status", "energy_pulses_j",
                                                               "energy_crosstalk_j", "reentries")}
    result = build_result(mirror, plan, cat["status"], cat["pulses"],
                          (cat["energy_pulses_j"], cat["energy_crosstalk_j"]), cat["reentries"], S + 1,
                          cat["remnant"], sum(p["drops"] for p in parts), wall_s)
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
    (task,) = part_tasks(mirror, plan, spec, seed, [(g0, g1)], chunk, None, 0, None)
    return run_segment_group(task)
