"""Slow reference models for the tests: straight from the paper's definitions."""

from __future__ import annotations

import numpy as np


class RelayGrid:
    """Brute-force Preisach operator: one relay per weight, stepped one by one.

    Relay ``(i, j)`` has thresholds ``alpha = a[i]``, ``beta = b[j]`` and weight
    ``w[i, j]``; per the paper, ``R = +1`` if ``u > alpha``, ``-1`` if
    ``u < beta``, and unchanged otherwise. The output is ``sum w * R``.
    """

    def __init__(self, weights, alpha, beta, state):
        self.w = np.asarray(weights, dtype=float)
        self.alpha = np.asarray(alpha, dtype=float)[:, None]
        self.beta = np.asarray(beta, dtype=float)[None, :]
        self.r = np.array(state, dtype=float)

    @classmethod
    def of_material(cls, material, initial="negative"):
        """Relays at the cell centres of a material (exact at node inputs)."""
        c = material.levels
        n = material.n
        r = np.full((n, n), -1.0 if initial == "negative" else 1.0)
        return cls(np.tril(material.mu), c, c, r)

    @classmethod
    def refined(cls, material, r, initial="negative"):
        """Each cell split in ``r x r`` relays (diagonal cells: ``r`` relays on alpha = beta).

        This reproduces the engine's continuous measure exactly at the nodes
        of the ``r``-times finer grid.
        """
        n = material.n
        N = n * r
        fine = material.u_min + (np.arange(N) + 0.5) * material.du / r
        w = np.zeros((N, N))
        mu = material.mu
        for i in range(n):
            for j in range(i):
                w[i * r:(i + 1) * r, j * r:(j + 1) * r] = mu[i, j] / r**2
            for k in range(r):
                w[i * r + k, i * r + k] = mu[i, i] / r
        state = np.full((N, N), -1.0 if initial == "negative" else 1.0)
        return cls(w, fine, fine, state)

    def step(self, u: float) -> float:
        self.r[np.broadcast_to(u > self.alpha, self.r.shape)] = 1.0
        self.r[np.broadcast_to(u < self.beta, self.r.shape)] = -1.0
        return float((self.w * np.tril(self.r)).sum())

    def run(self, inputs) -> np.ndarray:
        return np.array([self.step(float(u)) for u in inputs])
