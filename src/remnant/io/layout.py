"""The run store's format name and its per-slot and final arrays (store name -> block field, dtype, fill, units).

Shared by the writer (:mod:`.record`) and the reader (:mod:`.reader`).
"""

import numpy as np

__all__ = ["FORMAT", "FORMAT_VERSION", "SLOT_2D", "SLOT_1D", "SLOT_1D_TRUE", "FINAL", "slot_1d"]

FORMAT = "remnant-run"
FORMAT_VERSION = 1

#: per-slot arrays: store name -> (SlotBlock field, dtype, fill, units)
SLOT_2D = {"pulsed_channel": ("channel", "int64", -1, ""), "w": ("w", "float64", np.nan, "V"),
            "measured": ("measured", "float64", np.nan, "nm"), "true": ("true", "float64", np.nan, "nm"),
            "error": ("error", "float64", np.nan, "nm")}
SLOT_1D = {"rms_error": ("rms_error", "float64", np.nan, "nm"),
            "max_abs_error": ("max_abs_error", "float64", np.nan, "nm"),
            "converged": ("converged", "int64", -1, "channels")}
#: per-slot arrays of a wavefront-sensor run only: the true errors beside the estimated ``rms_error`` and
#: ``max_abs_error`` (a remnant-sensor store has none of them)
SLOT_1D_TRUE = {"true_rms_error": ("true_rms_error", "float64", np.nan, "nm"),
                "true_max_abs_error": ("true_max_abs_error", "float64", np.nan, "nm")}


def slot_1d(scenario: dict) -> dict:
    """The per-slot (S,) arrays of a run with this scenario: :data:`SLOT_1D`, plus :data:`SLOT_1D_TRUE`
    when its sensor is not the remnant sensor."""
    kind = (scenario or {}).get("sensor", {}).get("kind", "remnant")
    return {**SLOT_1D, **SLOT_1D_TRUE} if kind != "remnant" else dict(SLOT_1D)


FINAL = {"final_remnant": ("final_remnant", "float64", np.nan, "nm"),
          "final_error": ("error", "float64", np.nan, "nm"),
          "pulse_count": ("pulse_count", "int64", -1, "pulses"),
          "final_converged": ("converged_flag", "bool", False, "")}
