"""Declared state: dataclass fields that carry their dtype, dims and units.

A run's state is declared once, as dataclasses whose array fields are made with :func:`array_field`.
Everything that handles that state derives from the declaration instead of spelling it out again:
the store layout (shape, dtype and dims of each array, :func:`layout`), the checkpoint and resume
(:func:`array_fields`), and the kernel's argument packs (:func:`pack_type`, :func:`pack`).

Example
-------
>>> @dataclass
... class S:
...     e: np.ndarray = array_field("float64", ("channel",), "nm", "last measured error")
>>> layout(S, {"channel": 3})["e"]
FieldSpec(dtype='float64', dims=('channel',), units='nm', doc='last measured error', shape=(3,))
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple
from typing import NamedTuple

__all__ = ["FieldSpec", "array_field", "array_fields", "layout", "pack_type", "pack"]

_KEY = "remnant"


class FieldSpec(NamedTuple):
    """What a declared array is: ``dtype`` (numpy name), ``dims`` (dimension names), ``units``, ``doc``."""

    dtype: str
    dims: tuple
    units: str = ""
    doc: str = ""
    shape: tuple | None = None


def array_field(dtype: str, dims: tuple, units: str = "", doc: str = "", **kw):
    """A dataclass field declaring an array of ``dtype`` over ``dims`` (``dataclasses.field(metadata=...)``)."""
    return dataclasses.field(metadata={_KEY: FieldSpec(str(dtype), tuple(dims), units, doc)}, **kw)


def array_fields(cls, dims: tuple | None = None) -> dict[str, FieldSpec]:
    """The declared array fields of a dataclass (or instance), in declaration order; only those over ``dims``."""
    out = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_KEY)
        if spec is not None and (dims is None or spec.dims == tuple(dims)):
            out[f.name] = spec
    return out


def layout(cls, sizes: dict, dims: tuple | None = None) -> dict[str, FieldSpec]:
    """The declared arrays with their ``shape`` from the sizes of their dims (``{"channel": N, ...}``)."""
    return {k: s._replace(shape=tuple(int(sizes[d]) for d in s.dims)) for k, s in array_fields(cls, dims).items()}


_PACKS: dict = {}


def pack_type(cls, name: str | None = None, dims: tuple | None = None, module: str | None = None):
    """A namedtuple type of the declared array fields of ``cls`` (over ``dims``): a kernel's argument pack.

    Bind it to a module-level name equal to ``name`` in ``module`` (numba's cache pickles the type
    by reference). One type per ``(cls, dims)``: later calls return the first.
    """
    key = (cls, dims)
    if key not in _PACKS:
        _PACKS[key] = namedtuple(name or f"{cls.__name__}Pack", list(array_fields(cls, dims)), module=module)
    return _PACKS[key]


def pack(obj, dims: tuple | None = None):
    """The declared arrays of ``obj`` as its :func:`pack_type` (the same arrays, not copies)."""
    t = pack_type(type(obj), dims=dims)
    return t(*(getattr(obj, k) for k in t._fields))
