"""From a validated :class:`Scenario` to the engine's :class:`Setup`."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pvfc.control.centralized import build_central
from pvfc.control.decentralized import DecentralizedGains, build_controllers
from pvfc.fields import CircleField, ellipse_field
from pvfc.models import Payload, Plant, PlantOptions, nomad_scout, regular_polygon, rigid_body, rod
from pvfc.models import robot as rb
from pvfc.scenarios import schema as sc
from pvfc.sensors.observer import PhiObserver
from pvfc.sim.disturbances import build_wrench
from pvfc.sim.setup import SensorSetup, Setup, Timing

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


def build_sensors(s: sc.Scenario) -> SensorSetup:
    se = s.sensors
    return SensorSetup(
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


def build_setup(s: sc.Scenario, duration: float | None = None) -> Setup:
    """Everything the engine needs, from a validated scenario."""
    robots = build_robots(s)
    payload = build_payload(s)
    po = s.plant
    options = PlantOptions(
        viscous=po.viscous,
        coulomb=po.coulomb,
        coulomb_smoothing=po.coulomb_smoothing,
        torque_limit=float("inf") if po.torque_limit is None else po.torque_limit,
    )
    plant = Plant(robots, payload, options)
    field = build_field(s)
    center = np.asarray(s.field.center, dtype=float)
    c = s.controller
    n = plant.n
    rho = c.rho if c.rho is not None else [1.0 / n] * n
    gains = DecentralizedGains(
        mu=c.mu,
        energy_ref=c.energy_ref,
        flywheel_ref=c.flywheel_ref,
        gamma_ref=c.gamma_ref,
        Kp=c.Kp,
        Kd=c.Kd,
        phi_off=c.phi_off,
        feedforward=1.0 if c.feedforward else 0.0,
    )
    ap = c.assumed_payload
    assumed = Payload(
        mass=payload.mass if ap.mass is None else ap.mass,
        inertia=payload.inertia if ap.inertia is None else ap.inertia,
        attachments=payload.attachments,
    )
    initial = build_initial(s, plant, field, center)
    if c.type == "decentralized":
        controller = build_controllers(robots, assumed, rho, gains)
    else:
        f = s.field
        radius = getattr(f, "radius", 1.0)
        rate = (-1.0 if getattr(f, "clockwise", False) else 1.0) * f.speed / radius
        r0 = np.asarray(initial.xo) - center
        controller = build_central(
            robots,
            assumed,
            gains,
            k_phi=c.k_phi,
            omega_n=c.bandwidth,
            radius=radius,
            rate=rate,
            theta0=float(np.arctan2(r0[1], r0[0])),
        )
    wrench, env_update = build_wrench(s.disturbances)
    timing = Timing(
        mode=s.timing.mode,
        period=s.timing.period,
        substeps=s.timing.n_substeps,
        duration=s.duration if duration is None else duration,
        log_every=s.timing.log_every,
    )
    return Setup(
        plant=plant,
        field=field,
        center=center,
        controller=controller,
        sensors=build_sensors(s),
        timing=timing,
        initial=initial,
        v_I=build_signal(c.v_I),
        wrench=wrench,
        env_update=env_update,
        controller_type=c.type,
        seed=s.seed,
    )
