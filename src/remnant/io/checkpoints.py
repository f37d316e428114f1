"""Checkpoint files of a run store: the pointer (switched atomically), loading, dropping, cleaning up.

See :mod:`remnant.io.record` for what a checkpoint holds and how the writer commits one; the
sections it holds (``engine``, ``trace_engine``, ``scheduler``) are the declared state arrays.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..errors import StoreError

__all__ = ["POINTER_GROUP", "POINTER", "CK_GROUPS", "CK_SECTIONS", "write_pointer", "read_checkpoint_pointer",
           "load_checkpoint", "drop_checkpoints", "remove_partials", "choose_checkpoint"]


POINTER_GROUP = "checkpoint"  # a group whose attributes are the pointer {"group", "seq", "slot"}
POINTER = POINTER_GROUP + "/zarr.json"
CK_GROUPS = ("checkpoint_b", "checkpoint_a")  # checkpoint k goes into CK_GROUPS[k % 2]
CK_SECTIONS = ("engine", "trace_engine", "scheduler", "pending")


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def write_pointer(path: str, obj: dict) -> None:
    """Switch the checkpoint pointer atomically: write a temporary file, fsync, rename over.

    The pointer is the metadata document of the group ``checkpoint`` (so zarr and xarray see a
    plain group, with the pointer as its attributes).
    """
    folder = os.path.join(path, POINTER_GROUP)
    os.makedirs(folder, exist_ok=True)
    final = os.path.join(path, POINTER)
    tmp = final + ".tmp"
    doc = {"zarr_format": 3, "node_type": "group", "attributes": obj}
    with open(tmp, "w") as f:
        json.dump(doc, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    _fsync_dir(folder)


def read_checkpoint_pointer(path) -> dict | None:
    """The pointer ``{"group", "seq", "slot"}`` of a run store's last checkpoint, or None."""
    p = os.path.join(os.fspath(path), POINTER)
    try:
        with open(p) as f:
            return dict(json.load(f)["attributes"])
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StoreError(f"run store {path}: unreadable checkpoint pointer ({exc})") from None


def load_checkpoint(path: str, group) -> dict | None:
    ptr = read_checkpoint_pointer(path)
    if ptr is None:
        return None
    name = ptr.get("group")
    if name not in CK_GROUPS or name not in group:
        raise StoreError(f"run store {path}: the checkpoint pointer names {name!r}, which is missing")
    grp = group[name]
    meta = grp.attrs.asdict()
    if meta.get("seq") != ptr.get("seq") or meta.get("slot") != ptr.get("slot"):
        raise StoreError(f"run store {path}: checkpoint {name} does not match its pointer (seq "
                         f"{meta.get('seq')} != {ptr.get('seq')})")
    out = {"meta": meta, "traced": np.asarray(grp["traced"][...])}
    for section in CK_SECTIONS:
        sub = grp[section]
        out[section] = {k: np.asarray(sub[k][...]) for k in meta["fields"][section]}
    return out


def drop_checkpoints(path: str, group) -> None:
    """Remove the pointer (first: from then on there is no checkpoint), then both groups."""
    import shutil

    p = os.path.join(path, POINTER)
    if os.path.exists(p):
        os.remove(p)
    shutil.rmtree(os.path.join(path, POINTER_GROUP), ignore_errors=True)
    for name in CK_GROUPS:
        if name in group:
            del group[name]


def remove_partials(path: str) -> None:
    """Delete the temporary files a killed writer left (zarr's ``*.partial``, the pointer's ``.tmp``)."""
    for root, _, files in os.walk(path):
        for f in files:
            if f.endswith(".partial") or f == "zarr.json.tmp":
                try:
                    os.remove(os.path.join(root, f))
                except OSError:
                    pass


def choose_checkpoint(path: str, force: bool = False) -> str:
    """The checkpoint group a resume starts from, verified; raise when it is damaged.

    The pointer's checkpoint, when it verifies (:func:`remnant.io.integrity.verify_checkpoint`).
    Otherwise :class:`~remnant.io.integrity.StoreDamagedError` naming the damage, unless ``force``
    and the other group holds the previous checkpoint (seq one less) and that one verifies: then
    the pointer is switched to it (one ``os.replace``) and its name returned.
    """
    from .integrity import StoreDamagedError, verify_checkpoint

    ptr = read_checkpoint_pointer(path)
    name = ptr.get("group") if ptr else None
    if name not in CK_GROUPS:
        raise StoreError(f"run store {path}: the checkpoint pointer names {name!r}, which is no checkpoint")
    damage = verify_checkpoint(path, name)
    if not damage:
        return name
    other = CK_GROUPS[1 - CK_GROUPS.index(name)]
    meta = {}
    try:
        with open(os.path.join(path, other, "zarr.json")) as f:
            meta = dict(json.load(f).get("attributes") or {})
    except (OSError, ValueError, TypeError, AttributeError):
        pass
    previous_ok = meta.get("seq") == ptr.get("seq", 0) - 1 and not verify_checkpoint(path, other)
    if force and previous_ok:
        write_pointer(path, {"group": other, "seq": meta["seq"], "slot": meta["slot"]})
        return other
    if previous_ok:
        hint = (f"`remnant resume --force {path}` continues it from the previous checkpoint "
                f"(slot {meta['slot']})")
    else:
        hint = "no good checkpoint is left: run it again with `remnant run ... --overwrite`"
    raise StoreDamagedError(path, damage, hint)
