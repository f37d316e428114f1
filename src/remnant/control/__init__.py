"""Controllers: recursive remnant laws per channel (and, later, the multiplexing scheduler)."""

from .laws import RULES, ControlTrace, RemnantController, run_control

__all__ = ["RULES", "ControlTrace", "RemnantController", "run_control"]
