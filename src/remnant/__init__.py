"""remnant: a simulator of high-density hysteretic deformable mirrors.

Public names: :class:`Material`, :class:`ActuatorBank`, :class:`Interface`,
:class:`BankState`; the material library :mod:`remnant.materials`; the
paper's theory (:func:`sector_bounds`, :func:`remnant_range`,
:func:`lambda_bound`, :func:`check_conditions`, :func:`conditioning_pulse`);
a mirror-shaping run (:func:`shape`, :func:`resume_run`, :func:`load_array`,
:class:`ZarrRecorder`); identification from measured loops (:func:`identify`);
and the project's errors (:mod:`remnant.errors`).

The run, the store and identification are imported on first use, so that
``import remnant`` stays light.
"""

from importlib import metadata as _metadata

from . import errors
from .errors import InputError, RemnantError
from .preisach import ActuatorBank, BankState, Interface, Material, materials, theory
from .preisach.theory import (
    ConditionReport,
    RemnantRange,
    SectorBounds,
    check_conditions,
    conditioning_pulse,
    lambda_bound,
    remnant_range,
    sector_bounds,
)

try:
    __version__ = _metadata.version("remnant")  # the one source: [project] version in pyproject.toml
except _metadata.PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"

#: name -> (module, attribute) of the names imported on first use
_LAZY = {
    "shape": ("remnant.shaping", "shape"),
    "resume_run": ("remnant.shaping", "resume_run"),
    "load_array": ("remnant.mirror.arrayfile", "load_array"),
    "ZarrRecorder": ("remnant.io.record", "ZarrRecorder"),
    "identify": ("remnant.preisach.identify", "identify"),
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'remnant' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "ActuatorBank",
    "BankState",
    "ConditionReport",
    "InputError",
    "Interface",
    "Material",
    "RemnantError",
    "ZarrRecorder",
    "RemnantRange",
    "SectorBounds",
    "__version__",
    "check_conditions",
    "conditioning_pulse",
    "errors",
    "identify",
    "lambda_bound",
    "load_array",
    "materials",
    "remnant_range",
    "resume_run",
    "sector_bounds",
    "shape",
    "theory",
]
