"""The decentralized PVFC of robot i (paper §4, eqs. 39–80; MODEL.md §5 steps 1–6).

Each robot runs :func:`robot_control` on its own parameters, its own measurement and
its own state (its flywheel and its copy of the task's state, e.g. the pseudo-time of a
self-paced path). Nothing else is an argument, so robot ``i`` cannot read robot ``j``'s
data; the engine applies it to all robots with ``jax.vmap``. The task is a
:class:`pvfc.parts.Reference`: one law serves a plain field (virtual mass ``c_i``) and a
self-paced path (augmented virtual mass ``(c_i, m_s,i)``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.objectlevel import grasp_pinv_and_squeeze, point_mass_pvfc
from pvfc.linalg import mtv, mv, perp, rot, vdot, wrap
from pvfc.models import robot as rb
from pvfc.models.payload import Payload
from pvfc.models.plant import stack_robots
from pvfc.models.robot import RobotParams
from pvfc.params import is_concrete, pytree_dataclass, require
from pvfc.parts import Measurement, Reference

Array = jax.Array


@pytree_dataclass
class DecentralizedGains:
    """Design parameters shared by all robots (MODEL.md §5).

    Attributes
    ----------
    mu : virtual joint mass ``μ`` (kg), > 0 (the paper: 1; see §7 for its limit)
    energy_ref : ``Ē_ref`` (J/kg); robot i uses ``Ē_i = c_i Ē_ref``, ``c_i = μ + ρ_i m``
    flywheel_ref : ``M_F,ref``; ``M_F,i = c_i M_F,ref``
    gamma_ref : ``γ_ref``; ``γ_i = γ_ref / c_i``
    Kp, Kd : orientation PD gains (N m/rad, N m s/rad)
    phi_off : ``φ_off`` (rad), the object's angle relative to the radial direction
    feedforward : scale of the ``I_o φ̈_d`` feed-forward (0 = off, 1 = on)
    """

    mu: float = 1.0
    energy_ref: float = 0.5
    flywheel_ref: float = 1.0
    gamma_ref: float = 10.0
    Kp: float = 2.0
    Kd: float = 1.0
    phi_off: float = 0.0
    feedforward: float = 0.0

    def __post_init__(self):
        for name in ("mu", "energy_ref", "flywheel_ref", "gamma_ref"):
            require(self, name, 0.0, owner="controller")
        for name in ("Kp", "Kd", "feedforward"):
            require(self, name, 0.0, strict=False, owner="controller")


@pytree_dataclass
class RobotController:
    """Everything robot ``i`` knows statically: its own parameters, its share and gains,
    and the object's geometry and inertia (MODEL.md §5).

    Build with :func:`build_controllers`; the leaves are stacked over robots.

    Attributes
    ----------
    robot : RobotParams
        Robot ``i``'s own parameters as it knows them.
    attachment : (2,) array
        ``a_i``, its joint point in the object frame (m).
    torque_row : (2,) array
        Its rows of ``W_b⁺ [0, 0, 1]ᵀ`` (1/m): its share of a unit object torque, in the
        object frame (:func:`~pvfc.control.objectlevel.grasp_pinv_and_squeeze`).
    squeeze : (2,) array
        ``n_i``, its internal-force direction in the object frame (``v_I > 0``
        compresses).
    c : scalar array
        ``c_i = μ + ρ_i m`` (kg), the mass of its virtual system (eqs. 69–70).
    energy : scalar array
        ``Ē_i = c_i Ē_ref`` (J).
    flywheel : scalar array
        ``M_F,i = c_i M_F,ref``.
    gamma : scalar array
        ``γ_i = γ_ref / c_i``.
    mu : scalar array
        Virtual joint mass ``μ`` (kg).
    Kp, Kd : scalar array
        Orientation PD gains (N m/rad, N m s/rad).
    phi_off : scalar array
        ``φ_off`` (rad).
    feedforward : scalar array
        Scale of the ``I_o φ̈_d`` feed-forward (0 or 1).
    inertia : scalar array
        The object's yaw inertia ``I_o`` (kg m²).
    comp_viscous, comp_coulomb : scalar array
        The wheel friction the minor loop adds back: viscous (N m s/rad) and Coulomb
        (N m), the believed values times ``controller.compensation``.
    comp_smoothing : scalar array
        ``ω_s`` (rad/s) of the Coulomb term's ``tanh(ϕ̇/ω_s)``.
    reference : pytree
        Robot ``i``'s values of the task (:meth:`pvfc.parts.Reference.params`, e.g. the
        pseudo-time's inertia ``m_s,i`` and ``s(0)``); ``()`` for a plain field.
    recovery : EnergyRecovery or ()
        The closed-loop energy compensation of Dang et al.
        (:class:`pvfc.control.scheduled.EnergyRecovery`); ``()`` without it.
    rotation : scalar array or ()
        ``β``, the fraction of the virtual joint masses' rotational inertia ``μΣ|a|²``
        that step 5 cancels with the estimated ``φ̈`` (:func:`rotation_term`;
        ``controller.rotation_compensation``); ``()``: all of it, the paper's step 5.
    """

    robot: RobotParams
    attachment: Array  # a_i, object frame
    torque_row: Array  # robot i's rows of W_b⁺ [0, 0, 1]
    squeeze: Array  # n_i, object frame
    c: Array  # μ + ρ_i m
    energy: Array  # Ē_i
    flywheel: Array  # M_F,i
    gamma: Array  # γ_i
    mu: Array
    Kp: Array
    Kd: Array
    phi_off: Array
    feedforward: Array
    inertia: Array  # I_o
    comp_viscous: Array  # compensated viscous wheel friction (N m s/rad)
    comp_coulomb: Array  # compensated Coulomb wheel friction (N m)
    comp_smoothing: Array  # ω_s of its tanh (rad/s)
    reference: Any = ()
    recovery: Any = ()
    rotation: Any = ()


class FlywheelState(NamedTuple):
    """A PVFC controller's state: its flywheel(s) and the task's state it holds (leaves
    stacked over robots in the decentralized law).

    Attributes
    ----------
    flywheel : array
        ``q̇_F,i`` (one per robot; the centralized law's one flywheel: a scalar).
    reference : pytree
        The reference's state (:meth:`pvfc.parts.Reference.init`; robot ``i``'s copy of
        the pseudo-time), ``()`` for a plain field.
    """

    flywheel: Array
    reference: Any


class ControlOutput(NamedTuple):
    """What robot ``i``'s law computes in one evaluation (leaves stacked under ``vmap``).

    Attributes
    ----------
    u : (2,) array
        Wheel torques ``(τ_R, τ_L)`` (N m).
    tau_flywheel : scalar array
        ``τ_F`` of the virtual flywheel.
    energy : scalar array
        ``E_i = ½ c_i |ẋ_o|² + ½ M_F,i q̇_F²`` (J), the robot's virtual energy.
    phi_desired : scalar array
        ``φ_d`` (rad).
    nu_prime : (2,) array
        ``ν'_i = ν'_pvfc,i + ν'_I,i`` (N, world frame; eq. 71).
    xo : (2,) array
        Robot ``i``'s estimate of ``x_o`` (m).
    xo_dot : (2,) array
        Its estimate of ``ẋ_o`` (m/s).
    """

    u: Array  # (2,) wheel torques (τ_R, τ_L)
    tau_flywheel: Array  # τ_F of the virtual flywheel
    energy: Array  # E_i = ½ c_i |ẋ_o|² + ½ M_F,i q̇_F²
    phi_desired: Array
    nu_prime: Array  # ν'_i (2,)
    xo: Array  # robot i's estimate of x_o
    xo_dot: Array


def build_controllers(
    robots, payload: Payload, rho, gains: DecentralizedGains, friction=(0.0, 0.0, 0.05)
) -> RobotController:
    """Per-robot static knowledge, stacked over robots (leaves of shape ``(N, …)``).

    Parameters
    ----------
    robots
        The robots as the controllers believe them (one :class:`RobotParams` or one each).
    payload
        The payload as believed (mass, inertia, attachment points).
    rho
        Load shares ``ρ_i`` (N,), ``Σ ρ_i = 1``.
    gains
        :class:`DecentralizedGains`.
    friction
        ``(viscous, coulomb, ω_s)``: the wheel friction the minor loop adds back, already
        scaled by the compensation fraction (zeros: no compensation).

    Raises
    ------
    ValueError
        If ``ρ`` has the wrong length or does not sum to 1 (when concrete).

    Every value but the robots' stacking and the attachment geometry may be traced
    (the gains, ``ρ``, the payload's mass and inertia, the friction): the derived
    ``c_i = μ + ρ_i m``, ``Ē_i``, ``M_F,i``, ``γ_i`` are then functions of them
    (``pvfc tune``, :mod:`pvfc.analysis.tunable`).
    """
    a = np.asarray(payload.attachments, dtype=float)
    N = a.shape[0]
    if isinstance(robots, RobotParams):
        robots = [robots] * N
    if is_concrete(rho) or isinstance(rho, list | tuple):
        rho = np.asarray(rho, dtype=float)
        if rho.shape != (N,):
            raise ValueError(
                f"controller.rho must have {N} entries (one per robot), got {rho.tolist()}"
            )
        if abs(rho.sum() - 1.0) > 1e-9:
            raise ValueError(
                f"controller.rho must sum to 1, got sum {rho.sum():.12g} ({rho.tolist()})"
            )
        if np.any(rho < 0):
            raise ValueError(f"controller.rho must be >= 0, got {rho.tolist()}")
    torque_rows, squeeze = grasp_pinv_and_squeeze(a)
    # jnp on concrete values rounds as NumPy did; on traced gains (tuning) it is the
    # same algebra, differentiable
    c = gains.mu + jnp.asarray(rho, dtype=float) * payload.mass

    def full(v):
        return jnp.broadcast_to(jnp.asarray(v, dtype=float), (N,))

    return RobotController(
        robot=stack_robots(robots),
        attachment=jnp.asarray(a),
        torque_row=jnp.asarray(torque_rows),
        squeeze=jnp.asarray(squeeze),
        c=jnp.asarray(c),
        energy=jnp.asarray(c * gains.energy_ref),
        flywheel=jnp.asarray(c * gains.flywheel_ref),
        gamma=jnp.asarray(gains.gamma_ref / c),
        mu=full(gains.mu),
        Kp=full(gains.Kp),
        Kd=full(gains.Kd),
        phi_off=full(gains.phi_off),
        feedforward=full(gains.feedforward),
        inertia=full(payload.inertia),
        comp_viscous=full(friction[0]),
        comp_coulomb=full(friction[1]),
        comp_smoothing=full(friction[2]),
    )


def robot_control(
    reference: Reference, k: RobotController, meas: Measurement, state: FlywheelState,
    v_I: Array,
) -> tuple[ControlOutput, Array]:  # fmt: skip
    """Robot ``i``'s wheel torques from its own signals (MODEL.md §5 steps 1–6).

    Step 2 runs PVFC on robot ``i``'s augmented virtual system: ``c_i I₂`` on ``x_o``
    for a plain field, ``diag(c_i I₂, m_s,i)`` on ``(x_o, s_i)`` for a self-paced path
    (paper §2.1, refs. (4)(5); docs/fields.md), with its own flywheel and its own copy
    of the task's state. The orientation reference (step 3) is the task's.

    Parameters
    ----------
    reference
        The task (static knowledge shared by design).
    k
        Robot ``i``'s :class:`RobotController` (one row of the stacked pytree).
    meas
        Robot ``i``'s :class:`Measurement`.
    state
        Its :class:`FlywheelState`: ``q̇_F,i`` and its reference state.
    v_I
        The internal-force command at this instant (N).

    Returns
    -------
    out : ControlOutput
        Torques, ``τ_F``, the virtual energy (the task's coordinates' share included),
        ``φ_d``, ``ν'_i`` and the object estimate.
    accel : (dim,) array
        The accelerations of the task's coordinates (``s̈_i = τ_s / m_s,i``).
    """
    p = k.robot
    phi = meas.phi
    qF, r = state.flywheel, state.reference
    Rphi = rot(phi)
    Ra = mv(Rphi, k.attachment)
    ERa = perp(Ra)
    # 1. the object's position and velocity from robot i's own pose and joint
    xo, xo_dot = object_from_robot(p, k.attachment, meas)
    # 2. PVFC on the augmented virtual system (eqs. 69–71), the field evaluated once
    _, zdot = reference.augment(k.reference, r, xo, xo_dot)
    V, dV = reference.velocity(k.reference, r, xo)
    mass = reference.virtual_mass(k.c, k.reference)
    tau_z, tauF, _ = point_mass_pvfc(mass, zdot, qF, V, dV, k.energy, k.flywheel, k.gamma)
    tau, accel = tau_z[:2], tau_z[2:] / jnp.atleast_1d(mass)[2:]
    # 3. orientation (eqs. 78–80 corrected)
    phi_d, phi_d_dot, phi_d_ddot = reference.orientation(
        k.reference, r, accel, xo, xo_dot, V, dV, phi, k.phi_off
    )
    u, nu_prime = _object_and_minor_loop(
        k, meas, Rphi, ERa, Ra, tau, phi_d, phi_d_dot, phi_d_ddot, v_I
    )
    energy = (
        0.5 * k.c * vdot(xo_dot, xo_dot) + reference.kinetic(k.reference, r)
        + 0.5 * k.flywheel * qF**2
    )  # fmt: skip
    if getattr(reference, "force_consensus", 0.0):  # its own force sensor's excess over
        # the force it expects with every robot on its copy, λ_set,i = ν'_i − μ τ_i/c_i
        excess = meas.force - (nu_prime - k.mu * tau / k.c)
        accel = reference.drive(k.reference, r, xo, accel, excess)
    else:
        accel = reference.drive(k.reference, r, xo, accel)  # robot i's own estimate only
    return ControlOutput(u, tauF, energy, phi_d, nu_prime, xo, xo_dot), accel


def _object_and_minor_loop(k, meas, Rphi, ERa, Ra, tau, phi_d, phi_d_dot, phi_d_ddot, v_I):
    """Steps 3 (the PD torque), 4, 5 and 6 of MODEL.md §5 from the PVFC force ``tau``
    and the orientation reference: ``(u, ν'_i)``."""
    phi, dphi, ddphi = meas.phi, meas.phi_dot, meas.phi_ddot
    T_phi = (
        k.feedforward * k.inertia * phi_d_ddot
        + k.Kp * wrap(phi_d - phi)
        + k.Kd * (phi_d_dot - dphi)
    )
    # 4. object torque by W⁺ and internal force in ker W (eq. 74)
    nu_I = mv(Rphi, k.torque_row * T_phi + k.squeeze * v_I)
    nu_prime = tau + nu_I
    # 5. eqs. 65–66 (a fraction β of the φ̈ term where controller.rotation_compensation is set)
    nu = nu_prime + k.mu * (rotation_term(k.rotation, ddphi) * ERa - dphi**2 * Ra)
    # 6. the joint behaves as the point mass μ: p̈_i = (ν_i − λ_i)/μ (eqs. 39, 56)
    u = minor_loop(k.robot, k.mu, meas.pose[2], meas.eta, meas.force, nu)
    return u, nu_prime


def rotation_term(rotation, ddphi):
    """The ``φ̈`` that step 5 (eqs. 65–66) feeds forward: ``φ̈̂`` itself (the paper's,
    ``rotation == ()``), or ``β φ̈̂`` (``controller.rotation_compensation``).

    Step 5 adds ``μ φ̈̂ E R(φ) a_i`` to ``ν_i``: through the rigid object the joint masses'
    rotational inertia ``M = μ Σ|a_j|²`` is cancelled by a positive feedback of the
    *estimated* angular acceleration, ``(I_o + M) φ̈ = T_φ + β M φ̈̂``. Any lag of ``φ̈̂``
    behind ``φ̈`` (the observer's ``2/p`` = 40 ms, the sample, a command delay ``τ``) turns
    the cancellation into a negative damping ``≈ β M τ s³`` of the orientation PD, whose
    low-frequency characteristic ``β M τ s³ + (I_o + (1 − β) M) s² + K_d s + K_p``
    needs, roughly, ``(I_o + (1 − β) M) K_d > β M τ K_p`` (Routh; docs/network.md). ``β < 1`` leaves
    ``(1 − β) M`` of the joint masses on the object: a delay-aware choice of the loop's
    gain, derived as the force loop's margin is. Sources: the undelayed orientation
    margin of :mod:`pvfc.control.margins` (MODEL.md §7's ``φ̈`` loop closed with the PD),
    extended with the delay by :func:`pvfc.sim.channel.orientation_loop_poles`; that an
    inertia cancelled by feedback is what a lag makes active is the classical limit of
    inertia shaping (Colgate & Hogan, "Robust control of dynamically interacting
    systems", *Int. J. Control* 48(1), 1988). It uses robot ``i``'s own estimate only.

    Parameters
    ----------
    rotation : scalar array or ()
        ``β`` in ``[0, 1]``, or ``()``.
    ddphi : scalar array
        The estimated ``φ̈̂`` (rad/s²).

    Returns
    -------
    scalar array
    """
    if isinstance(rotation, tuple):  # unset: the paper's step 5, the very same operations
        return ddphi
    return rotation * ddphi


def object_from_robot(p: RobotParams, attachment, meas: Measurement) -> tuple[Array, Array]:
    """Robot i's own estimate of ``x_o`` and ``ẋ_o`` (MODEL.md §5 step 1)::

    p_i = Q_i − h f(θ_i),  x_o = p_i − R(φ) a_i,  ẋ_o = J_x η_i − φ̇ E R(φ) a_i

    Parameters
    ----------
    p : RobotParams
        Robot ``i``'s own parameters (joint offset ``h``).
    attachment : (2,) array
        ``a_i`` in the object frame (m).
    meas : Measurement
        Robot ``i``'s row: pose estimate, ``η_i``, ``φ`` and ``φ̂̇``.

    Returns
    -------
    xo : (2,) array
        The object centre (m).
    xo_dot : (2,) array
        Its velocity (m/s).
    """
    th = meas.pose[2]
    Ra = mv(rot(meas.phi), attachment)
    xo = meas.pose[:2] - p.h * rb.forward(th) - Ra
    xo_dot = mv(rb.joint_jacobian(p, th), meas.eta) - meas.phi_dot * perp(Ra)
    return xo, xo_dot


def minor_loop(p: RobotParams, mu, theta, eta, force, nu) -> Array:
    """Wheel torques that make robot i's joint the point mass ``μ``: ``p̈_i = (ν_i − λ_i)/μ``.

    MODEL.md §5 step 6 (eqs. 39 and 56 in one line)::

        η̇_des = J_x⁻¹ ((ν_i − λ_i)/μ − J̇_x η_i),   u_i = G⁻¹ (M_r η̇_des + f_r + J_xᵀ λ_i)

    Parameters
    ----------
    p : RobotParams
        Robot ``i``'s own model (``M_r``, ``f_r``, ``G``, ``J_x``; massless castor).
    mu : scalar array
        Virtual joint mass ``μ`` (kg); MODEL.md §7 bounds its choice.
    theta : scalar array
        Heading estimate ``θ_i`` (rad).
    eta : (2,) array
        Measured ``η_i = (ζ1, ζ2)`` (m/s, rad/s).
    force : (2,) array
        Measured joint force ``λ_i`` (N, world frame).
    nu : (2,) array
        ``ν_i``, the force commanded on the virtual point mass (N, world frame;
        eqs. 65–66).

    Returns
    -------
    (2,) array
        Wheel torques ``u_i = (τ_R, τ_L)`` (N m).
    """
    Jx = rb.joint_jacobian(p, theta)
    eta_dot_des = mv(
        rb.joint_jacobian_inv(p, theta),
        (nu - force) / mu - rb.joint_jacobian_dot_eta(p, theta, eta),
    )
    gen = mv(rb.base_mass_matrix(p), eta_dot_des) + rb.base_bias(p, eta) + mtv(Jx, force)
    return mv(rb.input_matrix_inv(p), gen)


def control_all(
    reference: Reference, ks: RobotController, meas: Measurement, state: FlywheelState, v_I
):  # fmt: skip
    """All robots' controllers side by side (``vmap``: no robot sees another's row).

    Parameters
    ----------
    reference : Reference
        The task (static).
    ks : RobotController
        Every robot's controller knowledge, stacked along a leading axis (N).
    meas : Measurement
        Every robot's measurement row, stacked (N).
    state : FlywheelState
        Every robot's flywheel velocity ``q̇_F,i`` and reference state, stacked (N).
    v_I : (N,) array
        Internal-force command per robot (N).

    Returns
    -------
    out : ControlOutput
        :func:`robot_control`'s output, one leading row per robot.
    accel : (N, dim) array
        The accelerations of each robot's task coordinates.
    """

    def one(k, m, st, v):
        return robot_control(reference, k, m, st, v)

    return jax.vmap(one)(ks, meas, state, v_I)


def initial_flywheel(ks: RobotController, xo_dot0) -> Array:
    """``q̇_F,i(0) = sqrt(2(Ē_i − ½ c_i |ẋ_o|²)/M_F,i)``: each flywheel holds the rest.

    Parameters
    ----------
    ks : RobotController
        Every robot's static knowledge, stacked.
    xo_dot0 : (2,) array
        The object's initial velocity ``ẋ_o(0)`` (m/s).

    Returns
    -------
    (N,) array
        Initial flywheel velocities (NaN where ``Ē_i`` is below the kinetic energy).
    """
    xo_dot0 = jnp.asarray(xo_dot0)
    return jnp.sqrt(2.0 * (ks.energy - 0.5 * ks.c * (xo_dot0 @ xo_dot0)) / ks.flywheel)


def friction_compensation(p: RobotParams, eta, viscous, coulomb, smoothing) -> Array:
    """The believed wheel friction at the measured wheel rates, ``b ϕ̇ + c tanh(ϕ̇/ω_s)``
    (N m per wheel), which the minor loop adds to its torques (MODEL.md §6).

    Parameters
    ----------
    p : RobotParams
        The robot as believed (its wheel radius and half track convert ``η`` to rates).
    eta : (2,) array
        Its measured ``(ζ1, ζ2)``.
    viscous, coulomb : scalar array
        Compensated viscous (N m s/rad) and Coulomb (N m) coefficients.
    smoothing : scalar array
        ``ω_s`` (rad/s).

    Returns
    -------
    (2,) array
        Torques ``(τ_R, τ_L)`` to add (N m).
    """
    rates = rb.wheel_rates(p, eta)
    return viscous * rates + coulomb * jnp.tanh(rates / smoothing)


def energy_guard(c, MF, energy, xo_dot, qF) -> Array:
    """The flywheel velocity with the virtual energy capped at ``Ē``: if
    ``½ c |v̂|² + ½ M_F q̇_F² > Ē``, ``q̇_F`` is scaled down (sign kept) so that the sum is
    ``Ē`` (or to 0 when the kinetic part alone exceeds it). docs/passivity.md.

    Parameters
    ----------
    c : scalar array
        The virtual mass ``c_i = μ + ρ_i m`` (kg).
    MF : scalar array
        The flywheel's inertia ``M_F,i``.
    energy : scalar array
        The ceiling ``Ē_i`` (J).
    xo_dot : array
        The estimated velocity ``v̂`` (m/s), or any vector whose ``½ c |·|²`` is the
        kinetic part.
    qF : scalar array
        The flywheel velocity before the guard.

    Returns
    -------
    scalar array
        The flywheel velocity after it.
    """
    kin = 0.5 * c * vdot(xo_dot, xo_dot)
    over = kin + 0.5 * MF * qF**2 > energy
    room = jnp.sqrt(jnp.maximum(2.0 * (energy - kin) / MF, 0.0))
    return jnp.where(over, jnp.sign(qF) * room, qF)


class FlywheelSteps:
    """``step`` and ``law`` of a PVFC controller with virtual flywheels and the task's
    state (:class:`FlywheelState`): the subclass gives ``_guarded``, ``_outputs`` (the
    :class:`ControlOutput` and the task coordinates' accelerations), ``_log`` and
    ``_inertia(params)`` (``M_F``), the control period ``period`` and the
    :attr:`reference`. Sampled, the flywheels advance explicitly at the period,
    ``q̇_F ← q̇_F + T_c τ_F / M_F`` (after the energy guard, if on), and the task's state
    by :meth:`pvfc.parts.Reference.advance`."""

    reference: Reference

    def step(self, params, state: FlywheelState, meas, t):
        """One period: torques held, flywheels and the task's state advanced (after the
        guard, if on).

        Implements :meth:`pvfc.parts.Controller.step`.
        """
        state = self._guarded(params, state, meas)
        out, accel = self._outputs(params, state, meas, t)
        T = self.period
        new = FlywheelState(
            state.flywheel + T * out.tau_flywheel / self._inertia(params),
            self.reference.advance(state.reference, accel, T),
        )
        return new, out.u, self._log(out, state)

    def guarding(self) -> bool:
        """Whether the energy guard is on.

        Implements :meth:`pvfc.parts.Guarding.guarding`.
        """
        return bool(self.guard)

    def guard_state(self, params, state, meas, t):
        """The state after the energy guard: in continuous timing the loop applies it at
        every period's start, as :meth:`step` does sampled.

        Implements :meth:`pvfc.parts.Guarding.guard_state`.
        """
        return self._guarded(params, state, meas)

    def law(self, params, state: FlywheelState, meas, t):
        """The continuous-time law (the guard is the loop's at the period's start,
        :meth:`guard_state`): torques, ``q̈_F = τ_F / M_F`` and the task's rate.

        Implements :meth:`pvfc.parts.Controller.law`.
        """
        out, accel = self._outputs(params, state, meas, t)
        rate = FlywheelState(
            out.tau_flywheel / self._inertia(params), self.reference.rate(state.reference, accel)
        )
        return out.u, rate, self._log(out, state)


class DecentralizedController(FlywheelSteps):
    """:class:`pvfc.parts.Controller`: every robot's own PVFC (MODEL.md §5), side by side.

    Robot ``i``'s law (:func:`robot_control`) is applied to all robots with ``vmap``; it
    receives robot ``i``'s parameters, its own :class:`~pvfc.parts.Measurement` row and
    its own :class:`FlywheelState` (flywheel and copy of the task's state), and nothing
    else. Sampled, the state is integrated at the control period,
    ``q̇_F ← q̇_F + T_c τ_F / M_F,i`` and the task's by its reference (a self-paced
    path: ``ṡ ← ṡ + T s̈``, ``s ← s + T ṡ + ½ T² s̈``, ``m_s,i s̈_i = τ_s,i``).

    Parameters
    ----------
    reference
        The task (:class:`pvfc.parts.Reference`: static knowledge shared by design).
    params
        The concrete :class:`RobotController` (the defaults of :meth:`params`); its
        ``reference`` the task's values (:func:`with_reference`).
    period
        Control period ``T_c`` (s).
    v_I
        The internal-force command ``v_I(t)`` (N).
    compensate
        Add the believed wheel friction (``params.comp_*``) to the torques.
    guard
        Cap each robot's virtual energy at ``Ē_i`` every period (:func:`energy_guard`).
    """

    def __init__(
        self, reference: Reference, params: RobotController, period, v_I,
        compensate: bool = False, guard: bool = False,
    ):  # fmt: skip
        self.reference = reference
        self.defaults = params
        self.period = period
        self.v_I = v_I
        self.compensate = compensate
        self.guard = guard
        self.n = int(np.shape(params.c)[0])

    def params(self) -> RobotController:
        """The concrete parameters it was built with.

        Implements :meth:`pvfc.parts.Controller.params`.
        """
        return self.defaults

    def init(self, params: RobotController, twist0) -> FlywheelState:
        """Each robot's task state at its start (a pseudo-time at ``s0``, at rest), its
        flywheel holding ``Ē_i`` minus the object's initial kinetic share.

        Implements :meth:`pvfc.parts.Controller.init`.
        """
        return FlywheelState(
            initial_flywheel(params, twist0[:2]), self.reference.init(params.reference)
        )

    def _guarded(self, params, state: FlywheelState, meas) -> FlywheelState:
        if not self.guard:
            return state
        ref = self.reference

        def one(k, m, q, r):
            _, xo_dot = object_from_robot(k.robot, k.attachment, m)
            v = ref.guard_velocity(k.reference, r, k.c, xo_dot)
            return energy_guard(k.c, k.flywheel, k.energy, v, q)

        qF = jax.vmap(one)(params, meas, state.flywheel, state.reference)
        return state._replace(flywheel=qF)

    def _outputs(self, params, state, meas, t):
        return self._law(params, state, meas, jnp.full(self.n, self.v_I(t)))

    def _law(self, params, state, meas, v):
        """Every robot's law at internal-force set-points ``v`` (plus the friction
        compensation from the believed values): the ``(ControlOutput, accel)`` of
        :func:`control_all` (:class:`~pvfc.control.scheduled.ScheduledController`
        calls it with its scheduled gains and ``v``)."""
        out, accel = control_all(self.reference, params, meas, state, v)
        if self.compensate:
            comp = jax.vmap(friction_compensation)(
                params.robot, meas.eta, params.comp_viscous, params.comp_coulomb,
                params.comp_smoothing,
            )  # fmt: skip
            out = out._replace(u=out.u + comp)
        return out, accel

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Energies, flywheels, each robot's estimate of the object's motion and the
        task's entries (a self-paced path: each robot's pseudo-time).

        Implements :meth:`pvfc.parts.Controller.log_layout`.
        """
        N = self.n
        return {
            "energy": (N,), "flywheel_velocity": (N,), "xo_hat": (N, 2), "xo_dot_hat": (N, 2),
            **self.reference.log_layout(N),
        }  # fmt: skip

    def _log(self, out: ControlOutput, state: FlywheelState) -> dict:
        # beyond log_layout: diagnostics a caller may read (the loop logs the layout only)
        return {
            "energy": out.energy, "flywheel_velocity": state.flywheel,
            "phi_desired": out.phi_desired, "nu_prime": out.nu_prime, "xo_hat": out.xo,
            "xo_dot_hat": out.xo_dot, **self.reference.log(state.reference),
        }  # fmt: skip

    @staticmethod
    def _inertia(params):
        return params.flywheel

    def energy_levels(self, params):
        """``(Ē_i − E_task,i, c_i)``: the energy left for the object (a self-paced path
        holds ``½ m_s,i ω²`` at the nominal pace; the pre-run check asks the rest to
        exceed ``½ c_i sup|V|²``).

        Implements :meth:`pvfc.parts.Controller.energy_levels`.
        """
        return params.energy - self.reference.reserved_energy(params.reference), params.c

    def margin_inputs(self, params) -> dict:
        """``μ``, ``K_p``, ``K_d`` (the φ̈ loop of §7 exists in this law).

        Implements :meth:`pvfc.parts.Controller.margin_inputs`.
        """
        out = {"mu": float(params.mu[0]), "Kp": float(params.Kp[0]), "Kd": float(params.Kd[0])}
        if not isinstance(params.rotation, tuple):  # controller.rotation_compensation
            out["rotation_compensation"] = float(params.rotation[0])
        return out

    def phi_offset(self, params):
        """``φ_off`` of the orientation reference (for the logged ``φ_d``).

        Implements :meth:`pvfc.parts.Controller.phi_offset`.

        Parameters
        ----------
        params
            The controller's parameters.
        """
        return params.phi_off[0]


def with_reference(params: RobotController, reference: Reference) -> RobotController:
    """``params`` holding the task's values for each robot
    (:meth:`pvfc.parts.Reference.params` of the robots' ``c_i``: a self-paced path's
    ``m_s,i = c_i m_s,ref`` and ``s(0)``).

    Parameters
    ----------
    params : RobotController
        The stacked parameters of :func:`build_controllers`.
    reference : Reference
        The task.

    Returns
    -------
    RobotController
    """
    return dataclasses.replace(params, reference=reference.params(params.c))
