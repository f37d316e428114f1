"""The Zarr v3 run store: one directory per run, written by :class:`ZarrRecorder`, read by :func:`open_run`.

Layout (every array has ``dimension_names``, so ``xarray.open_zarr(path)`` opens the
root group and ``xarray.open_datatree(path, engine="zarr")`` opens all groups)::

    /                       attributes: format, format_version, status (running|complete|failed),
                            reason, array_name, array_toml, scenario, seed, versions, channels,
                            drivers, tau_s, chunking, started_at, finished_at, summary (scalars)
      slot            (slot)            int64   global slot index (coordinate)
      pulsed_channel  (slot, driver)    int64   channel pulsed by each driver, -1 idle
      driver_w, driver_measured, driver_true, driver_error (slot, driver) float64
                                        V, nm, nm, nm (measured - target): the pulse of each driver
      rms_error, max_abs_error (slot)   float64 nm;   converged (slot) int64
      channel (channel) int64; driver (driver) int64            coordinates
      target_remnant, reachable_min, reachable_max, x_mm, y_mm (channel) float64
      driver_of, segment_of (channel) int64
      final_remnant, final_error (channel) float64; pulse_count (channel) int64;
      final_converged (channel) bool                            written by finish()
      x (x), y (y) float64 mm; aperture_mask (y, x) bool; target_surface (y, x) float64 nm
      snapshot (snapshot) int64 coordinate; snapshot_slot (snapshot) int64;
      remnant (snapshot, channel); surface (snapshot, y, x)
      trace_channel (trace_channel) int64; time (time) s; trace_u, trace_y (trace_channel, time)
      driver_energy_reset_j, driver_energy_pulses_j, driver_energy_crosstalk_j (driver) float64 J
                                                                written by finish()
      engine_state/     stack, psum (channel, stack_slot) float64; depth, drops (channel) int64;
                        last (channel) float64                  written by finish()
      controller_state/ the per-channel arrays SchedulerState declares (w_next .. status)  written by finish()

The root arrays are declared once, with dtype, dims, units and long_name, in
:class:`remnant.io.layout.RunStoreLayout` (the state groups in BankState and SchedulerState); every
array carries ``units`` ("1" when dimensionless) and a CF ``long_name`` from its declaration.

The per-slot arrays are chunked ``(chunk_slots, D)`` inside shards ``(shard_slots, D)``; slot
blocks are buffered in memory and written as whole shards (the last, partial shard at the end).
Channel-dim arrays are chunked by ``channel_chunk`` (no sharding), so a process that owns a
range of whole ``channel_chunk`` blocks can write it without corrupting its neighbours.

Lifecycle: ``start`` writes the root attributes whole, in the group's first metadata write
(status ``running``, and ``provenance``: digests of the array text, scenario, seed, tau_s and
sizes, which a resume checks, see :mod:`.provenance`); ``finish`` flushes everything, writes the
final arrays, consolidates the metadata once, and only then writes status ``complete`` (or
``failed`` if the summary says so) together with ``manifest``, the chunk files of every array
(:mod:`.integrity`). ``fail(reason)`` (or an exception in a ``with`` block) writes ``failed`` first,
then what is buffered; while the store is written a spare file ``RUN.zarr.reserve`` beside it
keeps room to record that on a full disk. A store whose run died before ``finish`` reads
``running``. Every array carries a CRC-32C after each chunk.

Checkpoints (crash safety and resume): while the run goes, the recorder commits its progress
in steps. A checkpoint holds everything a resume needs at one chunk boundary (slot ``S``, the
next slot to run): the engine state (``engine/``), the traced channels' engine state
(``trace_engine/``), the full scheduler state (``scheduler/``, plus ``slot`` in the attributes),
the per-slot rows the recorder still buffers (``pending/``: slots ``slots_written + 1 .. S - 1``,
less than one shard, so the slot arrays only ever receive whole shards), the traced channels, and
in its attributes the lengths of the slot, snapshot and trace arrays at that moment and the run
loop's position (``next_snap``, ``chunk``, ``snapshot_every``)::

      checkpoint_a/, checkpoint_b/   alternating; attributes seq, slot, slots_written, snapshots,
                                     trace_len, next_snap, chunk, snapshot_every, written_at, and
                                     manifest {group, store}: the chunk files it and the store held
      checkpoint/                    the pointer: a group whose attributes are {"group", "seq", "slot"},
                                     its zarr.json written by tmp file + fsync + os.replace

Checkpoint ``k`` is built whole in ``RUN.zarr.ckpt`` beside the store (its attributes last),
the group the pointer does not name is renamed out (``RUN.zarr.trash``) and removed, the new one
renamed in, and only then does the pointer switch to it (one ``os.replace``), so a SIGKILL
at any moment leaves the pointer naming a complete checkpoint. Committed slot, snapshot and trace
rows are never rewritten (appends only add rows beyond them; zarr's LocalStore writes every file
through a temporary file and a rename), so the store up to the checkpoint's lengths stays
consistent with it; :meth:`ZarrRecorder.resume_from` cuts whatever lies beyond. One checkpoint is
taken at the start, then one after every chunk in which whole shards were written (or every
``checkpoint_every`` slots), and one at the first chunk boundary after ``checkpoint_seconds`` of
wall time (at least 4x the last checkpoint's own cost). ``finish`` removes the checkpoints before
the final status. :meth:`resume_from` verifies the checkpoint against its manifest first.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from datetime import UTC, datetime

import numpy as np

from ..control.scheduler import SchedulerState
from ..declare import FieldSpec, array_fields
from ..errors import InputError
from ..preisach.bank import BankState
from .checkpoints import CK_GROUPS as _CK_GROUPS
from .checkpoints import discard as _discard
from .checkpoints import drop_checkpoints as _drop_checkpoints
from .checkpoints import load_checkpoint as _load_checkpoint
from .checkpoints import read_checkpoint_pointer
from .checkpoints import remove_partials as _remove_partials
from .checkpoints import staging_path as _staging_path
from .checkpoints import trash_path as _trash_path
from .checkpoints import write_pointer as _write_pointer
from .integrity import STORE_SKIP as _STORE_SKIP
from .integrity import manifest as _manifest
from .integrity import manifest_digest as _manifest_digest
from .integrity import store_manifest as _store_manifest
from .layout import DRIVER_FINAL, FINAL, FORMAT, FORMAT_VERSION, SLOT_2D, STORE_FIELDS, cf_attrs, slot_1d
from .observers import SLOT_FIELDS_2D, NullObserver, RunInfo, RunSummary, SlotBlock, Snapshot, Traces
from .paths import check_store_target
from .provenance import changed as _changed
from .provenance import provenance_of as _provenance_of
from .reader import RunStore, open_run, read_controller_state, read_engine_state  # re-exported: the reader

__all__ = ["ZarrRecorder", "RunStore", "open_run", "read_engine_state", "read_controller_state",
           "read_checkpoint_pointer", "FORMAT", "FORMAT_VERSION"]

_RESERVE_BYTES = 256 * 1024  # kept beside the store while it is written, freed to record a failure on a full disk
_CHUNK_BYTES = 512 * 1024  # target size of one per-slot chunk (uncompressed)
_CHUNKS_PER_SHARD = 8


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    return str(obj)


def jsonable(obj):
    """A JSON-clean copy (NumPy scalars and arrays become Python numbers and lists)."""
    return json.loads(json.dumps(obj, default=_json_default))


def _compressors():
    """Blosc/zstd, then a CRC-32C after every chunk: a cut or altered chunk fails to decode."""
    from zarr.codecs import BloscCodec

    from .integrity import checksum_codec

    return (BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), checksum_codec())


def reserve_path(path) -> str:
    """The spare file beside a store being written (``RUN.zarr.reserve``): room to record a failure."""
    return os.path.normpath(os.fspath(path)) + ".reserve"


def _make_reserve(path) -> None:
    try:
        with open(reserve_path(path), "wb") as f:
            f.write(b"\0" * _RESERVE_BYTES)
    except OSError:  # no room even for that: the run will find out on its first write
        _drop_reserve(path)


def _drop_reserve(path) -> None:
    try:
        os.remove(reserve_path(path))
    except OSError:
        pass


def _remnant_version() -> str:
    from .. import __version__

    return str(__version__)


def default_chunk_slots(drivers: int) -> int:
    """A power of two near 512 KiB of float64 per (chunk_slots, drivers) chunk, in [256, 65536]."""
    rows = _CHUNK_BYTES // (8 * max(int(drivers), 1))
    return int(min(65536, max(256, 2 ** int(math.floor(math.log2(max(rows, 1)))))))


class ZarrRecorder(NullObserver):
    """Writes a run into a Zarr v3 store (a directory); see the module docstring for the layout.

    Parameters
    ----------
    path : str or PathLike
        The store directory (conventionally ``*.zarr``). Its parent folder must exist.
    overwrite : bool
        Replace an existing store. Without it an existing path raises ``FileExistsError``.
    shard_slots, chunk_slots : int, optional
        Shard and chunk length along ``slot`` of the per-slot arrays; ``shard_slots`` must be a
        multiple of ``chunk_slots``. Default: chunks of about 512 KiB, 8 chunks per shard.
        Slot blocks are buffered in memory until a whole shard can be written.
    channel_chunk : int, optional
        Chunk length along ``channel`` of every channel-dim array (default: all channels, at
        most 65536). A writer that owns whole ``channel_chunk`` ranges may write in parallel.

    checkpoint_every : int, optional
        Slots between checkpoints (taken at the first chunk boundary after that many slots).
        Default (None): after every chunk in which whole shards were written. 0: no checkpoints.
    checkpoint_seconds : float, optional
        Also checkpoint at the first chunk boundary after this many seconds of wall time since
        the last checkpoint (the buffered rows go into the checkpoint), so that a resume continues
        mid-run even when a shard holds the whole run; the wait is at least 4x what the last
        checkpoint took, so checkpoints cost at most a fifth of the wall time. Default (None): by
        slots only.

    Errors raised here propagate to the run (the recorder is ``critical``).
    To continue a run that died, use :meth:`ZarrRecorder.resume_from` (``remnant resume``).
    """

    critical = True

    def __init__(self, path, overwrite: bool = False, shard_slots: int | None = None,
                 chunk_slots: int | None = None, channel_chunk: int | None = None,
                 checkpoint_every: int | None = None, checkpoint_seconds: float | None = None):
        self.path = os.fspath(path)
        self.overwrite = bool(overwrite)
        if checkpoint_every is not None and (not isinstance(checkpoint_every, (int, np.integer))
                                             or checkpoint_every < 0):
            raise InputError(f"ZarrRecorder checkpoint_every must be a non-negative integer, got "
                             f"{checkpoint_every!r}")
        self.checkpoint_every = None if checkpoint_every is None else int(checkpoint_every)
        if checkpoint_seconds is not None and (isinstance(checkpoint_seconds, bool) or not isinstance(
                checkpoint_seconds, (int, float, np.integer, np.floating)) or not checkpoint_seconds > 0):
            raise InputError(f"ZarrRecorder checkpoint_seconds must be a positive number of seconds, got "
                             f"{checkpoint_seconds!r}")
        self.checkpoint_seconds = None if checkpoint_seconds is None else float(checkpoint_seconds)
        self._ck_time = time.monotonic()
        self._ck_cost = 0.0  # wall seconds the last checkpoint took (the time rule waits at least 4x that)
        self._resume = None  # the checkpoint being resumed from (resume_from)
        self._ck_seq = 0
        self._ck_slot = 0
        self._ck_written = -1
        for name, v in (("shard_slots", shard_slots), ("chunk_slots", chunk_slots),
                        ("channel_chunk", channel_chunk)):
            if v is not None and (not isinstance(v, (int, np.integer)) or v < 1):
                raise InputError(f"ZarrRecorder {name} must be a positive integer, got {v!r}")
        if shard_slots is not None and chunk_slots is not None and shard_slots % chunk_slots:
            raise InputError(f"ZarrRecorder shard_slots ({shard_slots}) must be a multiple of "
                             f"chunk_slots ({chunk_slots})")
        self._shard_arg, self._chunk_arg, self._cc_arg = shard_slots, chunk_slots, channel_chunk
        check_store_target(self.path, self.overwrite)
        self._group = None
        self._info: RunInfo | None = None
        self._buf: list[SlotBlock] = []
        self._buffered = 0
        self._written = 0
        self._next_slot = None
        self._snapshots = 0
        self._traced = None
        self.status = "new"
        self.closed = False

    # -- chunking -------------------------------------------------------------------------------
    def _choose_chunks(self, info: RunInfo) -> None:
        chunk, shard = self._chunk_arg, self._shard_arg
        if chunk is None:
            chunk = default_chunk_slots(info.drivers)
            if shard is not None:
                chunk = min(chunk, shard)
                while shard % chunk:
                    chunk -= 1
        if shard is None:
            shard = chunk * _CHUNKS_PER_SHARD
        self.chunk_slots, self.shard_slots = int(chunk), int(shard)
        n = int(info.channels)
        self.channel_chunk = int(min(self._cc_arg or min(n, 65536), n))

    # -- helpers --------------------------------------------------------------------------------
    def _array(self, name, shape, dtype, dims, chunks=None, shards=None, fill=None, group=None, data=None,
               spec: FieldSpec | None = None):
        """Create an array; its ``units`` and ``long_name`` come from its declaration ``spec``."""
        g = self._group if group is None else group
        attrs = cf_attrs(spec) if spec is not None else {}
        if fill is None:
            fill = {"bool": False}.get(str(dtype), 0)
        chunks = tuple(max(int(c), 1) for c in (chunks or shape))
        arr = g.create_array(name, shape=shape, dtype=dtype, chunks=chunks, shards=shards,
                             fill_value=fill, compressors=_compressors(), dimension_names=dims,
                             attributes=attrs)
        if data is not None and arr.size:
            arr[...] = np.asarray(data, dtype=dtype)
        return arr

    def _declared(self, name, shape, chunks=None, shards=None, fill=None, data=None):
        """A root array as :data:`~remnant.io.layout.STORE_FIELDS` declares it (dtype, dims, units, long_name)."""
        spec = STORE_FIELDS[name]
        return self._array(name, shape, spec.dtype, spec.dims, chunks, shards, fill=fill, data=data, spec=spec)

    def _require_started(self, what: str):
        if self._group is None:
            raise RuntimeError(f"ZarrRecorder.{what} called before start()")
        if self.status != "running":
            raise RuntimeError(f"ZarrRecorder.{what} called after the run ended (status {self.status})")

    # -- Observer -------------------------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        import zarr

        if self._group is not None:
            raise RuntimeError("ZarrRecorder.start called twice")
        info.validate()
        if self._resume is not None:
            return self._reopen(info)
        check_store_target(self.path, self.overwrite)
        self._choose_chunks(info)
        self._slot_1d = slot_1d(info.scenario)
        n, d = int(info.channels), int(info.drivers)
        h, w = len(info.pixel_y_mm), len(info.pixel_x_mm)
        cc = self.channel_chunk
        versions = dict(info.versions)
        versions.setdefault("zarr", zarr.__version__)
        # the attributes go in the group's first and only metadata write (zarr's attrs.update
        # rewrites zarr.json once per key: a Ctrl-C between two would leave half of them)
        attrs = jsonable({
            "format": FORMAT, "format_version": FORMAT_VERSION, "status": "running", "reason": "",
            "array_name": info.array_name, "array_toml": info.array_toml, "scenario": info.scenario,
            "seed": int(info.seed), "versions": versions, "channels": n, "drivers": d,
            "tau_s": float(info.tau_s), "started_at": utc_now(),
            "chunking": {"chunk_slots": self.chunk_slots, "shard_slots": self.shard_slots,
                         "channel_chunk": cc},
            "checkpointing": {"every": self.checkpoint_every, "seconds": self.checkpoint_seconds},
        })
        attrs["provenance"] = _provenance_of(attrs)  # what a resume checks the store against
        self._group = zarr.open_group(self.path, mode="w", zarr_format=3, attributes=attrs)
        self._info, self.status = info, "running"  # from here on fail() can mark the store failed
        _make_reserve(self.path)
        cs, ss = self.chunk_slots, self.shard_slots
        self._declared("slot", (0,), (cs,), (ss,), fill=-1)
        for name, (_, _, fill, _) in SLOT_2D.items():
            self._declared(name, (0, d), (cs, d), (ss, d), fill)
        for name, (_, _, fill, _) in self._slot_1d.items():
            self._declared(name, (0,), (cs,), (ss,), fill)
        # per channel, known at the start
        pos = np.asarray(info.positions_mm, dtype=np.float64)
        reach = np.asarray(info.reachable, dtype=np.float64)
        static = {"channel": np.arange(n), "target_remnant": info.target_remnant, "reachable_min": reach[:, 0],
                  "reachable_max": reach[:, 1], "x_mm": pos[:, 0], "y_mm": pos[:, 1], "driver_of": info.driver_of,
                  "segment_of": info.segment_of}
        for name, data in static.items():
            self._declared(name, (n,), (cc,), data=data)
        for name, (_, _, fill, _) in FINAL.items():
            self._declared(name, (n,), (cc,), fill=fill)
        self._declared("driver", (d,), data=np.arange(d))
        for name, (_, _, fill, _) in DRIVER_FINAL.items():
            self._declared(name, (d,), fill=fill)
        # surface grid
        self._declared("x", (w,), data=info.pixel_x_mm)
        self._declared("y", (h,), data=info.pixel_y_mm)
        self._declared("aperture_mask", (h, w), data=info.aperture_mask)
        self._declared("target_surface", (h, w), fill=np.nan, data=info.target_surface)
        # snapshots: one chunk per snapshot; ``snapshot`` is their coordinate (0, 1, ...)
        self._declared("snapshot", (0,), (1024,), fill=-1)
        self._declared("snapshot_slot", (0,), (1024,), fill=-1)
        self._declared("remnant", (0, n), (1, cc), fill=np.nan)
        self._declared("surface", (0, h, w), (1, h, w), fill=np.nan)

    def slots(self, block: SlotBlock) -> None:
        self._require_started("slots")
        block.validate(self._info.drivers)
        s = len(block)
        if s == 0:
            return
        first = int(block.slot[0])
        if self._next_slot is not None and first != self._next_slot:
            raise InputError(f"SlotBlock starts at slot {first}, expected {self._next_slot} (slots must be "
                             f"consecutive across blocks)")
        self._next_slot = first + s
        self._buf.append(block)
        self._buffered += s
        if self._buffered >= self.shard_slots:
            self._flush_slots(whole_shards_only=True)

    def _flush_slots(self, whole_shards_only: bool) -> None:
        if not self._buf:
            return
        total = self._buffered
        k = (total // self.shard_slots) * self.shard_slots if whole_shards_only else total
        if k == 0:
            return
        cat = {f: np.concatenate([np.asarray(getattr(b, f)) for b in self._buf], axis=0)
               for f in ("slot",) + tuple(v[0] for v in SLOT_2D.values())
               + tuple(v[0] for v in self._slot_1d.values())}
        g = self._group
        g["slot"].append(cat["slot"][:k].astype(np.int64, copy=False), axis=0)
        for name, (field, dt, _, _) in {**SLOT_2D, **self._slot_1d}.items():
            g[name].append(cat[field][:k].astype(dt, copy=False), axis=0)
        self._written += k
        rest = total - k
        if rest:
            self._buf = [SlotBlock(**{f: a[k:] for f, a in cat.items()})]
        else:
            self._buf = []
        self._buffered = rest

    def flush(self) -> None:
        """Write every buffered slot now (a partial shard; later writes then rewrite it)."""
        if self._group is not None and self.status == "running":
            self._flush_slots(whole_shards_only=False)

    def snapshot(self, snap: Snapshot) -> None:
        self._require_started("snapshot")
        info = self._info
        rem = np.asarray(snap.remnant, dtype=np.float64)
        surf = np.asarray(snap.surface, dtype=np.float64)
        if rem.shape != (info.channels,):
            raise InputError(f"Snapshot.remnant has shape {rem.shape}, expected {(info.channels,)}")
        want = (len(info.pixel_y_mm), len(info.pixel_x_mm))
        if surf.shape != want:
            raise InputError(f"Snapshot.surface has shape {surf.shape}, expected {want}")
        g = self._group
        g["remnant"].append(rem[None], axis=0)
        g["surface"].append(surf[None], axis=0)
        g["snapshot_slot"].append(np.array([int(snap.slot)], dtype=np.int64), axis=0)
        g["snapshot"].append(np.array([self._snapshots], dtype=np.int64), axis=0)
        self._snapshots += 1

    def traces(self, tr: Traces) -> None:
        self._require_started("traces")
        tr.validate()
        ch = np.asarray(tr.channels, dtype=np.int64)
        g = self._group
        if self._traced is None:
            c = len(ch)
            tchunk = 16384
            self._declared("trace_channel", (c,), data=ch)
            self._declared("time", (0,), (tchunk,), fill=np.nan)
            self._declared("trace_u", (c, 0), (max(c, 1), tchunk), fill=np.nan)
            self._declared("trace_y", (c, 0), (max(c, 1), tchunk), fill=np.nan)
            self._traced = ch
        elif not np.array_equal(ch, self._traced):
            raise InputError(f"Traces.channels changed from {self._traced.tolist()} to {ch.tolist()}")
        g["time"].append(np.asarray(tr.t_s, dtype=np.float64), axis=0)
        g["trace_u"].append(np.asarray(tr.u, dtype=np.float64), axis=1)
        g["trace_y"].append(np.asarray(tr.y, dtype=np.float64), axis=1)

    def finish(self, summary: RunSummary) -> None:
        self._require_started("finish")
        if summary.status not in ("complete", "failed"):
            raise InputError(f"RunSummary.status must be 'complete' or 'failed', got {summary.status!r}")
        info, g = self._info, self._group
        n, cc = int(info.channels), self.channel_chunk
        self._flush_slots(whole_shards_only=False)
        for name, (field, dt, _, _) in FINAL.items():
            values = np.asarray(getattr(summary, field))
            if values.shape != (n,):
                raise InputError(f"RunSummary.{field} has shape {values.shape}, expected {(n,)}")
            g[name][...] = values.astype(dt, copy=False)
        self._write_driver_final(summary)
        # dims as BankState and SchedulerState declare them (the segmented store uses the same)
        for name, state, decl in (("engine_state", summary.engine_state, array_fields(BankState)),
                                  ("controller_state", summary.controller_state, array_fields(SchedulerState))):
            if state:
                grp = g.create_group(name, attributes={"fields": list(state)})
                for key, value in state.items():
                    dims = decl[key].dims if key in decl else ()
                    self._state_array(grp, key, np.asarray(value), n, cc, dims[1] if len(dims) > 1 else None,
                                      decl.get(key))
        g.update_attributes(jsonable({"summary": summary.scalars(), "slots_written": self._written,
                                      "snapshots": self._snapshots, "finished_at": utc_now()}))
        # every final array is written: the checkpoints go (a resume of a store killed from
        # here on only finalizes it), then the metadata is consolidated and the status set
        _drop_checkpoints(self.path, self._group)
        self._end(summary.status, summary.reason or "")

    def _write_driver_final(self, summary: RunSummary) -> None:
        """The per-driver energy breakdown (left NaN when the summary has none)."""
        d = int(self._info.drivers)
        for name, (field, dt, _, _) in DRIVER_FINAL.items():
            if field in summary.energy_by_driver and name in self._group:
                values = np.asarray(summary.energy_by_driver[field])
                if values.shape != (d,):
                    raise InputError(f"RunSummary.energy_by_driver[{field!r}] has shape {values.shape}, "
                                     f"expected {(d,)}")
                self._group[name][...] = values.astype(dt, copy=False)

    def _state_array(self, group, key, a, n, cc, second_dim, spec=None):
        if a.ndim == 0 or a.shape[0] != n:
            raise InputError(f"state array {key!r} has shape {a.shape}; its first axis must be the {n} channels")
        dims = ("channel",) + tuple(second_dim if (second_dim and i == 1) else f"{key}_dim{i}"
                                    for i in range(1, a.ndim))
        self._array(key, a.shape, a.dtype.str if a.dtype.kind != "b" else "bool", dims,
                    (cc,) + a.shape[1:], fill=np.nan if a.dtype.kind == "f" else None, group=group, data=a,
                    spec=spec)

    def _end(self, status: str, reason: str, with_manifest: bool = True) -> None:
        """Consolidate once, then write the final status (with the store's manifest) as the very last thing."""
        import zarr

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
            # an array folder a full disk left without its metadata (a failed run's; verify names it)
            warnings.filterwarnings("ignore", message=".*not recognized as a component of a Zarr hierarchy.*")
            # consolidate_metadata returns the group with the consolidated view; writing
            # attributes through the old handle would drop the consolidated metadata again.
            self._group = zarr.consolidate_metadata(self.path, zarr_format=3)
        final = {"status": status, "reason": reason}
        if with_manifest:  # the chunk files of every array, so that `remnant verify` finds a lost one
            final["manifest"] = _store_manifest(self.path)
        self._group = self._group.update_attributes(final)  # one metadata write
        self.status = status
        _drop_reserve(self.path)

    def fail(self, reason: str) -> None:
        """Mark the run failed (then write what is buffered). Safe to call at any point; never raises.

        The status goes first, in one small metadata write, so that even a full disk (where the
        buffered rows can no longer be written) leaves the store ``failed`` with the reason. When
        that write itself finds no space, what the resume does not need is removed first (a
        checkpoint being built, the older checkpoint, temporary files) and the write is retried.
        """
        if self._group is None or self.status != "running":
            return
        reason = str(reason)
        mark = {"status": "failed", "reason": reason, "finished_at": utc_now()}
        try:
            self._group.update_attributes(mark)
        except OSError:
            self._free_space()
            try:
                self._group.update_attributes(mark)
            except OSError:
                pass
        self.status = "failed"
        try:
            self._flush_slots(whole_shards_only=False)
        except Exception as exc:  # the store may be what failed
            reason = f"{reason} (and buffered slots were lost: {exc})"
        try:
            self._group.update_attributes({"slots_written": self._written, "snapshots": self._snapshots})
            self._end("failed", reason, with_manifest=False)
        except Exception:
            try:
                self._group.update_attributes({"status": "failed", "reason": reason})
            except Exception:
                pass
        _drop_reserve(self.path)

    def _free_space(self) -> None:
        """Remove what a resume does not need: temporary files, a half-built and the older checkpoint."""
        _drop_reserve(self.path)
        try:
            _remove_partials(self.path)
            ptr = read_checkpoint_pointer(self.path)
            if ptr is not None and ptr.get("group") in _CK_GROUPS:
                other = _CK_GROUPS[1 - _CK_GROUPS.index(ptr["group"])]
                _discard(os.path.join(self.path, other), _trash_path(self.path))
        except Exception:
            pass

    def close(self) -> None:
        """Write what is buffered. A store closed without ``finish`` stays ``running``."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._group is not None and self.status == "running":
                self._flush_slots(whole_shards_only=False)
        finally:
            if self._group is not None:
                _drop_reserve(self.path)

    # -- checkpoints and resume -----------------------------------------------------------------
    def checkpoint(self, ck: dict, force: bool = False) -> bool:
        """Commit a checkpoint if one is due (``force``: now); return whether one was written.

        ``ck`` is the run's state at a chunk boundary (built by ``remnant.shaping``): ``slot``
        (the next slot to run), ``next_snap``, ``chunk``, ``snapshot_every``, ``traced`` and the
        dicts ``engine``, ``trace_engine`` (BankState fields) and ``scheduler`` (SchedulerState
        arrays). Every slot before ``slot`` must have been sent to :meth:`slots`.
        """
        self._require_started("checkpoint")
        if self.checkpoint_every == 0:
            return False
        slot = int(ck["slot"])
        if self._next_slot is not None and self._next_slot != slot:
            raise InputError(f"checkpoint at slot {slot}, but the recorder has slots up to {self._next_slot - 1}")
        if self.checkpoint_every is None:
            due = self._written != self._ck_written
        else:
            due = slot - self._ck_slot >= self.checkpoint_every
        if self.checkpoint_seconds is not None and slot != self._ck_slot:
            # at most a fifth of the wall time goes into checkpoints: a big state (giant-1024's engine
            # state is about 0.5 GB) is not rewritten every few seconds
            wait = max(self.checkpoint_seconds, 4.0 * self._ck_cost)
            due = due or time.monotonic() - self._ck_time >= wait
        if not (force or due):
            return False
        self._write_checkpoint(ck, slot)
        return True

    def _write_checkpoint(self, ck: dict, slot: int) -> None:
        import zarr

        t_start = time.monotonic()
        g, info = self._group, self._info
        n, d = int(info.channels), int(info.drivers)
        seq = self._ck_seq + 1
        name = _CK_GROUPS[seq % 2]  # never the group the pointer names
        # built whole in a staging folder beside the store, then renamed into place: inside the
        # store a checkpoint group is always a complete Zarr group (never a folder zarr warns about)
        stage = _staging_path(self.path)
        _discard(stage, _trash_path(self.path))
        grp = zarr.open_group(stage, mode="w", zarr_format=3)
        fields = {}
        for section in ("engine", "trace_engine", "scheduler"):
            sub = grp.create_group(section)
            fields[section] = list(ck[section])
            for key, value in ck[section].items():
                a = np.ascontiguousarray(value)
                if section == "scheduler":
                    first = {n: "channel", d: "driver"}.get(a.shape[0], "segment")
                else:
                    first = "channel" if section == "engine" else "trace_channel"
                dims = (first, "stack_slot")[:a.ndim]
                chunks = ((min(self.channel_chunk, a.shape[0]) if first == "channel" else a.shape[0]),) + a.shape[1:]
                self._ck_array(sub, key, a, dims, chunks)
        pend = grp.create_group("pending")
        fields["pending"] = []
        for f, a in self._pending().items():
            self._ck_array(pend, f, a, ("pending_slot", "driver")[:a.ndim], a.shape)
            fields["pending"].append(f)
        traced = np.asarray(ck["traced"], dtype=np.int64)
        self._array("traced", traced.shape, "int64", ("trace_channel",), group=grp, data=traced)
        trace_len = int(g["time"].shape[0]) if self._traced is not None else None
        # what this checkpoint committed: its own chunk files and the store's (verified on resume)
        own = {f"{name}/{a}": keys for a, keys in _manifest(stage)["arrays"].items()}
        mf = {"group": {"arrays": own, "digest": _manifest_digest(own)}, "store": _store_manifest(self.path)}
        # the attributes go last: a group whose seq matches the pointer is complete
        grp.attrs.put(jsonable({
            "seq": seq, "slot": slot, "slots_written": self._written, "pending": self._buffered,
            "snapshots": self._snapshots, "trace_len": trace_len, "next_snap": int(ck["next_snap"]),
            "chunk": int(ck["chunk"]), "snapshot_every": int(ck["snapshot_every"]), "fields": fields,
            "written_at": utc_now(), "manifest": mf}))
        _discard(os.path.join(self.path, name), _trash_path(self.path))  # the older one: renamed out, removed
        os.rename(stage, os.path.join(self.path, name))
        _write_pointer(self.path, {"group": name, "seq": seq, "slot": slot})
        self._ck_seq, self._ck_slot, self._ck_written = seq, slot, self._written
        self._ck_time = time.monotonic()
        self._ck_cost = self._ck_time - t_start

    def _ck_array(self, group, key, a, dims, chunks):
        dt = "bool" if a.dtype.kind == "b" else a.dtype.str
        self._array(key, a.shape, dt, dims, chunks, fill=None if dt == "bool" else 0, group=group, data=a)

    def _pending(self) -> dict:
        """The buffered slot rows as one dict of arrays (SlotBlock field names)."""
        names = ("slot",) + tuple(v[0] for v in SLOT_2D.values()) + tuple(v[0] for v in self._slot_1d.values())
        dts = {"slot": "int64", **{v[0]: v[1] for v in {**SLOT_2D, **self._slot_1d}.values()}}
        d = int(self._info.drivers)
        out = {}
        for f in names:
            parts = [np.asarray(getattr(b, f)) for b in self._buf]
            if parts:
                out[f] = np.concatenate(parts, axis=0).astype(dts[f], copy=False)
            else:
                out[f] = np.zeros((0, d) if f in SLOT_FIELDS_2D else (0,), dtype=dts[f])
        return out

    @classmethod
    def resume_from(cls, path, force: bool = False, checkpoint_seconds=...) -> ZarrRecorder:
        """A recorder that continues the run store at ``path`` from its last checkpoint.

        Its :attr:`resume_state` holds the checkpoint (``meta``, ``engine``, ``trace_engine``,
        ``scheduler``, ``traced``); :meth:`start` then re-opens the store for appending, cuts
        the slot, snapshot and trace arrays back to the checkpoint and restores the buffered
        rows. A store killed inside ``finish`` (final arrays written, checkpoints already gone)
        has :attr:`finalize_only` set: :meth:`finalize` just writes its final status.

        The checkpoint and the rows it committed are verified first
        (:func:`remnant.io.integrity.verify_checkpoint`): a lost, cut or altered chunk raises
        :class:`~remnant.io.integrity.StoreDamagedError` naming the array. With ``force`` a
        store that reads ``complete`` but still holds a checkpoint is resumed, and a damaged
        last checkpoint is passed over for the previous one when that one verifies.
        ``checkpoint_seconds`` overrides the wall-time checkpoint interval the run stored.
        ``InputError`` for a complete store, a store with no checkpoint, or a torn pointer.
        """
        import zarr

        from .checkpoints import choose_checkpoint

        store = open_run(path)
        edited = _changed(store.attrs)
        if edited:
            raise InputError(f"cannot resume {store.path}: its {', '.join(edited)} changed since the run started "
                             f"(the store's provenance digest no longer matches); run it again with `remnant run`")
        old, new = store.versions.get("remnant"), _remnant_version()
        if old and old != new:
            warnings.warn(f"run store {store.path} was written by remnant {old}; it is resumed by remnant {new}, "
                          f"so the resumed slots may differ from an uninterrupted run", stacklevel=2)
        ptr = read_checkpoint_pointer(store.path)
        if store.status == "complete" and not force:
            hint = (f"; it still holds a checkpoint at slot {ptr.get('slot')}, so it did not end as a run ends: "
                    f"`remnant resume --force {store.path}` continues it from there") if ptr else ""
            raise InputError(f"run store {store.path} is complete: there is nothing to resume{hint}")
        ch = store.attrs.get("chunking", {})
        cking = store.attrs.get("checkpointing", {})
        every = cking.get("every")
        seconds = cking.get("seconds") if checkpoint_seconds is ... else checkpoint_seconds
        rec = cls(path, overwrite=True, shard_slots=ch.get("shard_slots"), chunk_slots=ch.get("chunk_slots"),
                  channel_chunk=ch.get("channel_chunk"), checkpoint_every=every, checkpoint_seconds=seconds)
        group = zarr.open_group(rec.path, mode="r", use_consolidated=False)
        rec.finalize_only = False
        if ptr is not None:
            choose_checkpoint(rec.path, force)  # verifies; may switch the pointer to the previous one
        elif store.status == "complete":
            raise InputError(f"run store {store.path} is complete and keeps no checkpoint to resume from: "
                             f"run it again with `remnant run ... --overwrite`")
        ck = _load_checkpoint(rec.path, group)
        if ck is None:
            if store.summary is not None and "engine_state" in group:
                from .integrity import StoreDamagedError, verify

                damage = verify(rec.path, None, skip=_STORE_SKIP)
                if damage:
                    raise StoreDamagedError(rec.path, damage, "run it again with `remnant run ... --overwrite`")
                rec.finalize_only = True
                rec.resume_state = None
                return rec
            raise InputError(f"run store {store.path} has no checkpoint to resume from (status {store.status}; "
                             f"the run stopped before its first one): start it again with `remnant run`")
        rec._resume = rec.resume_state = ck
        return rec

    def _reopen(self, info: RunInfo) -> None:
        """``start`` in resume mode: cut the store back to the checkpoint and append from there."""
        import zarr

        meta = self._resume["meta"]
        _remove_partials(self.path)
        g = zarr.open_group(self.path, mode="r+", use_consolidated=False)
        attrs = g.attrs.asdict()
        for key in ("channels", "drivers"):
            if int(attrs.get(key, -1)) != int(getattr(info, key)):
                raise InputError(f"cannot resume {self.path}: the store has {key} = {attrs.get(key)}, "
                                 f"the rebuilt run {getattr(info, key)}")
        ch = attrs.get("chunking", {})
        self.chunk_slots, self.shard_slots = int(ch["chunk_slots"]), int(ch["shard_slots"])
        self.channel_chunk = int(ch["channel_chunk"])
        # status first, in one metadata write that also drops a stale consolidated view
        for key in ("summary", "finished_at", "slots_written", "snapshots", "manifest"):
            attrs.pop(key, None)
        attrs.update(status="running", reason="")
        attrs["resumes"] = list(attrs.get("resumes", [])) + [{"slot": int(meta["slot"]), "at": utc_now(),
                                                               "remnant": _remnant_version()}]
        g.attrs.put(jsonable(attrs))
        rows, snaps = int(meta["slots_written"]), int(meta["snapshots"])
        self._slot_1d = slot_1d(info.scenario)
        for name in ("slot",) + tuple(SLOT_2D) + tuple(self._slot_1d):
            g[name].resize((rows,) + g[name].shape[1:])
        for name in ("snapshot", "snapshot_slot", "remnant", "surface"):
            if name in g:
                g[name].resize((snaps,) + g[name].shape[1:])
        tl = meta.get("trace_len")
        if tl is None:
            for name in ("trace_channel", "time", "trace_u", "trace_y"):
                if name in g:
                    del g[name]
            self._traced = None
        else:
            g["time"].resize((int(tl),))
            for name in ("trace_u", "trace_y"):
                g[name].resize((g[name].shape[0], int(tl)))
            self._traced = np.asarray(g["trace_channel"][...])
        for name in ("engine_state", "controller_state"):
            if name in g:
                del g[name]
        pend = self._resume["pending"]
        p = int(np.shape(pend["slot"])[0])
        self._buf = [SlotBlock(**pend)] if p else []
        self._buffered = p
        self._written = rows
        self._next_slot = int(meta["slot"]) if rows + p else None
        self._snapshots = snaps
        self._ck_seq, self._ck_slot, self._ck_written = int(meta["seq"]), int(meta["slot"]), rows
        self._group, self._info = g, info
        self._resume = None
        self.status = "running"
        _make_reserve(self.path)

    def finalize(self) -> str:
        """Finish a store killed inside ``finish`` (see :meth:`resume_from`); return its status."""
        import zarr

        if not getattr(self, "finalize_only", False):
            raise RuntimeError("ZarrRecorder.finalize is only for a store killed inside finish()")
        _remove_partials(self.path)
        self._group = zarr.open_group(self.path, mode="r+", use_consolidated=False)
        _drop_checkpoints(self.path, self._group)
        s = self._group.attrs.asdict().get("summary", {})
        self._end(str(s.get("status", "complete")), str(s.get("reason", "")))
        return self.status
