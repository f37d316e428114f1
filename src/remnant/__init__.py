"""remnant: a simulator of high-density hysteretic deformable mirrors.

Public names: :class:`Material`, :class:`ActuatorBank`, :class:`Interface`,
:class:`BankState`.
"""

from .preisach import ActuatorBank, BankState, Interface, Material

__version__ = "0.1.0"

__all__ = ["ActuatorBank", "BankState", "Interface", "Material", "__version__"]
