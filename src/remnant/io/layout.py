"""The run store's arrays, declared once: name, dtype, dims, units and CF ``long_name``.

Shared by the writer (:mod:`.record`, also the segmented one) and the reader (:mod:`.reader`).
Every array of the root group is a field of :class:`RunStoreLayout` (made with
:func:`remnant.declare.array_field`); the groups ``engine_state/`` and ``controller_state/`` take
theirs from :class:`~remnant.preisach.bank.BankState` and
:class:`~remnant.control.scheduler.SchedulerState`. Each array carries the attributes ``units``
and ``long_name`` (:func:`cf_attrs`): ``units`` is ``"1"`` for every dimensionless quantity
(counts, indices and flags as well, the CF rule), ``long_name`` is the declaration's ``doc``.

The per-slot arrays over ``(slot, driver)`` belong to the pulse each driver gave in that slot, and
their names start with ``driver_`` (``driver_w``, ``driver_measured``, ``driver_true``,
``driver_error``); ``pulsed_channel`` says which channel it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..declare import FieldSpec, array_field, array_fields

__all__ = ["FORMAT", "FORMAT_VERSION", "RunStoreLayout", "STORE_FIELDS", "SLOT_2D", "SLOT_1D", "SLOT_1D_TRUE",
           "FINAL", "DRIVER_FINAL", "cf_attrs", "slot_1d"]

FORMAT = "remnant-run"
#: 2: the per-pulse arrays are named ``driver_*``, every array has units and long_name, ``snapshot`` and the
#: per-driver energy arrays exist (1: ``w``, ``measured``, ``true``, ``error``)
FORMAT_VERSION = 2

_SD, _S, _C, _D = ("slot", "driver"), ("slot",), ("channel",), ("driver",)


@dataclass
class RunStoreLayout:
    """Every array of a run store's root group (see :mod:`remnant.io.record` for when each is written)."""

    # coordinates
    slot: np.ndarray = array_field("int64", _S, "1", "slot index")
    channel: np.ndarray = array_field("int64", _C, "1", "channel index")
    driver: np.ndarray = array_field("int64", _D, "1", "driver index")
    snapshot: np.ndarray = array_field("int64", ("snapshot",), "1", "snapshot index")
    x: np.ndarray = array_field("float64", ("x",), "mm", "pixel x position on the mirror")
    y: np.ndarray = array_field("float64", ("y",), "mm", "pixel y position on the mirror")
    trace_channel: np.ndarray = array_field("int64", ("trace_channel",), "1", "traced channel index")
    time: np.ndarray = array_field("float64", ("time",), "s", "time since the first slot")
    # per slot and driver: the pulse each driver gave
    pulsed_channel: np.ndarray = array_field("int64", _SD, "1", "channel pulsed by the driver (-1: idle)")
    driver_w: np.ndarray = array_field("float64", _SD, "V", "pulse amplitude w of the driver")
    driver_measured: np.ndarray = array_field("float64", _SD, "nm", "measured remnant of the driver's pulsed channel")
    driver_true: np.ndarray = array_field("float64", _SD, "nm", "true remnant of the driver's pulsed channel")
    driver_error: np.ndarray = array_field("float64", _SD, "nm",
                                           "remnant error e (measured - target) of the driver's pulsed channel")
    # per slot, over all channels
    rms_error: np.ndarray = array_field("float64", _S, "nm", "RMS remnant error over all channels")
    max_abs_error: np.ndarray = array_field("float64", _S, "nm", "largest absolute remnant error")
    converged: np.ndarray = array_field("int64", _S, "1", "number of channels within tolerance")
    # per slot, a wavefront-sensor run only: the true errors beside the estimated rms_error and max_abs_error
    true_rms_error: np.ndarray = array_field("float64", _S, "nm", "true RMS remnant error over all channels")
    true_max_abs_error: np.ndarray = array_field("float64", _S, "nm", "largest true absolute remnant error")
    # per channel, known at the start
    target_remnant: np.ndarray = array_field("float64", _C, "nm", "target remnant gamma_d")
    reachable_min: np.ndarray = array_field("float64", _C, "nm", "smallest reachable remnant gamma_min")
    reachable_max: np.ndarray = array_field("float64", _C, "nm", "largest reachable remnant gamma_max")
    x_mm: np.ndarray = array_field("float64", _C, "mm", "actuator x position")
    y_mm: np.ndarray = array_field("float64", _C, "mm", "actuator y position")
    driver_of: np.ndarray = array_field("int64", _C, "1", "driver index of the channel")
    segment_of: np.ndarray = array_field("int64", _C, "1", "segment index of the channel")
    # per channel, written by finish
    final_remnant: np.ndarray = array_field("float64", _C, "nm", "final true remnant")
    final_error: np.ndarray = array_field("float64", _C, "nm", "final remnant error (true - target)")
    pulse_count: np.ndarray = array_field("int64", _C, "1", "number of driver pulses of the channel")
    final_converged: np.ndarray = array_field("bool", _C, "1", "channel ended within tolerance (flag)")
    # per driver, written by finish: the energy breakdown
    driver_energy_reset_j: np.ndarray = array_field("float64", _D, "J",
                                                    "energy of the initial pulses on the driver's channels")
    driver_energy_pulses_j: np.ndarray = array_field("float64", _D, "J", "energy of the driver's pulses")
    driver_energy_crosstalk_j: np.ndarray = array_field(
        "float64", _D, "J", "energy of the crosstalk charge on the driver's electrodes")
    # the surface grid
    aperture_mask: np.ndarray = array_field("bool", ("y", "x"), "1", "pixel inside the aperture (flag)")
    target_surface: np.ndarray = array_field("float64", ("y", "x"), "nm", "target surface height")
    # snapshots
    snapshot_slot: np.ndarray = array_field("int64", ("snapshot",), "1", "slot after which the snapshot was taken")
    remnant: np.ndarray = array_field("float64", ("snapshot", "channel"), "nm", "true remnant at the snapshot")
    surface: np.ndarray = array_field("float64", ("snapshot", "y", "x"), "nm", "surface height at the snapshot")
    # traces of a few channels
    trace_u: np.ndarray = array_field("float64", ("trace_channel", "time"), "V", "input voltage u(t)")
    trace_y: np.ndarray = array_field("float64", ("trace_channel", "time"), "nm", "actuator output y(t)")


#: the declarations of the root arrays, by store name
STORE_FIELDS: dict[str, FieldSpec] = array_fields(RunStoreLayout)


def cf_attrs(spec: FieldSpec) -> dict:
    """The CF attributes of a declared array: ``{"units": ..., "long_name": ...}`` (units ``"1"`` if unitless)."""
    return {"units": spec.units or "1", "long_name": spec.doc}


def _table(names_fields: dict, fills: dict) -> dict:
    """store name -> (block field, dtype, fill, units), from the declarations."""
    return {name: (f, STORE_FIELDS[name].dtype, fills[name], STORE_FIELDS[name].units)
            for name, f in names_fields.items()}


#: per-slot arrays over (slot, driver): store name -> (SlotBlock field, dtype, fill, units)
SLOT_2D = _table({"pulsed_channel": "channel", "driver_w": "w", "driver_measured": "measured",
                  "driver_true": "true", "driver_error": "error"},
                 {"pulsed_channel": -1, "driver_w": np.nan, "driver_measured": np.nan, "driver_true": np.nan,
                  "driver_error": np.nan})
#: per-slot arrays over (slot,)
SLOT_1D = _table({"rms_error": "rms_error", "max_abs_error": "max_abs_error", "converged": "converged"},
                 {"rms_error": np.nan, "max_abs_error": np.nan, "converged": -1})
#: per-slot arrays of a wavefront-sensor run only: the true errors beside the estimated ``rms_error`` and
#: ``max_abs_error`` (a remnant-sensor store has none of them)
SLOT_1D_TRUE = _table({"true_rms_error": "true_rms_error", "true_max_abs_error": "true_max_abs_error"},
                      {"true_rms_error": np.nan, "true_max_abs_error": np.nan})


def slot_1d(scenario: dict) -> dict:
    """The per-slot (S,) arrays of a run with this scenario: :data:`SLOT_1D`, plus :data:`SLOT_1D_TRUE`
    when its sensor is not the remnant sensor."""
    kind = (scenario or {}).get("sensor", {}).get("kind", "remnant")
    return {**SLOT_1D, **SLOT_1D_TRUE} if kind != "remnant" else dict(SLOT_1D)


#: per-channel arrays written by finish: store name -> (RunSummary field, dtype, fill, units)
FINAL = _table({"final_remnant": "final_remnant", "final_error": "error", "pulse_count": "pulse_count",
                "final_converged": "converged_flag"},
               {"final_remnant": np.nan, "final_error": np.nan, "pulse_count": -1, "final_converged": False})
#: per-driver arrays written by finish: store name -> (RunSummary field, dtype, fill, units)
DRIVER_FINAL = _table({"driver_energy_reset_j": "energy_reset_j", "driver_energy_pulses_j": "energy_pulses_j",
                       "driver_energy_crosstalk_j": "energy_crosstalk_j"},
                      {"driver_energy_reset_j": np.nan, "driver_energy_pulses_j": np.nan,
                       "driver_energy_crosstalk_j": np.nan})
