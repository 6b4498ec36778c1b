"""From a validated :class:`Scenario` to its parts and their :class:`ClosedLoop`.

The registries here map each scenario section's ``type`` to the function that builds
its part: adding a controller is one class (``pvfc.control``), one spec
(``pvfc.scenarios.schema``) and one entry of :data:`CONTROLLERS` (docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from pvfc.control.baselines import TrackingController
from pvfc.control.centralized import CentralizedController, build_central
from pvfc.control.decentralized import (
    DecentralizedController,
    DecentralizedGains,
    build_controllers,
)
from pvfc.fields import CircleField, ellipse_field
from pvfc.models import Payload, Plant, PlantOptions, nomad_scout, regular_polygon, rigid_body, rod
from pvfc.models import robot as rb
from pvfc.models.environment import Environment, Hold, Post, Push, Wall
from pvfc.plants.minimal import MinimalPlant
from pvfc.plants.mjcf import MjcfOptions
from pvfc.plants.mujoco import MujocoPlant
from pvfc.scenarios import schema as sc
from pvfc.sensors.observer import PhiObserver
from pvfc.sensors.suite import SensorSuite
from pvfc.sim.loop import ClosedLoop, Initial, LoopParams
from pvfc.sim.timing import Timing

PRESETS = {"nomad_scout": nomad_scout}


def build_robots(s: sc.Scenario):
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


def build_payload(s: sc.Scenario):
    p = s.payload
    if isinstance(p, sc.RodSpec):
        return rod(p.half_length, p.mass, p.inertia)
    if isinstance(p, sc.PolygonSpec):
        return regular_polygon(p.n, p.radius, p.mass, p.inertia)
    return rigid_body(p.mass, p.inertia, [list(a) for a in p.attachments])


def build_field(s: sc.Scenario):
    f = s.field
    if isinstance(f, sc.CircleSpec):
        return CircleField(f.center, f.radius, f.speed, f.epsilon, f.clockwise)
    return ellipse_field(f.center, f.semi_axes, f.angle, f.speed, f.gain, f.clockwise)


def build_signal(sig):
    if isinstance(sig, int | float):
        value = float(sig)
        return lambda t: jnp.asarray(value)
    if isinstance(sig, sc.ConstantSignal):
        return lambda t: jnp.asarray(sig.value)
    if isinstance(sig, sc.StepSignal):
        return lambda t: jnp.where(t < sig.time, sig.before, sig.after)
    return lambda t: sig.offset + sig.amplitude * jnp.sin(2 * jnp.pi * sig.frequency * t)


def build_sensors(s: sc.Scenario, n: int) -> SensorSuite:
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
        force_noise=se.force.noise_std,
        force_bias=tuple(se.force.bias),
        phi_noise=se.joint_encoder.noise_std,
        rate_noise=se.encoders.noise_std,
    )


#: disturbance type → its part (plain dataclasses of pvfc.models.environment)
DISTURBANCES = {"push": Push, "wall": Wall, "post": Post, "hold": Hold}


def build_environment(s: sc.Scenario) -> Environment:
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


def build_initial(s: sc.Scenario, plant: Plant, field, center):
    ini = s.initial
    xo = np.array([ini.object.x, ini.object.y])
    phi_off = getattr(s.controller, "phi_off", 0.0)
    if ini.object.phi == "desired":
        r = xo - center
        phi = float(np.arctan2(r[1], r[0]) + phi_off)
    else:
        phi = float(ini.object.phi)
    nu = jnp.asarray(ini.velocity, dtype=float)
    v = np.asarray(field(jnp.asarray(xo)))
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


def _decentralized(s, ctx):
    c = s.controller
    n = len(ctx["robots"])
    rho = c.rho if c.rho is not None else [1.0 / n] * n
    params = build_controllers(ctx["robots"], ctx["believed_payload"], rho, _gains(c))
    return DecentralizedController(ctx["field"], ctx["center"], params, s.timing.period, ctx["v_I"])


def _timed_circle(s, ctx) -> dict:
    """The tracking baseline's timed circle: radius, signed rate, initial angle."""
    f = s.field
    radius = getattr(f, "radius", 1.0)
    rate = (-1.0 if getattr(f, "clockwise", False) else 1.0) * f.speed / radius
    r0 = np.asarray(ctx["initial"].xo) - ctx["center"]
    return {"radius": radius, "rate": rate, "theta0": float(np.arctan2(r0[1], r0[0]))}


def _centralized(s, ctx):
    c = s.controller
    params = build_central(
        ctx["robots"], ctx["believed_payload"], _gains(c), k_phi=c.k_phi, **_timed_circle(s, ctx)
    )
    return CentralizedController(ctx["field"], ctx["center"], params, s.timing.period, ctx["v_I"])


def _tracking(s, ctx):
    c = s.controller
    params = build_central(
        ctx["robots"], ctx["believed_payload"], _gains(c), omega_n=c.bandwidth,
        **_timed_circle(s, ctx),
    )  # fmt: skip
    return TrackingController(ctx["field"], ctx["center"], params, s.timing.period, ctx["v_I"])


#: controller type → builder ``(scenario, context) -> Controller``
CONTROLLERS = {"decentralized": _decentralized, "centralized": _centralized, "tracking": _tracking}


def _minimal_plant(s: sc.Scenario, model: Plant, timing: Timing):
    return MinimalPlant(model, substeps=timing.substeps)


def mjcf_options(s: sc.Scenario) -> MjcfOptions:
    """The :class:`~pvfc.plants.mjcf.MjcfOptions` of ``plant.mujoco``."""
    return MjcfOptions(**s.plant.mujoco.model_dump())


def _mujoco_plant(s: sc.Scenario, model: Plant, timing: Timing):
    # the mujoco package itself is imported by the plant when one is built (start-up)
    return MujocoPlant(
        model.robot_list, model.payload, mjcf_options(s), model.options, timing.period,
        shape=s.payload.type,
    )  # fmt: skip


#: plant type → builder ``(scenario, minimal model, timing) -> plant``
PLANTS = {"minimal": _minimal_plant, "mujoco": _mujoco_plant}


@dataclass(frozen=True)
class Built:
    """A scenario's closed loop and what the checks and metrics need besides it.

    Attributes
    ----------
    loop : the :class:`ClosedLoop`
    scenario : the resolved scenario
    robots : the plant's robots (one :class:`~pvfc.models.RobotParams` each)
    payload : the plant's payload
    field, center : the task's velocity field and orientation centre
    environment : the disturbances
    """

    loop: ClosedLoop
    scenario: sc.Scenario
    robots: list
    payload: Payload
    field: object
    center: np.ndarray
    environment: Environment


def build(s: sc.Scenario, duration: float | None = None) -> Built:
    """Every part of a validated scenario and their :class:`ClosedLoop`.

    Raises
    ------
    ValueError
        Naming the field, for values the schema cannot check alone.
    """
    robots = build_robots(s)
    payload = build_payload(s)
    po = s.plant
    options = PlantOptions(
        viscous=po.viscous,
        coulomb=po.coulomb,
        coulomb_smoothing=po.coulomb_smoothing,
        torque_limit=float("inf") if po.torque_limit is None else po.torque_limit,
    )
    model = Plant(robots, payload, options)
    field = build_field(s)
    center = np.asarray(s.field.center, dtype=float)
    c = s.controller
    ap = c.assumed_payload
    believed = Payload(
        mass=payload.mass if ap.mass is None else ap.mass,
        inertia=payload.inertia if ap.inertia is None else ap.inertia,
        attachments=payload.attachments,
    )
    initial = build_initial(s, model, field, center)
    ctx = {
        "robots": robots, "believed_payload": believed, "field": field, "center": center,
        "initial": initial, "v_I": build_signal(c.v_I),
    }  # fmt: skip
    controller = CONTROLLERS[c.type](s, ctx)
    timing = Timing(
        mode=s.timing.mode,
        period=s.timing.period,
        substeps=s.timing.n_substeps,
        duration=s.duration if duration is None else duration,
        log_every=s.timing.log_every,
    )
    plant = PLANTS[po.type](s, model, timing)
    environment = build_environment(s)
    params = LoopParams(
        plant=plant.params(),
        sensors=model.robots,
        controller=controller.params(),
        seed=jnp.asarray(s.seed),
    )
    loop = ClosedLoop(
        plant,
        build_sensors(s, model.n),
        controller,
        timing,
        Initial(initial, initial.nu),
        field=field,
        center=center,
        environment=environment,
        params=params,
    )
    return Built(loop, s, robots, payload, field, center, environment)
