"""Can I write here? The one check, made before any work, for output files and run stores."""

from __future__ import annotations

import os

from ..errors import InputError, StoreError

__all__ = ["check_writable", "check_store_target"]


def check_writable(path, what: str | None = None) -> None:
    """Fail when the folder of ``path`` is missing or not writable; ``what`` names the action (``write PATH``)."""
    what = what or f"write {path}"
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"cannot {what}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot {what}: folder {folder} is not writable")


def check_store_target(path, overwrite: bool) -> None:
    """Fail when a run store cannot be created at ``path`` (exists without ``overwrite``, is no store, ...)."""
    path = os.fspath(path)
    if os.path.lexists(path):
        if not overwrite:
            raise FileExistsError(f"run store {path} already exists; pass --overwrite to replace it")
        if not os.path.isdir(path):
            raise StoreError(f"refusing to overwrite {path}: it is a file, not a Zarr run store")
        if os.listdir(path) and not os.path.exists(os.path.join(path, "zarr.json")):
            raise StoreError(f"refusing to overwrite {path}: it is a non-empty folder that is not a Zarr store")
        if not os.access(path, os.W_OK):
            raise PermissionError(f"cannot overwrite run store {path}: it is not writable")
    check_writable(path, f"create run store {path}")
