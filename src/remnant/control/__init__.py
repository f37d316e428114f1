"""Controllers: recursive remnant laws per channel (:mod:`.laws`) and the multiplexing scheduler (:mod:`.scheduler`)."""

from .laws import RULES, ControlTrace, RemnantController, run_control

__all__ = ["RULES", "ControlTrace", "RemnantController", "run_control"]
