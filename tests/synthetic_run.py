"""A small fabricated mirror-shaping run, so observer tests do not depend on the scheduler.

``synthetic_run()`` returns a :class:`SyntheticRun` holding every event a run would send:
N = 30 channels on a hexagon-ish grid, D = 3 drivers, a few hundred slots. Remnants decay
geometrically toward their targets whenever their channel is pulsed, so the numbers look like a
converging run (RMS falls, converged count rises) and are fully deterministic for a seed.
``play(observer, run)`` sends the events in protocol order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from remnant.io.observers import RunInfo, RunSummary, SlotBlock, Snapshot, Traces

ARRAY_TOML = """name = "synthetic-30"
pitch_mm = 1.0
channels = 30
drivers = 3
"""


@dataclass
class SyntheticRun:
    info: RunInfo
    blocks: list
    snapshots: list
    traces: Traces
    summary: RunSummary
    all_slots: dict = field(default_factory=dict)  # the concatenated per-slot arrays

    @property
    def n_slots(self) -> int:
        return len(self.all_slots["slot"])


def synthetic_run(n: int = 30, d: int = 3, slots: int = 300, block: int = 37, snapshot_every: int = 100,
                  seed: int = 0, h: int = 12, w: int = 16, cap: int = 8, first_slot: int = 0,
                  status: str = "complete") -> SyntheticRun:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    pos = np.stack([gx.ravel() + 0.5 * (gy.ravel() % 2), gy.ravel() * 0.866], axis=1)[:n].astype(float)
    pos -= pos.mean(axis=0)
    driver_of = np.arange(n) % d
    segment_of = (np.arange(n) * 2) // n
    target = rng.uniform(50, 250, n)
    reachable = np.stack([np.full(n, -300.0), np.full(n, 300.0)], axis=1)
    px = np.linspace(pos[:, 0].min() - 0.5, pos[:, 0].max() + 0.5, w)
    py = np.linspace(pos[:, 1].min() - 0.5, pos[:, 1].max() + 0.5, h)
    X, Y = np.meshgrid(px, py)
    r = np.hypot(X, Y)
    mask = r <= 0.9 * r.max()
    sigma = 0.8

    def surface_of(rem):
        k = np.exp(-((X[..., None] - pos[:, 0]) ** 2 + (Y[..., None] - pos[:, 1]) ** 2) / (2 * sigma**2))
        s = k @ rem / 3.0
        return np.where(mask, s, np.nan)

    target_surface = surface_of(target)
    info = RunInfo(array_name="synthetic-30", array_toml=ARRAY_TOML,
                   scenario={"target": {"kind": "zernike", "noll": [4], "rms_nm": 80.0}, "rule": "fixed",
                             "policy": "round-robin", "lambda": 0.28, "tol_nm": 1.0, "max_pulses": 50},
                   seed=seed, channels=n, drivers=d, tau_s=1e-3, positions_mm=pos, driver_of=driver_of,
                   segment_of=segment_of, target_remnant=target, reachable=reachable, pixel_x_mm=px,
                   pixel_y_mm=py, aperture_mask=mask, target_surface=target_surface,
                   traced_channels=np.array([0, 7, 19]), versions={"remnant": "0.1.0", "numpy": np.__version__})

    rem = np.zeros(n)
    pulses = np.zeros(n, dtype=np.int64)
    rows = {k: [] for k in ("slot", "channel", "w", "measured", "true", "error", "rms_error",
                            "max_abs_error", "converged")}
    snaps = []
    members = [np.flatnonzero(driver_of == j) for j in range(d)]
    for s in range(first_slot, first_slot + slots):
        ch = np.full(d, -1, dtype=np.int64)
        wv = np.full(d, np.nan)
        meas = np.full(d, np.nan)
        tru = np.full(d, np.nan)
        err = np.full(d, np.nan)
        for j in range(d):
            if (s + j) % 7 == 6:  # some idle slots
                continue
            c = members[j][s % len(members[j])]
            wv[j] = 500.0 * (target[c] - rem[c]) / 250.0
            rem[c] += 0.4 * (target[c] - rem[c])
            pulses[c] += 1
            ch[j], tru[j] = c, rem[c]
            meas[j] = rem[c] + 0.05 * rng.standard_normal()
            err[j] = meas[j] - target[c]
        e = rem - target
        for k, v in (("slot", s), ("channel", ch), ("w", wv), ("measured", meas), ("true", tru), ("error", err),
                     ("rms_error", np.sqrt(np.mean(e**2))), ("max_abs_error", np.abs(e).max()),
                     ("converged", int(np.count_nonzero(np.abs(e) <= 1.0)))):
            rows[k].append(v)
        if (s - first_slot + 1) % snapshot_every == 0 or s == first_slot + slots - 1:
            snaps.append(Snapshot(slot=s, remnant=rem.copy(), surface=surface_of(rem)))
    all_slots = {k: np.asarray(v) for k, v in rows.items()}
    all_slots["slot"] = all_slots["slot"].astype(np.int64)
    all_slots["converged"] = all_slots["converged"].astype(np.int64)
    blocks = [SlotBlock(**{k: v[a:a + block] for k, v in all_slots.items()}) for a in range(0, slots, block)]

    t = np.linspace(0, slots * info.tau_s, 400)
    u = np.stack([300 * np.abs(np.sin(2 * np.pi * t / info.tau_s / 10 + c)) for c in info.traced_channels])
    y = np.stack([target[c] * (1 - np.exp(-t / (0.3 * slots * info.tau_s))) for c in info.traced_channels])
    traces = Traces(channels=info.traced_channels, t_s=t, u=u, y=y)

    e = rem - target
    stack = rng.uniform(-1400, 1400, (n, cap))
    summary = RunSummary(status=status, reason="" if status == "complete" else "max_pulses reached",
                         converged=bool(np.all(np.abs(e) <= 1.0)), slots=slots, pulses=int(pulses.sum()),
                         mirror_time_s=slots * info.tau_s, target_rms_nm=float(np.sqrt(np.mean(target**2))),
                         residual_rms_nm=float(np.sqrt(np.mean(e**2))), residual_pv_nm=float(np.ptp(e)),
                         max_abs_error_nm=float(np.abs(e).max()), energy_j=1.5e-3, wall_s=0.25, reentries=2,
                         unreachable=0, final_remnant=rem.copy(), error=e, pulse_count=pulses,
                         converged_flag=np.abs(e) <= 1.0,
                         engine_state={"stack": stack, "psum": np.cumsum(stack, axis=1),
                                       "depth": rng.integers(0, cap, n).astype(np.int64),
                                       "last": rng.uniform(-100, 100, n),
                                       "drops": np.zeros(n, dtype=np.int64)},
                         controller_state={"w_next": rng.uniform(-50, 50, n), "w_prev": rng.uniform(-50, 50, n),
                                           "g_prev": rng.uniform(0.5, 1.5, n)})
    return SyntheticRun(info=info, blocks=blocks, snapshots=snaps, traces=traces, summary=summary,
                        all_slots=all_slots)


def play(observer, run: SyntheticRun, finish: bool = True, close: bool = True, stop_after_blocks=None) -> None:
    """Send the run's events to ``observer`` in protocol order (snapshots after the block holding them)."""
    observer.start(run.info)
    snaps = list(run.snapshots)
    for i, b in enumerate(run.blocks):
        if stop_after_blocks is not None and i >= stop_after_blocks:
            break
        observer.slots(b)
        while snaps and snaps[0].slot <= int(b.slot[-1]):
            observer.snapshot(snaps.pop(0))
    if finish:
        observer.traces(run.traces)
        observer.finish(run.summary)
    if close:
        observer.close()
