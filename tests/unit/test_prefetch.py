"""The cache hint `remnant._jit.prefetch` compiles to LLVM's prefetch and changes nothing."""

import numba
import numpy as np
import pytest

from remnant._jit import prefetch


@numba.njit
def _gather(a2, a1, idx):
    acc = 0.0
    for k in range(idx.shape[0]):
        if k + 4 < idx.shape[0]:
            prefetch(a2, idx[k + 4])  # row idx[k + 4] of a 2-D array
            prefetch(a1, idx[k + 4])
        acc += a2[idx[k], 0] + a1[idx[k]]
    prefetch(a1, a1.shape[0])  # one past the end: a hint never faults
    return acc


def test_prefetch_is_a_hint_only():
    rng = np.random.default_rng(0)
    a2, a1 = rng.random((1000, 8)), rng.integers(0, 9, 1000)
    idx = rng.integers(0, 1000, 500)
    assert _gather(a2, a1, idx) == pytest.approx(float((a2[idx, 0] + a1[idx]).sum()), rel=1e-12)
    ir = _gather.inspect_llvm(_gather.signatures[0])
    assert ir.count("@llvm.prefetch") >= 3  # the declaration and the calls


def test_prefetch_rejects_a_float_index():
    @numba.njit
    def bad(a):
        prefetch(a, 1.5)

    with pytest.raises(numba.core.errors.TypingError):
        bad(np.zeros(3))
