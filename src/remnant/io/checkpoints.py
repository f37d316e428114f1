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
           "load_checkpoint", "drop_checkpoints", "remove_partials", "choose_checkpoint", "staging_path",
           "trash_path", "discard"]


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
    doc = {"zarr_format": 3, "node_type": "group", "attributes": obj}
    if not os.path.isdir(folder):  # the first one: built beside the store, renamed in whole
        stage = staging_path(path)
        discard(stage, trash_path(path))
        os.makedirs(stage)
        with open(os.path.join(stage, "zarr.json"), "w") as f:
            json.dump(doc, f)
            f.flush()
            os.fsync(f.fileno())
        os.rename(stage, folder)
        _fsync_dir(path)
        return
    final = os.path.join(path, POINTER)
    tmp = final + ".tmp"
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


def group_attrs(path, name: str = "") -> dict:
    """The attributes of the group ``name`` of the store at ``path`` (read from its ``zarr.json``), or ``{}``."""
    try:
        with open(os.path.join(os.fspath(path), name, "zarr.json"), "rb") as f:
            return dict(json.load(f).get("attributes") or {})
    except (OSError, ValueError, AttributeError, TypeError):
        return {}


class PointerError(StoreError):
    """The checkpoint pointer is unreadable, or names a checkpoint that is missing or not the one it names.

    ``node`` is the store node at fault (``"checkpoint"`` for the pointer itself, else the checkpoint
    group) and ``why`` says what is wrong, for :func:`remnant.io.integrity.verify_run_store`.
    """

    def __init__(self, path, node: str, why: str):
        super().__init__(f"run store {path}: {why}")
        self.node, self.why = node, why


def pointed_checkpoint(path) -> tuple[dict, str, dict] | None:
    """``(pointer, group name, group attributes)`` of the checkpoint the pointer names, or None without one.

    The one check of a pointer against its checkpoint (loading, choosing and verifying all use it):
    raises :class:`PointerError` when the pointer cannot be read, names no checkpoint group or a
    missing one, or a group whose ``seq`` and ``slot`` differ from the pointer's.
    """
    try:
        ptr = read_checkpoint_pointer(path)
    except StoreError as exc:
        raise PointerError(path, POINTER_GROUP, f"the checkpoint pointer cannot be read ({exc})") from None
    if ptr is None:
        return None
    name = ptr.get("group")
    if name not in CK_GROUPS or not os.path.isdir(os.path.join(os.fspath(path), name)):
        raise PointerError(path, str(name), f"the checkpoint pointer names {name!r}, which is missing")
    meta = group_attrs(path, name)
    if meta.get("seq") != ptr.get("seq") or meta.get("slot") != ptr.get("slot"):
        raise PointerError(path, name, f"checkpoint {name} does not match its pointer (seq {meta.get('seq')} != "
                                       f"{ptr.get('seq')}, slot {meta.get('slot')} != {ptr.get('slot')})")
    return ptr, name, meta


def load_checkpoint(path: str, group) -> dict | None:
    pointed = pointed_checkpoint(path)
    if pointed is None:
        return None
    _, name, meta = pointed
    grp = group[name]
    out = {"meta": meta, "traced": np.asarray(grp["traced"][...])}
    for section in CK_SECTIONS:
        sub = grp[section]
        out[section] = {k: np.asarray(sub[k][...]) for k in meta["fields"][section]}
    return out


def staging_path(path: str) -> str:
    """Where a checkpoint is built before it is renamed into the store (beside it: ``RUN.zarr.ckpt``)."""
    return os.path.normpath(os.fspath(path)) + ".ckpt"


def trash_path(path: str) -> str:
    """Where a folder leaving a store goes before it is deleted (``RUN.zarr.trash``, beside it)."""
    return os.path.normpath(os.fspath(path)) + ".trash"


def discard(folder: str, trash: str) -> None:
    """Delete ``folder`` (if any) by first renaming it to ``trash`` (one ``os.rename``), then removing that.

    With ``trash`` beside the store, a kill during the removal leaves the half-deleted tree
    there, never a folder inside the store that zarr would list as an unknown node.
    """
    import shutil

    if not os.path.lexists(folder):
        return
    shutil.rmtree(trash, ignore_errors=True)
    os.rename(folder, trash)
    shutil.rmtree(trash, ignore_errors=True)


def drop_checkpoints(path: str, group=None) -> None:
    """Remove the pointer (first: from then on there is no checkpoint), then both groups."""
    p = os.path.join(path, POINTER)
    if os.path.exists(p):
        os.remove(p)
    for name in (POINTER_GROUP,) + CK_GROUPS:
        discard(os.path.join(path, name), trash_path(path))


def remove_partials(path: str) -> None:
    """Delete the temporary files a killed writer left (zarr's ``*.partial``, the pointer's ``.tmp``,
    a checkpoint being built or removed beside the store)."""
    import shutil

    for extra in (staging_path(path), trash_path(path)):
        shutil.rmtree(extra, ignore_errors=True)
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

    pointed = pointed_checkpoint(path)
    if pointed is None:
        raise StoreError(f"run store {path}: it holds no checkpoint to resume from")
    ptr, name, _ = pointed
    damage = verify_checkpoint(path, name)
    if not damage:
        return name
    other = CK_GROUPS[1 - CK_GROUPS.index(name)]
    meta = group_attrs(path, other)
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
