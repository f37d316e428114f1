"""Checked data: which chunks a store holds, a digest of that list, and a check that reads them back.

zarr reads a missing chunk as its fill value, without a word: a deleted chunk of a checkpoint's
engine state would resume a run from a wrong state, and a deleted ``error`` chunk reads as NaN
rows. Two things close that gap:

- every array is written with zarr v3's ``crc32c`` codec, so a truncated or bit-flipped chunk
  fails to decode (zarr raises), which :func:`verify` turns into a named damage;
- a *manifest* (:func:`manifest`) lists, for every array under a group, the chunk (or shard)
  files that exist when a checkpoint or the final state is committed, with a digest of the
  whole list; :func:`verify` then finds a chunk that was written and is gone.

A chunk may legitimately be rewritten after a manifest was taken (a later append fills a
partial chunk), so the manifest records which chunk files exist, not their bytes; their bytes
are covered by the codec's checksum. A chunk zarr never wrote (all fill values, which zarr
skips) is in no manifest and is not missed.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass

import numpy as np

from ..errors import StoreError
from .checkpoints import CK_GROUPS, POINTER_GROUP, PointerError, group_attrs, pointed_checkpoint

__all__ = ["Damage", "StoreDamagedError", "manifest", "manifest_digest", "verify", "checksum_codec",
           "STORE_SKIP", "store_manifest", "verify_checkpoint", "verify_run_store"]

#: the checkpoint groups and the pointer group: they have manifests of their own (or hold no arrays)
STORE_SKIP = CK_GROUPS + (POINTER_GROUP,)


def checksum_codec():
    """The bytes-to-bytes codec that puts a CRC-32C after every chunk (zarr v3 ``crc32c``)."""
    from zarr.codecs import Crc32cCodec

    return Crc32cCodec()


@dataclass(frozen=True)
class Damage:
    """One thing wrong in a store: ``array`` (path inside the store) and what is wrong with it."""

    array: str
    problem: str

    def __str__(self) -> str:
        return f"{self.array}: {self.problem}"


class StoreDamagedError(StoreError):
    """A run store's data do not match what was committed (a lost, truncated or altered chunk).

    Attributes
    ----------
    path : str
    damage : list of Damage
    """

    def __init__(self, path: str, damage: list[Damage], hint: str = ""):
        self.path = path
        self.damage = list(damage)
        first = "; ".join(map(str, self.damage[:3])) + (f"; and {len(self.damage) - 3} more"
                                                        if len(self.damage) > 3 else "")
        super().__init__(f"run store {path} is damaged: {first}" + (f"; {hint}" if hint else ""))


def _is_array(folder: str) -> bool:
    try:
        with open(os.path.join(folder, "zarr.json"), "rb") as f:
            return json.load(f).get("node_type") == "array"
    except (OSError, ValueError):
        return False


def _arrays(root: str, under: str = "", skip: tuple[str, ...] = ()):
    """Paths (relative to ``root``, '/'-separated) of the arrays below ``root/under``, sorted."""
    top = os.path.join(root, under) if under else root
    out = []
    for folder, dirs, files in os.walk(top):
        rel = os.path.relpath(folder, root).replace(os.sep, "/")
        rel = "" if rel == "." else rel
        if any(rel == s or rel.startswith(s + "/") for s in skip):
            dirs[:] = []
            continue
        if "zarr.json" in files and _is_array(folder):
            out.append(rel)
            dirs[:] = []  # an array's chunk folder holds no nodes
    return sorted(out)


def _chunk_files(root: str, array: str) -> list[str]:
    base = os.path.join(root, array)
    keys = []
    for folder, _, files in os.walk(base):
        for f in files:
            if f == "zarr.json" and folder == base:
                continue
            keys.append(os.path.relpath(os.path.join(folder, f), base).replace(os.sep, "/"))
    return sorted(keys)


def manifest(root, under: str = "", skip: tuple[str, ...] = ()) -> dict:
    """The chunk files of every array below ``root/under``: ``{"arrays": {path: [key, ...]}, "digest"}``.

    Parameters
    ----------
    root : path
        The store folder (a zarr v3 ``LocalStore``).
    under : str
        Only the arrays in this group ('' = the whole store).
    skip : tuple of str
        Groups left out (e.g. the checkpoint groups, which have manifests of their own).
    """
    root = os.fspath(root)
    arrays = {a: _chunk_files(root, a) for a in _arrays(root, under, skip)}
    return {"arrays": arrays, "digest": manifest_digest(arrays)}


def manifest_digest(arrays: dict) -> str:
    """A BLAKE2b digest of a manifest's array -> chunk-key lists (so that a damaged manifest shows)."""
    text = json.dumps(arrays, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return hashlib.blake2b(text, digest_size=16).hexdigest()


def verify(root, committed: dict | None = None, under: str = "", skip: tuple[str, ...] = (),
           read: bool = True, limits: dict | None = None, ignore: tuple[str, ...] = ()) -> list[Damage]:
    """What is wrong in a store, or ``[]``.

    Parameters
    ----------
    root : path
        The store folder.
    committed : dict, optional
        A :func:`manifest` taken when the data were committed: every array it names must still
        exist with every chunk file it lists, and its digest must match its lists.
    under, skip :
        As in :func:`manifest`: which arrays are read back.
    read : bool
        Read every array below ``under`` back in full, so that a chunk whose checksum fails (or
        that cannot be decoded) is found.
    limits : dict, optional
        ``{array: (axis, n)}``: read (and check) only the first ``n`` entries along ``axis`` of
        these arrays (the rows a checkpoint committed; what lies beyond is cut on resume).
    ignore : tuple of str
        Arrays whose damage does not matter (a resume rewrites them whole).
    """
    import zarr

    root = os.fspath(root)
    damage: list[Damage] = []
    if committed is not None:
        arrays = committed.get("arrays") if isinstance(committed, dict) else None
        if not isinstance(arrays, dict) or manifest_digest(arrays) != committed.get("digest"):
            damage.append(Damage("(manifest)", "the recorded list of chunks does not match its digest"))
            arrays = arrays if isinstance(arrays, dict) else {}
        for array, keys in sorted(arrays.items()):
            if not _is_array(os.path.join(root, array)):
                damage.append(Damage(array, "the array is missing"))
                continue
            have = set(_chunk_files(root, array))
            lost = [k for k in keys if k not in have]
            if lost:
                damage.append(Damage(array, f"{len(lost)} chunk file(s) lost (first: {lost[0]})"))
    if read:
        lost_arrays = {d.array for d in damage}
        limits = limits or {}
        for array in _arrays(root, under, skip):
            if array in lost_arrays or array in ignore:
                continue
            try:
                a = zarr.open_array(store=root, path=array, mode="r")
                if array in limits:
                    axis, n = limits[array]
                    np.asarray(a[(slice(None),) * int(axis) + (slice(0, int(n)),)])
                elif a.ndim == 0 or a.shape[0] == 0:
                    np.asarray(a[...])
                else:  # in blocks of whole chunks along the first axis, so that memory stays bounded
                    block = max(1, int(a.chunks[0])) * max(1, (1 << 24) // max(a.nbytes // a.shape[0], 1)
                                                           // max(1, int(a.chunks[0])))
                    for i in range(0, a.shape[0], block):
                        np.asarray(a[i:i + block])
            except Exception as exc:  # a failed checksum, a cut chunk, unreadable metadata
                damage.append(Damage(array, f"cannot be read back ({type(exc).__name__}: {exc})"))
    return [d for d in damage if d.array not in ignore]


def store_manifest(root) -> dict:
    """The manifest of a run store's own arrays (the checkpoint groups left out)."""
    return manifest(root, skip=STORE_SKIP)




REWRITTEN_GROUPS = ("engine_state", "controller_state")


def _rewritten(root) -> tuple[str, ...]:
    """What a resume rewrites whole (the final arrays and states), so their damage does not stop it."""
    from .layout import DRIVER_FINAL, FINAL

    extra = [a for g in REWRITTEN_GROUPS for a in _arrays(root, g)] if os.path.isdir(root) else []
    return tuple(FINAL) + tuple(DRIVER_FINAL) + tuple(extra)


def verify_checkpoint(root, group: str, read: bool = True) -> list[Damage]:
    """What is wrong with checkpoint ``group`` (``checkpoint_a`` or ``checkpoint_b``) for a resume from it.

    Its own arrays must match its manifest and read back; the store's arrays must still hold
    every chunk file the checkpoint committed, and their rows up to the checkpoint (slots,
    snapshots, trace samples) must read back. Rows beyond it, and the final arrays, are
    rewritten by the resume, so their damage does not count.
    """
    root = os.fspath(root)
    meta = group_attrs(root, group)
    m = meta.get("manifest")
    if not isinstance(m, dict) or "seq" not in meta:
        return [Damage(group, "the checkpoint is incomplete (no manifest)")]
    damage = verify(root, m.get("group"), under=group, read=read)
    rows, snaps, tl = int(meta.get("slots_written", 0)), int(meta.get("snapshots", 0)), meta.get("trace_len")
    from .layout import SLOT_1D, SLOT_1D_TRUE, SLOT_2D

    limits = {name: (0, rows) for name in ("slot",) + tuple(SLOT_2D) + tuple(SLOT_1D) + tuple(SLOT_1D_TRUE)}
    limits.update({name: (0, snaps) for name in ("snapshot", "snapshot_slot", "remnant", "surface")})
    if tl is not None:
        limits.update({"time": (0, int(tl)), "trace_u": (1, int(tl)), "trace_y": (1, int(tl))})
    ignore = _rewritten(root)
    committed = m.get("store")
    arrays = committed.get("arrays") if isinstance(committed, dict) else None
    if not isinstance(arrays, dict) or manifest_digest(arrays) != committed.get("digest"):
        damage.append(Damage(f"{group} (manifest)", "the recorded list of chunks does not match its digest"))
        arrays = arrays if isinstance(arrays, dict) else {}
    arrays = {k: v for k, v in arrays.items() if k not in ignore}
    committed = {"arrays": arrays, "digest": manifest_digest(arrays)}
    damage += verify(root, committed, skip=STORE_SKIP, read=read, limits=limits, ignore=ignore)
    return damage


def verify_run_store(root, read: bool = True) -> list[Damage]:
    """What is wrong in a run store, or ``[]`` (what ``remnant verify`` reports).

    A finished store is checked against the manifest ``finish`` wrote; a running, failed or
    interrupted store against its last checkpoint's (see :func:`verify_checkpoint`). With
    ``read`` every array (every committed row) is read back, so a chunk whose CRC-32C fails is
    found. A store that holds neither (killed before its first checkpoint) is only read back.
    """
    root = os.fspath(root)
    attrs = group_attrs(root)
    try:
        pointed = pointed_checkpoint(root)
    except PointerError as exc:
        return [Damage(exc.node, exc.why)]
    if pointed is not None:
        return verify_checkpoint(root, pointed[1], read=read)
    # a store of an earlier format (or killed before its first checkpoint) has no manifest: read only
    return verify(root, attrs.get("manifest"), skip=STORE_SKIP, read=read)
