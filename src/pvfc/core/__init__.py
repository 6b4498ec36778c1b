"""General PVFC for any mechanical system (paper §2, MODEL.md §1)."""

from pvfc.core.library import TaskSpaceField, point_mass, two_link_arm
from pvfc.core.pvfc import PVFC
from pvfc.core.selfpacing import SelfPacedField, figure_eight, self_paced
from pvfc.core.simulate import PVFCResult, simulate
from pvfc.core.system import MechanicalSystem

__all__ = [
    "PVFC",
    "MechanicalSystem",
    "PVFCResult",
    "SelfPacedField",
    "TaskSpaceField",
    "figure_eight",
    "point_mass",
    "self_paced",
    "simulate",
    "two_link_arm",
]
