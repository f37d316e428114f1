"""remnant: a simulator of high-density hysteretic deformable mirrors.

Public names: :class:`Material`, :class:`ActuatorBank`, :class:`Interface`,
:class:`BankState`; the material library :mod:`remnant.materials`; and the
paper's theory (:func:`sector_bounds`, :func:`remnant_range`,
:func:`lambda_bound`, :func:`check_conditions`, :func:`conditioning_pulse`).
"""

from .preisach import ActuatorBank, BankState, Interface, Material
from .preisach import materials, theory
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

__version__ = "0.1.0"

__all__ = [
    "ActuatorBank",
    "BankState",
    "ConditionReport",
    "Interface",
    "Material",
    "RemnantRange",
    "SectorBounds",
    "__version__",
    "check_conditions",
    "conditioning_pulse",
    "lambda_bound",
    "materials",
    "remnant_range",
    "sector_bounds",
    "theory",
]
