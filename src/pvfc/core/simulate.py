"""Closed-loop simulation of a general PVFC system (MODEL.md §1).

:func:`simulate` computes in float64 without a prior :func:`pvfc.configure`
(:func:`pvfc.runtime.ensure_x64`); a float32 ``q0``, ``qdot0`` or external force is
promoted to float64, and every array of the result is float64.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.core.pvfc import PVFC
from pvfc.fields.base import as_float64
from pvfc.integrators import RK4, ExplicitRungeKutta
from pvfc.runtime import ensure_x64

Array = jax.Array


@dataclass
class PVFCResult:
    """Trajectory of a PVFC-controlled mechanical system.

    Attributes
    ----------
    t : (K,) sample times (s)
    q, qdot : (K, n) configuration and velocity
    flywheel_velocity : (K,) ``q̇_F``
    energy : (K,) ``H = ½ q̄̇ᵀ M̄ q̄̇`` (J)
    alpha : (K,) angle between ``q̄̇`` and ``V̄`` in the ``M̄`` metric (rad, MODEL.md P4)
    external_work : (K,) ``∫ F_eᵀ q̇ dt`` (J), zero without an external force
    params : the controller's parameters (energy, gamma, flywheel inertia, dt)
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    flywheel_velocity: np.ndarray
    energy: np.ndarray
    alpha: np.ndarray
    external_work: np.ndarray
    params: dict = field(default_factory=dict)

    def plot(self, path=None):
        """Configuration, energy and convergence angle against time (see ``pvfc.viz``).

        Parameters
        ----------
        path : str or path-like, optional
            Also save the figure there (format from the suffix).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from pvfc.viz.core_plots import plot_pvfc_result  # hand-off to the plotting layer

        return plot_pvfc_result(self, path)


def simulate(
    controller: PVFC,
    q0,
    qdot0,
    duration: float,
    dt: float,
    external_force: Callable[[Array, Array, Array], Array] | None = None,
    flywheel_velocity0: float | None = None,
    method: ExplicitRungeKutta = RK4,
) -> PVFCResult:
    """Integrate ``M q̈ + C q̇ = τ + F_e``, ``M_F q̈_F = τ_F`` under PVFC.

    One compiled ``lax.scan`` over steps of a fixed-step Runge–Kutta method (RK4 by
    default). The external work ``∫ F_eᵀ q̇ dt`` is integrated alongside, so that the
    passivity identity ``H(t) − H(0) = ∫ F_eᵀ q̇ dt`` (eq. 4, P2) can be checked.

    Parameters
    ----------
    controller
        The PVFC controller (it carries the system and the field).
    q0, qdot0
        Initial configuration and velocity.
    duration, dt
        Simulated time and step (s); ``duration / dt`` is rounded to whole steps.
    external_force
        Optional ``(t, q, q̇) -> F_e``.
    flywheel_velocity0
        Initial ``q̇_F``; by default the flywheel holds ``Ē − ½q̇ᵀMq̇``.
    method
        Fixed-step explicit Runge–Kutta method (:data:`pvfc.integrators.RK4`).

    Returns
    -------
    PVFCResult
        The trajectory at ``t = 0, dt, …, steps·dt`` (float64 arrays).

    Raises
    ------
    RuntimeError
        When the process switched float64 off (:func:`pvfc.runtime.require_x64`).
    """
    ensure_x64()
    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    q0, qdot0 = as_float64(q0), as_float64(qdot0)
    if q0.shape != qdot0.shape or q0.ndim != 1:
        raise ValueError(f"q0 and qdot0 must be 1-D of equal shape, got {q0.shape}, {qdot0.shape}")
    controller.augmented_field(q0)  # raises if the energy is short at the start
    n = q0.shape[0]
    steps = round(duration / dt)
    qF0 = (
        controller.initial_flywheel_velocity(q0, qdot0)
        if flywheel_velocity0 is None
        else as_float64(flywheel_velocity0)
    )
    system = controller.system
    MF = controller.flywheel_inertia

    def force(t, q, qd):
        if external_force is None:
            return jnp.zeros(n)
        return as_float64(external_force(t, q, qd))

    def rhs(t, y):
        q, qd, qF, _ = y[:n], y[n : 2 * n], y[2 * n], y[2 * n + 1]
        tau, tauF = controller.torque(q, qd, qF)
        Fe = force(t, q, qd)
        qdd = system.acceleration(q, qd, tau + Fe)
        return jnp.concatenate([qd, qdd, (tauF / MF)[None], (Fe @ qd)[None]])

    y0 = jnp.concatenate([q0, qdot0, qF0[None], jnp.zeros(1)])

    # the energy and α inside the one program: evaluated after it, op by op, they were a
    # compilation of every operation of the controller's energy for the batch's shape
    # (test_core's P1-P6: 60-150 programs a test, issue 37)
    @jax.jit
    def run(y0):
        def step(y, k):
            t = k * dt
            return method.step(rhs, t, y, dt), y

        yK, ys = jax.lax.scan(step, y0, jnp.arange(steps))
        ys = jnp.concatenate([ys, yK[None]])
        q, qd, qF = ys[:, :n], ys[:, n : 2 * n], ys[:, 2 * n]
        return ys, jax.vmap(controller.total_energy)(q, qd, qF), jax.vmap(controller.alpha)(
            q, qd, qF
        )

    ys, energy, alpha = run(y0)
    q, qd, qF, work = ys[:, :n], ys[:, n : 2 * n], ys[:, 2 * n], ys[:, 2 * n + 1]
    return PVFCResult(
        t=np.arange(steps + 1) * dt,
        q=np.asarray(q),
        qdot=np.asarray(qd),
        flywheel_velocity=np.asarray(qF),
        energy=np.asarray(energy),
        alpha=np.asarray(alpha),
        external_work=np.asarray(work),
        params={
            "energy": controller.energy,
            "gamma": controller.gamma,
            "flywheel_inertia": MF,
            "dt": dt,
            "duration": steps * dt,
        },
    )
