"""The PNZT material identified from the shared measured loops (see remnant.preisach.identify)."""

from __future__ import annotations


def pnzt():
    """PNZT butterfly material identified from measured loops. Not identified yet."""
    raise NotImplementedError("the PNZT material has not been identified yet")
