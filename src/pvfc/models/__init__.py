"""Robots, payloads and the cooperative plant (paper §3; MODEL.md §3–4)."""

from pvfc.models.dae import DAEPlant, DAEState
from pvfc.models.payload import Payload, grasp_matrix, regular_polygon, rigid_body, rod
from pvfc.models.plant import Plant, PlantOptions, PlantState, stack_robots
from pvfc.models.robot import RobotParams, nomad_scout

__all__ = [
    "DAEPlant",
    "DAEState",
    "Payload",
    "Plant",
    "PlantOptions",
    "PlantState",
    "RobotParams",
    "grasp_matrix",
    "nomad_scout",
    "regular_polygon",
    "rigid_body",
    "rod",
    "stack_robots",
]
