"""The result of a run: arrays with names from ARCHITECTURE.md, parameters, metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: name → (dims, units, long name); the names are part of the public contract
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "object_x": (("time",), "m", "object centre x"),
    "object_y": (("time",), "m", "object centre y"),
    "object_phi": (("time",), "rad", "object orientation (continuous)"),
    "object_vx": (("time",), "m s-1", "object centre velocity x"),
    "object_vy": (("time",), "m s-1", "object centre velocity y"),
    "object_omega": (("time",), "rad s-1", "object angular velocity"),
    "robot_x": (("time", "robot"), "m", "axle midpoint x"),
    "robot_y": (("time", "robot"), "m", "axle midpoint y"),
    "robot_theta": (("time", "robot"), "rad", "robot heading"),
    "robot_beta": (("time", "robot"), "rad", "castor angle"),
    "robot_zeta1": (("time", "robot"), "m s-1", "forward speed"),
    "robot_zeta2": (("time", "robot"), "rad s-1", "yaw rate"),
    "torque_right": (("time", "robot"), "N m", "right wheel torque"),
    "torque_left": (("time", "robot"), "N m", "left wheel torque"),
    "force_x": (("time", "robot"), "N", "joint force on the object x (world, true)"),
    "force_y": (("time", "robot"), "N", "joint force on the object y (world, true)"),
    "force_meas_x": (("time", "robot"), "N", "force sensor reading x (world)"),
    "force_meas_y": (("time", "robot"), "N", "force sensor reading y (world)"),
    "energy": (("time", "robot"), "J", "virtual energy of the robot's PVFC subsystem"),
    "flywheel_velocity": (("time", "robot"), "1", "virtual flywheel velocity"),
    "phi_desired": (("time",), "rad", "desired object orientation"),
    "field_vx": (("time",), "m s-1", "velocity field at the object centre x"),
    "field_vy": (("time",), "m s-1", "velocity field at the object centre y"),
    "wrench_x": (("time",), "N", "external force on the object x (contact, push, hold)"),
    "wrench_y": (("time",), "N", "external force on the object y"),
    "wrench_torque": (("time",), "N m", "external torque on the object"),
    "env_work": (("time",), "J", "work done by the environment on the object since t = 0"),
    "actuator_work": (("time",), "J", "work done by the wheel torques since t = 0"),
}


@dataclass
class Result:
    """A finished (or diverged) run.

    Attributes
    ----------
    time : (K,) sample instants ``t_k`` (s); the state at ``t_k`` is logged before the
        torques of step ``k`` act
    data : variable name → array (see :data:`VARIABLES`)
    scenario : the resolved :class:`pvfc.scenarios.Scenario`
    status : ``"ok"`` or ``"diverged"``; ``diverged_at`` (s) and ``reason`` say when/why
    metrics, margins : see ARCHITECTURE.md
    """

    time: np.ndarray
    data: dict[str, np.ndarray]
    scenario: object
    status: str = "ok"
    diverged_at: float | None = None
    reason: str | None = None
    metrics: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    compile_time_s: float = 0.0
    realtime_factor: float = 0.0
    created: str = ""
    extra: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def n_robots(self) -> int:
        return int(self.data["robot_x"].shape[1])

    # -- export -----------------------------------------------------------------------
    def to_xarray(self):
        """An ``xarray.Dataset`` with units and long names as attributes."""
        from pvfc.io.netcdf import to_dataset

        return to_dataset(self)

    def save(self, path) -> Path:
        """Write NetCDF-4 atomically (temporary name, then rename)."""
        from pvfc.io.netcdf import save_result

        return save_result(self, path)

    def summary(self) -> dict:
        return {
            "scenario": getattr(self.scenario, "name", ""),
            "status": self.status,
            "diverged_at": self.diverged_at,
            "reason": self.reason,
            "metrics": self.metrics,
            "margins": self.margins,
            "wall_time_s": self.wall_time_s,
            "compile_time_s": self.compile_time_s,
            "realtime_factor": self.realtime_factor,
            "simulated_s": float(self.time[-1]) if len(self.time) else 0.0,
            "seed": getattr(self.scenario, "seed", None),
        }

    def write_summary(self, path) -> Path:
        from pvfc.io.atomic import write_text

        write_text(path, json.dumps(self.summary(), indent=2, default=_json_default) + "\n")
        return Path(path)

    # -- figures --------------------------------------------------------------------------
    def plot(self, out_dir=None) -> dict:
        """The paper's figures (trajectories, orientation, energy); see :mod:`pvfc.viz`."""
        from pvfc.viz.figures import paper_figures

        return paper_figures(self, out_dir)

    def animate(self, path, **kw) -> Path:
        """GIF or MP4 of the run (see :func:`pvfc.viz.animation.animate`)."""
        from pvfc.viz.animation import animate

        return animate(self, path, **kw)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)!r}")
