"""Provenance of a run store: digests of what defines the run, so that an edited store is not resumed.

A store keeps the array file's text and the scenario (target, seed, controller, sensor and fault
overrides) in its attributes, and a resume rebuilds the run from them. Edited there (by hand, or
by a tool), they would silently continue another run than the one whose rows the store holds.
:func:`provenance_of` takes a BLAKE2b digest of each item when the run starts (of every table of
the array text, of every scenario key, of ``seed``, ``tau_s``, ``channels``, ``drivers`` and the
array name); :func:`changed` names the items whose digest no longer matches.
"""

from __future__ import annotations

import hashlib
import json

__all__ = ["provenance_of", "changed", "IDENTITY_KEYS"]

#: the root attributes that define the run besides the array text and the scenario
IDENTITY_KEYS = ("array_name", "seed", "tau_s", "channels", "drivers")


def _digest(value) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode("utf-8")
    return hashlib.blake2b(text, digest_size=12).hexdigest()


def _tables(text: str) -> dict:
    """The digests of every top-level table of an array text (``[crosstalk]``, ``[pulse]``...)."""
    import tomllib

    try:
        doc = tomllib.loads(text or "")
    except (tomllib.TOMLDecodeError, TypeError):
        return {}
    return {k: _digest(v) for k, v in doc.items()}


def provenance_of(attrs: dict) -> dict:
    """The digests of a store's defining attributes (``array_toml``, ``scenario`` and :data:`IDENTITY_KEYS`)."""
    scenario = attrs.get("scenario") or {}
    return {"array_toml": _digest(attrs.get("array_toml", "")), "array_tables": _tables(attrs.get("array_toml", "")),
            "scenario": {k: _digest(v) for k, v in scenario.items()},
            **{k: _digest(attrs.get(k)) for k in IDENTITY_KEYS}}


def changed(attrs: dict) -> list[str]:
    """What no longer matches the store's recorded provenance (``[]`` when all does, or none is recorded).

    Items are named as a user would look for them: ``scenario.seed``, ``array text [crosstalk]``,
    ``tau_s``.
    """
    old = attrs.get("provenance")
    if not isinstance(old, dict):
        return []
    new = provenance_of(attrs)
    out = [k for k in IDENTITY_KEYS if old.get(k) != new[k]]
    for key in sorted(set(old.get("scenario", {})) | set(new["scenario"])):
        if old.get("scenario", {}).get(key) != new["scenario"].get(key):
            out.append(f"scenario.{key}")
    if old.get("array_toml") != new["array_toml"]:
        tables = old.get("array_tables", {})
        now = new["array_tables"]
        diff = [t for t in sorted(set(tables) | set(now)) if tables.get(t) != now.get(t)]
        out.append("array text" + (" " + ", ".join(f"[{t}]" if t else t for t in diff) if diff else ""))
    return out
