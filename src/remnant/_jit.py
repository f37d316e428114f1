"""The one place where numba's compilation flags are set.

Every kernel in the package is decorated with :func:`kernel` (serial) or
:func:`parallel_kernel` (``prange`` over actuators). Nothing else calls
``numba.njit`` directly.

Flags
-----
fastmath
    A set, not ``True``: ``nnan`` and ``ninf`` are left out, because the
    wrappers and some kernels test for non-finite values and LLVM would fold
    those tests away under ``nnan``. ``reassoc`` is left out too, so sums keep
    the order written in the kernel and results do not depend on the
    vectoriser's choices.
cache
    On by default (first-call compile of a parallel kernel costs about a
    second). Set ``REMNANT_NUMBA_CACHE=0`` to switch it off; CI instead points
    ``NUMBA_CACHE_DIR`` at a fresh folder, since numba's cache can miss an
    edit to a jitted callee in another module.
"""

from __future__ import annotations

import os

import numba
from .errors import InputError

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn"})
CACHE = os.environ.get("REMNANT_NUMBA_CACHE", "1") not in ("0", "false", "no", "off")

prange = numba.prange


def kernel(fn):
    """Compile ``fn`` as a serial, no-Python kernel with the package's flags."""
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy")(fn)


def inline_kernel(fn):
    """Compile ``fn`` as a small serial helper that numba inlines into its callers."""
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy", inline="always")(fn)


def parallel_kernel(fn):
    """Compile ``fn`` as a parallel kernel (its ``prange`` loops run on threads)."""
    return numba.njit(cache=CACHE, fastmath=set(FASTMATH), error_model="numpy", parallel=True)(fn)


def set_threads(n: int | None) -> int:
    """Set numba's thread count for the calling thread and return the count in force.

    ``None`` leaves it unchanged. Raises ``ValueError`` when ``n`` is outside
    ``1..numba.config.NUMBA_NUM_THREADS``.
    """
    if n is not None:
        top = numba.config.NUMBA_NUM_THREADS
        if not 1 <= int(n) <= top:
            raise InputError(f"threads must be between 1 and {top} (NUMBA_NUM_THREADS), got {n}")
        numba.set_num_threads(int(n))
    return numba.get_num_threads()
