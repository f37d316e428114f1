"""BLAS threading for the dense and sparse solves (bounded least squares, identification).

These solves are small enough that OpenBLAS's worker threads only fight over the
cores (and with numba's): on a loaded 2-core machine a multithreaded planning
solve took 44 s against 5 s on one thread. They run on one BLAS thread.
"""

from __future__ import annotations

import functools

from threadpoolctl import threadpool_limits


def one_blas_thread(fn):
    """Run ``fn`` with BLAS limited to one thread (numba's own threads are untouched)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)
    return wrapper
