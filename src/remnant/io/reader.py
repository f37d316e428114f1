"""Reading a run store written by :class:`~remnant.io.record.ZarrRecorder`: :func:`open_run`, :class:`RunStore`."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError, StoreError
from .checkpoints import read_checkpoint_pointer
from .layout import DRIVER_FINAL, FINAL, FORMAT, FORMAT_VERSION, SLOT_1D, SLOT_1D_TRUE, SLOT_2D
from .observers import ENGINE_STATE_FIELDS, RunInfo, RunSummary, SlotBlock, Snapshot, Traces

__all__ = ["RunStore", "open_run", "read_engine_state", "read_controller_state"]



class RunStore:
    """Read access to a run store written by :class:`ZarrRecorder` (see :func:`open_run`)."""

    def __init__(self, path):
        import zarr

        self.path = os.fspath(path)
        if not os.path.exists(self.path):
            raise FileNotFoundError(f"run store {self.path} does not exist")
        if os.path.isfile(self.path):
            with open(self.path, "rb") as f:
                rerun = f.read(4) == b"RRF2"  # the magic of a Rerun recording
            raise StoreError(f"{self.path} is a Rerun recording, not a run store: open it with `rerun {self.path}`"
                             if rerun else f"{self.path} is a file, not a run store (a RUN.zarr folder)")
        try:
            self.group = zarr.open_group(self.path, mode="r")
        except Exception as exc:
            raise StoreError(f"{self.path} is not a Zarr store ({type(exc).__name__}: {exc})") from None
        self.attrs = self.group.attrs.asdict()
        if self.attrs.get("format") != FORMAT:
            raise StoreError(f"{self.path} is a Zarr store but not a remnant run store")
        version = self.attrs.get("format_version", 0)
        if not isinstance(version, int) or version < FORMAT_VERSION:
            raise StoreError(f"{self.path} is a run store of format version {version}; this remnant reads version "
                             f"{FORMAT_VERSION} (per-pulse arrays named driver_w ...): run it again to rewrite it")

    # attributes
    @property
    def status(self) -> str:
        return str(self.attrs.get("status", "running"))

    @property
    def reason(self) -> str:
        return str(self.attrs.get("reason", ""))

    array_name = property(lambda self: self.attrs.get("array_name", ""))
    array_toml = property(lambda self: self.attrs.get("array_toml", ""))
    scenario = property(lambda self: dict(self.attrs.get("scenario", {})))
    seed = property(lambda self: int(self.attrs.get("seed", 0)))
    versions = property(lambda self: dict(self.attrs.get("versions", {})))
    channels = property(lambda self: int(self.attrs["channels"]))
    drivers = property(lambda self: int(self.attrs["drivers"]))
    tau_s = property(lambda self: float(self.attrs["tau_s"]))

    @property
    def summary(self) -> dict | None:
        """The scalar summary written by ``finish`` (None for a run that did not finish)."""
        s = self.attrs.get("summary")
        return dict(s) if s else None

    @property
    def n_slots(self) -> int:
        """Rows of the ``slot`` array (0 when a store interrupted at its start lacks it)."""
        return int(self.group["slot"].shape[0]) if "slot" in self.group else 0

    @property
    def n_snapshots(self) -> int:
        return int(self.group["snapshot_slot"].shape[0]) if "snapshot_slot" in self.group else 0

    def has(self, name: str) -> bool:
        return name in self.group

    def array(self, name: str, sl=slice(None)) -> np.ndarray:
        """Any array of the store by name (``engine_state/stack`` for subgroups) as NumPy."""
        if name not in self.group:
            raise KeyError(f"run store {self.path} has no array {name!r}")
        return np.asarray(self.group[name][sl])

    def slot_arrays(self, start: int = 0, stop: int | None = None) -> dict:
        """The per-slot arrays for rows ``start:stop`` (row indices, not global slot numbers)."""
        sl = slice(start, stop)
        extra = tuple(n for n in SLOT_1D_TRUE if n in self.group)  # a wavefront-sensor run's true errors
        return {name: self.array(name, sl) for name in ("slot",) + tuple(SLOT_2D) + tuple(SLOT_1D) + extra}

    def slot_blocks(self, rows: int | None = None):
        """Iterate over the slots as :class:`SlotBlock` of ``rows`` rows (default: one shard)."""
        rows = int(rows or self.attrs.get("chunking", {}).get("shard_slots", 65536))
        for a in range(0, self.n_slots, rows):
            d = self.slot_arrays(a, a + rows)
            yield SlotBlock(slot=d["slot"], **{f: d[name] for name, (f, *_) in {**SLOT_2D, **SLOT_1D,
                                                                              **SLOT_1D_TRUE}.items() if name in d})

    def snapshots(self):
        """Iterate over the snapshots as :class:`Snapshot`."""
        slots = self.array("snapshot_slot")
        for i, s in enumerate(slots):
            yield Snapshot(slot=int(s), remnant=self.array("remnant", i), surface=self.array("surface", i))

    def traces(self) -> Traces | None:
        if "trace_channel" not in self.group:
            return None
        return Traces(channels=self.array("trace_channel"), t_s=self.array("time"),
                      u=self.array("trace_u"), y=self.array("trace_y"))

    def final(self) -> dict:
        """Per-channel results of ``finish``: final_remnant, final_error, pulse_count, final_converged."""
        return {name: self.array(name) for name in FINAL}

    def energy_by_driver(self) -> dict:
        """The per-driver energy breakdown of ``finish`` (J): ``{"energy_reset_j": (D,), ...}``; {} if absent."""
        return {f: self.array(name) for name, (f, *_) in DRIVER_FINAL.items() if name in self.group}

    def run_info(self) -> RunInfo:
        """The :class:`RunInfo` the run started with (used by :func:`remnant.io.viewer.replay`)."""
        tc = self.array("trace_channel") if "trace_channel" in self.group else np.zeros(0, np.int64)
        return RunInfo(array_name=self.array_name, array_toml=self.array_toml, scenario=self.scenario,
                       seed=self.seed, channels=self.channels, drivers=self.drivers, tau_s=self.tau_s,
                       positions_mm=np.stack([self.array("x_mm"), self.array("y_mm")], axis=1),
                       driver_of=self.array("driver_of"), segment_of=self.array("segment_of"),
                       target_remnant=self.array("target_remnant"),
                       reachable=np.stack([self.array("reachable_min"), self.array("reachable_max")], axis=1),
                       pixel_x_mm=self.array("x"), pixel_y_mm=self.array("y"),
                       aperture_mask=self.array("aperture_mask"), target_surface=self.array("target_surface"),
                       traced_channels=tc, versions=self.versions)

    def _group_arrays(self, name: str) -> dict:
        if name not in self.group:
            return {}
        sub = self.group[name]
        keys = sub.attrs.get("fields") or sorted(k for k, _ in sub.arrays())
        return {k: np.asarray(sub[k][...]) for k in keys}

    def engine_state(self) -> dict:
        """The final engine state {stack, psum, depth, last, drops}; ValueError if there is none."""
        state = self._group_arrays("engine_state")
        if not state:
            raise InputError(f"run store {self.path} has no final engine state (status {self.status}); "
                             f"only a run that reached finish() can be continued")
        missing = [k for k in ENGINE_STATE_FIELDS if k not in state]
        if missing:
            raise InputError(f"run store {self.path}: engine state lacks {', '.join(missing)}")
        return state

    def controller_state(self) -> dict:
        return self._group_arrays("controller_state")

    def run_summary(self) -> RunSummary | None:
        """The :class:`RunSummary` rebuilt from the store (None when ``finish`` never ran)."""
        s = self.summary
        if s is None:
            return None
        f = self.final()
        return RunSummary(**{k: s[k] for k in RunSummary.SCALARS if k in s},
                          final_remnant=f["final_remnant"], error=f["final_error"],
                          pulse_count=f["pulse_count"], converged_flag=f["final_converged"],
                          engine_state=self._group_arrays("engine_state"),
                          controller_state=self.controller_state(), energy_by_driver=self.energy_by_driver())

    def to_xarray(self):
        """The root group as an ``xarray.Dataset`` (lazy, dask-backed)."""
        import xarray as xr

        consolidated = self.group.metadata.consolidated_metadata is not None
        return xr.open_zarr(self.path, consolidated=consolidated)

    #: the root attributes every run store has from its start (written in one metadata write)
    REQUIRED = ("status", "array_name", "channels", "drivers", "tau_s", "seed", "scenario", "chunking")

    def describe(self) -> dict:
        """A JSON-able overview (what ``remnant inspect`` prints).

        A store in any state gets one: a run killed mid-write (slot arrays of unequal lengths)
        is summarized up to its shortest slot array. A store that cannot be summarized (missing
        attributes or arrays, unreadable chunks) raises :class:`~remnant.errors.StoreError` with
        one line saying what is wrong.
        """
        missing = [k for k in self.REQUIRED if k not in self.attrs]
        if missing:
            raise StoreError(f"run store {self.path} lacks the attributes {', '.join(missing)} (its start was "
                             f"interrupted or its zarr.json edited): run it again with `remnant run ... --overwrite`")
        try:
            return self._describe()
        except StoreError:
            raise
        except Exception as exc:  # a damaged store can fail anywhere in zarr or its codecs: say so, in one line
            raise StoreError(f"run store {self.path} cannot be summarized ({type(exc).__name__}: {exc}); "
                             f"`remnant verify {self.path}` names the damaged arrays") from None

    def _describe(self) -> dict:
        s = self.summary or {}
        out = {"path": self.path, "status": self.status, "reason": self.reason, "array": self.array_name,
               "channels": self.channels, "drivers": self.drivers, "tau_s": self.tau_s, "seed": self.seed,
               "slots": self.n_slots, "snapshots": self.n_snapshots,  # rows of `slot` (and `snapshot_slot`)
               "traced_channels": int(self.group["trace_channel"].shape[0]) if "trace_channel" in self.group else 0,
               "started_at": self.attrs.get("started_at"), "finished_at": self.attrs.get("finished_at")}
        # a run killed between two appends can leave the slot arrays of unequal lengths: the last
        # row all of them hold
        rows = min(int(self.group[k].shape[0]) if k in self.group else 0 for k in ("slot", "rms_error", "converged"))
        if rows:
            last = rows - 1
            out["last_slot"] = int(self.group["slot"][last])
            out["last_rms_error_nm"] = float(self.group["rms_error"][last])
            out["last_converged"] = int(self.group["converged"][last])
        for k in ("converged", "pulses", "mirror_time_s", "target_rms_nm", "residual_rms_nm", "residual_pv_nm",
                  "max_abs_error_nm", "energy_j", "energy_reset_j", "energy_pulses_j", "energy_crosstalk_j", "wall_s",
                  "reentries", "unreachable"):
            if k in s:
                out[k] = s[k]
        if "final_converged" in self.group and s:
            out["channels_converged"] = int(np.count_nonzero(self.array("final_converged")))
        ptr = read_checkpoint_pointer(self.path)
        if ptr is not None:
            out["checkpoint_slot"] = int(ptr.get("slot", 0))
        out["scenario"] = self.scenario
        out["versions"] = self.versions
        out["chunking"] = self.attrs.get("chunking", {})
        return out


def open_run(path) -> RunStore:
    """Open a run store for reading. ``FileNotFoundError`` if missing, ``ValueError`` if not a run store."""
    return RunStore(path)


def read_engine_state(path) -> dict:
    """The final engine state of a finished run: {stack, psum, depth, last, drops} as NumPy arrays.

    ``remnant.preisach.bank.BankState(**read_engine_state(path))`` rebuilds the bank state.
    """
    return open_run(path).engine_state()


def read_controller_state(path) -> dict:
    """The final controller state of a finished run (free-form per-channel arrays)."""
    return open_run(path).controller_state()
