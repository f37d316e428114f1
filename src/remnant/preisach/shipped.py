"""Materials shipped as weight tables (``data/*.npz``, the layout of :meth:`Material.save`)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from .material import Material

DATA = Path(__file__).resolve().parent / "data"
#: written by ``examples/identify_pnzt.py``
PNZT_FILE = DATA / "pnzt.npz"
#: the first-wave calibration of :func:`remnant.materials.paper`, frozen (see :func:`paper_ridge`)
PAPER_RIDGE_FILE = DATA / "paper-ridge.npz"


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


def paper_ridge() -> Material:
    """The first calibration of the paper's PZT, frozen: the four constants, not Fig. 3 (V -> nm).

    On ``[-1400, 1400]`` V, 224 cells. It meets the paper's four published
    constants (Gamma2+^Q 6.817, Gamma1-^Q 5.500, gamma_max 439.8, gamma_min
    -141.5) but NOT its Fig. 3: a dense ridge at the origin puts about 85 nm of
    remnant change into the first 12.5 V from ``I0`` (a 1 V pulse moves it by
    6.8 nm), where the paper's curve is gentle; :func:`remnant.materials.paper`
    is the faithful one. The shipped mirror arrays (``dm-32x32``,
    ``hdm-64x64``, ``giant-1024``) still use this material, because the mirror
    controller does not yet converge on the faithful one: after an overshoot it
    cannot raise a remnant again on its gentle curve below 700 V (see the
    README's Results). Use it knowing that its small-pulse sensitivity, and so
    the crosstalk its mirrors see, is too large.
    """
    return _load(PAPER_RIDGE_FILE)
