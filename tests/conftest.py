"""Shared test setup: the slow reference models live in tests/reference.py."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="module")
def one_numba_thread():
    """Run a module's engine calls on one numba thread: on a loaded 2-core machine the parallel
    kernels' start-up dominates the tiny banks these tests use."""
    import numba

    from remnant._jit import set_threads

    prev = numba.get_num_threads()
    set_threads(1)
    yield
    set_threads(prev)
