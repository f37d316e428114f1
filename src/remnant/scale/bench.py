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
from ..errors import InputError
from ..preisach import ActuatorBank, Material
from ..preisach.bank import _PULSE_WORK, _threaded
from . import _engine_b60b5c0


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
        return (np.exp(-((a - 0.3) ** 2 + (b + 0.3) ** 2) / 0.2)
                - 0.4 * np.exp(-((a + 0.5) ** 2 + (b + 0.8) ** 2) / 0.05))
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
SPREAD_WARN = 0.20  # (max - min) / median of the repeats above which a figure is flagged
PARALLEL_WARN = 1.2  # a parallel figure on 2+ threads below this many times its 1-thread figure is flagged


def parallel_warning(what: str, speedup: float, threads: int) -> str | None:
    """A warning when ``threads`` (2 or more) ran ``what`` less than ``PARALLEL_WARN`` times faster than one.

    Parallel engine calls on 2 threads run 1.5-1.9x one thread here. Far less means a busy host or a
    kernel that is not running in parallel (numba's cache once served the serial compilation of the
    pulse kernel to the parallel one, and the shaping benchmark's replay then ran on one thread).
    """
    if threads < 2 or not np.isfinite(speedup) or speedup >= PARALLEL_WARN:
        return None
    return (f"{what}: {threads} threads ran only {speedup:.2f}x one thread: the host is busy, or the parallel "
            f"kernel is not running in parallel")


@dataclass
class Timing:
    """Throughput of one mode, engine and thread count over repeats: median, min and max."""

    mode: str
    threads: int
    items: int  # actuator-samples or actuator-pulses per repeat
    engine: str = "new"
    seconds: list = field(default_factory=list)

    @property
    def rates(self) -> np.ndarray:
        return self.items / np.asarray(self.seconds, dtype=float)

    @property
    def median_rate(self) -> float:
        return float(np.median(self.rates))

    @property
    def best_rate(self) -> float:
        return float(self.rates.max())

    @property
    def spread(self) -> float:
        r = self.rates
        return float((r.max() - r.min()) / np.median(r))

    def as_dict(self) -> dict:
        r = self.rates
        return {"mode": self.mode, "engine": self.engine, "threads": self.threads, "items": self.items,
                "median_per_s": self.median_rate, "min_per_s": float(r.min()), "max_per_s": float(r.max()),
                "best_per_s": self.best_rate, "spread": self.spread, "repeats": len(self.seconds),
                "seconds": list(self.seconds)}


def summary(values) -> dict:
    """Median, min and max of repeated values (and the values)."""
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "repeats": v.tolist()}


def spread_of(stat: dict) -> float:
    """``(max - min) / median`` of a :func:`summary`."""
    return (stat["max"] - stat["min"]) / abs(stat["median"]) if stat["median"] else float("inf")


def load_warning() -> str | None:
    """A warning when the 1-minute load average passes half the core count (the figures are then noisy)."""
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:  # not available on this platform
        return None
    if load > cores / 2:
        return (f"the 1-minute load average is {load:.1f} on {cores} cores (above half the cores): "
                "other work shares the CPUs, so the figures are noisy")
    return None


def machine() -> dict:
    """What machine the numbers came from (and how busy it was)."""
    import numba
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "numba": numba.__version__, "numpy": np.__version__,
            "date": time.strftime("%Y-%m-%d %H:%M"), "load_average": load}


class BaselineBank(ActuatorBank):
    """The engine as of b60b5c0: its kernels, frozen in :mod:`._engine_b60b5c0`, on the same state."""

    _kernels = _engine_b60b5c0


ENGINES = {"new": ActuatorBank, "b60b5c0": BaselineBank}


def _timed(fn, inner: int) -> float:
    t0 = time.perf_counter()
    for _ in range(inner):
        fn()
    return time.perf_counter() - t0


def bench_engine(count: int = 16384, n: int = 128, samples_per_pulse: int = 50, block: int = 100,
                 blocks: int = 10, repeats: int = 5, threads=(1, 2), baseline_count: int = 64,
                 seed: int = 0, min_seconds: float = 0.05, progress=None) -> dict:
    """The engine benchmark of ``remnant bench engine``: today's engine against b60b5c0, same run.

    Streams triangular pulse trains (``samples_per_pulse`` samples per pulse)
    through :meth:`ActuatorBank.apply` in blocks of ``block`` samples after
    one warm block, and the same pulses through :meth:`ActuatorBank.pulse`
    (one call per pulse over all actuators) and :meth:`ActuatorBank.pulse_train`
    (one call per train), each into a preallocated output (``out=``). Every mode runs on
    today's engine and on the frozen b60b5c0 engine (:class:`BaselineBank`),
    alternating, in every repeat and at every thread count; each repeat
    times at least ``min_seconds`` of work (the rounds are repeated), so
    that a thread wake-up on a busy host cannot decide a figure. The NumPy
    relay-grid baseline runs the same kind of workload on ``baseline_count``
    actuators.

    Returns a dict with ``config``, ``machine``, ``timings`` (per mode, engine
    and thread count: median, min and max rates and every repeat),
    ``speedup`` (max over min threads, medians, today's engine),
    ``new_over_old`` (per mode and thread count: median, min and max of the
    per-repeat ratios), ``baseline``, ``ratio_vs_baseline``,
    ``state_bytes_per_actuator`` and ``warnings`` (spread over 20 %, a busy host).
    """
    if repeats < 1:
        raise InputError(f"repeats must be at least 1, got {repeats}")
    material = bench_material(n)
    pulses_total = (blocks + 1) * block // samples_per_pulse + 1
    W = pulse_amplitudes(count, pulses_total, seed)
    Ublocks = triangle_blocks(W, samples_per_pulse, block)[: blocks + 1]
    n_pulses = max(blocks * block // samples_per_pulse, 1)  # pulses in the timed part
    Wp = np.ascontiguousarray(W[:, :n_pulses])
    WT = np.ascontiguousarray(Wp.T)  # one contiguous amplitude vector per pulse() call
    out = np.empty((count, block))
    out_train = np.zeros(Wp.shape)
    out_pulse = np.zeros(count)  # reused by every pulse() call, as out_train by pulse_train()
    timings: dict[tuple, Timing] = {}

    def rounds(bank):
        """The timed work of each mode on a fresh, warm bank (one round each)."""
        bank.apply(Ublocks[0], out=out)  # warm block (and JIT on first use)

        def apply():
            for b in range(1, blocks + 1):
                bank.apply(Ublocks[b], out=out)

        pbank = type(bank)(material, count)
        pbank.pulse(W[:, -1], out=out_pulse)

        def pulse():
            for k in range(n_pulses):
                pbank.pulse(WT[k], out=out_pulse)

        tbank = type(bank)(material, count)
        tbank.pulse_train(W[:, -1:])

        def train():
            tbank.pulse_train(Wp, out=out_train)

        return {"apply": (apply, count * blocks * block), "pulse": (pulse, count * n_pulses),
                "pulse_train": (train, count * n_pulses)}

    saved = set_threads(None)
    try:
        # calibrate: how many rounds make ``min_seconds`` on one thread (JIT and first touch happen here)
        set_threads(min(threads))
        inner = {}
        for engine in ENGINES.values():
            for mode, (fn, _) in rounds(engine(material, count)).items():
                fn()
                inner[mode] = max(inner.get(mode, 1), int(np.ceil(min_seconds / max(_timed(fn, 1), 1e-9))))
        for rep in range(repeats):
            for th in (threads if rep % 2 == 0 else tuple(reversed(threads))):
                set_threads(th)
                names = list(ENGINES) if (rep + th) % 2 == 0 else list(reversed(ENGINES))
                for name in names:
                    for mode, (fn, items) in rounds(ENGINES[name](material, count)).items():
                        t = timings.setdefault((mode, name, th), Timing(mode, th, items * inner[mode], name))
                        t.seconds.append(_timed(fn, inner[mode]))
                if progress:
                    progress(rep, th)
        # baseline: same kind of workload on a few actuators, one thread (NumPy)
        set_threads(1)
        base = RelayGridBaseline(material, baseline_count)
        Ub = np.ascontiguousarray(Ublocks[1][:baseline_count, :20])
        ob = np.empty(Ub.shape)
        nb = min(5, n_pulses)
        base_apply, base_pulse = [], []
        for _ in range(repeats):
            base_apply.append(Ub.size / _timed(lambda: base.apply(Ub, ob), 1))
            base_pulse.append(baseline_count * nb / _timed(lambda: [base.pulse(Wp[:baseline_count, k])
                                                                   for k in range(nb)], 1))
    finally:
        set_threads(saved)

    rows = [t.as_dict() for t in timings.values()]
    med = {key: t.median_rate for key, t in timings.items()}
    speedup = {}
    if len(threads) > 1:
        lo, hi = min(threads), max(threads)
        for mode in ("apply", "pulse", "pulse_train"):
            speedup[mode] = med[(mode, "new", hi)] / med[(mode, "new", lo)]
    ratios = []
    for mode in ("apply", "pulse", "pulse_train"):
        for th in threads:
            new, old = timings[(mode, "new", th)], timings[(mode, "b60b5c0", th)]
            r = summary(new.rates / old.rates)  # paired: the two ran back to back in each repeat
            ratios.append({"mode": mode, "threads": th, **r})
    top = max(threads)
    targets = engine_targets(timings, ratios, top)
    base_a, base_p = summary(base_apply), summary(base_pulse)
    warnings = [f"{t.mode} ({t.engine}, {t.threads} thread{'s' if t.threads > 1 else ''}): the repeats spread "
                f"{100 * t.spread:.0f} % (max - min over median)"
                for t in timings.values() if len(t.seconds) > 1 and t.spread > SPREAD_WARN]
    work = {"apply": count * block, "pulse": _PULSE_WORK * count, "pulse_train": _PULSE_WORK * count * n_pulses}
    for mode, x in speedup.items():
        if _threaded(work[mode]):  # smaller calls run on the calling thread by design
            pw = parallel_warning(f"{mode} (new engine)", x, max(threads))
            if pw:
                warnings.append(pw)
    if repeats < 5:
        warnings.append(f"only {repeats} repeats: figures are medians of fewer than 5")
    lw = load_warning()
    if lw:
        warnings.append(lw)
    return {
        "config": {"count": count, "levels": n, "samples_per_pulse": samples_per_pulse, "block": block,
                   "blocks": blocks, "repeats": repeats, "threads": list(threads), "rounds_per_repeat": inner,
                   "min_seconds": min_seconds, "baseline_count": baseline_count,
                   "capacity": ActuatorBank(material, 1).capacity, "old_engine": "b60b5c0"},
        "machine": machine(),
        "timings": rows,
        "speedup": speedup,
        "new_over_old": ratios,
        "baseline": {"apply_per_s": base_a["median"], "pulse_per_s": base_p["median"], "threads": 1,
                     "apply_repeats": base_a["repeats"], "pulse_repeats": base_p["repeats"]},
        "ratio_vs_baseline": {"apply": med[("apply", "new", top)] / base_a["median"],
                              "pulse": med[("pulse", "new", top)] / base_p["median"],
                              "pulse_train": med[("pulse_train", "new", top)] / base_p["median"]},
        "state_bytes_per_actuator": ActuatorBank(material, count).state.nbytes_per_actuator,
        "targets": targets,
        "warnings": warnings,
    }


#: issue 14 item 5: pulse-level stepping on 2 threads (actuator-pulses/s), and apply against b60b5c0
PULSE_BAR, PULSE_GOAL, APPLY_BAR = 1e8, 2e8, 1.5


def engine_targets(timings: dict, ratios: list, top: int) -> list:
    """The engine's targets judged on medians: ``pulse`` on ``top`` threads, ``apply`` new over b60b5c0.

    Each entry has ``target``, ``threads``, ``median``, ``min``, ``max``, ``bar``, ``goal`` and
    ``met`` (the median reaches the bar). The rates of ``pulse`` and ``pulse_train`` are both given
    (pulse-level stepping is one pulse per call over all actuators, or a train per call).
    """
    out = []
    for mode in ("pulse", "pulse_train"):
        t = timings[(mode, "new", top)]
        r = t.rates
        out.append({"target": f"{mode} actuator-pulses/s", "threads": top, "median": t.median_rate,
                    "min": float(r.min()), "max": float(r.max()), "bar": PULSE_BAR, "goal": PULSE_GOAL,
                    "met": bool(t.median_rate >= PULSE_BAR)})
    for r in ratios:
        if r["mode"] == "apply":
            out.append({"target": "apply new / b60b5c0", "threads": r["threads"], "median": r["median"],
                        "min": r["min"], "max": r["max"], "bar": APPLY_BAR, "goal": None,
                        "met": bool(r["median"] >= APPLY_BAR)})
    return out


def format_engine(result: dict) -> str:
    """A plain-text table of :func:`bench_engine`'s result (warnings are not included)."""
    c, m = result["config"], result["machine"]
    load = m.get("load_average")
    lines = [f"engine benchmark: {c['count']} actuators, n = {c['levels']} levels, "
             f"{c['samples_per_pulse']} samples/pulse, blocks of {c['block']} samples, {c['repeats']} repeats",
             f"machine: {m['cpu']}, {m['cores']} cores, numba {m['numba']}, {m['date']}"
             + (f", load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}" if load else ""),
             f"engines: new (this tree) and {c['old_engine']} (frozen copy), alternated in every repeat",
             "",
             f"{'mode':<12} {'engine':<8} {'threads':>7} {'median /s':>11} {'min /s':>10} {'max /s':>10}"]
    for t in result["timings"]:
        unit = "samples" if t["mode"] == "apply" else "pulses"
        lines.append(f"{t['mode']:<12} {t['engine']:<8} {t['threads']:>7} {t['median_per_s']:>11.3e} "
                     f"{t['min_per_s']:>10.2e} {t['max_per_s']:>10.2e}  actuator-{unit}")
    lines.append("")
    for r in result["new_over_old"]:
        lines.append(f"new / {c['old_engine']} {r['mode']:<12} {r['threads']} thread{'s' if r['threads'] > 1 else ' '}"
                     f" {r['median']:5.2f}x  ({r['min']:.2f}-{r['max']:.2f}, per-repeat ratios)")
    for mode, s in result["speedup"].items():
        lines.append(f"speedup {mode:<12} {s:5.2f}x  (max threads / 1 thread, medians, new engine)")
    b = result["baseline"]
    lines.append(f"NumPy relay-grid baseline ({c['baseline_count']} actuators, 1 thread): "
                 f"{b['apply_per_s']:.3e} samples/s, {b['pulse_per_s']:.3e} pulses/s (medians)")
    for mode, r in result["ratio_vs_baseline"].items():
        lines.append(f"engine / baseline {mode:<12} {r:10.0f}x")
    lines.append(f"state: {result['state_bytes_per_actuator']:.0f} bytes per actuator")
    lines.append("")
    lines.append("targets (issue 14, item 5; medians, judged only on a quiet host: see the warnings):")
    for t in result.get("targets", []):
        goal = f", goal {t['goal']:.0e}" if t["goal"] else ""
        lines.append(f"  {t['target']:<30} {t['threads']} thread{'s' if t['threads'] > 1 else ' '} "
                     f"{t['median']:10.3g} ({t['min']:.3g}-{t['max']:.3g})  bar {t['bar']:g}{goal}: "
                     + ("met" if t["met"] else "NOT met"))
    return "\n".join(lines)


# -- shaping: the whole control loop against the engine alone --------------------------------
def _run_pulses(mirror, blocks):
    """Every actuator pulse a shaping run made (driver pulses and their crosstalk): ``(slot, channel, amplitude)``.

    ``blocks`` are the run's ``(channel, w)`` records per block of slots; the amplitude a channel felt is its
    own driver's ``w`` plus the crosstalk of the slot's other pulses (``V + V X``), plus with all-to-all
    crosstalk ``c_all`` times the rest of its segment's pulses (every channel of a busy segment is pulsed;
    one whose amplitude sums to exactly 0 is left out, as such a pulse changes no state, unless a driver
    pulsed it: the loop reads it after that pulse).
    """
    import scipy.sparse as sp

    N = mirror.channels
    X = sp.csr_matrix((mirror.xt_val, mirror.xt_idx, mirror.xt_ptr), shape=(N, N))  # row j: the sources
    seg = sp.csr_matrix((np.ones(N), (np.arange(N), mirror.layout.segment_of)), shape=(N, mirror.segments))
    slots, chans, amps = [], [], []
    row0 = 0
    for ch, w in blocks:
        s_idx, d_idx = np.nonzero(ch >= 0)
        V = sp.csr_matrix((w[s_idx, d_idx], (s_idx, ch[s_idx, d_idx])), shape=(ch.shape[0], N))
        A = V + V @ X
        if mirror.c_all != 0.0:
            A = A + mirror.c_all * ((V @ seg) @ seg.T - V)
        A = A.tocoo()
        # a driver pulse whose amplitude sums to exactly 0 (the law's w = 0, no crosstalk) drops out of
        # the sparse sums; the loop still pulses it, so it is put back (it changes no state either way)
        own = s_idx * N + ch[s_idx, d_idx]
        gone = np.setdiff1d(own, A.row.astype(np.int64) * N + A.col)
        slots.append(np.concatenate([A.row, gone // N]) + row0)
        chans.append(np.concatenate([A.col, gone % N]))
        amps.append(np.concatenate([A.data, np.zeros(gone.size)]))
        row0 += ch.shape[0]
    slot, chan, amp = (np.concatenate(x) if x else np.zeros(0) for x in (slots, chans, amps))
    return slot.astype(np.int64), chan.astype(np.int64), amp


def _by_channel(slot, chan, amp, N):
    """The pulses as trains, one per channel in slot order, grouped by length: ``[(channels, W, out)]``.

    ``W`` (len(channels), k) for the channels that got ``k`` pulses; ``out`` is allocated (and touched) here.
    """
    order = np.lexsort((slot, chan))
    chan, amp = chan[order], amp[order]
    counts = np.bincount(chan, minlength=N)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    groups = []
    for k in np.unique(counts[counts > 0]):
        idx = np.flatnonzero(counts == k)
        W = np.ascontiguousarray(amp[start[idx][:, None] + np.arange(k)[None, :]])
        groups.append((idx, W, np.zeros(W.shape)))
    return groups


def _by_slot(slot, chan, amp):
    """The pulses in the loop's order, one engine call per slot: ``[(channels, W, out)]`` with ``W`` (n, 1).

    A closed loop cannot batch a channel's pulses into a train (each amplitude waits for the reading
    after the last pulse), so this is the engine's own cost in the order the run pulses.
    """
    order = np.lexsort((chan, slot))
    slot, chan, amp = slot[order], chan[order], amp[order]
    cuts = np.flatnonzero(np.diff(slot)) + 1
    return [(np.ascontiguousarray(c), np.ascontiguousarray(a).reshape(-1, 1), np.zeros((a.size, 1)))
            for c, a in zip(np.split(chan, cuts), np.split(amp, cuts), strict=True)]


def _same_state(x, y) -> bool:
    """Whether two bank states are equal: every field, the stack and its sums up to each actuator's depth
    (the slots above it are no state: no kernel reads one before writing it)."""
    if not all(np.array_equal(getattr(x, k), getattr(y, k)) for k in ("depth", "last", "drops")):
        return False
    live = np.arange(x.stack.shape[1])[None, :] <= x.depth[:, None]
    return np.array_equal(x.stack[live], y.stack[live]) and np.array_equal(x.psum[live], y.psum[live])


def _replay(reset, calls):
    """Pulse every ``(channels, W, out)`` of ``calls`` in turn on a fresh copy of the bank ``reset``.

    Returns ``(seconds, bank)``: the copy is made before the timing, and nothing is allocated in it.
    """
    fresh = reset.copy()
    t0 = time.perf_counter()
    for idx, W, o in calls:
        fresh._pulse_into(idx, W, o)
    return time.perf_counter() - t0, fresh


def bench_shaping(array: str = "giant-1024", target: str = "remnant=300", seed: int = 0, threads: int | None = None,
                  chunk: int = 256, repeats: int = 5) -> dict:
    """``remnant bench shaping``: a shaping run's wall time against the engine alone on the same pulses.

    The mirror is built once (timed, not counted). Each repeat times one
    shaping run by phase (plan and reset, control loop, result) and then the
    engine-only replay of every pulse of that run (driver pulses and the
    crosstalk pulses they cause, each channel's in order, grouped by pulse
    count) through the engine's pulse kernel. The replay is made fair: it
    starts from a copy of the run's own reset bank (the same state and memory
    layout), its channel lists, amplitudes and outputs are prepared and
    touched before the timing (no allocation or validation inside it), and
    the kernels are warm (an untimed first run and an untimed replay compile
    or load them).
    The same pulses are replayed twice: as trains, one per channel (the engine's
    best case, and the ratio the target is judged on), and slot by slot, one
    call per slot (the order a closed loop must pulse in, since each amplitude
    waits for the reading after the last pulse: the engine's floor for the
    loop). Both replays must end in the same state.
    Figures are medians with min and max over the repeats;
    the ratios are per repeat (run and replay back to back).
    """
    from ..mirror.arrayfile import load_array
    from ..mirror.model import build_mirror
    from ..shaping import plan_run, start_run

    if repeats < 1:
        raise InputError(f"repeats must be at least 1, got {repeats}")
    saved = set_threads(None)
    phases = {k: [] for k in ("plan_s", "loop_s", "result_s", "shaping_s", "engine_only_s", "ratio", "loop_ratio",
                              "engine_slot_order_s", "loop_ratio_slot_order")}
    try:
        set_threads(threads)
        spec = load_array(array)
        t0 = time.perf_counter()
        mirror = build_mirror(spec)
        t_build = time.perf_counter() - t0
        plan, bank = plan_run(mirror, target)  # warm-up, not timed: compile or load every kernel the run uses
        warm = start_run(mirror, plan, bank, seed)
        warm.step(chunk)
        warm.result(0.0)
        del warm, plan, bank
        replay = None
        for _rep in range(repeats):
            t0 = time.perf_counter()
            plan, bank = plan_run(mirror, target)
            t_plan = time.perf_counter() - t0
            reset = bank.copy() if replay is None else None  # not timed: where the replay starts
            t0 = time.perf_counter()
            run = start_run(mirror, plan, bank, seed)
            t_plan += time.perf_counter() - t0
            blocks = [] if replay is None else None
            t0 = time.perf_counter()
            while not run.done and run.state.slot < run.slot_limit:
                block, _ = run.step(chunk)
                if block.slot.size == 0:
                    break
                if blocks is not None:
                    blocks.append((block.channel, block.w))
            t_loop = time.perf_counter() - t0
            t0 = time.perf_counter()
            result = run.result(0.0)
            t_result = time.perf_counter() - t0
            if replay is None:
                slot, chan, amp = _run_pulses(mirror, blocks)
                del blocks
                n_pulses = int(amp.size)
                # outputs allocated and touched here, before any timing
                groups, per_slot = _by_channel(slot, chan, amp, mirror.channels), _by_slot(slot, chan, amp)
                del slot, chan, amp
                replay = (reset, groups, per_slot)
                # untimed: compiles or loads the kernel for these argument types; both orders must end equal
                _, a = _replay(reset, groups)
                _, b = _replay(reset, per_slot)
                if not _same_state(a.state, b.state):
                    raise RuntimeError("the replay by channel and the replay by slot end in different states")
                del a, b
                first = result
            elif (result.slots, result.pulses) != (first.slots, first.pulses):
                raise RuntimeError("shaping runs of the same seed differ between repeats")
            reset, groups, per_slot = replay
            t_engine = _replay(reset, groups)[0]
            t_slots = _replay(reset, per_slot)[0]
            shaping = t_plan + t_loop + t_result
            for k, v in (("plan_s", t_plan), ("loop_s", t_loop), ("result_s", t_result), ("shaping_s", shaping),
                         ("engine_only_s", t_engine), ("ratio", shaping / t_engine if t_engine > 0 else np.inf),
                         ("loop_ratio", t_loop / t_engine if t_engine > 0 else np.inf),
                         ("engine_slot_order_s", t_slots),
                         ("loop_ratio_slot_order", t_loop / t_slots if t_slots > 0 else np.inf)):
                phases[k].append(v)
        th = set_threads(None)
        # the replay once more on one thread (not in the ratios): its speedup shows that it ran in parallel
        t_one = None
        if th > 1:
            set_threads(1)
            t_one = _replay(reset, groups)[0]
            set_threads(th)
    finally:
        set_threads(saved)
    stats = {k: summary(v) for k, v in phases.items()}
    warnings = [f"{k}: the repeats spread {100 * spread_of(st):.0f} % (max - min over median)"
                for k, st in stats.items() if repeats > 1 and spread_of(st) > SPREAD_WARN]
    replay_speedup = None
    if t_one is not None and stats["engine_only_s"]["median"] > 0:
        replay_speedup = t_one / stats["engine_only_s"]["median"]
        big = sum(W.size for _, W, _ in groups if _threaded(_PULSE_WORK * W.size))  # pulses in calls on threads
        pw = parallel_warning("the engine-only replay", replay_speedup, th) if 2 * big >= n_pulses else None
        if pw:
            warnings.append(pw)
    if repeats < 5:
        warnings.append(f"only {repeats} repeats: figures are medians of fewer than 5")
    lw = load_warning()
    if lw:
        warnings.append(lw)
    return {"config": {"array": spec.name, "target": target, "seed": seed, "channels": mirror.channels,
                       "drivers": mirror.drivers, "segments": mirror.segments, "threads": th, "chunk": chunk,
                       "repeats": repeats},
            "machine": machine(),
            "slots": first.slots, "driver_pulses": first.pulses, "actuator_pulses": n_pulses,
            "converged": first.converged, "build_s": t_build,
            **{k: stats[k]["median"] for k in phases}, "stats": stats, "target_ratio": 3.0,
            "engine_only_1thread_s": t_one, "replay_speedup": replay_speedup,
            "warnings": warnings}


def format_shaping(r: dict) -> str:
    c, m, st = r["config"], r["machine"], r["stats"]

    def f(k, unit=" s"):
        return f"{st[k]['median']:.2f}{unit} ({st[k]['min']:.2f}-{st[k]['max']:.2f})"

    load = m.get("load_average")
    return "\n".join([
        f"shaping benchmark: {c['array']} ({c['channels']} channels, {c['drivers']} drivers, {c['segments']} "
        f"segments), target {c['target']}, {c['threads']} threads, {c['repeats']} repeats (median (min-max))",
        f"machine: {m['cpu']}, {m['cores']} cores, numba {m['numba']}, {m['date']}"
        + (f", load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}" if load else ""),
        f"{r['slots']} slots, {r['driver_pulses']} driver pulses, {r['actuator_pulses']} actuator pulses "
        f"(with crosstalk); converged: {r['converged']}",
        f"mirror build (pixels, influence) {r['build_s']:.2f} s  (once, not counted)",
        f"shaping: plan + reset {f('plan_s')}, control loop {f('loop_s')}, result {f('result_s')}",
        f"         total {f('shaping_s')}",
        f"engine only, the same pulses (warm pulse kernel, the run's reset state, no allocation): {f('engine_only_s')}"
        + (f"; on 1 thread {r['engine_only_1thread_s']:.2f} s ({r['replay_speedup']:.2f}x)"
           if r.get("replay_speedup") is not None else ""),
        f"shaping / engine-only: {f('ratio', 'x')}; loop alone {f('loop_ratio', 'x')}; target <= "
        f"{r['target_ratio']:.0f}x",
        f"engine only, slot by slot (the loop's order, one call per slot): {f('engine_slot_order_s')}; "
        f"loop / that {f('loop_ratio_slot_order', 'x')}"])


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
    from ..mirror.model import build_mirror
    from ..shaping import plan_run, start_run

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
def _warmup_spec(spec):
    """A two-segment copy of a segmented ``spec`` (the same kernels and dtypes, a fraction of the work)."""
    from dataclasses import replace as _replace

    sx, sy = spec.geometry["segments"]
    if sx * sy <= 2:
        return spec
    return _replace(spec, name=f"{spec.name}-warmup", geometry={**spec.geometry, "segments": [2, 1]})


def _dask_phases(tm: dict) -> dict:
    setup, runs = tm.get("task_setup_s") or [0.0], tm.get("task_run_s") or [0.0]
    prep = tm.get("task_prepare_s") or [0.0]
    return {"build_s": tm.get("build_s"), "plan_s": tm.get("plan_run_s"), "loop_s": tm.get("tasks_s"),
            "assemble_s": tm.get("assemble_s"), "task_prepare_s": float(np.max(prep)),
            "task_setup_s": float(np.max(setup)), "task_run_s": float(np.max(runs))}


def bench_dask(array: str = "giant-1024", target: str = "Z4=60", workers: int = 2, seed: int = 0,
               repeats: int = 5) -> dict:
    """``remnant bench dask``: the same segmented shaping run threaded (all cores) and on ``local:N``.

    The cluster is started once (timed apart, not counted). An untimed
    warm-up runs a two-segment copy of the array both ways, so that the
    client and every worker have compiled or loaded the kernels. Then each
    repeat runs the whole array once threaded (:func:`remnant.shaping.shape`,
    ``min(cores, threads)`` numba threads) and once on Dask
    (:func:`~remnant.scale.distributed.shape_dask`), alternating which goes
    first; both walls include the mirror build and the planning. Every repeat
    checks that the two results are bit-equal (remnant, pulse count, status,
    slots). Figures are medians (min-max) over the repeats; the ratio
    ``dask / threaded`` is per repeat. The default target is the issue's bar
    (``Z4=60``: planning included; ``remnant=300`` skips the planning).
    """
    from ..mirror.arrayfile import load_array
    from ..shaping import shape
    from .distributed import dask_client, shape_dask

    if repeats < 1:
        raise InputError(f"repeats must be at least 1, got {repeats}")
    spec = load_array(array)
    cores = os.cpu_count() or 1
    saved = set_threads(None)
    n_threads = min(cores, saved)
    keys = ("threaded_s", "dask_s", "ratio", "threaded_build_s", "threaded_plan_s", "threaded_loop_s",
            "dask_build_s", "dask_plan_s", "dask_loop_s", "dask_assemble_s", "dask_task_prepare_s",
            "dask_task_setup_s", "dask_task_run_s")
    rep = {k: [] for k in keys}
    equal_all, order = [], []

    def threaded(sp):
        set_threads(n_threads)
        try:
            t0 = time.perf_counter()
            res = shape(sp, target, seed=seed)
            return res, time.perf_counter() - t0
        finally:
            set_threads(saved)

    def on_dask(sp, client):
        tm: dict = {}
        t0 = time.perf_counter()
        res = shape_dask(sp, target, seed, client=client, timings=tm)
        return res, time.perf_counter() - t0, tm

    t0 = time.perf_counter()
    with dask_client(f"local:{workers}") as client:
        t_cluster = time.perf_counter() - t0
        t0 = time.perf_counter()
        warm = _warmup_spec(spec)
        threaded(warm)
        on_dask(warm, client)
        t_warm = time.perf_counter() - t0
        tm = {}
        for i in range(repeats):
            first = "threaded" if i % 2 == 0 else "dask"
            order.append(first)
            if first == "threaded":
                ref, t_thr = threaded(spec)
                res, t_dask, tm = on_dask(spec, client)
            else:
                res, t_dask, tm = on_dask(spec, client)
                ref, t_thr = threaded(spec)
            equal_all.append(bool(np.array_equal(ref.remnant, res.remnant)
                                  and np.array_equal(ref.pulse_count, res.pulse_count)
                                  and np.array_equal(ref.status, res.status) and ref.slots == res.slots))
            ph = _dask_phases(tm)
            for k, v in (("threaded_s", t_thr), ("dask_s", t_dask), ("ratio", t_dask / t_thr),
                         ("threaded_build_s", ref.build_s), ("threaded_plan_s", ref.plan_s),
                         ("threaded_loop_s", ref.loop_s)):
                rep[k].append(v)
            for k, v in ph.items():
                rep[f"dask_{k}"].append(v)
    stats = {k: summary(v) for k, v in rep.items()}
    warnings = [f"{k}: the repeats spread {100 * spread_of(stats[k]):.0f} % (max - min over median)"
                for k in ("threaded_s", "dask_s", "ratio") if repeats > 1 and spread_of(stats[k]) > SPREAD_WARN]
    if repeats < 5:
        warnings.append(f"only {repeats} repeats: figures are medians of fewer than 5")
    lw = load_warning()
    if lw:
        warnings.append(lw)
    if not all(equal_all):
        warnings.append(f"the Dask result differs from the threaded one in repeats "
                        f"{[i for i, e in enumerate(equal_all) if not e]}")
    ratios = np.asarray(rep["ratio"])
    return {"config": {"array": spec.name, "channels": ref.channels, "target": target, "workers": workers,
                       "threads_threaded": n_threads, "tasks": tm.get("tasks"),
                       "segments_per_task": tm.get("segments_per_task"), "repeats": repeats, "seed": seed,
                       "first": order, "warmup_array": warm.name},
            "machine": machine(), "threaded_s": stats["threaded_s"]["median"], "dask_s": stats["dask_s"]["median"],
            "ratio": stats["ratio"]["median"], "cluster_start_s": t_cluster, "warmup_s": t_warm,
            "target_ratio": 1.3, "repeats_within_target": int(np.count_nonzero(ratios <= 1.3)),
            "bit_equal": bool(all(equal_all)), "bit_equal_repeats": equal_all,
            "stats": stats, "warnings": warnings,
            # the last repeat's Dask phases, as this benchmark reported them before it repeated
            "dask_phases": {"plan_s": tm.get("plan_s"), "tasks_s": tm.get("tasks_s"),
                            "assemble_s": tm.get("assemble_s"), "task_setup_s": tm.get("task_setup_s"),
                            "task_run_s": tm.get("task_run_s")}}


def format_dask(r: dict) -> str:
    c, m, st = r["config"], r["machine"], r["stats"]

    def f(k, unit=" s"):
        return f"{st[k]['median']:.2f}{unit} ({st[k]['min']:.2f}-{st[k]['max']:.2f})"

    load = m.get("load_average")
    return "\n".join([
        f"dask benchmark: {c['array']} ({c['channels']} channels), target {c['target']}, {c['repeats']} repeats "
        "(median (min-max); threaded and Dask alternate which runs first)",
        f"machine: {m['cpu']}, {m['cores']} cores, numba {m['numba']}, {m['date']}"
        + (f", load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}" if load else ""),
        f"cluster start {r['cluster_start_s']:.2f} s, warm-up ({c['warmup_array']}, both ways) "
        f"{r['warmup_s']:.2f} s: not counted",
        f"threaded ({c['threads_threaded']} numba threads, one process): {f('threaded_s')}",
        f"  build {f('threaded_build_s')}, plan {f('threaded_plan_s')}, loop {f('threaded_loop_s')}",
        f"dask local:{c['workers']} ({c['tasks']} tasks of {c['segments_per_task']} segments): {f('dask_s')}",
        f"  build {f('dask_build_s')}, plan (as tasks) {f('dask_plan_s')}, tasks {f('dask_loop_s')}, "
        f"assemble {f('dask_assemble_s')}",
        f"  slowest task: its part of the mirror and bank {f('dask_task_prepare_s')}, set-up in all "
        f"{f('dask_task_setup_s')}, loop {f('dask_task_run_s')}",
        f"dask / threaded: {f('ratio', 'x')}, {r['repeats_within_target']} of {c['repeats']} repeats within "
        f"{r['target_ratio']}x (target <= {r['target_ratio']}x); "
        f"bit-equal in every repeat: {r['bit_equal']}"])
