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
from dataclasses import dataclass, field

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


# -- shaping: the whole control loop against the engine alone --------------------------------
def _engine_only_pulses(mirror, blocks):
    """Every actuator pulse a shaping run made (driver pulses and their crosstalk), per channel in order.

    Returns ``(channels, W)`` groups: ``W`` of shape (len(channels), k) for channels that got k pulses.
    """
    import scipy.sparse as sp

    N = mirror.channels
    X = sp.csr_matrix((mirror.xt_val, mirror.xt_idx, mirror.xt_ptr), shape=(N, N))  # row j: the sources
    slots, chans, amps = [], [], []
    row0 = 0
    for ch, w in blocks:
        s_idx, d_idx = np.nonzero(ch >= 0)
        V = sp.csr_matrix((w[s_idx, d_idx], (s_idx, ch[s_idx, d_idx])), shape=(ch.shape[0], N))
        A = (V + V @ X).tocoo()
        slots.append(A.row + row0)
        chans.append(A.col)
        amps.append(A.data)
        row0 += ch.shape[0]
    slot, chan, amp = (np.concatenate(x) if x else np.zeros(0) for x in (slots, chans, amps))
    order = np.lexsort((slot, chan))
    chan, amp = chan[order].astype(np.int64), amp[order]
    counts = np.bincount(chan, minlength=N)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    groups = []
    for k in np.unique(counts[counts > 0]):
        idx = np.flatnonzero(counts == k)
        groups.append((idx, np.ascontiguousarray(amp[start[idx][:, None] + np.arange(k)[None, :]])))
    return groups, int(amp.size)


def bench_shaping(array: str = "giant-1024", target: str = "remnant=300", seed: int = 0, threads: int | None = None,
                  chunk: int = 256) -> dict:
    """``remnant bench shaping``: a shaping run's wall time against the engine alone on the same pulses.

    The run is timed by phase (mirror build, plan and reset, control loop). The
    engine-only time replays every pulse of the run (driver pulses and the
    crosstalk pulses they cause, each channel's in order) through
    :meth:`ActuatorBank.pulse_train` on a freshly reset bank, grouped by pulse count.
    """
    from ..mirror.arrayfile import load_array
    from ..mirror.model import build_mirror
    from ..shaping import plan_run, start_run

    saved = set_threads(None)
    try:
        set_threads(threads)
        spec = load_array(array)
        t0 = time.perf_counter()
        mirror = build_mirror(spec)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        plan, bank = plan_run(mirror, target)
        run = start_run(mirror, plan, bank, seed)
        t_plan = time.perf_counter() - t0
        blocks = []
        t0 = time.perf_counter()
        while not run.done and run.state.slot < run.slot_limit:
            block, _ = run.step(chunk)
            if block.slot.size == 0:
                break
            blocks.append((block.channel, block.w))
        t_loop = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = run.result(0.0)
        t_result = time.perf_counter() - t0
        groups, n_pulses = _engine_only_pulses(mirror, blocks)
        del blocks
        _, fresh = plan_run(mirror, target)  # the same reset state
        t0 = time.perf_counter()
        for idx, W in groups:
            fresh.pulse_train(W, channels=idx)
        t_engine = time.perf_counter() - t0
        th = set_threads(None)
    finally:
        set_threads(saved)
    shaping = t_plan + t_loop + t_result
    return {"config": {"array": spec.name, "target": target, "seed": seed, "channels": mirror.channels,
                       "drivers": mirror.drivers, "segments": mirror.segments, "threads": th, "chunk": chunk},
            "machine": machine(),
            "slots": result.slots, "driver_pulses": result.pulses, "actuator_pulses": n_pulses,
            "converged": result.converged,
            "build_s": t_build, "plan_s": t_plan, "loop_s": t_loop, "result_s": t_result,
            "shaping_s": shaping, "engine_only_s": t_engine,
            "ratio": shaping / t_engine if t_engine > 0 else float("inf"),
            "loop_ratio": t_loop / t_engine if t_engine > 0 else float("inf"), "target_ratio": 3.0}


def format_shaping(r: dict) -> str:
    c, m = r["config"], r["machine"]
    return "\n".join([
        f"shaping benchmark: {c['array']} ({c['channels']} channels, {c['drivers']} drivers, {c['segments']} "
        f"segments), target {c['target']}, {c['threads']} threads",
        f"machine: {m['cpu']}, {m['cores']} cores, numba {m['numba']}, {m['date']}",
        f"{r['slots']} slots, {r['driver_pulses']} driver pulses, {r['actuator_pulses']} actuator pulses "
        f"(with crosstalk); converged: {r['converged']}",
        f"mirror build (pixels, influence) {r['build_s']:.2f} s  (not counted)",
        f"shaping: plan + reset {r['plan_s']:.2f} s, control loop {r['loop_s']:.2f} s, result {r['result_s']:.2f} s"
        f" = {r['shaping_s']:.2f} s",
        f"engine only, the same pulses (pulse_train): {r['engine_only_s']:.2f} s",
        f"shaping / engine-only: {r['ratio']:.2f}x (loop alone {r['loop_ratio']:.2f}x; target <= "
        f"{r['target_ratio']:.0f}x)"])


# -- scaling: throughput against actuators and threads ---------------------------------------
def _scaling_spec(count: int, n_levels: int):
    """A segmented array of about ``count`` channels (4 drivers per segment) for shaping."""
    from ..mirror.arrayfile import validate

    # segments of 10 x 10, 32 x 32 or 64 x 64 (the pixel grid's cost grows with the segment count)
    side = (64 if count >= 10 ** 6 else 32 if count >= 10 ** 4 else 10) if count >= 100 else \
        max(2, int(round(np.sqrt(count))))
    segs = max(1, count // (side * side))
    sx = int(np.ceil(np.sqrt(segs)))
    sy = max(1, segs // sx)
    return validate({"name": f"scaling-{count}", "geometry": {"nx": side, "ny": side, "pitch_mm": 1.0,
                                                               "segments": [sx, sy]},
                     "material": {"name": "paper", "gain_spread": 0.03, "seed": 1},
                     "drivers": {"count": 4}, "pulse": {"clamp_V": [-850.0, 1400.0]},
                     "crosstalk": {"neighbour": 0.05}, "surface": {"pixels_per_pitch": 1},
                     "sensor": {"noise_nm": 0.2}, "controller": {"max_pulses": 30}})


def bench_scaling(sizes=(100, 1000, 10_000, 100_000, 1_000_000), threads=(1, 2), n: int = 128,
                  pulses: int = 20, samples_per_pulse: int = 50, baseline_max: int = 1000,
                  shaping_max: int = 1_000_000, progress=None) -> dict:
    """``remnant bench scaling``: throughput of the sampled, pulse and shaping modes by size and threads.

    * sampled: :meth:`ActuatorBank.apply` on triangular trains (actuator-samples/s);
    * pulse: :meth:`ActuatorBank.pulse_train` (actuator-pulses/s);
    * shaping: :func:`remnant.shaping.shape` loop on a segmented array of that size
      (segments of 10 x 10 up to 64 x 64, 4 drivers each), remnant target; driver pulses/s of the loop;
    * baseline: the NumPy relay grid (1 thread) up to ``baseline_max`` actuators.

    Parallel efficiency = rate(max threads) / (max threads * rate(1 thread)).
    """
    from ..shaping import plan_run, start_run
    from ..mirror.model import build_mirror

    material = bench_material(n)
    rows = []
    saved = set_threads(None)
    try:
        # warm-up: compile (or load from the cache) every kernel once, on every thread count
        for th in threads:
            set_threads(th)
            wb = ActuatorBank(material, 8)
            wb.apply(np.zeros((8, 10)), out=np.empty((8, 10)))
            wb.pulse_train(np.zeros((8, 2)))
            wm = build_mirror(_scaling_spec(100, n))
            wp, wbank = plan_run(wm, "remnant=300")
            wr = start_run(wm, wp, wbank, 0)
            wr.step(8)
        for N in sizes:
            W = pulse_amplitudes(N, pulses)
            U = triangle_blocks(W[:, :4], samples_per_pulse, 100)
            spec = _scaling_spec(N, n) if N <= shaping_max else None
            mirror = build_mirror(spec) if spec is not None else None
            for th in threads:
                set_threads(th)
                bank = ActuatorBank(material, N)
                out = np.empty((N, U.shape[2]))
                bank.apply(U[0], out=out)
                t0 = time.perf_counter()
                for b in range(1, U.shape[0]):
                    bank.apply(U[b], out=out)
                dt = time.perf_counter() - t0
                rows.append({"mode": "sampled", "actuators": N, "threads": th,
                             "per_s": N * U.shape[2] * (U.shape[0] - 1) / dt, "seconds": dt})
                bank = ActuatorBank(material, N)
                bank.pulse_train(W[:, :1])
                t0 = time.perf_counter()
                bank.pulse_train(W)
                dt = time.perf_counter() - t0
                rows.append({"mode": "pulse", "actuators": N, "threads": th, "per_s": N * pulses / dt, "seconds": dt})
                if mirror is not None:
                    plan, b2 = plan_run(mirror, "remnant=300")
                    run = start_run(mirror, plan, b2, 0)
                    t0 = time.perf_counter()
                    while not run.done and run.state.slot < run.slot_limit:
                        blk, _ = run.step(256)
                        if blk.slot.size == 0:
                            break
                    dt = time.perf_counter() - t0
                    rows.append({"mode": "shaping", "actuators": mirror.channels, "threads": th,
                                 "per_s": int(run.state.pulses.sum()) / dt, "seconds": dt})
                if progress:
                    progress(N, th)
            if N <= baseline_max:
                set_threads(1)
                base = RelayGridBaseline(material, N)
                t0 = time.perf_counter()
                k = 3
                for j in range(k):
                    base.pulse(W[:, j])
                dt = time.perf_counter() - t0
                rows.append({"mode": "baseline-pulse", "actuators": N, "threads": 1, "per_s": N * k / dt,
                             "seconds": dt})
    finally:
        set_threads(saved)
    eff = []
    lo, hi = min(threads), max(threads)
    rate = {(r["mode"], r["actuators"], r["threads"]): r["per_s"] for r in rows}
    for (mode, N, th), v in rate.items():
        if th == hi and hi != lo and (mode, N, lo) in rate:
            eff.append({"mode": mode, "actuators": N, "speedup": v / rate[(mode, N, lo)],
                        "efficiency": v / (hi * rate[(mode, N, lo)])})
    return {"config": {"sizes": list(sizes), "threads": list(threads), "levels": n, "pulses": pulses,
                       "samples_per_pulse": samples_per_pulse, "baseline_max": baseline_max},
            "machine": machine(), "rows": rows, "efficiency": eff}


def format_scaling(r: dict) -> str:
    m = r["machine"]
    lines = [f"scaling benchmark: n = {r['config']['levels']} levels; machine {m['cpu']}, {m['cores']} cores, "
             f"numba {m['numba']}, {m['date']}", "",
             f"{'mode':<15} {'actuators':>10} {'threads':>7} {'rate /s':>12}"]
    for row in r["rows"]:
        lines.append(f"{row['mode']:<15} {row['actuators']:>10} {row['threads']:>7} {row['per_s']:>12.3e}")
    lines += ["", "parallel efficiency (max threads / (threads x 1 thread)):"]
    for e in r["efficiency"]:
        lines.append(f"  {e['mode']:<10} {e['actuators']:>10}: speedup {e['speedup']:.2f}x, "
                     f"efficiency {100 * e['efficiency']:.0f}%")
    return "\n".join(lines)


def plot_scaling(r: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    series: dict = {}
    for row in r["rows"]:
        series.setdefault((row["mode"], row["threads"]), []).append((row["actuators"], row["per_s"]))
    for (mode, th), pts in sorted(series.items()):
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{mode}, {th} thread{'s' if th > 1 else ''}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("actuators")
    ax.set_ylabel("throughput (actuator-samples/s, actuator-pulses/s, driver pulses/s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- dask: the segmented run threaded against local workers -----------------------------------
def bench_dask(array: str = "giant-1024", target: str = "remnant=300", workers: int = 2, seed: int = 0) -> dict:
    """``remnant bench dask``: the same segmented shaping run threaded (all cores) and on ``local:N``.

    Both include the mirror build and plan on the client (the same code); the
    cluster start is timed apart. Returns the wall times and their ratio.
    """
    from ..mirror.arrayfile import load_array
    from ..shaping import shape
    from .distributed import dask_client, shape_dask

    spec = load_array(array)
    cores = os.cpu_count() or 1
    saved = set_threads(None)
    try:
        set_threads(min(cores, saved))
        t0 = time.perf_counter()
        ref = shape(spec, target, seed=seed)
        t_thr = time.perf_counter() - t0
    finally:
        set_threads(saved)
    t0 = time.perf_counter()
    with dask_client(f"local:{workers}") as client:
        t_cluster = time.perf_counter() - t0
        tm: dict = {}
        t0 = time.perf_counter()
        res = shape_dask(spec, target, seed, client=client, timings=tm)
        t_dask = time.perf_counter() - t0
    equal = bool(np.array_equal(ref.remnant, res.remnant) and np.array_equal(ref.pulse_count, res.pulse_count))
    return {"config": {"array": spec.name, "channels": ref.channels, "target": target, "workers": workers,
                       "threads_threaded": min(cores, saved), "tasks": tm.get("tasks"),
                       "segments_per_task": tm.get("segments_per_task")},
            "machine": machine(), "threaded_s": t_thr, "dask_s": t_dask, "cluster_start_s": t_cluster,
            "ratio": t_dask / t_thr, "target_ratio": 1.3, "bit_equal": equal,
            "dask_phases": {"plan_s": tm.get("plan_s"), "tasks_s": tm.get("tasks_s"),
                            "assemble_s": tm.get("assemble_s"), "task_setup_s": tm.get("task_setup_s"),
                            "task_run_s": tm.get("task_run_s")}}


def format_dask(r: dict) -> str:
    c, ph = r["config"], r["dask_phases"]
    setup = ph["task_setup_s"] or [0.0]
    runs = ph["task_run_s"] or [0.0]
    return "\n".join([
        f"dask benchmark: {c['array']} ({c['channels']} channels), target {c['target']}",
        f"threaded ({c['threads_threaded']} numba threads, one process): {r['threaded_s']:.2f} s",
        f"dask local:{c['workers']} ({c['tasks']} tasks of {c['segments_per_task']} segments): {r['dask_s']:.2f} s "
        f"(+ cluster start {r['cluster_start_s']:.2f} s, not counted)",
        f"  client build + plan {ph['plan_s']:.2f} s, tasks {ph['tasks_s']:.2f} s (per task: set-up "
        f"{np.mean(setup):.2f} s, loop {np.mean(runs):.2f} s), assemble {ph['assemble_s']:.2f} s",
        f"dask / threaded: {r['ratio']:.2f}x (target <= {r['target_ratio']}x); results bit-equal: {r['bit_equal']}"])
