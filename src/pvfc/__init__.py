"""pvfc: Passive Velocity Field Control of cooperative mobile robots.

Importing the package enables float64 in JAX.
"""

from pvfc import _jax  # noqa: F401  (float64 before anything else touches JAX)
from pvfc.core import PVFC, MechanicalSystem, self_paced, simulate
from pvfc.fields import CircleField, FunctionField, LevelSetField, check_field, ellipse_field

__version__ = "0.1.0"

__all__ = [
    "PVFC",
    "CircleField",
    "FunctionField",
    "LevelSetField",
    "MechanicalSystem",
    "__version__",
    "check_field",
    "ellipse_field",
    "self_paced",
    "simulate",
]
