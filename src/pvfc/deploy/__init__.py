"""Controllers that leave the simulator (issue 30; docs/deploy.md): robot ``i``'s
controller as a compiled step of its own (:mod:`pvfc.deploy.controller`) and the
versioned wire layout of its sensor message and command (:mod:`pvfc.deploy.message`).
"""

from pvfc.deploy.controller import RobotController, RobotMeasurement, RobotState, record_readings
from pvfc.deploy.message import (
    Command,
    Inbox,
    MalformedError,
    SensorMessage,
    pack_command,
    pack_sensors,
    unpack,
)

__all__ = [
    "Command",
    "Inbox",
    "MalformedError",
    "RobotController",
    "RobotMeasurement",
    "RobotState",
    "SensorMessage",
    "pack_command",
    "pack_sensors",
    "record_readings",
    "unpack",
]
