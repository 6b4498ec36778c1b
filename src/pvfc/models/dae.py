"""Lagrange-multiplier form of the cooperative plant (paper eqs. 20–30; MODEL.md §4, §8).

An independent cross-check of :mod:`pvfc.models.plant`: every robot keeps its own pose
as a state, the object is free, and the passive joints are constraints
``J_s ẋ_s = 0`` enforced by the multipliers ``λ`` with Baumgarte stabilisation::

    M_s ẍ_s + f_s = G_s u − J_sᵀ λ,    J_s ẍ_s = −J̇_s ẋ_s − 2α ġ − α² g
    ẋ_s = (η_1, …, η_N, ẋ_o, φ̇)
    J_s = [[J_x1, 0, −I₂, j_1], [0, J_x2, −I₂, j_2], …],   j_i = −E R(φ) a_i

(eq. 29 as corrected in MODEL.md §8: for the rod ``j_1 = l(−sin φ, cos φ) = −j_2``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pvfc.linalg import E2, rot
from pvfc.models import robot as rb
from pvfc.models.plant import Plant, PlantState

Array = jax.Array


class DAEState(NamedTuple):
    """State of the Lagrange-multiplier plant (a pytree): every robot's own pose.

    Attributes
    ----------
    poses : (N, 3) array
        Robot axle midpoints and headings ``(x, y, θ)`` (m, m, rad).
    beta : (N,) array
        Castor angles ``β_i`` (rad).
    wheels : (N, 2) array
        Wheel angles ``(ϕ_R, ϕ_L)`` (rad).
    eta : (N, 2) array
        ``η_i = (ζ1, ζ2)``: forward speed (m/s) and yaw rate (rad/s).
    xo : (2,) array
        Object centre (m).
    phi : () array
        Object angle ``φ`` (rad, CCW).
    nu : (3,) array
        Object twist ``(ẋ_o, ẏ_o, φ̇)`` (m/s, m/s, rad/s).
    """

    poses: Array
    beta: Array
    wheels: Array
    eta: Array
    xo: Array
    phi: Array
    nu: Array


class DAEPlant:
    """The same robots and payload as a :class:`Plant`, in Lagrange-multiplier form.

    Parameters
    ----------
    plant
        The minimal-coordinate plant whose robots, payload and options are used.
    baumgarte
        ``α`` (1/s) of the constraint stabilisation ``g̈ + 2αġ + α²g = 0``.
    """

    def __init__(self, plant: Plant, baumgarte: float = 20.0):
        self.plant = plant
        self.alpha = float(baumgarte)

    def from_plant_state(self, s: PlantState) -> DAEState:
        """The same instant as a DAE state (constraints satisfied exactly).

        Parameters
        ----------
        s : PlantState
            A state of the minimal-coordinate plant.

        Returns
        -------
        DAEState
            Robot poses and velocities computed from the object's pose and twist.
        """
        return DAEState(
            poses=self.plant.robot_poses(s),
            beta=s.beta,
            wheels=s.wheels,
            eta=self.plant.velocities(s),
            xo=s.xo,
            phi=s.phi,
            nu=s.nu,
        )

    def constraint(self, s: DAEState) -> Array:
        """``g`` (N, 2): joint point from the robot minus joint point from the object.

        Parameters
        ----------
        s : DAEState
            The state.

        Returns
        -------
        (N, 2) array
            Constraint violation ``(Q_i − h f(θ_i)) − (x_o + R(φ) a_i)`` (m), zero on
            the constraint manifold (eqs. 24–27).
        """
        pts_r = jax.vmap(rb.joint_point)(self.plant.robots, s.poses)
        pts_o = s.xo + (rot(s.phi) @ self.plant.attachments.T).T
        return pts_r - pts_o

    def constraint_jacobian(self, s: DAEState) -> Array:
        """``J_s`` (2N × (2N + 3)), eq. 29 corrected.

        Parameters
        ----------
        s : DAEState
            The state (robot headings and ``φ``).

        Returns
        -------
        (2N, 2N + 3) array
            ``ġ = J_s ẋ_s`` with ``ẋ_s = (η_1, …, η_N, ẋ_o, φ̇)`` (MODEL.md §8).
        """
        N = self.plant.n
        rows = []
        for i in range(N):
            p = jax.tree.map(lambda x, i=i: x[i], self.plant.robots)
            blocks = [jnp.zeros((2, 2))] * N
            blocks[i] = rb.joint_jacobian(p, s.poses[i, 2])
            j_i = -(E2 @ rot(s.phi) @ self.plant.attachments[i])
            rows.append(jnp.concatenate([*blocks, -jnp.eye(2), j_i[:, None]], axis=1))
        return jnp.concatenate(rows, axis=0)

    def dynamics(self, s: DAEState, u: Array, wrench: Array | None = None):
        """Derivative of the DAE state and the multipliers ``λ`` (N, 2).

        Solves the saddle-point system of eq. 30 with the Baumgarte-stabilised
        constraint acceleration (module docstring).

        Parameters
        ----------
        s : DAEState
            The state.
        u : (N, 2) array
            Wheel torques ``(τ_R, τ_L)`` (N m), before saturation and friction.
        wrench : (3,) array, optional
            External ``(F_x, F_y, T)`` on the object at its centre (N, N, N m).

        Returns
        -------
        deriv : DAEState
            The state derivative.
        lam : (N, 2) array
            The multipliers ``λ_i`` (N, world frame): the force robot ``i`` applies to
            the object, as in :meth:`pvfc.models.plant.Plant.dynamics`.
        """
        P = self.plant
        N = P.n
        Mr = jax.vmap(lambda p, th, be: rb.mass_matrix(p, th, be, P.castor))(
            P.robots, s.poses[:, 2], s.beta
        )
        fr = jax.vmap(lambda p, th, be, e: rb.bias(p, th, be, e, P.castor))(
            P.robots, s.poses[:, 2], s.beta, s.eta
        )
        rates = jax.vmap(rb.wheel_rates)(P.robots, s.eta)
        G = jax.vmap(rb.input_matrix)(P.robots)
        gen = jnp.einsum("nij,nj->ni", G, P.effective_torques(u, rates))
        n = 2 * N + 3
        Ms = jnp.zeros((n, n))
        for i in range(N):
            Ms = Ms.at[2 * i : 2 * i + 2, 2 * i : 2 * i + 2].set(Mr[i])
        m, Io = P.payload.mass, P.payload.inertia
        Ms = Ms.at[2 * N, 2 * N].set(m).at[2 * N + 1, 2 * N + 1].set(m).at[n - 1, n - 1].set(Io)
        force = jnp.concatenate([(gen - fr).reshape(-1), jnp.zeros(3)])
        if wrench is not None:
            force = force.at[2 * N :].add(wrench)
        Js = self.constraint_jacobian(s)
        xs_dot = jnp.concatenate([s.eta.reshape(-1), s.nu])
        Jdot = jax.vmap(rb.joint_jacobian_dot_eta)(P.robots, s.poses[:, 2], s.eta)
        Jdot = Jdot + s.nu[2] ** 2 * (rot(s.phi) @ P.attachments.T).T
        g = self.constraint(s).reshape(-1)
        gdot = Js @ xs_dot
        a = self.alpha
        K = jnp.block([[Ms, Js.T], [Js, jnp.zeros((2 * N, 2 * N))]])
        rhs = jnp.concatenate([force, -Jdot.reshape(-1) - 2 * a * gdot - a**2 * g])
        sol = jnp.linalg.solve(K, rhs)
        xs_ddot, lam = sol[:n], sol[n:].reshape(N, 2)
        f = jax.vmap(rb.forward)(s.poses[:, 2])
        pose_dot = jnp.concatenate([s.eta[:, :1] * f, s.eta[:, 1:]], axis=1)
        deriv = DAEState(
            poses=pose_dot,
            beta=jax.vmap(rb.castor_rate)(P.robots, s.beta, s.eta),
            wheels=rates,
            eta=xs_ddot[: 2 * N].reshape(N, 2),
            xo=s.nu[:2],
            phi=s.nu[2],
            nu=xs_ddot[2 * N :],
        )
        return deriv, lam

    def kinetic_energy(self, s: DAEState) -> Array:
        """``½ ẋ_sᵀ M_s ẋ_s``: object plus robots (J).

        Parameters
        ----------
        s : DAEState
            The state.

        Returns
        -------
        scalar array
            Kinetic energy (J), to compare with :meth:`Plant.kinetic_energy`.
        """
        P = self.plant
        Mr = jax.vmap(lambda p, th, be: rb.mass_matrix(p, th, be, P.castor))(
            P.robots, s.poses[:, 2], s.beta
        )
        m, Io = P.payload.mass, P.payload.inertia
        return (
            0.5 * m * s.nu[:2] @ s.nu[:2]
            + 0.5 * Io * s.nu[2] ** 2
            + 0.5 * jnp.einsum("ni,nij,nj->", s.eta, Mr, s.eta)
        )
