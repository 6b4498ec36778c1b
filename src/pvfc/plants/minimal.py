"""The minimal-coordinate plant as a loop part: RK4 over :meth:`pvfc.models.Plant.dynamics`.

The physics is :class:`pvfc.models.Plant` (MODEL.md §4, paper eqs. 20–36); this part
integrates it over one control period with the torques held (zero-order hold, MODEL.md
§6), together with the analog sensor states (force filters) and the two work integrals
``∫ F_ext·ν dt`` (environment) and ``∫ Σ τ_eff ϕ̇ dt`` (actuators), at every stage, so
that a contact switching on inside a period is resolved by the physics step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.integrators import RK4, ExplicitRungeKutta, keep_first, zeros_like
from pvfc.linalg import rot, vdot
from pvfc.models import robot as rb
from pvfc.models.payload import Payload
from pvfc.models.plant import Plant, PlantState
from pvfc.params import pytree_dataclass
from pvfc.parts import Truth, Wrench

Array = jax.Array


@pytree_dataclass
class PlantParams:
    """The values of the plant a compiled run takes as arguments (stacked robots, payload).

    Attributes
    ----------
    robots : RobotParams
        The robots' true parameters, stacked (leaves of shape ``(N,)``).
    payload : Payload
        The carried object's true mass, inertia and attachments.
    """

    robots: object
    payload: Payload


class MinimalState(NamedTuple):
    """The plant part's state (a pytree).

    Attributes
    ----------
    q : PlantState
        The configuration and twist.
    work : (2,) array
        Work done on the plant since ``t = 0`` (J): by the environment's wrench
        (``∫ F_ext·ν dt``) and by the actuators (``∫ Σ τ_eff ϕ̇ dt``).
    force : (N, 2) array
        ``λ`` (N, world frame) at the start of the last step.
    accel : (3,) array
        ``ν̇`` (m/s², m/s², rad/s²) at the start of the last step.
    applied : (N, 2) array or None
        The wheel torques the drives apply, ``τ_a`` (N m), with a current-loop lag
        (``plant.current_loop``); ``None`` without one.
    """

    q: PlantState
    work: Array
    force: Array
    accel: Array
    applied: Array | None = None

    # -- what the analysis needs of this state (pvfc.analysis.carry.SymmetricState) --
    def rotated(self, psi, center, gains) -> MinimalState:
        """The state in the world rotated by ``psi`` about ``center``: positions and
        world-frame vectors turn, world-frame angles shift; castor angles (body) stay.

        Parameters
        ----------
        psi : scalar array
            The angle (rad).
        center : (2,) array
            The centre (m).
        gains
            Unused (the sensors' observer gains).
        """
        center, R, q = jnp.asarray(center), rot(psi), self.q
        q = q._replace(
            xo=center + (q.xo - center) @ R.T, phi=q.phi + psi, theta=q.theta + psi,
            nu=jnp.concatenate([R @ q.nu[:2], q.nu[2:]]),
        )  # fmt: skip
        accel = jnp.concatenate([R @ self.accel[:2], self.accel[2:]])
        return self._replace(q=q, force=self.force @ R.T, accel=accel)

    def cyclic(self) -> dict:
        """The wheel angles and the work integrals: nothing depends on their values."""
        N = np.shape(self.q.wheels)[0]

        def zeros(K):
            return jax.tree.map(lambda x: np.zeros((K, *np.shape(x)), jnp.result_type(x)), self)

        w, e = zeros(2 * N), zeros(2)
        w = w._replace(q=w.q._replace(wheels=np.eye(2 * N).reshape(2 * N, N, 2)))
        return {
            "wheel angles": (w, self.q.wheels.reshape(-1)),
            "work integrals": (e._replace(work=np.eye(2)), self.work),
        }

    def on_slice(self) -> MinimalState:
        """The slice puts the object on the ray ``ψ = 0``: its ``y`` is fixed."""
        f = jax.tree.map(lambda x: np.zeros(np.shape(x), bool), self)
        return f._replace(q=f.q._replace(xo=np.array([False, True])))

    def against(self, truth, gains) -> MinimalState:
        """The truth itself (no estimates): :meth:`pvfc.analysis.carry.SymmetricState.against`.

        Parameters
        ----------
        truth : Truth
            The plant's true signals (unused: the plant's state is the truth).
        gains : (2,) array
            The φ observer's ``L`` (unused).
        """
        return self

    def labels(self) -> MinimalState:
        """The group names of the leaves."""
        q = PlantState("object position", "object angle", "robot headings", "castor angles",
                       "wheel angles", "object twist")  # fmt: skip
        applied = None if self.applied is None else "applied torques"
        return MinimalState(q, "work integrals", "joint forces", "object acceleration", applied)

    def object_position(self):
        """``x_o`` (m)."""
        return self.q.xo


class MinimalPlant:
    """:class:`pvfc.parts.Plant` for :class:`pvfc.models.Plant` (minimal coordinates).

    Parameters
    ----------
    model
        The cooperative plant (robots, payload, friction, saturation).
    substeps
        Integrator steps per control period (``h = T_c / substeps``).
    method
        The explicit Runge–Kutta method (default RK4).
    """

    def __init__(self, model: Plant, substeps: int = 2, method: ExplicitRungeKutta = RK4):
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"timing.substeps must be an integer >= 1, got {substeps!r}")
        self.model = model
        self.n = model.n
        self.substeps = substeps
        self.method = method

    def params(self) -> PlantParams:
        """This plant's parameter values (the concrete ones it was built with)."""
        return PlantParams(self.model.robots, self.model.payload)

    def _bind(self, p: PlantParams) -> Plant:
        return self.model.with_params(p.robots, p.payload)

    # -- the protocol ------------------------------------------------------------
    def init(self, params: PlantParams, initial: PlantState) -> MinimalState:
        """The state at ``t = 0``: ``initial``, zero work, force and acceleration.

        Parameters
        ----------
        params : PlantParams
            Parameter values (unused: the state does not depend on them).
        initial : PlantState
            The initial configuration and twist.

        Returns
        -------
        MinimalState
        """
        N = self.n
        applied = jnp.zeros((N, 2)) if self.model.lagged else None
        return MinimalState(initial, jnp.zeros(2), jnp.zeros((N, 2)), jnp.zeros(3), applied)

    def truth(self, params: PlantParams, state: MinimalState) -> Truth:
        """The true signals at the state's instant (what sensors may read).

        Parameters
        ----------
        params : PlantParams
            Parameter values.
        state : MinimalState
            The plant's state.

        Returns
        -------
        Truth
            ``joint_force`` and ``object_accel`` as at the start of the last step.
        """
        return self._truth(self._bind(params), state.q, state.force, state.accel)

    @staticmethod
    def _truth(P: Plant, s: PlantState, force, accel, eta=None) -> Truth:
        eta = P.velocities(s) if eta is None else eta
        return Truth(
            wheel_angles=s.wheels,
            wheel_rates=jax.vmap(rb.wheel_rates)(P.robots, eta),
            robot_pose=P.robot_poses(s),
            robot_twist=eta,
            castor=s.beta,
            joint_angle=s.phi - s.theta,
            object_pose=jnp.concatenate([s.xo, s.phi[None]]),
            object_twist=s.nu,
            joint_force=force,
            object_accel=accel,
        )

    @staticmethod
    def watched(state: MinimalState):
        """What the divergence check watches: the configuration and twist (the work
        integrals and the last forces follow from them).

        Parameters
        ----------
        state : MinimalState
            The plant's state.
        """
        return state.q

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Name → shape of each log entry of :meth:`step` (:meth:`pvfc.parts.Plant.log_layout`).

        Returns
        -------
        dict of str to tuple of int
            ``xo`` (2,), ``phi`` (), ``nu`` (3,), ``theta``, ``beta`` (N,), ``lam``
            (N, 2), ``wrench`` (3,), ``work`` (2,).
        """
        N = self.n
        out = {
            "xo": (2,), "phi": (), "nu": (3,), "theta": (N,), "beta": (N,),
            "lam": (N, 2), "wrench": (3,), "work": (2,),
        }  # fmt: skip
        if self.model.lagged:
            out["applied"] = (N, 2)
        return out

    def _power(self, P: Plant, s: PlantState, d: PlantState, u, w) -> Array:
        """``(wrench power, wheel power)``: ``F·ν`` and ``Σ τ_eff ϕ̇``."""
        env_p = jnp.zeros(()) if w is None else vdot(w, s.nu)
        return jnp.stack([env_p, jnp.sum(P.effective_torques(u, d.wheels) * d.wheels)])

    @staticmethod
    def _wrench(wrench: Wrench | None, t, s: PlantState, env):
        return None if wrench is None else wrench.fn(t, s.xo, s.nu, env)

    def step(self, params, state: MinimalState, u, t, period, wrench=None, analog=None):
        """Advance one control period with the torques ``u`` held (``substeps`` RK steps).

        Parameters
        ----------
        params : PlantParams
            Parameter values (possibly traced).
        state : MinimalState
            State at the period's start.
        u : (N, 2) array
            Wheel torques ``(τ_R, τ_L)`` (N m), held over the period.
        t : scalar array
            The period's start time (s).
        period : float
            The control period ``T_c`` (s).
        wrench : Wrench, optional
            The environment's wrench function and its state latched at ``t``.
        analog : Analog, optional
            The analog sensors' rate function and state, integrated with the physics.

        Returns
        -------
        state : MinimalState
            State at ``t + period``.
        analog_y : array or None
            The analog sensors' state at ``t + period``.
        log : dict
            Entries of :meth:`log_layout` at the period's start.
        """
        return self._step(params, state, u, t, period, wrench, analog)

    def step_integrating(
        self, params, state: MinimalState, u, t, period, integrand, wrench=None, analog=None
    ):  # fmt: skip
        """:meth:`step`, and the integral over the period of ``integrand`` by the same
        Runge–Kutta stages (its weights ``b`` at every stage of every substep), as the
        work integrals are (:mod:`pvfc.sim.budget`'s energy budget).

        Parameters
        ----------
        params, state, u, t, period, wrench, analog
            As :meth:`step`.
        integrand : callable
            ``integrand(P, s, d, lam, u, w) -> (K,) array`` at a stage: the bound
            :class:`~pvfc.models.Plant` ``P``, the stage's :class:`PlantState` ``s``, its
            derivative ``d``, the joint forces ``λ`` (N, 2), the held torques and the
            external wrench (``None`` without one).

        Returns
        -------
        state, analog_y, log
            As :meth:`step` (the same values).
        integral : (K,) array
            ``∫ integrand dt`` over ``[t, t + period]``.
        """
        return self._step(params, state, u, t, period, wrench, analog, integrand)

    def _step(self, params, state, u, t, period, wrench, analog, integrand=None):
        P = self._bind(params)
        s = state.q
        h = period / self.substeps
        env = None if wrench is None else wrench.state
        y_an = None if analog is None else analog.y
        n = 3 if integrand is None else 4  # the integral rides along as a fourth state
        lagged = state.applied is not None
        if lagged:
            # the current loop, solved exactly over the held command: τ_a(t + τ) =
            # u + (τ_a(t) − u) e^{−τ/T_i}, evaluated at each stage's own time
            Ti, a0, ucmd = P.options.current_loop, state.applied, u

            def applied(tt):
                return ucmd + (a0 - ucmd) * jnp.exp(-(tt - t) / Ti)
        else:

            def applied(tt):
                return None

        def f(tt, y, u, env):
            ss, ya = y[0], y[1]
            if lagged:
                u = applied(tt)
            w = self._wrench(wrench, tt, ss, env)
            d, lam = P.dynamics(ss, u, w)
            dya = None if analog is None else analog.rate(ya, self._truth(P, ss, lam, d.nu))
            out = (d, dya, self._power(P, ss, d, u, w))
            out = out if integrand is None else (*out, integrand(P, ss, d, lam, u, w))
            return out, (d.nu, lam)

        u0 = state.applied if lagged else u
        w0 = self._wrench(wrench, t, s, env)

        def at_start():  # traced for its shapes only
            d, lam = P.dynamics(s, u0, w0)
            return (d.nu, lam), None if integrand is None else integrand(P, s, d, lam, u0, w0)

        aux, integral = jax.eval_shape(at_start)

        def sub(i, y):
            # the held torques ride in the loop state rather than being a loop invariant
            # (XLA may sink invariants into the body; measured ~4 % faster this way)
            y, held, first = y[:n], y[n:-1], y[-1]
            y, at = self.method.step(lambda tt, yy: f(tt, yy, *held), t + i * h, y, h,
                                     has_aux=True)  # fmt: skip
            # the period's start is the first substep's first stage: its ν̇ and λ are
            # logged from there, not from one more copy of the dynamics (issue 37)
            return (*y, *held, keep_first(i, first, at))

        y0 = (s, y_an, state.work)
        if integrand is not None:
            y0 = (*y0, zeros_like(integral))
        res = jax.lax.fori_loop(0, self.substeps, sub, (*y0, u, env, zeros_like(aux)))
        s1, y1, work1 = res[:3]
        nu_dot0, lam0 = res[-1]
        log = {
            "xo": s.xo, "phi": s.phi, "nu": s.nu, "theta": s.theta, "beta": s.beta,
            "lam": lam0, "wrench": jnp.zeros(3) if w0 is None else w0, "work": state.work,
        }  # fmt: skip
        a1 = None
        if lagged:
            log["applied"] = state.applied
            a1 = applied(t + period)
        out = MinimalState(s1, work1, lam0, nu_dot0, a1), y1, log
        return out if integrand is None else (*out, res[3])

    # -- continuous timing: the plant as a vector field ----------------------------
    def derivative(self, params, state: MinimalState, u, t, wrench=None):
        """``(d state/dt, truth)`` for continuous timing (the algebraic loop is closed
        by the loop; ``truth.joint_force`` and ``object_accel`` are those under ``u``).

        Parameters
        ----------
        params : PlantParams
            Parameter values.
        state : MinimalState
            The state.
        u : (N, 2) array
            Wheel torques (N m).
        t : scalar array
            Time (s).
        wrench : Wrench, optional
            The environment's wrench function and state.

        Returns
        -------
        deriv : MinimalState
            ``d state/dt`` (zeros for ``force`` and ``accel``).
        truth : Truth
            The true signals under ``u``.
        w : (3,) array or None
            The external wrench at ``t`` (N, N, N m).
        """
        P = self._bind(params)
        s = state.q
        env = None if wrench is None else wrench.state
        w = self._wrench(wrench, t, s, env)
        if state.applied is None:
            d, lam = P.dynamics(s, u, w)
            ds = MinimalState(d, self._power(P, s, d, u, w), jnp.zeros_like(lam), jnp.zeros(3))
        else:  # the current loop as a state: τ̇_a = (u − τ_a)/T_i
            a = state.applied
            d, lam = P.dynamics(s, a, w)
            ds = MinimalState(d, self._power(P, s, d, a, w), jnp.zeros_like(lam), jnp.zeros(3),
                              (u - a) / P.options.current_loop)  # fmt: skip
        return ds, self._truth(P, s, lam, d.nu), w

    def stage_truth(self, params, state: MinimalState) -> Truth:
        """The input-independent part of :meth:`truth` at an integrator stage.

        Parameters
        ----------
        params : PlantParams
            Parameter values.
        state : MinimalState
            The stage's state.

        Returns
        -------
        Truth
        """
        return self.truth(params, state)

    def with_outputs(self, state: MinimalState, truth: Truth) -> MinimalState:
        """The state with the joint force and acceleration last evaluated (``truth``).

        Parameters
        ----------
        state : MinimalState
            The state.
        truth : Truth
            Its ``joint_force`` and ``object_accel`` are stored.

        Returns
        -------
        MinimalState
        """
        return state._replace(force=truth.joint_force, accel=truth.object_accel)

    def continuous_log(self, state: MinimalState, truth: Truth, w) -> dict:
        """The plant's log entries at a sample in continuous timing.

        Parameters
        ----------
        state : MinimalState
            The state at the sample.
        truth : Truth
            The true signals there (for ``lam``).
        w : (3,) array or None
            The external wrench there.

        Returns
        -------
        dict
            Entries of :meth:`log_layout`.
        """
        s = state.q
        out = {
            "xo": s.xo, "phi": s.phi, "nu": s.nu, "theta": s.theta, "beta": s.beta,
            "lam": truth.joint_force, "wrench": jnp.zeros(3) if w is None else w,
            "work": state.work,
        }  # fmt: skip
        if state.applied is not None:
            out["applied"] = state.applied
        return out

    # -- post-processing -------------------------------------------------------------
    def signals(self, params: PlantParams, row: dict) -> dict:
        """Robot poses and twists at one logged sample (for the result variables).

        Parameters
        ----------
        params : PlantParams
            Parameter values.
        row : dict
            One sample's entries of :meth:`log_layout`.

        Returns
        -------
        dict
            ``{"robot_pose": (N, 3), "robot_twist": (N, 2)}``.
        """
        P = self._bind(params)
        s = PlantState(
            xo=row["xo"], phi=row["phi"], theta=row["theta"], beta=row["beta"],
            wheels=jnp.zeros((self.n, 2)), nu=row["nu"],
        )  # fmt: skip
        return {"robot_pose": P.robot_poses(s), "robot_twist": P.velocities(s)}
