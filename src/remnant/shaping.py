"""The names ``remnant.shaping`` always had; the run itself lives in :mod:`remnant.run`."""

from .run import (
                  DEFAULT_CHUNK,
                  REACH_MARGIN,
                  Plan,
                  Run,
                  ShapingResult,
                  default_traced,
                  plan_run,
                  resume_run,
                  run_info,
                  run_summary,
                  scenario_of,
                  sensor_params,
                  shape,
                  spec_from_store,
                  start_run,
)

__all__ = ["DEFAULT_CHUNK", "REACH_MARGIN", "Plan", "Run", "ShapingResult", "default_traced", "plan_run",
           "resume_run", "run_info", "run_summary", "scenario_of", "sensor_params", "shape", "spec_from_store",
           "start_run"]
