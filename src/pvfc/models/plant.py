"""The cooperative plant in minimal coordinates (MODEL.md §4; paper eqs. 20–36).

Configuration ``(x_o, φ, θ_1..θ_N, β_1..β_N)`` plus wheel angles; velocity
``ν = (ẋ_o, φ̇)``. The joints coincide by construction, so nothing drifts::

    S_i = [I₂ | E R(φ) a_i],  A_i = J_x(θ_i)⁻¹ S_i,  η_i = A_i ν,  θ̇_i = ζ2_i
    c_i = J_x⁻¹ (−φ̇² R(φ) a_i − J̇_x η_i)                 (η̇_i = A_i ν̇ + c_i)
    (diag(m, m, I_o) + Σ A_iᵀ M_r A_i) ν̇ = Σ A_iᵀ (G u_i − f_r − M_r c_i) + F_ext
    λ_i = J_x⁻ᵀ (G u_i − f_r − M_r η̇_i)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import mm, mtm, mtv, mv, perp, rot, solve3
from pvfc.models import robot as rb
from pvfc.models.payload import Payload
from pvfc.models.robot import RobotParams
from pvfc.params import is_concrete, pytree_dataclass, require

Array = jax.Array


class PlantState(NamedTuple):
    """State of the cooperative plant (a pytree).

    Attributes
    ----------
    xo : (2,) array
        Object centre ``x_o`` (m, world frame).
    phi : () array
        Object angle ``φ`` (rad, CCW).
    theta : (N,) array
        Robot headings ``θ_i`` (rad).
    beta : (N,) array
        Castor angles ``β_i`` (rad).
    wheels : (N, 2) array
        Wheel angles ``(ϕ_R, ϕ_L)`` (rad).
    nu : (3,) array
        Object twist ``ν = (ẋ_o, ẏ_o, φ̇)`` (m/s, m/s, rad/s).
    """

    xo: Array
    phi: Array
    theta: Array
    beta: Array
    wheels: Array
    nu: Array


@pytree_dataclass
class PlantOptions:
    """Optional effects, off by default.

    Attributes
    ----------
    viscous : wheel viscous friction (N m s/rad), >= 0
    coulomb : wheel Coulomb friction (N m), >= 0, smoothed as ``tanh(ϕ̇/ω_s)``
    coulomb_smoothing : ``ω_s`` (rad/s), > 0
    torque_limit : wheel torque saturation (N m), > 0 (``inf`` = none)
    castor_rolling : the castor wheel's rolling resistance ``F_r`` (N), >= 0
        (:func:`pvfc.models.robot.castor_rolling_force`; uncompensated: no robot
        measures its castor's angle)
    castor_smoothing : ``v_s`` (m/s) of its ``tanh``, > 0
    current_loop : the drives' current-loop time constant ``T_i`` (s), >= 0 (0 = none):
        each wheel's applied torque follows the command as ``τ̇_a = (τ_cmd − τ_a)/T_i``
        (:class:`pvfc.plants.minimal.MinimalPlant`); ``torque_limit`` and the friction
        act on ``τ_a``
    """

    viscous: float = 0.0
    coulomb: float = 0.0
    coulomb_smoothing: float = 0.05
    torque_limit: float = float("inf")
    castor_rolling: float = 0.0
    castor_smoothing: float = 0.01
    current_loop: float = 0.0

    def __post_init__(self):
        require(self, "viscous", 0.0, strict=False, owner="plant")
        require(self, "coulomb", 0.0, strict=False, owner="plant")
        require(self, "coulomb_smoothing", 0.0, owner="plant")
        require(self, "castor_rolling", 0.0, strict=False, owner="plant")
        require(self, "castor_smoothing", 0.0, owner="plant")
        require(self, "current_loop", 0.0, strict=False, owner="plant")
        if isinstance(self.torque_limit, int | float) and not self.torque_limit > 0:
            raise ValueError(f"plant.torque_limit must be > 0 N m, got {self.torque_limit!r}")


def stack_robots(robots) -> RobotParams:
    """Stack a sequence of :class:`RobotParams` into one with leaves of shape ``(N,)``.

    Parameters
    ----------
    robots : iterable of RobotParams
        One per robot, in attachment order.

    Returns
    -------
    RobotParams
        Every field an ``(N,)`` array (for ``vmap`` over robots).
    """
    robots = list(robots)
    return jax.tree.map(lambda *xs: jnp.asarray(np.array(xs, dtype=float)), *robots)


class Plant:
    """``N`` robots carrying one payload; pure JAX functions of the state.

    Parameters
    ----------
    robots
        One :class:`RobotParams` per attachment point (or one for all).
    payload
        The carried :class:`Payload`.
    options
        :class:`PlantOptions` (friction, saturation).
    """

    def __init__(self, robots, payload: Payload, options: PlantOptions | None = None):
        if not isinstance(payload, Payload):
            raise TypeError(f"payload must be a Payload, got {type(payload)!r}")
        N = payload.n_robots
        if isinstance(robots, RobotParams):
            robots = [robots] * N
        robots = list(robots)
        if len(robots) != N:
            raise ValueError(
                f"robots: {len(robots)} given for {N} attachment points; give one per point"
            )
        if N < 2:
            raise ValueError(f"robots: at least 2 are needed, got {N}")
        self.robot_list = robots
        self.robots = stack_robots(robots)
        self.payload = payload
        self.options = options or PlantOptions()
        self.n = N
        self.castor = any(r.castor_mass > 0 or r.castor_inertia > 0 for r in robots)
        self.attachments = jnp.asarray(payload.attachments)

    def with_params(self, robots: RobotParams, payload: Payload) -> Plant:
        """The same plant structure with other (possibly traced) parameter values.

        Used to pass parameters into a compiled run as arguments (batches with ``vmap``,
        one compilation for every run of the same structure); no validation here: the
        values were validated when their concrete plant was built.

        Parameters
        ----------
        robots : RobotParams
            Stacked robot parameters, leaves of shape ``(N,)`` (:func:`stack_robots`).
        payload : Payload
            Payload with the same number of attachments.

        Returns
        -------
        Plant
            A shallow copy holding these values.
        """
        other = object.__new__(Plant)
        other.__dict__.update(self.__dict__)
        other.robots = robots
        other.payload = payload
        other.attachments = jnp.asarray(payload.attachments)
        return other

    # -- kinematics --------------------------------------------------------------
    def joint_points(self, state: PlantState) -> Array:
        """``x_o + R(φ) a_i`` (N, 2), the joint points computed from the object.

        Parameters
        ----------
        state : PlantState
            The plant's state.

        Returns
        -------
        (N, 2) array
            Joint positions ``p_i`` (m, world frame).
        """
        return state.xo + (rot(state.phi) @ self.attachments.T).T

    def robot_poses(self, state: PlantState) -> Array:
        """Axle midpoints and headings ``(x, y, θ)`` (N, 3): ``Q_i = x_o + R a_i + h f(θ_i)``.

        Parameters
        ----------
        state : PlantState
            The plant's state.

        Returns
        -------
        (N, 3) array
            Poses ``(x, y, θ)`` (m, m, rad) of the robots' axle midpoints (MODEL.md §4).
        """
        f = jax.vmap(rb.forward)(state.theta)
        Q = self.joint_points(state) + self.robots.h[:, None] * f
        return jnp.concatenate([Q, state.theta[:, None]], axis=1)

    @staticmethod
    def _velocity_map(p: RobotParams, a_i, theta, phi):
        """``(R(φ) a_i, J_x⁻¹, A_i = J_x⁻¹ S_i)`` of one robot (module docstring)."""
        Ra = mv(rot(phi), a_i)
        S = jnp.concatenate([jnp.eye(2), perp(Ra)[:, None]], axis=1)
        Jinv = rb.joint_jacobian_inv(p, theta)
        return Ra, Jinv, mm(Jinv, S)

    def _robot_terms(self, p: RobotParams, a_i, theta, beta, phi, nu):
        Ra, Jinv, A = self._velocity_map(p, a_i, theta, phi)
        eta = mv(A, nu)
        c = mv(Jinv, -(nu[2] ** 2) * Ra - rb.joint_jacobian_dot_eta(p, theta, eta))
        Mr = rb.mass_matrix(p, theta, beta, self.castor)
        fr = rb.bias(p, theta, beta, eta, self.castor)
        return A, eta, c, Mr, fr, Jinv

    def velocities(self, state: PlantState) -> Array:
        """``η_i = A_i ν`` (N, 2).

        Parameters
        ----------
        state : PlantState
            The plant's state.

        Returns
        -------
        (N, 2) array
            ``η_i = (ζ1, ζ2)``: each robot's forward speed (m/s) and yaw rate (rad/s).
        """

        def one(p, a_i, th):
            return mv(self._velocity_map(p, a_i, th, state.phi)[2], state.nu)

        return jax.vmap(one)(self.robots, self.attachments, state.theta)

    def effective_torques(self, u: Array, wheel_rates: Array) -> Array:
        """Saturation and wheel friction applied to commanded torques (N, 2).

        Parameters
        ----------
        u : (N, 2) array
            Commanded wheel torques ``(τ_R, τ_L)`` (N m).
        wheel_rates : (N, 2) array
            Wheel rates ``(ϕ̇_R, ϕ̇_L)`` (rad/s), for the friction terms.

        Returns
        -------
        (N, 2) array
            Clipped to ``±torque_limit``, minus viscous and smoothed Coulomb friction
            (:class:`PlantOptions`), N m.
        """
        o = self.options

        def off(v, none):  # a term switched off by a concrete value costs no kernel
            return is_concrete(v) and float(v) == none

        if not off(o.torque_limit, float("inf")):
            u = jnp.clip(u, -o.torque_limit, o.torque_limit)
        if not off(o.viscous, 0.0):
            u = u - o.viscous * wheel_rates
        if not off(o.coulomb, 0.0):
            u = u - o.coulomb * jnp.tanh(wheel_rates / o.coulomb_smoothing)
        return u

    @property
    def lagged(self) -> bool:
        """Whether the drives have a current-loop lag (``options.current_loop > 0``)."""
        return float(self.options.current_loop) > 0.0

    # -- dynamics -----------------------------------------------------------------
    def dynamics(self, state: PlantState, u: Array, wrench: Array | None = None):
        """State derivative and joint forces.

        Parameters
        ----------
        state
            :class:`PlantState`.
        u
            Wheel torques ``(τ_R, τ_L)`` per robot, shape ``(N, 2)``.
        wrench
            External ``(F_x, F_y, T)`` on the object at its centre, or ``None``.

        Returns
        -------
        (PlantState, Array)
            The derivative (same structure) and ``λ`` (N, 2), world frame, the force
            robot ``i`` applies to the object.
        """
        A, eta, c, Mr, fr, Jinv = jax.vmap(self._robot_terms, in_axes=(0, 0, 0, 0, None, None))(
            self.robots, self.attachments, state.theta, state.beta, state.phi, state.nu
        )
        rates = jax.vmap(rb.wheel_rates)(self.robots, eta)
        G = jax.vmap(rb.input_matrix)(self.robots)
        gen = mv(G, self.effective_torques(u, rates))  # G u_i
        o = self.options
        if not (is_concrete(o.castor_rolling) and float(o.castor_rolling) == 0.0):
            gen = gen + jax.vmap(rb.castor_rolling_force, in_axes=(0, 0, 0, 0, None, None))(
                self.robots, state.theta, state.beta, eta, o.castor_rolling, o.castor_smoothing
            )
        m, Io = self.payload.mass, self.payload.inertia
        rhs_i = gen - fr - mv(Mr, c)
        Mtot = jnp.diag(jnp.stack([m, m, Io])) + jnp.sum(mtm(A, mm(Mr, A)), axis=0)
        rhs = jnp.sum(mtv(A, rhs_i), axis=0)
        if wrench is not None:
            rhs = rhs + wrench
        nudot = solve3(Mtot, rhs)
        etadot = mv(A, nudot) + c
        lam = mtv(Jinv, gen - fr - mv(Mr, etadot))
        betadot = jax.vmap(rb.castor_rate)(self.robots, state.beta, eta)
        deriv = PlantState(
            xo=state.nu[:2],
            phi=state.nu[2],
            theta=eta[:, 1],
            beta=betadot,
            wheels=rates,
            nu=nudot,
        )
        return deriv, lam

    def kinetic_energy(self, state: PlantState) -> Array:
        """``½ νᵀ M(q) ν`` = object plus robots (J).

        Parameters
        ----------
        state : PlantState
            The plant's state.

        Returns
        -------
        scalar array
            Kinetic energy (J); conserved with ``u = 0`` and no external wrench.
        """
        eta = self.velocities(state)
        Mr = jax.vmap(lambda p, th, be: rb.mass_matrix(p, th, be, self.castor))(
            self.robots, state.theta, state.beta
        )
        m, Io = self.payload.mass, self.payload.inertia
        obj = 0.5 * m * state.nu[:2] @ state.nu[:2] + 0.5 * Io * state.nu[2] ** 2
        return obj + 0.5 * jnp.einsum("ni,nij,nj->", eta, Mr, eta)

    def wheel_power(self, state: PlantState, u: Array) -> Array:
        """``Σ (τ_R ϕ̇_R + τ_L ϕ̇_L)`` of the effective torques (W).

        Parameters
        ----------
        state : PlantState
            The plant's state.
        u : (N, 2) array
            Commanded wheel torques (N m), before :meth:`effective_torques`.

        Returns
        -------
        scalar array
            Power of the actuators into the plant, friction included (W).
        """
        rates = jax.vmap(rb.wheel_rates)(self.robots, self.velocities(state))
        return jnp.sum(self.effective_torques(u, rates) * rates)

    # -- construction ------------------------------------------------------------
    def initial_state(
        self,
        xo=(0.0, 0.0),
        phi: float = 0.0,
        theta=None,
        beta=None,
        nu=(0.0, 0.0, 0.0),
    ) -> PlantState:
        """A state with the given object pose and twist, headings and castor angles.

        Defaults: every robot at ``θ = φ`` (facing along the object's y axis), castor
        ``β = 0``, wheel angles zero.

        Parameters
        ----------
        xo : (2,) sequence
            Object centre (m).
        phi : float
            Object angle (rad).
        theta : (N,) sequence, optional
            Robot headings (rad); default ``φ`` for every robot.
        beta : (N,) sequence, optional
            Castor angles (rad); default 0.
        nu : (3,) sequence
            Object twist ``(ẋ_o, ẏ_o, φ̇)`` (m/s, m/s, rad/s).

        Returns
        -------
        PlantState
        """
        N = self.n
        theta = jnp.full(N, phi) if theta is None else jnp.asarray(theta, dtype=float)
        beta = jnp.zeros(N) if beta is None else jnp.asarray(beta, dtype=float)
        if theta.shape != (N,) or beta.shape != (N,):
            raise ValueError(
                f"theta and beta must have {N} entries, got {theta.shape}, {beta.shape}"
            )
        return PlantState(
            xo=jnp.asarray(xo, dtype=float),
            phi=jnp.asarray(phi, dtype=float),
            theta=theta,
            beta=beta,
            wheels=jnp.zeros((N, 2)),
            nu=jnp.asarray(nu, dtype=float),
        )
