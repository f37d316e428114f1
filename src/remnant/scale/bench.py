"""Benchmarks behind ``remnant bench``: workloads, a NumPy relay-grid baseline, timing.

Speed is measured here and reported as throughput and as ratios taken in the
same run, never asserted by tests. Timings use preallocated outputs (a fresh
100+ MB output per call mostly measures page faults), and the modes compared
are interleaved over repeats so that a noisy neighbour hits them alike.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .._jit import set_threads
from ..preisach import ActuatorBank, Material


# -- the NumPy baseline -------------------------------------------------------
class RelayGridBaseline:
    """Straightforward NumPy Preisach model: every relay of every actuator stored and updated.

    ``R`` has shape (count, n, n) with relays at the cell centres (exact at node
    inputs, like the engine). Each sample sets the relays with ``alpha < u``
    to +1 and those with ``beta > u`` to -1, then sums ``mu * R``: O(n^2) work
    and memory per actuator and sample, which is what the engine avoids.
    """

    def __init__(self, material: Material, count: int):
        self.material = material
        self.levels = material.levels
        self.mu = np.tril(material.mu)
        self.R = np.full((count, material.n, material.n), -1, dtype=np.int8)

    def pulse(self, w: np.ndarray) -> np.ndarray:
        """One triangular pulse per actuator via its turning points 0 -> w -> 0."""
        for u in (np.zeros_like(w), w, np.zeros_like(w)):
            self._set(u)
        return self._out()

    def apply(self, U: np.ndarray, out: np.ndarray) -> np.ndarray:
        for t in range(U.shape[1]):
            self._set(U[:, t])
            out[:, t] = self._out()
        return out

    def _set(self, u):
        up = self.levels[None, :] < u[:, None]      # alpha < u  -> +1 (rows i)
        down = self.levels[None, :] > u[:, None]    # beta > u   -> -1 (columns j)
        self.R[up[:, :, None] & np.ones((1, 1, self.R.shape[2]), bool)] = 1
        self.R[down[:, None, :] & np.ones((1, self.R.shape[1], 1), bool)] = -1

    def _out(self):
        return np.einsum("kij,ij->k", self.R, self.mu, dtype=np.float64)


# -- workloads ----------------------------------------------------------------
def bench_material(n: int = 128) -> Material:
    """A sign-indefinite smooth material on [-1, 1] for benchmarking."""
    def f(a, b):
        return np.exp(-((a - 0.3) ** 2 + (b + 0.3) ** 2) / 0.2) - 0.4 * np.exp(-((a + 0.5) ** 2 + (b + 0.8) ** 2) / 0.05)
    return Material.from_function(f, -1.0, 1.0, n, name="bench")


def pulse_amplitudes(count: int, pulses: int, seed: int = 0) -> np.ndarray:
    """Random pulse amplitudes in [-0.95, 0.95], shape (count, pulses)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.95, 0.95, size=(count, pulses))


def triangle_blocks(W: np.ndarray, samples_per_pulse: int, block: int) -> np.ndarray:
    """Sample the pulse trains ``W`` (count, P) as triangles, cut in contiguous blocks.

    Returns an array of shape (blocks, count, block) whose blocks, applied in
    order, are the sampled trains (each pulse 0 -> w -> 0 over
    ``samples_per_pulse`` samples, the peak on a sample).
    """
    count, P = W.shape
    half = samples_per_pulse // 2
    ramp = np.concatenate([np.arange(1, half + 1) / half, np.arange(samples_per_pulse - half - 1, -1, -1) / max(
        samples_per_pulse - half, 1)])
    total = P * samples_per_pulse
    nblocks = total // block
    U = (W[:, :, None] * ramp[None, None, :]).reshape(count, total)[:, : nblocks * block]
    return np.ascontiguousarray(U.reshape(count, nblocks, block).transpose(1, 0, 2))


# -- results ------------------------------------------------------------------
@dataclass
class Timing:
    """Throughput of one mode at one thread count: min/median over repeats."""

    mode: str
    threads: int
    items: int  # actuator-samples or actuator-pulses per repeat
    seconds: list = field(default_factory=list)

    @property
    def best_rate(self) -> float:
        return self.items / min(self.seconds)

    @property
    def median_rate(self) -> float:
        return self.items / float(np.median(self.seconds))

    def as_dict(self) -> dict:
        return {"mode": self.mode, "threads": self.threads, "items": self.items,
                "best_per_s": self.best_rate, "median_per_s": self.median_rate,
                "repeats": len(self.seconds)}


def machine() -> dict:
    """What machine the numbers came from."""
    import numba
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "numba": numba.__version__, "numpy": np.__version__,
            "date": time.strftime("%Y-%m-%d")}


def bench_engine(count: int = 16384, n: int = 128, samples_per_pulse: int = 50, block: int = 100,
                 blocks: int = 10, repeats: int = 5, threads=(1, 2), baseline_count: int = 64,
                 seed: int = 0, progress=None) -> dict:
    """The engine benchmark of ``remnant bench engine``.

    Streams triangular pulse trains (``samples_per_pulse`` samples per pulse)
    through :meth:`ActuatorBank.apply` in blocks of ``block`` samples after
    one warm block, and the same pulses through :meth:`ActuatorBank.pulse`
    (one call per pulse) and :meth:`ActuatorBank.pulse_train` (one call per
    train). Each repeat runs every mode and thread count in turn. The NumPy
    relay-grid baseline runs the same kind of workload on ``baseline_count``
    actuators.

    Returns a dict with ``config``, ``machine``, ``timings`` (list of
    per-mode dicts), ``speedup`` (2-thread over 1-thread per mode),
    ``baseline`` and ``ratio_vs_baseline``, and ``state_bytes_per_actuator``.
    """
    material = bench_material(n)
    pulses_total = (blocks + 1) * block // samples_per_pulse + 1
    W = pulse_amplitudes(count, pulses_total, seed)
    Ublocks = triangle_blocks(W, samples_per_pulse, block)[: blocks + 1]
    n_pulses = blocks * block // samples_per_pulse  # pulses in the timed part
    Wp = np.ascontiguousarray(W[:, :n_pulses])
    out = np.empty((count, block))
    timings: dict[tuple, Timing] = {}

    def timing(mode, th, items):
        return timings.setdefault((mode, th), Timing(mode, th, items))

    saved = set_threads(None)
    try:
        for rep in range(repeats):
            for th in (threads if rep % 2 == 0 else tuple(reversed(threads))):
                set_threads(th)
                bank = ActuatorBank(material, count)
                bank.apply(Ublocks[0], out=out)  # warm block (and JIT on first use)
                t_apply = timing("apply", th, count * block)
                for b in range(1, blocks + 1):
                    t0 = time.perf_counter()
                    bank.apply(Ublocks[b], out=out)
                    t_apply.seconds.append(time.perf_counter() - t0)
                bank = ActuatorBank(material, count)
                bank.pulse(W[:, -1])  # warm
                t0 = time.perf_counter()
                for k in range(n_pulses):
                    bank.pulse(Wp[:, k])
                timing("pulse", th, count * n_pulses).seconds.append(time.perf_counter() - t0)
                bank = ActuatorBank(material, count)
                bank.pulse_train(W[:, -1:])  # warm
                t0 = time.perf_counter()
                bank.pulse_train(Wp)
                timing("pulse_train", th, count * n_pulses).seconds.append(time.perf_counter() - t0)
                if progress:
                    progress(rep, th)
        # baseline: same kind of workload on a few actuators, one thread (NumPy)
        set_threads(1)
        base = RelayGridBaseline(material, baseline_count)
        Ub = np.ascontiguousarray(Ublocks[1][:baseline_count, :20])
        ob = np.empty(Ub.shape)
        t0 = time.perf_counter()
        base.apply(Ub, ob)
        base_apply = Ub.size / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        nb = min(5, n_pulses)
        for k in range(nb):
            base.pulse(Wp[:baseline_count, k])
        base_pulse = baseline_count * nb / (time.perf_counter() - t0)
    finally:
        set_threads(saved)

    rows = [t.as_dict() for t in timings.values()]
    rate = {(t.mode, t.threads): t.best_rate for t in timings.values()}
    speedup = {}
    if len(threads) > 1:
        lo, hi = min(threads), max(threads)
        for mode in ("apply", "pulse", "pulse_train"):
            speedup[mode] = rate[(mode, hi)] / rate[(mode, lo)]
    top = max(threads)
    return {
        "config": {"count": count, "levels": n, "samples_per_pulse": samples_per_pulse, "block": block,
                   "blocks": blocks, "repeats": repeats, "threads": list(threads),
                   "baseline_count": baseline_count, "capacity": ActuatorBank(material, 1).capacity},
        "machine": machine(),
        "timings": rows,
        "speedup": speedup,
        "baseline": {"apply_per_s": base_apply, "pulse_per_s": base_pulse, "threads": 1},
        "ratio_vs_baseline": {"apply": rate[("apply", top)] / base_apply,
                              "pulse": rate[("pulse", top)] / base_pulse,
                              "pulse_train": rate[("pulse_train", top)] / base_pulse},
        "state_bytes_per_actuator": ActuatorBank(material, count).state.nbytes_per_actuator,
    }


def format_engine(result: dict) -> str:
    """A plain-text table of :func:`bench_engine`'s result."""
    c, m = result["config"], result["machine"]
    lines = [f"engine benchmark: {c['count']} actuators, n = {c['levels']} levels, "
             f"{c['samples_per_pulse']} samples/pulse, blocks of {c['block']} samples, {c['repeats']} repeats",
             f"machine: {m['cpu']}, {m['cores']} cores, numba {m['numba']}, {m['date']}",
             "",
             f"{'mode':<12} {'threads':>7} {'best /s':>12} {'median /s':>12}"]
    for t in result["timings"]:
        unit = "samples" if t["mode"] == "apply" else "pulses"
        lines.append(f"{t['mode']:<12} {t['threads']:>7} {t['best_per_s']:>12.3e} {t['median_per_s']:>12.3e}"
                     f"  actuator-{unit}")
    lines.append("")
    for mode, s in result["speedup"].items():
        lines.append(f"speedup {mode:<12} {s:5.2f}x  (max threads / 1 thread, best runs)")
    b = result["baseline"]
    lines.append(f"NumPy relay-grid baseline ({c['baseline_count']} actuators, 1 thread): "
                 f"{b['apply_per_s']:.3e} samples/s, {b['pulse_per_s']:.3e} pulses/s")
    for mode, r in result["ratio_vs_baseline"].items():
        lines.append(f"engine / baseline {mode:<12} {r:10.0f}x")
    lines.append(f"state: {result['state_bytes_per_actuator']:.0f} bytes per actuator")
    return "\n".join(lines)
