"""From a validated :class:`Scenario` to its parts and their :class:`ClosedLoop`.

Each part is built by the builder its section's ``type`` names in
:data:`pvfc.registry.PARTS` (:func:`build`: the controller, the sensors, the plant;
:func:`field_of`: the reference's field); the built-in builders are the functions
here, registered by :mod:`pvfc.scenarios.schema` like any plugin's
(docs/extending.md).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from pvfc.control.baselines import TrackingController
from pvfc.control.centralized import CentralizedController, build_central
from pvfc.control.decentralized import (
    DecentralizedController,
    DecentralizedGains,
    build_controllers,
    with_reference,
)
from pvfc.control.scheduled import EnergyRecovery, ScheduledController
from pvfc.fields import (
    CircleField,
    LineField,
    ObstacleField,
    PathField,
    PointField,
    Superquadric,
    ellipse_field,
)
from pvfc.fields.blend import BlendedReference
from pvfc.fields.reference import FieldReference, PacedReference
from pvfc.fields.selfpaced import SelfPacedPathField, figure_eight_field
from pvfc.models import (
    Payload,
    Plant,
    PlantOptions,
    nomad_scout,
    regular_polygon,
    rigid_body,
    rod,
    stack_robots,
)
from pvfc.models import robot as rb
from pvfc.models.environment import Environment, Hold, Post, Push, Wall
from pvfc.plants.minimal import MinimalPlant
from pvfc.plants.mjcf import MjcfOptions
from pvfc.plants.mujoco import MujocoPlant
from pvfc.registry import KINDS, PARTS
from pvfc.runtime import ensure_x64
from pvfc.scenarios import schema as sc
from pvfc.scenarios.schedule import compile_schedule, schedule_fields
from pvfc.sensors.localisation import Localisation
from pvfc.sensors.observer import PhiObserver
from pvfc.sensors.suite import SensorSuite
from pvfc.sim.channel import Channel, ChannelParams
from pvfc.sim.loop import ClosedLoop, Initial, LoopParams
from pvfc.sim.timing import Timing

PRESETS = {"nomad_scout": nomad_scout}


def build_robots(s: sc.Scenario):
    """The plant's robots: the preset with the overrides for all, then each robot's.

    Parameters
    ----------
    s : Scenario
        Its ``robots`` section (and the payload's robot count).

    Returns
    -------
    list of RobotParams
        One per attachment point.

    Raises
    ------
    ValueError
        Naming the robot, for a parameter out of range.
    """
    n = sc.n_robots(s)
    base = s.robots.overrides.model_dump(exclude_none=True)
    each = s.robots.each or [sc.RobotOverrides()] * n
    out = []
    for i in range(n):
        kw = dict(base)
        kw.update(each[i].model_dump(exclude_none=True))
        try:
            out.append(PRESETS[s.robots.preset](**kw))
        except ValueError as e:
            raise ValueError(f"robots (robot {i}): {e}") from None
    return out


def build_believed_robots(s: sc.Scenario, plant_robots: list) -> list:
    """The robots as the controllers and sensors believe them (``controller.model.robots``):
    the plant's own, or the preset's nominal values, with the belief's overrides.

    Parameters
    ----------
    s : Scenario
        The validated scenario.
    plant_robots : list of RobotParams
        The plant's (true) robots.

    Raises
    ------
    ValueError
        Naming ``controller.model.robots`` and the robot, for invalid values.
    """
    b = s.controller.model.robots
    n = len(plant_robots)
    base = b.overrides.model_dump(exclude_none=True)
    each = b.each or [sc.RobotOverrides()] * n
    if len(each) != n:
        raise ValueError(f"controller.model.robots.each has {len(each)} entries for {n} robots")
    out = []
    for i in range(n):
        kw = dict(base)
        kw.update(each[i].model_dump(exclude_none=True))
        try:
            start = plant_robots[i] if b.preset is None else PRESETS[b.preset]()
            out.append(start.replace(**kw) if kw else start)
        except ValueError as e:
            raise ValueError(f"controller.model.robots (robot {i}): {e}") from None
    return out


def build_payload(s: sc.Scenario):
    """The carried object of the ``payload`` section (rod, regular polygon or rigid body).

    Parameters
    ----------
    s : Scenario
        The scenario.

    Returns
    -------
    Payload
    """
    p = s.payload
    if isinstance(p, sc.RodSpec):
        return rod(p.half_length, p.mass, p.inertia)
    if isinstance(p, sc.PolygonSpec):
        return regular_polygon(p.n, p.radius, p.mass, p.inertia)
    return rigid_body(p.mass, p.inertia, [list(a) for a in p.attachments])


def build_field(s: sc.Scenario):
    """The scenario's velocity field (:data:`FIELDS` by ``field.type``).

    Parameters
    ----------
    s : Scenario
        The validated scenario.

    Returns
    -------
    VelocityField
        ``V(x_o)`` (m/s), ready to be called on a (2,) position (m).
    """
    return field_of(s.field)


def field_of(f):
    """The field of one field spec (obstacles wrap their inner field).

    Parameters
    ----------
    f : field spec
        One member of :data:`pvfc.scenarios.schema.FieldSpec` (``circle``, ``ellipse``,
        ``path``, ``line``, ``point`` or ``obstacles``).

    Returns
    -------
    VelocityField
    """
    return PARTS.part("reference", f.type).builder()(f)


def builtin_field(f):
    """The field of a built-in field spec (:data:`FIELDS` by ``type``): the registered
    builder of the built-in reference types.

    Parameters
    ----------
    f : field spec
        A built-in member of :data:`pvfc.scenarios.schema.FieldSpec`.

    Returns
    -------
    VelocityField
    """
    return FIELDS[f.type](f)


def _obstacle(o) -> Superquadric:
    if isinstance(o, sc.CircleObstacleSpec):
        return Superquadric(o.center, (o.radius, o.radius), 0.0, 1, o.inflate)
    axes = o.half_sizes if isinstance(o, sc.BoxObstacleSpec) else o.semi_axes
    return Superquadric(o.center, axes, o.angle, o.exponent, o.inflate)


#: field type → builder ``spec -> field`` (docs/extending.md)
FIELDS = {
    "circle": lambda f: CircleField(f.center, f.radius, f.speed, f.epsilon, f.clockwise),
    "ellipse": lambda f: ellipse_field(
        f.center, f.semi_axes, f.angle, f.speed, f.gain, f.clockwise
    ),
    "path": lambda f: PathField(f.points, f.closed, f.speed, f.length, f.samples),
    "line": lambda f: LineField(f.point, f.angle, f.speed, f.length),
    "point": lambda f: PointField(f.goal, f.speed, f.radius),
    "obstacles": lambda f: ObstacleField(
        field_of(f.field), [_obstacle(o) for o in f.obstacles], f.margin, f.tangent_gain
    ),
    "figure_eight": lambda f: figure_eight_field(
        f.center, f.semi_axes, f.angle, f.speed, f.gain, f.length, f.s0
    ),
}


def build_reference(s: sc.Scenario, field=None, orientation: str | None = None):
    """The scenario's task (:class:`pvfc.parts.Reference`): the field with the
    controller's orientation reference; a self-paced path (obstacles round it or not)
    with its pseudo-time; or the part a registered field type builds itself
    (:func:`pvfc.register_reference`'s ``part``).

    Parameters
    ----------
    s : Scenario
        The validated scenario (its ``field`` and ``controller.orientation``).
    field : VelocityField, optional
        Its field, when built already (default :func:`build_field`).
    orientation : str, optional
        The orientation reference (default ``controller.orientation``, or ``radial``
        for a controller without one).

    Returns
    -------
    Reference
        A :class:`~pvfc.fields.reference.FieldReference`, a
        :class:`~pvfc.fields.reference.PacedReference` or the registered type's own.
    """
    field = build_field(s) if field is None else field
    kind = orientation or getattr(s.controller, "orientation", "radial")
    if len(schedule_fields(s.schedule)) > 1:  # a schedule that switches fields
        return blended_reference(s, field, kind)
    whole = PARTS.part("reference", s.field.type).part_builder()
    if whole is not None:  # a registered type that builds its task part itself
        return whole(s, field, kind)
    path = field.base if isinstance(field, ObstacleField) else field
    if isinstance(path, SelfPacedPathField):
        spec = s.field.field if s.field.type == "obstacles" else s.field
        pull = spec.correction
        return PacedReference(
            path, kind, pacing_inertia(spec, path), field,
            *((pull.gain, pull.steps, pull.localize, pull.force, pull.clock)
              if pull is not None else ()),
        )  # fmt: skip
    # the radial reference's centre: the field's (a path's: its points' mean)
    center = np.asarray(getattr(field, "center", (0.0, 0.0)), dtype=float)
    return FieldReference(field, kind, center)


def blended_reference(s: sc.Scenario, field, kind: str) -> BlendedReference:
    """The task of a schedule that switches fields: the scenario's field and every
    ``set.field`` (:func:`pvfc.scenarios.schedule.schedule_fields`), blended.

    Parameters
    ----------
    s : Scenario
        The validated scenario.
    field : VelocityField
        The scenario's own field.
    kind : str
        The orientation reference.

    Returns
    -------
    BlendedReference
    """
    specs = [sc.field_spec(d) for d in schedule_fields(s.schedule)[1:]]
    fields = [field, *(field_of(f) for f in specs)]
    inertia = 1.0
    for f, built in zip(specs, fields[1:], strict=True):
        if isinstance(built, SelfPacedPathField):
            inertia = pacing_inertia(f, built)
    return BlendedReference(fields, kind, inertia)


def pacing_inertia(f, field) -> float:
    """``m_s,ref`` of a self-paced field spec: given, or ``(L/2π)²`` (m²/rad²).

    Parameters
    ----------
    f : FigureEightSpec
        The field spec.
    field : SelfPacedPathField
        Its field (the perimeter ``L``).

    Returns
    -------
    float
    """
    if f.pacing_inertia is not None:
        return float(f.pacing_inertia)
    return float((field.perimeter / (2.0 * np.pi)) ** 2)


def build_signal(sig):
    """A scalar signal of time from its spec (e.g. the internal-force command ``v_I``).

    Parameters
    ----------
    sig : float or ConstantSignal or StepSignal or SineSignal
        A number (constant) or a signal spec.

    Returns
    -------
    callable
        JAX-traceable ``t -> value`` (``t`` in s).
    """
    if isinstance(sig, int | float):
        value = float(sig)
        return lambda t: jnp.asarray(value)
    if isinstance(sig, sc.ConstantSignal):
        return lambda t: jnp.asarray(sig.value)
    if isinstance(sig, sc.StepSignal):
        return lambda t: jnp.where(t < sig.time, sig.before, sig.after)
    return lambda t: sig.offset + sig.amplitude * jnp.sin(2 * jnp.pi * sig.frequency * t)


def build_sensors(s: sc.Scenario, n: int) -> SensorSuite:
    """Every robot's sensors from the ``sensors`` section (MODEL.md §6).

    Parameters
    ----------
    s : Scenario
        The scenario (its ``sensors`` and the control period).
    n : int
        Number of robots.

    Returns
    -------
    SensorSuite
    """
    se = s.sensors
    return SensorSuite(
        n=n,
        period=s.timing.period,
        force_bandwidth=None if se.force.filter == "ideal" else se.force.bandwidth,
        observer=None
        if se.observer.type == "exact"
        else PhiObserver(poles=se.observer.poles, period=s.timing.period),
        dead_reckoning=se.dead_reckoning,
        counts_per_rev=se.encoders.counts_per_rev,
        wheel_velocity=se.encoders.velocity,
        velocity_bandwidth=se.encoders.bandwidth,
        velocity_accel_std=se.encoders.acceleration_std,
        force_noise=se.force.noise_std,
        force_bias=tuple(se.force.bias),
        phi_noise=se.joint_encoder.noise_std,
        rate_noise=se.encoders.noise_std,
        force_saturation=se.force.saturation,
        angle_noise=se.encoders.angle_noise_std,
        slip=se.encoders.slip_std,
        joint_counts=se.joint_encoder.counts_per_rev,
        localisation=None if se.localisation is None else Localisation(
            s.timing.period, **se.localisation.model_dump()
        ),
    )


def _sensor_suite(s: sc.Scenario, ctx: dict) -> SensorSuite:
    # the registered builder of sensors.type = suite
    return build_sensors(s, len(ctx["robots"]))


#: disturbance type → its part (plain dataclasses of pvfc.models.environment)
DISTURBANCES = {"push": Push, "wall": Wall, "post": Post, "hold": Hold}


def build_environment(s: sc.Scenario) -> Environment:
    """The disturbances of the ``disturbances`` list as one environment part.

    Parameters
    ----------
    s : Scenario
        The scenario.

    Returns
    -------
    Environment
    """
    parts = []
    for d in s.disturbances:
        kw = d.model_dump(exclude={"type"})
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
        parts.append(DISTURBANCES[d.type](**kw))
    return Environment(parts)


def _heading_for(direction, against: bool) -> float:
    d = -direction if against else direction
    # f(θ) = (−sin θ, cos θ) = d
    return float(np.arctan2(-d[0], d[1]))


def build_initial(s: sc.Scenario, plant: Plant, reference):
    """The plant's initial state from the ``initial`` section.

    ``phi: desired`` starts the object at ``φ_d``; ``heading: against_travel`` turns
    every robot's forward direction against the initial direction of travel (the
    given velocity, else the field's) and ``along_travel`` along it; ``castor:
    trailing`` sets ``β = π`` for a robot that drives backwards, else 0.

    Parameters
    ----------
    s : Scenario
        The scenario.
    plant : Plant
        The plant (robot count).
    reference : Reference
        The task (the direction of travel from rest, ``φ_d`` at the start).

    Returns
    -------
    PlantState
    """
    ini = s.initial
    xo = np.array([ini.object.x, ini.object.y])
    if ini.object.phi == "desired":
        phi = reference.start_orientation(xo, getattr(s.controller, "phi_off", 0.0))
    else:
        phi = float(ini.object.phi)
    nu = jnp.asarray(ini.velocity, dtype=float)
    v = reference.start_velocity(xo)
    travel = np.asarray(nu[:2]) if float(jnp.linalg.norm(nu[:2])) > 1e-9 else v
    vhat = travel / max(np.linalg.norm(travel), 1e-12)
    n = plant.n
    if isinstance(ini.heading, list):
        theta = np.asarray(ini.heading, dtype=float)
    else:
        theta = np.full(n, _heading_for(vhat, ini.heading == "against_travel"))
    if isinstance(ini.castor, list):
        beta = np.asarray(ini.castor, dtype=float)
    else:
        fwd = np.array([float(rb.forward(t) @ vhat) for t in theta])
        beta = np.where(fwd < 0, np.pi, 0.0)
    return plant.initial_state(xo=xo, phi=phi, theta=theta, beta=beta, nu=nu)


def _gains(c) -> DecentralizedGains:
    return DecentralizedGains(
        mu=c.mu,
        energy_ref=c.energy_ref,
        flywheel_ref=c.flywheel_ref,
        gamma_ref=c.gamma_ref,
        Kp=c.Kp,
        Kd=c.Kd,
        phi_off=c.phi_off,
        feedforward=1.0 if c.feedforward else 0.0,
    )


def _friction(s, ctx) -> tuple[tuple[float, float, float], bool]:
    """The compensated friction ``(b, c, ω_s)`` (believed values × the fraction) and
    whether the minor loop adds it at all (a static switch: off costs nothing)."""
    c = s.controller
    f = c.model.friction
    po = s.plant
    visc = po.viscous if f.viscous is None else f.viscous
    coul = po.coulomb if f.coulomb is None else f.coulomb
    ws = po.coulomb_smoothing if f.coulomb_smoothing is None else f.coulomb_smoothing
    on = c.compensation > 0 and (visc > 0 or coul > 0)
    return (c.compensation * visc, c.compensation * coul, ws), on


def _decentralized(s, ctx):
    c = s.controller
    n = len(ctx["robots"])
    rho = c.rho if c.rho is not None else [1.0 / n] * n
    friction, on = _friction(s, ctx)
    params = build_controllers(ctx["robots"], ctx["believed_payload"], rho, _gains(c), friction)
    reference = ctx["reference"]
    params = with_reference(params, reference)
    rec = c.energy_recovery
    if rec is not None:
        params = dataclasses.replace(params, recovery=EnergyRecovery(
            gain=jnp.full(n, rec.gain), exponent=jnp.full(n, rec.exponent)))  # fmt: skip
    if c.rotation_compensation is not None:  # unset: the paper's step 5 (same bits)
        params = dataclasses.replace(params, rotation=jnp.full(n, c.rotation_compensation))
    if s.schedule or rec is not None:  # only then: else the same controller (same bits)
        return ScheduledController(
            reference, params, s.timing.period, ctx["v_I"],
            compile_schedule(s.schedule or []), compensate=on, guard=c.energy_guard,
        )  # fmt: skip
    return DecentralizedController(
        reference, params, s.timing.period, ctx["v_I"], compensate=on, guard=c.energy_guard,
    )  # fmt: skip


def _timed_circle(s, ctx) -> dict:
    """The tracking baseline's timed circle: radius, signed rate, initial angle."""
    f = s.field
    if f.type == "obstacles":
        f = f.field
    radius = getattr(f, "radius", 1.0)
    rate = (-1.0 if getattr(f, "clockwise", False) else 1.0) * f.speed / radius
    r0 = np.asarray(ctx["initial"].xo) - ctx["reference"].center
    return {"radius": radius, "rate": rate, "theta0": float(np.arctan2(r0[1], r0[0]))}


def _centralized(s, ctx):
    c = s.controller
    friction, on = _friction(s, ctx)
    params = build_central(
        ctx["robots"], ctx["believed_payload"], _gains(c), k_phi=c.k_phi,
        friction=friction, **_timed_circle(s, ctx),
    )  # fmt: skip
    return CentralizedController(
        ctx["reference"], params, s.timing.period, ctx["v_I"], compensate=on,
        guard=c.energy_guard,
    )  # fmt: skip


def _tracking(s, ctx):
    c = s.controller
    friction, on = _friction(s, ctx)
    params = build_central(
        ctx["robots"], ctx["believed_payload"], _gains(c), omega_n=c.bandwidth,
        friction=friction, **_timed_circle(s, ctx),
    )  # fmt: skip
    # the baseline follows the radial reference about its circle's centre
    reference = build_reference(s, ctx["reference"].field, "radial")
    return TrackingController(reference, params, s.timing.period, ctx["v_I"], compensate=on)




def _minimal_plant(s: sc.Scenario, ctx: dict) -> MinimalPlant:
    return MinimalPlant(ctx["model"], substeps=ctx["timing"].substeps)


def mjcf_options(s: sc.Scenario) -> MjcfOptions:
    """The :class:`~pvfc.plants.mjcf.MjcfOptions` of ``plant.mujoco``.

    Parameters
    ----------
    s : Scenario
        The validated scenario; its ``plant.mujoco`` section is used.

    Returns
    -------
    MjcfOptions
    """
    return MjcfOptions(**s.plant.mujoco.model_dump())


def _mujoco_plant(s: sc.Scenario, ctx: dict) -> MujocoPlant:
    # the mujoco package itself is imported by the plant when one is built (start-up)
    model = ctx["model"]
    return MujocoPlant(
        model.robot_list, model.payload, mjcf_options(s), model.options, ctx["timing"].period,
        shape=s.payload.type,
    )  # fmt: skip


def _part(kind: str, s: sc.Scenario, ctx: dict):
    """The part of ``kind`` by the builder its section's ``type`` names."""
    return PARTS.part(kind, getattr(s, KINDS[kind]).type).builder()(s, ctx)


@dataclass(frozen=True)
class Built:
    """A scenario's closed loop and what the checks and metrics need besides it.

    Attributes
    ----------
    loop : the :class:`ClosedLoop`
    scenario : the resolved scenario
    robots : the plant's robots (one :class:`~pvfc.models.RobotParams` each)
    payload : the plant's payload
    believed_robots, believed_payload : the model the controllers and sensors use
    reference : the task (:class:`pvfc.parts.Reference`: its field, its orientation
        reference, its centre), as the controller holds it
    environment : the disturbances
    """

    loop: ClosedLoop
    scenario: sc.Scenario
    robots: list
    payload: Payload
    believed_robots: list
    believed_payload: Payload
    reference: object
    environment: Environment

    @property
    def field(self):
        """The task's velocity field (the reference's)."""
        return self.reference.field

    @property
    def center(self) -> np.ndarray:
        """The centre of the task's orientation reference (m)."""
        return self.reference.center


#: the sensors' static switches (:attr:`SensorSuite.branches`) by the scenario key that
#: sets each (a value switches a branch on when non-zero, or set)
SENSOR_BRANCHES = {
    "filter": "sensors.force.filter",
    "observer": "sensors.observer.type",
    "dead_reckoning": "sensors.dead_reckoning",
    "wheel_velocity": "sensors.encoders.velocity",
    "force_noise": "sensors.force.noise_std != 0",
    "phi_noise": "sensors.joint_encoder.noise_std != 0",
    "rate_noise": "sensors.encoders.noise_std != 0",
    "angle_noise": "sensors.encoders.angle_noise_std != 0",
    "slip": "sensors.encoders.slip_std != 0",
    "counts_per_rev": "sensors.encoders.counts_per_rev != 0",
    "joint_counts": "sensors.joint_encoder.counts_per_rev != 0",
    "force_saturation": "sensors.force.saturation set",
    "localisation": "sensors.localisation (periods between fixes, latency)",
}


def build_channel(s: sc.Scenario, period: float, n: int):
    """The scenario's command channel (:class:`pvfc.sim.channel.Channel`), or ``None``
    without a ``network:`` section or with an ideal one (no delay, jitter or loss: the
    loop's own period, bit for bit).

    Parameters
    ----------
    s : Scenario
    period : float
        The control period (s).
    n : int
        Robots.
    """
    net = s.network
    if net is None or net.ideal:
        return None
    f = jnp.asarray
    lo = net.loss
    return Channel(
        n, period, net.jitter.distribution, lo.model, net.reorder, net.max_delay,
        ChannelParams(f(net.delay), f(net.jitter.scale), f(lo.p), f(lo.p_gb), f(lo.p_bg),
                      f(lo.loss_good), f(lo.loss_bad), jnp.asarray(net.seed)),
    )  # fmt: skip


def structure_of(s: sc.Scenario) -> dict:
    """What a scenario compiles into its loop (shapes and branches), by scenario key;
    every other number is a traced leaf of the loop's :class:`LoopParams`.

    The sections compiled in as a whole (``field``, ``timing``, ``plant``, ``metrics``,
    ``disturbances``; with a plant other than ``minimal`` also ``robots``, ``payload``
    and ``initial``, of which an engine builds its model),
    the controller's type, ``v_I`` and switches (``energy_guard``, ``orientation``,
    friction compensation on or off, ``energy_recovery`` and ``rotation_compensation``
    set or not), the payload's
    type, the robot count and whether any robot has castor dynamics, and the sensors'
    branches (:data:`SENSOR_BRANCHES`): the sensors' values (bandwidth, noise levels,
    poles, resolutions, bias, range) are parameters.

    Parameters
    ----------
    s : Scenario
        A validated scenario.

    Returns
    -------
    dict
        JSON-serialisable; equal for two scenarios that one compiled loop runs.
    """
    d = s.model_dump(mode="json")
    c = d["controller"]
    out = {k: d[k] for k in ("field", "timing", "plant", "metrics", "disturbances")}
    if not PARTS.part("plant", s.plant.type).traced:
        # an engine's model is built from the robots, the payload and the start
        out.update({k: d[k] for k in ("robots", "payload", "initial")})
    out["controller.type"] = c["type"]
    out["controller.v_I"] = c["v_I"]
    for k in ("energy_guard", "orientation"):
        out[f"controller.{k}"] = c.get(k)
    out["controller.compensation on"] = _friction(s, None)[1]
    out["payload.type"] = d["payload"]["type"]
    robots = build_robots(s)
    out["robots"] = len(robots)
    out["castor dynamics"] = any(r.castor_mass > 0 or r.castor_inertia > 0 for r in robots)
    if s.network is not None:  # the channel's kinds and buffer; its values are parameters
        channel = build_channel(s, s.timing.period, len(robots))
        out["network"] = None if channel is None else channel.static
        out["network.split"] = s.network.split
    if s.schedule:  # its arrays are the program's constants (absent: the key as before)
        out["schedule"] = d["schedule"]
    if c.get("energy_recovery") is not None:  # a switch; its gain and exponent are leaves
        out["controller.energy_recovery"] = True
    if c.get("rotation_compensation") is not None:  # a switch; its β is a leaf
        out["controller.rotation_compensation"] = True
    if isinstance(s.sensors, sc.SensorsSpec):  # the suite: its values are parameters
        branches = build_sensors(s, len(robots)).branches
        out.update({SENSOR_BRANCHES[k]: v for k, v in branches.items()})
    else:  # a registered suite of its own: its section is compiled in as a whole
        out["sensors"] = d["sensors"]
    return out


def structure_key(s: sc.Scenario, duration: float | None = None) -> str:
    """:func:`structure_of` as canonical JSON, with the simulated time if given.

    Without ``duration`` it is the loop's ``structure``: loops with equal keys are one
    compiled program (they share it in the process and on disk), whatever their
    durations (the single run's chunk takes its sample count at the call,
    :mod:`pvfc.sim.compiled`). With it, the key of variants one batch can hold (their
    rows share one length: a study's groups).

    Parameters
    ----------
    s : Scenario
        A validated scenario.
    duration : float, optional
        The simulated time of the run (s).

    Returns
    -------
    str
        Equal for two scenarios whose loops are the same compiled program (and, with
        ``duration``, that run as long).
    """
    key = structure_of(s)
    if duration is not None:
        key["duration"] = duration
    return json.dumps(key, sort_keys=True)


def build(s: sc.Scenario, duration: float | None = None) -> Built:
    """Every part of a validated scenario and their :class:`ClosedLoop`.

    Parameters
    ----------
    s : Scenario
        A validated scenario.
    duration : float, optional
        Override of ``s.duration`` (s).

    Returns
    -------
    Built

    Raises
    ------
    ValueError
        Naming the field, for values the schema cannot check alone.

    Notes
    -----
    The controller, the sensors and the plant are built by the registered builders
    (:data:`pvfc.registry.PARTS`) as ``build(scenario, context)``; the context is a
    dict of what the scenario's sections make together:

    ``robots``, ``believed_payload``
        The robots and the payload as the controller and sensors believe them
        (``controller.model``).
    ``plant_robots``, ``payload``
        The true ones (the plant's).
    ``model``
        The minimal-coordinate plant model (:class:`pvfc.models.Plant`: the true
        robots, payload and friction).
    ``reference``
        The task (:class:`pvfc.parts.Reference`: the field, its orientation reference,
        self-pacing).
    ``initial``
        The plant's initial state (:class:`pvfc.models.plant.PlantState`).
    ``timing``
        The :class:`~pvfc.sim.timing.Timing` (period, substeps, duration).
    ``v_I``
        The internal-force command, ``t -> value``.
    """
    # every loop is built here: float64 before the first parameter array exists (a
    # build in float32 ran with other numbers, and a second build failed to reuse it)
    ensure_x64()
    robots = build_robots(s)
    payload = build_payload(s)
    po = s.plant
    options = PlantOptions(
        viscous=po.viscous,
        coulomb=po.coulomb,
        coulomb_smoothing=po.coulomb_smoothing,
        torque_limit=float("inf") if po.torque_limit is None else po.torque_limit,
        castor_rolling=po.castor_rolling,
        castor_smoothing=po.castor_smoothing,
        current_loop=0.0 if po.current_loop is None else po.current_loop.time_constant,
    )
    kind = getattr(po, "type", "minimal")
    if po.current_loop is not None and kind != "minimal":
        raise ValueError(
            f"plant.current_loop: the current-loop lag is modelled by plant.type = minimal, "
            f"got plant.type = {kind!r}; remove plant.current_loop (null) or use minimal"
        )
    model = Plant(robots, payload, options)
    reference = build_reference(s)
    c = s.controller
    bp = c.model.payload
    if bp.attachments is not None and len(bp.attachments) != len(payload.attachments):
        raise ValueError(
            f"controller.model.payload.attachments has {len(bp.attachments)} points for "
            f"{len(payload.attachments)} robots"
        )
    believed = Payload(
        mass=payload.mass if bp.mass is None else bp.mass,
        inertia=payload.inertia if bp.inertia is None else bp.inertia,
        attachments=payload.attachments if bp.attachments is None
        else np.asarray(bp.attachments, dtype=float),
    )  # fmt: skip
    believed_robots = build_believed_robots(s, robots)
    initial = build_initial(s, model, reference)
    timing = Timing(
        mode=s.timing.mode,
        period=s.timing.period,
        substeps=s.timing.n_substeps,
        duration=s.duration if duration is None else duration,
        log_every=s.timing.log_every,
    )
    ctx = {
        "robots": believed_robots, "believed_payload": believed, "plant_robots": robots,
        "payload": payload, "model": model, "reference": reference, "initial": initial,
        "timing": timing, "v_I": build_signal(c.v_I),
    }  # fmt: skip
    controller = _part("controller", s, ctx)
    plant = _part("plant", s, ctx)
    environment = build_environment(s)
    sensors = _part("sensors", s, ctx)
    channel = build_channel(s, timing.period, len(robots))
    params = LoopParams(
        plant=plant.params(),
        sensors=sensors.params(stack_robots(believed_robots)),
        controller=controller.params(),
        seed=jnp.asarray(s.seed),
        network=None if channel is None else channel.params(),
    )
    loop = ClosedLoop(
        plant,
        sensors,
        controller,
        timing,
        Initial(initial, initial.nu),
        environment=environment,
        params=params,
        structure=structure_key(s),
        network=channel,
    )
    return Built(
        loop, s, robots, payload, believed_robots, believed, controller.reference, environment
    )
