"""The identification experiments, run in simulation on :mod:`pvfc.models.robot` alone,
and their logs (docs/identification.md).

A robot alone is not a scenario (a scenario is robots carrying a payload), so these
runs are built here directly on the robot's equations (MODEL.md §3), with the same
wheel friction as :meth:`pvfc.models.plant.Plant.effective_torques` and the same
4096-count encoders as :func:`pvfc.sensors.quantize`:

- ``ground``: the robot on the floor, each wheel driven by a multisine torque
  (:class:`~pvfc.identify.excitation.Multisine`), open loop, from rest;
- ``lifted``: the same robot on blocks, wheels free (``I_w ϕ̈ = τ − friction``): the
  run that separates the wheels' inertia from the body's (on the floor they enter only
  as ``m_b + 2 I_w/r_w²`` and ``I_b + 2 I_w b²/r_w²``, :mod:`pvfc.identify.estimate`);
- ``straight``: a straight run of a nominal length by the robot's own odometry, the
  distance travelled measured (the scale of the wheel radius);
- ``umbmark``: UMBmark's squares (Borenstein & Feng 1996), clockwise and
  counter-clockwise, driven by the robot's own odometry, the return position measured.

Each record logs only what a robot and a tape measure give: timestamps, encoder counts,
commanded torques, measured positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.identify.excitation import Multisine
from pvfc.identify.odometry import drive
from pvfc.integrators import RK4
from pvfc.models import robot as rb
from pvfc.models.robot import RobotParams
from pvfc.runtime import ensure_x64

__all__ = ["Friction", "Protocol", "excitation_record", "odometry_records", "simulate_alone"]

Array = jax.Array


@dataclass(frozen=True)
class Friction:
    """Wheel friction ``τ_f = v ϕ̇ + c tanh(ϕ̇/ω_s)`` per wheel (MODEL.md §6).

    Attributes
    ----------
    viscous : float
        ``v`` (N m s/rad).
    coulomb : float
        ``c`` (N m).
    coulomb_smoothing : float
        ``ω_s`` (rad/s), a structural constant of the model (not identified).
    """

    viscous: float = 0.0002
    coulomb: float = 0.0004
    coulomb_smoothing: float = 0.05


@dataclass(frozen=True)
class Protocol:
    """The identification protocol of one robot (the ``identify`` preset's values).

    Attributes
    ----------
    excitation : Multisine
        The floor run's torques.
    lifted : Multisine
        The run on blocks' torques.
    duration : float
        Each excitation run's length (s).
    period : float
        Control (and logging) period (s).
    substeps : int
        RK4 substeps per period of the simulated robot.
    counts_per_rev : int
        Wheel encoder resolution.
    side : float
        UMBmark square side (m).
    runs : int
        UMBmark runs per direction.
    straight : float
        The straight run's nominal length (m).
    tape_std : float
        Standard deviation of the tape-measured positions (m).
    seed : int
        Seeds the tape measurements.
    """

    excitation: Multisine = field(
        default_factory=lambda: Multisine(amplitude=0.4, band=(0.2, 2.0), period=20.0, seed=0))
    lifted: Multisine = field(
        default_factory=lambda: Multisine(amplitude=0.02, band=(0.2, 2.0), period=20.0, seed=1))
    duration: float = 20.0
    period: float = 0.002
    substeps: int = 2
    counts_per_rev: int = 4096
    side: float = 4.0
    runs: int = 5
    straight: float = 10.0
    tape_std: float = 0.001
    seed: int = 0


def _friction_torque(fr, rates):
    """``v ϕ̇ + c tanh(ϕ̇/ω_s)`` (MODEL.md §6), ``fr = (v, c, ω_s)``."""
    return fr[0] * rates + fr[1] * jnp.tanh(rates / fr[2])


def _ground_rhs(p: RobotParams, fr, castor: bool):
    """``ẏ`` of ``y = (x, y, θ, β, ϕ_R, ϕ_L, ζ1, ζ2)`` under held wheel torques ``u``."""

    def f(y, u):
        th, be, eta = y[2], y[3], y[6:8]
        rates = rb.wheel_rates(p, eta)
        M = rb.mass_matrix(p, th, be, castor)
        rhs = rb.input_matrix(p) @ (u - _friction_torque(fr, rates)) - rb.bias(p, th, be, eta, castor)
        return jnp.concatenate(
            [
                jnp.stack([-eta[0] * jnp.sin(th), eta[0] * jnp.cos(th), eta[1]]),
                rb.castor_rate(p, be, eta)[None],
                rates,
                jnp.linalg.solve(M, rhs),
            ]
        )

    return f


def _lifted_rhs(p: RobotParams, fr):
    """``ẏ`` of ``y = (ϕ_R, ϕ_L, ϕ̇_R, ϕ̇_L)``: wheels free, ``I_w ϕ̈ = τ − τ_f``."""

    def f(y, u):
        return jnp.concatenate([y[2:], (u - _friction_torque(fr, y[2:])) / p.I_w])

    return f


def simulate_alone(
    p: RobotParams,
    friction: Array,
    u: Array,
    period: float,
    substeps: int,
    lifted: bool = False,
    castor: bool = False,
) -> Array:
    """Wheel angles of one robot under held torques, from rest (traceable in ``p``).

    Parameters
    ----------
    p : RobotParams
        The robot (any leaf may be traced: output-error identification differentiates
        through this function).
    friction : (3,) array
        ``(v, c, ω_s)`` of :class:`Friction`.
    u : (n, 2) array
        Wheel torques ``(τ_R, τ_L)`` held over each period (N m).
    period : float
        Control period (s).
    substeps : int
        RK4 steps per period.
    lifted : bool
        The robot on blocks (wheels free) instead of on the floor.
    castor : bool
        Include the castor's mass terms (:func:`pvfc.models.robot.castor_terms`).

    Returns
    -------
    (n + 1, 2) array
        ``(ϕ_R, ϕ_L)`` at the periods' starts and the last period's end (rad).
    """
    f = _lifted_rhs(p, friction) if lifted else _ground_rhs(p, friction, castor)
    y0 = jnp.zeros(4 if lifted else 8)
    i_phi = slice(0, 2) if lifted else slice(4, 6)
    h = period / substeps

    def period_step(y, uk):
        def sub(_, yy):
            return RK4.step(lambda _t, z: f(z, uk), 0.0, yy, h)

        y1 = jax.lax.fori_loop(0, substeps, sub, y)
        return y1, y1[i_phi]

    _, phis = jax.lax.scan(period_step, y0, jnp.asarray(u))
    return jnp.concatenate([y0[i_phi][None], phis])


def counts_of(angles: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Encoder counts ``⌊ϕ cpr / 2π⌋`` (as :func:`pvfc.sensors.quantize`), int64.

    Parameters
    ----------
    angles : ndarray
        Wheel angles (rad).
    counts_per_rev : int
        Resolution.

    Returns
    -------
    ndarray of int64
    """
    return np.floor(np.asarray(angles) * counts_per_rev / (2.0 * np.pi)).astype(np.int64)


def excitation_record(
    p: RobotParams, friction: Friction, protocol: Protocol, lifted: bool = False
) -> dict:
    """One excitation run's log: timestamps, wheel encoder counts, commanded torques.

    Parameters
    ----------
    p : RobotParams
        The true robot.
    friction : Friction
        Its true wheel friction.
    protocol : Protocol
        Excitation, duration, period, encoders.
    lifted : bool
        On blocks (wheels free) instead of on the floor.

    Returns
    -------
    dict
        ``time`` (n+1,) s, ``counts`` (n+1, 2) int, ``torque`` (n+1, 2) N m (the torque
        held from each timestamp on; the last row repeats the last torque).
    """
    ensure_x64()
    T = protocol.period
    n = round(protocol.duration / T)
    t = np.arange(n + 1) * T
    ms = protocol.lifted if lifted else protocol.excitation
    u = ms.torques(t)
    fr = jnp.array([friction.viscous, friction.coulomb, friction.coulomb_smoothing])
    sim = jax.jit(simulate_alone, static_argnums=(3, 4, 5))
    phi = np.asarray(sim(p, fr, jnp.asarray(u[:-1]), T, protocol.substeps, lifted))
    return {"time": t, "counts": counts_of(phi, protocol.counts_per_rev), "torque": u}


def odometry_records(p_true: RobotParams, believed: RobotParams, protocol: Protocol) -> dict:
    """The straight run and UMBmark's squares, driven by the robot's own odometry.

    The robot turns its wheels so that its odometry (the ``believed`` ``r_w``, ``b``,
    the commanded angles rounded to whole encoder counts) reads a straight line of
    ``protocol.straight`` m ``protocol.runs`` times, then as many squares of side ``protocol.side``
    each way, stopping at a square's corners to turn on the spot by ±90°
    (:func:`pvfc.identify.odometry.drive`, exact arcs of the true wheels). The true
    robot's positions at the end are measured with a tape (seeded noise
    ``protocol.tape_std``) in the start frame: ``x`` ahead of the start heading, ``y``
    to its left (Borenstein & Feng's frame).

    Parameters
    ----------
    p_true : RobotParams
        The true robot (its ``r_w``, ``b``).
    believed : RobotParams
        What its odometry uses.
    protocol : Protocol
        Square side, runs, straight length, encoder resolution, tape noise, seed.

    Returns
    -------
    dict
        ``straight``: the measured distance, mean of ``runs`` runs (m); ``cw`` and ``ccw``: ``(runs, 2)``
        measured return positions (m); ``r_w``, ``b``: the odometry's values.
    """
    rng = np.random.default_rng(protocol.seed)
    wheels = (float(p_true.r_w), float(p_true.r_w), float(p_true.b))
    odo = (float(believed.r_w), float(believed.b))
    out = {"r_w": odo[0], "b": odo[1], "counts_per_rev": protocol.counts_per_rev,
           "tape_std": protocol.tape_std}
    end = drive(wheels, odo, "straight", protocol.straight, protocol.counts_per_rev)
    ends = end[None, :] + rng.normal(0.0, protocol.tape_std, (protocol.runs, 2))
    out["straight"] = float(np.mean(np.hypot(ends[:, 0], ends[:, 1])))
    for name in ("cw", "ccw"):
        end = drive(wheels, odo, name, protocol.side, protocol.counts_per_rev)
        out[name] = end[None, :] + rng.normal(0.0, protocol.tape_std, (protocol.runs, 2))
    return out
