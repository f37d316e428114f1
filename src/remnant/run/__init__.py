"""One mirror-shaping run: array file + target -> reset -> multiplexed remnant control -> result.

The run's state is declared once (:mod:`.state`); the rest derives from it:

* :mod:`.state`   Plan, Scenario, the engine and scheduler state (fields with dtype, dims, units), the result
* :mod:`.plan`    target -> per-channel remnant targets (bounded least squares) -> :class:`Plan`
* :mod:`.step`    the slot loop: the state packed for the kernel, run in chunks; :func:`build_result`
* :mod:`.resume`  checkpoints written and read back from the declarations
* :mod:`.drive`   :func:`shape` and :func:`resume_run`: the loop with its observers and checkpoints
* :mod:`.parts`   a run as parts over ranges of segments (a threaded run is one part; Dask runs many)
"""

from .drive import drive, resume_run, run_info, run_summary, scenario_of, shape
from .plan import REACH_MARGIN, plan_run, sensor_params
from .resume import checkpoint_of, offer_checkpoint, restore_state, spec_from_store
from .state import CONTROLLER_KEYS, EngineState, Plan, Scenario, SchedulerState, ShapingResult
from .step import DEFAULT_CHUNK, Run, build_result, default_traced, start_run

__all__ = ["CONTROLLER_KEYS", "DEFAULT_CHUNK", "REACH_MARGIN", "EngineState", "Plan", "Run", "Scenario",
           "SchedulerState", "ShapingResult", "build_result", "checkpoint_of", "default_traced", "drive",
           "offer_checkpoint", "plan_run", "restore_state", "resume_run", "run_info", "run_summary", "scenario_of",
           "sensor_params", "shape", "spec_from_store", "start_run"]
