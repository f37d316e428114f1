"""Input signals for the engine: sampled triangular pulse trains (the paper's Eq. 4)."""

from __future__ import annotations

import numpy as np


def triangle_phase(samples_per_pulse: int) -> np.ndarray:
    """Unit triangle ``v_0`` sampled on one pulse length: rises to 1 on a sample, ends at 0.

    Returns ``2 * (samples_per_pulse // 2)`` samples (the first is after t = 0).
    """
    half = max(int(samples_per_pulse) // 2, 1)
    return np.concatenate([np.arange(1, half + 1) / half, np.arange(half - 1, -1, -1) / half])


def triangle_train(W: np.ndarray, samples_per_pulse: int) -> np.ndarray:
    """Sampled trains ``sum_k W[:, k] v_k(t)``: shape (rows, P) in, (rows, P * len(phase)) out."""
    W = np.atleast_2d(np.asarray(W, dtype=np.float64))
    phase = triangle_phase(samples_per_pulse)
    return (W[:, :, None] * phase[None, None, :]).reshape(W.shape[0], -1)
