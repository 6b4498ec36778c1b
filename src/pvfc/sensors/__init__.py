"""Sensors of each robot: force filter, encoders with dead reckoning, φ observer (MODEL.md §6)."""

from pvfc.sensors.encoders import dead_reckoning, quantize
from pvfc.sensors.force import filter_rate, to_robot_frame, to_world_frame
from pvfc.sensors.observer import PhiObserver

__all__ = [
    "PhiObserver",
    "dead_reckoning",
    "filter_rate",
    "quantize",
    "to_robot_frame",
    "to_world_frame",
]
