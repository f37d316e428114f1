"""The project's exception types: what a user can mend, told apart from a bug.

Every error the library raises on purpose, for bad input (an array file, a target, a store, a
parameter out of range), is one of these. They subclass the built-in types callers have always
caught (``ValueError``, ``TypeError``), so ``except ValueError`` keeps working. The command line
turns exactly these (and ``OSError``) into one line and exit status 2; any other exception is a
bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = ["RemnantError", "InputError", "InputTypeError", "StoreError"]


class RemnantError(Exception):
    """Base of the errors remnant raises on purpose. Its message says what is wrong and how to mend it."""


class InputError(RemnantError, ValueError):
    """A value the user gave is wrong: out of range, malformed, inconsistent with the rest."""


class InputTypeError(RemnantError, TypeError, ValueError):
    """A value the user gave has the wrong type (a ``ValueError`` too, as it always was)."""


class StoreError(InputError):
    """A run store cannot be written or read here: it exists, is not a run store, holds no checkpoint."""
