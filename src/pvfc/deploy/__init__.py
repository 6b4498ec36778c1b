"""Controllers that leave the simulator (issue 30; docs/deploy.md): robot ``i``'s
controller as a compiled step of its own (:mod:`pvfc.deploy.controller`), the versioned
wire layout of its messages (:mod:`pvfc.deploy.message`), the loop's period cut at the
wire (:mod:`pvfc.deploy.lockstep`), the plant and the robots as processes over zenoh
(:mod:`pvfc.deploy.network`, :mod:`pvfc.deploy.processes`) and a hardware driver's
adapter (:mod:`pvfc.deploy.hardware`).

The names load on first use (the ``pvfc plant`` / ``pvfc robot`` commands import
:mod:`pvfc.deploy.cli`, Typer only, before JAX is needed).
"""

from __future__ import annotations

import importlib

_LAZY = {
    "RobotController": "pvfc.deploy.controller",
    "RobotMeasurement": "pvfc.deploy.controller",
    "RobotState": "pvfc.deploy.controller",
    "record_readings": "pvfc.deploy.controller",
    "Command": "pvfc.deploy.message",
    "Inbox": "pvfc.deploy.message",
    "MalformedError": "pvfc.deploy.message",
    "SensorMessage": "pvfc.deploy.message",
    "Telemetry": "pvfc.deploy.message",
    "pack_command": "pvfc.deploy.message",
    "pack_sensors": "pvfc.deploy.message",
    "pack_telemetry": "pvfc.deploy.message",
    "unpack": "pvfc.deploy.message",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'pvfc.deploy' has no attribute {name!r}")
