"""The one set of scalar validators: a user's number checked once, with one wording.

Each returns the value as a Python ``float`` or raises :class:`remnant.errors.InputError`
naming the parameter, what it must be and what it got.
"""

from __future__ import annotations

import math

from .errors import InputError

__all__ = ["real", "positive"]


def real(name: str, value) -> float:
    """``value`` as a finite float; booleans are refused (``True`` is not a voltage)."""
    if isinstance(value, bool):
        raise InputError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite, got {x}")
    return x


def positive(name: str, value) -> float:
    """``value`` as a finite float > 0."""
    x = real(name, value)
    if not x > 0:
        raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    return x
