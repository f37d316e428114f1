"""Checkpoints and resume: the run's state written and read back from its declarations."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..io.observers import ENGINE_STATE_FIELDS, Broadcast
from ..mirror.arrayfile import ArraySpec
from .state import CONTROLLER_KEYS
from .step import Run

__all__ = ["checkpoint_of", "offer_checkpoint", "spec_from_store", "restore_state"]

def checkpoint_of(run: Run, next_snap: int, chunk: int, snapshot_every: int) -> dict:
    """What a checkpoint holds: the loop's position and the declared state arrays of the engine, the
    traced channels' engine, and the scheduler (the live arrays, not copies)."""
    s, t = run.bank.state, run.trace_bank.state
    return {"slot": int(run.state.slot), "next_snap": int(next_snap), "chunk": int(chunk),
            "snapshot_every": int(snapshot_every), "traced": run.traced,
            "engine": {f: getattr(s, f) for f in ENGINE_STATE_FIELDS},
            "trace_engine": {f: getattr(t, f) for f in ENGINE_STATE_FIELDS},
            "scheduler": run.state.arrays()}


def offer_checkpoint(obs, run: Run, next_snap: int, chunk: int, snapshot_every: int, force: bool = False) -> None:
    """Hand the run's state to every observer that takes checkpoints (the recorder), through Broadcasts."""
    targets = list(getattr(obs, "observers", None) or ()) if isinstance(obs, Broadcast) else [obs]
    takers = [o for o in targets if isinstance(o, Broadcast) or callable(getattr(o, "checkpoint", None))]
    if not takers:
        return
    ck = checkpoint_of(run, next_snap, chunk, snapshot_every)
    for o in takers:
        if isinstance(o, Broadcast):
            offer_checkpoint(o, run, next_snap, chunk, snapshot_every, force)
        else:
            o.checkpoint(ck, force=force)


def spec_from_store(store) -> ArraySpec:
    """The array spec of a run store: its TOML text with the scenario's overrides applied.

    Files the array names resolve against the array file's folder when the scenario recorded
    it (``array_file``).
    """
    import tomllib
    from pathlib import Path

    from ..mirror.arrayfile import validate

    sc = store.scenario
    text = store.array_toml
    if not text:
        raise InputError(f"run store {store.path} keeps no array file text (array_toml); it cannot be resumed")
    src = sc.get("array_file")
    spec = validate(tomllib.loads(text), source=Path(src) if src else None, text=text)
    controller = {k: sc[k] for k in CONTROLLER_KEYS if k in sc}
    return spec.with_changes(controller=controller, sensor=dict(sc.get("sensor", {})),
                             faults=dict(sc.get("faults", {})))


def restore_state(run: Run, ck: dict, path) -> None:
    """Copy a checkpoint's engine, trace-engine and scheduler arrays into a freshly started run, in place.

    The fields are the declared ones (``ENGINE_STATE_FIELDS``, ``SchedulerState``'s arrays); shapes
    must match and dtypes are the live arrays', so the restored run continues bit for bit.
    """
    for name, src_dict, dst in (("engine", ck["engine"], run.bank.state),
                                ("trace_engine", ck["trace_engine"], run.trace_bank.state)):
        for f in ENGINE_STATE_FIELDS:
            _restore(dst, f, src_dict[f], f"{name}.{f}", path)
    for f in run.state.arrays():
        if f not in ck["scheduler"]:
            raise InputError(f"cannot resume {path}: its checkpoint lacks scheduler.{f}")
        _restore(run.state, f, ck["scheduler"][f], f"scheduler.{f}", path)
    run.state.slot = int(ck["meta"]["slot"])


def _restore(obj, name: str, value, label: str, path) -> None:
    """Copy a saved array into the live one in place (same shape and dtype, so bit for bit)."""
    dst = getattr(obj, name)
    src = np.asarray(value)
    if src.shape != dst.shape:
        raise InputError(f"cannot resume {path}: checkpoint {label} has shape {src.shape}, the rebuilt run "
                         f"{dst.shape}")
    dst[...] = src.astype(dst.dtype, copy=False)
