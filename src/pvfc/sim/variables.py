"""The one registry of result variables (ARCHITECTURE.md: the names are a public contract).

Each :class:`Variable` names its dimensions, units, long name and its *source*: a
signal the loop logs (declared by the parts' ``log_layout``) or one computed after
the run from the logged samples (``robot_pose``, ``robot_twist``, ``phi_desired``,
``field``), with the component it takes along the signal's last axis. From this table
come the result arrays (:func:`from_signals`), the NetCDF attributes
(:mod:`pvfc.io.netcdf`) and the README's table (:func:`markdown_table`). A name that is
not here is an error, never an empty unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Variable:
    """One result variable.

    Attributes
    ----------
    name : public name (NetCDF variable)
    dims : ``("time",)`` or ``("time", "robot")``
    units : UDUNITS string
    long_name : description
    source : the signal it is taken from
    index : the component along the signal's last axis (``None``: the whole signal)
    optional : a part may not log its signal (then the variable is absent)
    """

    name: str
    dims: tuple[str, ...]
    units: str
    long_name: str
    source: str
    index: int | None = None
    optional: bool = False


T, TR = ("time",), ("time", "robot")

#: every result variable, in the order of the result files
REGISTRY: tuple[Variable, ...] = (
    Variable("object_x", T, "m", "object centre x", "xo", 0),
    Variable("object_y", T, "m", "object centre y", "xo", 1),
    Variable("object_phi", T, "rad", "object orientation (continuous)", "phi"),
    Variable("object_vx", T, "m s-1", "object centre velocity x", "nu", 0),
    Variable("object_vy", T, "m s-1", "object centre velocity y", "nu", 1),
    Variable("object_omega", T, "rad s-1", "object angular velocity", "nu", 2),
    Variable("robot_x", TR, "m", "axle midpoint x", "robot_pose", 0),
    Variable("robot_y", TR, "m", "axle midpoint y", "robot_pose", 1),
    Variable("robot_theta", TR, "rad", "robot heading", "robot_pose", 2),
    Variable("robot_beta", TR, "rad", "castor angle", "beta"),
    Variable("robot_zeta1", TR, "m s-1", "forward speed", "robot_twist", 0),
    Variable("robot_zeta2", TR, "rad s-1", "yaw rate", "robot_twist", 1),
    Variable("torque_right", TR, "N m", "right wheel torque", "u", 0),
    Variable("torque_left", TR, "N m", "left wheel torque", "u", 1),
    # the drives' current loop (plant.current_loop): the torque applied, logged with the lag only
    Variable("torque_applied_right", TR, "N m", "right wheel torque applied by the drive "
             "(current-loop lag)", "applied", 0, True),
    Variable("torque_applied_left", TR, "N m", "left wheel torque applied by the drive "
             "(current-loop lag)", "applied", 1, True),
    Variable("force_x", TR, "N", "joint force on the object x (world, true)", "lam", 0),
    Variable("force_y", TR, "N", "joint force on the object y (world, true)", "lam", 1),
    Variable("force_meas_x", TR, "N", "force sensor reading x (world)", "force_meas", 0),
    Variable("force_meas_y", TR, "N", "force sensor reading y (world)", "force_meas", 1),
    Variable("energy", TR, "J", "virtual energy of the robot's PVFC subsystem", "energy"),
    Variable("flywheel_velocity", TR, "1", "virtual flywheel velocity", "flywheel_velocity"),
    Variable("phi_desired", T, "rad", "desired object orientation", "phi_desired"),
    Variable("field_vx", T, "m s-1", "velocity field at the object centre x", "field", 0),
    Variable("field_vy", T, "m s-1", "velocity field at the object centre y", "field", 1),
    Variable("wrench_x", T, "N", "external force on the object x (contact, push, hold)", "wrench", 0),
    Variable("wrench_y", T, "N", "external force on the object y", "wrench", 1),
    Variable("wrench_torque", T, "N m", "external torque on the object", "wrench", 2),
    Variable("env_work", T, "J", "work done by the environment on the object since t = 0", "work", 0),
    Variable("actuator_work", T, "J", "work done by the wheel torques since t = 0", "work", 1),
    # estimates: what each robot believes (MODEL.md §5 step 1, §6); optional signals
    Variable("robot_x_est", TR, "m", "dead-reckoned axle midpoint x (the robot's estimate)",
             "pose_hat", 0, True),
    Variable("robot_y_est", TR, "m", "dead-reckoned axle midpoint y", "pose_hat", 1, True),
    Variable("robot_theta_est", TR, "rad", "dead-reckoned heading", "pose_hat", 2, True),
    # the localisation filter (sensors.localisation, pvfc.sensors.localisation): its covariance
    *(Variable(f"pose_cov_{c}", TR, u, f"localisation filter covariance P_{c}", "pose_cov", k, True)
      for k, (c, u) in enumerate((("xx", "m2"), ("yy", "m2"), ("thth", "rad2"), ("xy", "m2"),
                                  ("xth", "m rad"), ("yth", "m rad")))),
    Variable("pose_fix", TR, "1", "1 where the robot fused an external pose fix this period",
             "pose_fix", None, True),
    Variable("phi_meas", TR, "rad", "object orientation from the joint encoder and the heading estimate",
             "phi_meas", None, True),
    Variable("phi_dot_est", TR, "rad s-1", "observer estimate of the object's angular velocity",
             "phi_dot_hat", None, True),
    Variable("phi_ddot_est", TR, "rad s-2", "observer estimate of the object's angular acceleration",
             "phi_ddot_hat", None, True),
    Variable("object_x_est", TR, "m", "the robot's estimate of the object centre x", "xo_hat", 0, True),
    Variable("object_y_est", TR, "m", "the robot's estimate of the object centre y", "xo_hat", 1, True),
    Variable("object_vx_est", TR, "m s-1", "the robot's estimate of the object velocity x",
             "xo_dot_hat", 0, True),
    Variable("object_vy_est", TR, "m s-1", "the robot's estimate of the object velocity y",
             "xo_dot_hat", 1, True),
    # self-paced paths (docs/fields.md): each robot's own copy of the pseudo-time
    Variable("pseudo_time", TR, "rad", "the robot's pseudo-time s_i (self-paced path)",
             "pseudo_time", None, True),
    Variable("pseudo_time_rate", TR, "rad s-1", "the rate of the robot's pseudo-time",
             "pseudo_time_rate", None, True),
    Variable("energy_supply", TR, "J", "energy supplied to the robot's flywheel by the schedule",
             "energy_supply", None, True),
    # a run over the network (pvfc plant, docs/deploy.md): the plant's record of each period
    Variable("net_latency", TR, "s", "from the sample's sensor message sent to its command received",
             "net_latency", None, True),
    Variable("net_late", TR, "1", "1 where the robot's command missed the period's deadline",
             "net_late", None, True),
    Variable("net_zero_torque", TR, "1", "1 where the plant applied zero torque (robot silent)",
             "net_zero_torque", None, True),
    Variable("tick_jitter", T, "s", "the period's sample taken after its wall-clock due time",
             "tick_jitter", None, True),
    Variable("net_command_age", TR, "1", "periods since the sample of the command applied (channel)",
             "net_command_age", None, True),
    # the energy budget (pvfc.sim.budget, docs/passivity.md): the change of the summed virtual
    # energy since t = 0 split by cause, J; the terms sum to sum_i E_i(t) - sum_i E_i(0)
    *(Variable(f"budget_{name}", T, "J", f"energy budget: {text}", "budget", k, True)
      for k, (name, text) in enumerate((
          ("environment", "the environment's work on the object's translation"),
          ("friction", "wheel friction left by the compensation, and the castor's rolling resistance"),
          ("estimate_tau", "(v - v_hat) . tau: the velocity estimate's error against the PVFC force"),
          ("estimate_loop", "the other estimates: orientation commands, phi observer, own pose and twist"),
          ("estimate_offset", "sum of c_i (v_hat_i^2 - v^2)/2 (squared norms), now minus at t = 0"),
          ("force_sensing", "the minor loop's measured joint force against the true one"),
          ("model", "believed payload mass and robots against the true ones"),
          ("saturation", "torque cut by the saturation"),
          ("drive_lag", "torque the current loop's lag has not yet applied (command - applied)"),
          ("sampling", "zero-order hold and the flywheel's explicit update"),
          ("guard", "energy removed by the energy guard"),
      ))),
)  # fmt: skip

BY_NAME: dict[str, Variable] = {v.name: v for v in REGISTRY}

#: name → (dims, units, long name), the form ARCHITECTURE.md documents
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    v.name: (v.dims, v.units, v.long_name) for v in REGISTRY
}

#: signals computed after the run from the logged samples (not logged by the loop)
DERIVED_SIGNALS = ("robot_pose", "robot_twist", "phi_desired", "field")


def variable(name: str) -> Variable:
    """The registry entry of ``name``.

    Parameters
    ----------
    name : str
        A public result-variable name (e.g. ``"object_x"``).

    Returns
    -------
    Variable

    Raises
    ------
    KeyError
        For a name that is not a result variable (the message lists the known ones).
    """
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(
            f"unknown result variable {name!r}; known: {', '.join(BY_NAME)}"
        ) from None


def logged_signals() -> set[str]:
    """The signals the loop must log for the registry (the required sources not derived)."""
    return {v.source for v in REGISTRY if not v.optional} - set(DERIVED_SIGNALS)


def from_signals(signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every result variable from the signals (logged and derived), by the registry
    (an optional variable whose signal was not logged is left out).

    Parameters
    ----------
    signals : dict of str to ndarray
        Every source signal (logged and derived), time (and robot) leading.

    Returns
    -------
    dict of str to ndarray
        Result variable name → its array.
    """
    out = {}
    for v in REGISTRY:
        if v.optional and v.source not in signals:
            continue
        a = signals[v.source]
        out[v.name] = a if v.index is None else a[..., v.index]
    return out


def markdown_table() -> str:
    """The README's table of result variables (generated, checked by a test)."""
    rows = ["| variable | dims | units | meaning |", "|---|---|---|---|"]
    for v in REGISTRY:
        rows.append(f"| `{v.name}` | {', '.join(v.dims)} | {v.units} | {v.long_name} |")
    return "\n".join(rows)
