"""The physics: Preisach materials and banks of actuators. Imports nothing above it."""

from .bank import ActuatorBank, BankState, Interface
from .material import Material

__all__ = ["ActuatorBank", "BankState", "Interface", "Material"]
