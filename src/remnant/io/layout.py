"""The run store's format name and its per-slot and final arrays (store name -> block field, dtype, fill, units).

Shared by the writer (:mod:`.record`) and the reader (:mod:`.reader`).
"""

import numpy as np

__all__ = ["FORMAT", "FORMAT_VERSION", "SLOT_2D", "SLOT_1D", "FINAL"]

FORMAT = "remnant-run"
FORMAT_VERSION = 1

#: per-slot arrays: store name -> (SlotBlock field, dtype, fill, units)
SLOT_2D = {"pulsed_channel": ("channel", "int64", -1, ""), "w": ("w", "float64", np.nan, "V"),
            "measured": ("measured", "float64", np.nan, "nm"), "true": ("true", "float64", np.nan, "nm"),
            "error": ("error", "float64", np.nan, "nm")}
SLOT_1D = {"rms_error": ("rms_error", "float64", np.nan, "nm"),
            "max_abs_error": ("max_abs_error", "float64", np.nan, "nm"),
            "converged": ("converged", "int64", -1, "channels")}
FINAL = {"final_remnant": ("final_remnant", "float64", np.nan, "nm"),
          "final_error": ("error", "float64", np.nan, "nm"),
          "pulse_count": ("pulse_count", "int64", -1, "pulses"),
          "final_converged": ("converged_flag", "bool", False, "")}
