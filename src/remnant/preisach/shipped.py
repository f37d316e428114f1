"""Materials shipped as weight tables (``data/*.npz``, the layout of :meth:`Material.save`)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from .material import Material

DATA = Path(__file__).resolve().parent / "data"
#: written by ``examples/identify_pnzt.py``
PNZT_FILE = DATA / "pnzt.npz"


@lru_cache(maxsize=4)
def _load(path: Path) -> Material:
    return Material.load(path)


def pnzt() -> Material:
    """PNZT butterfly material identified from three measured loops (input V, output nm).

    Made by ``examples/identify_pnzt.py``: the ``smooth`` method (the former default) of
    :func:`remnant.preisach.identify.identify` fitted to one period each of
    the 0.5 Hz triangular sweeps at 1300, 1400 and 1600 V
    (``pnzt-loop-*.csv``), 128 levels on ``[-1600, 1600]`` V; RMS error of
    the fit 0.77% of the loop span (lambda by leave-one-loop-out CV). The loops' own zeros are arbitrary, so the
    material carries no output offset.

    For remnant control (see the example's report) use ``Q`` with
    ``alpha2 = 1600``, ``beta2 = -200`` (``mu >= 0`` there) and
    ``I0 = Interface([1600, -200, 0])``.
    """
    return _load(PNZT_FILE)

