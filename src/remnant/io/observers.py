"""The event protocol between a mirror-shaping run and its observers.

A run sends, in this order::

    start(RunInfo)                      once
    slots(SlotBlock) / snapshot(Snapshot) / traces(Traces)   interleaved, many times
    finish(RunSummary)                  once, at the end (also for a failed run)
    close()                             always (also after an exception)

and, when it dies from an exception, ``fail(reason)`` before ``close()``.
Events are plain frozen dataclasses of NumPy arrays, so they pickle and can be
built by tests without the scheduler. Observers never change them.

:class:`Broadcast` forwards the events to several observers. An observer with
``critical = False`` (the viewer) is dropped with a warning when it raises; a
critical one (the recorder, and any observer that says nothing) propagates the
exception to the run.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..declare import array_fields
from ..errors import InputError
from ..preisach.bank import BankState

__all__ = ["RunInfo", "SlotBlock", "Snapshot", "Traces", "RunSummary", "Observer", "NullObserver",
           "CollectingObserver", "Broadcast", "ENGINE_STATE_FIELDS", "SLOT_FIELDS_2D", "SLOT_FIELDS_1D",
           "SLOT_FIELDS_TRUE"]

#: The arrays of an engine state, as ``remnant.preisach.bank.BankState`` declares them.
ENGINE_STATE_FIELDS = tuple(array_fields(BankState))
#: Per-slot arrays of shape (S, D), and of shape (S,), in a :class:`SlotBlock`.
SLOT_FIELDS_2D = ("channel", "w", "measured", "true", "error")
SLOT_FIELDS_1D = ("rms_error", "max_abs_error", "converged")
#: Per-slot arrays (S,) that only a wavefront-sensor run has: the true errors beside the estimated ones.
SLOT_FIELDS_TRUE = ("true_rms_error", "true_max_abs_error")


@dataclass(frozen=True)
class RunInfo:
    """Everything known before the first slot. Sent once, by ``start``.

    Attributes
    ----------
    array_name, array_toml : str
        Name of the actuator array and the full text of its TOML file.
    scenario : dict
        JSON-able description of the run: target spec, rule, policy, lambda, tol, max_pulses, ...
    seed : int
    channels, drivers : int
        ``N`` actuators (channels) and ``D`` drivers (pulses per slot at most).
    tau_s : float
        Duration of one slot (one pulse) in seconds.
    positions_mm : (N, 2) float; driver_of, segment_of : (N,) int
    target_remnant : (N,) nm; reachable : (N, 2) nm, ``[gamma_min, gamma_max]`` per channel
    pixel_x_mm : (W,); pixel_y_mm : (H,); aperture_mask : (H, W) bool
    target_surface : (H, W) nm, NaN outside the aperture
    traced_channels : (C,) int
    versions : dict, package -> version string
    """

    array_name: str
    array_toml: str
    scenario: dict
    seed: int
    channels: int
    drivers: int
    tau_s: float
    positions_mm: np.ndarray
    driver_of: np.ndarray
    segment_of: np.ndarray
    target_remnant: np.ndarray
    reachable: np.ndarray
    pixel_x_mm: np.ndarray
    pixel_y_mm: np.ndarray
    aperture_mask: np.ndarray
    target_surface: np.ndarray
    traced_channels: np.ndarray
    versions: dict = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose shape does not fit N, D, H, W."""
        n, d = int(self.channels), int(self.drivers)
        if n < 1 or d < 1:
            raise InputError(f"RunInfo needs channels >= 1 and drivers >= 1, got {n} and {d}")
        h, w = len(self.pixel_y_mm), len(self.pixel_x_mm)
        want = {"positions_mm": (n, 2), "driver_of": (n,), "segment_of": (n,), "target_remnant": (n,),
                "reachable": (n, 2), "aperture_mask": (h, w), "target_surface": (h, w)}
        for name, shape in want.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise InputError(f"RunInfo.{name} has shape {got}, expected {shape}")
        if np.ndim(self.traced_channels) != 1:
            raise InputError("RunInfo.traced_channels must be 1-D")


@dataclass(frozen=True)
class SlotBlock:
    """Consecutive slots, sent every few thousand slots (never one slot at a time).

    ``channel[s, d]`` is the channel driver ``d`` pulsed in slot ``slot[s]``, or -1 if it idled;
    ``w``, ``measured``, ``true`` and ``error`` (measured - target, nm) belong to that pulse.
    ``rms_error``, ``max_abs_error`` and ``converged`` (channels within tolerance) describe
    all channels after the slot, as the sensor reports them. With the wavefront sensor, whose
    errors are estimates, ``true_rms_error`` and ``true_max_abs_error`` (S,) give the true ones
    beside them (true remnant - target over all channels); None with the remnant sensor.
    """

    slot: np.ndarray
    channel: np.ndarray
    w: np.ndarray
    measured: np.ndarray
    true: np.ndarray
    error: np.ndarray
    rms_error: np.ndarray
    max_abs_error: np.ndarray
    converged: np.ndarray
    true_rms_error: np.ndarray | None = None
    true_max_abs_error: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.shape(self.slot)[0])

    def validate(self, drivers: int) -> None:
        s = len(self)
        for name in SLOT_FIELDS_2D:
            if np.shape(getattr(self, name)) != (s, drivers):
                raise InputError(f"SlotBlock.{name} has shape {np.shape(getattr(self, name))}, "
                                 f"expected {(s, drivers)}")
        for name in SLOT_FIELDS_1D + SLOT_FIELDS_TRUE:
            if getattr(self, name, None) is None and name in SLOT_FIELDS_TRUE:
                continue
            if np.shape(getattr(self, name)) != (s,):
                raise InputError(f"SlotBlock.{name} has shape {np.shape(getattr(self, name))}, expected {(s,)}")
        if s > 1 and np.any(np.diff(self.slot) != 1):
            raise InputError("SlotBlock.slot must be consecutive slot indices")


@dataclass(frozen=True)
class Snapshot:
    """The mirror every K slots and at the end: true remnants (N,) and the surface (H, W) nm."""

    slot: int
    remnant: np.ndarray
    surface: np.ndarray


@dataclass(frozen=True)
class Traces:
    """Sampled input ``u`` (V) and output ``y`` (nm) of the traced channels, shape (C, T)."""

    channels: np.ndarray
    t_s: np.ndarray
    u: np.ndarray
    y: np.ndarray

    def validate(self) -> None:
        c, t = len(self.channels), len(self.t_s)
        for name in ("u", "y"):
            if np.shape(getattr(self, name)) != (c, t):
                raise InputError(f"Traces.{name} has shape {np.shape(getattr(self, name))}, expected {(c, t)}")


@dataclass(frozen=True)
class RunSummary:
    """The end of a run, complete or failed, with the final state needed to continue it."""

    status: str  # "complete" | "failed"
    reason: str
    converged: bool
    slots: int
    pulses: int
    mirror_time_s: float
    target_rms_nm: float
    residual_rms_nm: float
    residual_pv_nm: float
    max_abs_error_nm: float
    energy_j: float
    wall_s: float
    reentries: int
    unreachable: int
    final_remnant: np.ndarray
    error: np.ndarray
    pulse_count: np.ndarray
    converged_flag: np.ndarray
    engine_state: dict = field(default_factory=dict)
    controller_state: dict = field(default_factory=dict)
    energy_reset_j: float = 0.0
    energy_pulses_j: float = 0.0
    energy_crosstalk_j: float = 0.0
    #: per driver (D,) arrays ``energy_reset_j``, ``energy_pulses_j``, ``energy_crosstalk_j`` (or empty)
    energy_by_driver: dict = field(default_factory=dict)

    SCALARS = ("status", "reason", "converged", "slots", "pulses", "mirror_time_s", "target_rms_nm",
               "residual_rms_nm", "residual_pv_nm", "max_abs_error_nm", "energy_j", "wall_s",
               "reentries", "unreachable", "energy_reset_j", "energy_pulses_j", "energy_crosstalk_j")

    @classmethod
    def of(cls, result, engine_state: dict | None = None, controller_state: dict | None = None) -> RunSummary:
        """The summary of a complete run from its result (a :class:`remnant.shaping.ShapingResult`).

        The one builder, for threaded and segmented runs alike; ``engine_state`` and
        ``controller_state`` are the final state arrays when the recorder is to write them (a
        segmented run's parts write their own).
        """
        return cls(status="complete", reason="", converged=result.converged, slots=result.slots,
                   pulses=result.pulses, mirror_time_s=result.mirror_time_s, target_rms_nm=result.target_rms_nm,
                   residual_rms_nm=result.residual_rms_nm, residual_pv_nm=result.residual_pv_nm,
                   max_abs_error_nm=result.max_abs_error_nm, energy_j=result.energy_j, wall_s=result.wall_s,
                   reentries=result.reentries, unreachable=result.unreachable, final_remnant=result.remnant,
                   error=result.error, pulse_count=result.pulse_count, converged_flag=result.status == 1,
                   engine_state=dict(engine_state or {}), controller_state=dict(controller_state or {}),
                   energy_reset_j=result.energy_reset_j, energy_pulses_j=result.energy_pulses_j,
                   energy_crosstalk_j=result.energy_crosstalk_j, energy_by_driver=dict(result.energy_by_driver))

    def scalars(self) -> dict:
        """The JSON-able scalar part (no arrays)."""
        out = {}
        for k in self.SCALARS:
            v = getattr(self, k)
            if isinstance(v, (bool, np.bool_)):
                v = bool(v)
            elif isinstance(v, (int, np.integer)):
                v = int(v)
            elif isinstance(v, (float, np.floating)):
                v = float(v)
            out[k] = v
        return out


@runtime_checkable
class Observer(Protocol):
    """What a run calls. ``fail(reason)`` is optional (see :class:`Broadcast`)."""

    def start(self, info: RunInfo) -> None: ...
    def slots(self, block: SlotBlock) -> None: ...
    def snapshot(self, snap: Snapshot) -> None: ...
    def traces(self, tr: Traces) -> None: ...
    def finish(self, summary: RunSummary) -> None: ...
    def close(self) -> None: ...


class NullObserver:
    """Does nothing; subclass it and override what you need. Usable as a context manager."""

    critical = True

    def start(self, info: RunInfo) -> None:
        pass

    def slots(self, block: SlotBlock) -> None:
        pass

    def snapshot(self, snap: Snapshot) -> None:
        pass

    def traces(self, tr: Traces) -> None:
        pass

    def finish(self, summary: RunSummary) -> None:
        pass

    def fail(self, reason: str) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc is not None:
                self.fail(f"{exc_type.__name__}: {exc}")
        finally:
            self.close()
        return False


class CollectingObserver(NullObserver):
    """Keeps every event in memory (for tests and notebooks)."""

    def __init__(self):
        self.info = None
        self.blocks: list = []
        self.snapshots: list = []
        self.trace_list: list = []
        self.summary = None
        self.failed = None
        self.closed = False

    def start(self, info):
        self.info = info

    def slots(self, block):
        self.blocks.append(block)

    def snapshot(self, snap):
        self.snapshots.append(snap)

    def traces(self, tr):
        self.trace_list.append(tr)

    def finish(self, summary):
        self.summary = summary

    def fail(self, reason):
        self.failed = reason

    def close(self):
        self.closed = True


class Broadcast(NullObserver):
    """Forwards every event to several observers, in order.

    An observer whose ``critical`` attribute is False (:class:`~remnant.io.viewer.RerunViewer`)
    must never kill the run: when one of its methods raises, Broadcast warns
    (``warnings.warn``, RuntimeWarning), closes it quietly and stops sending to it.
    Any other observer's exception (the recorder's) propagates.

    Use it as a context manager: an exception inside the block calls ``fail`` on
    every observer (the store then reads ``failed``), and ``close`` always runs::

        with Broadcast([ZarrRecorder("run.zarr"), RerunViewer(rrd="run.rrd")]) as obs:
            obs.start(info); ...; obs.finish(summary)
    """

    critical = True

    def __init__(self, observers: Iterable = ()):
        self.observers = [o for o in observers if o is not None]

    def _call(self, method: str, *args) -> None:
        first_error = None
        for obs in list(self.observers):
            fn = getattr(obs, method, None)
            if fn is None:
                continue
            try:
                fn(*args)
            except Exception as exc:
                if getattr(obs, "critical", True):
                    if method in ("close", "fail"):  # still close/fail the others, raise after
                        first_error = first_error or exc
                        continue
                    raise
                self._drop(obs, method, exc)
        if first_error is not None:
            raise first_error

    def _drop(self, obs, method: str, exc: Exception) -> None:
        warnings.warn(f"{type(obs).__name__}.{method} failed ({type(exc).__name__}: {exc}); "
                      f"the run goes on without it", RuntimeWarning, stacklevel=3)
        self.observers.remove(obs)
        if method != "close":
            try:
                obs.close()
            except Exception:
                pass

    def start(self, info):
        self._call("start", info)

    def slots(self, block):
        self._call("slots", block)

    def snapshot(self, snap):
        self._call("snapshot", snap)

    def traces(self, tr):
        self._call("traces", tr)

    def finish(self, summary):
        self._call("finish", summary)

    def fail(self, reason):
        self._call("fail", reason)

    def close(self):
        self._call("close")
