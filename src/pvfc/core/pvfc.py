"""Passive Velocity Field Control of Li & Horowitz (paper §2, eqs. 2–6; MODEL.md §1).

:class:`PVFC` computes in float64 without a prior :func:`pvfc.configure`: constructing
it calls :func:`pvfc.runtime.ensure_x64`, and each method takes its arrays through
:func:`pvfc.fields.base.as_float64` (a float32 ``q``, ``q̇`` or ``q̇_F`` is promoted; a
float64 one passes unchanged).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pvfc.core.system import MechanicalSystem
from pvfc.fields.base import VelocityField, as_field, as_float64
from pvfc.linalg import vdot
from pvfc.runtime import ensure_x64

Array = jax.Array


def coupling_term(w: Array, P: Array, qbar_dot: Array, energy) -> Array:
    """``(w Pᵀ − P wᵀ) q̄̇ / (2Ē)`` (first term of eq. 3).

    Parameters
    ----------
    w : (n + 1,) array
        ``w = M̄ V̄̇ + C̄ V̄``, the rate of the desired momentum along the motion.
    P : (n + 1,) array
        Desired momentum ``P = M̄ V̄``.
    qbar_dot : (n + 1,) array
        Augmented velocity ``q̄̇ = (q̇, q̇_F)``.
    energy : float or scalar array
        Desired total energy ``Ē`` (J).

    Returns
    -------
    (n + 1,) array
        The coupling torque, ``w (Pᵀq̄̇) − P (wᵀq̄̇)`` over ``2Ē``.
    """
    return (w * vdot(P, qbar_dot) - P * vdot(w, qbar_dot)) / (2.0 * energy)


def pvfc_law(w: Array, P: Array, p: Array, qbar_dot: Array, energy, gamma) -> Array:
    """The PVFC law (eq. 3 in matrix form) from its ingredients.

    ``τ̄ = (w Pᵀ − P wᵀ) q̄̇ / (2Ē) + γ (P pᵀ − p Pᵀ) q̄̇`` with ``w = M̄V̄̇ + C̄V̄``,
    ``P = M̄V̄``, ``p = M̄q̄̇``. Pure function of arrays (the energy and gain may be
    traced), shared by :class:`PVFC` and the cooperative controllers.

    Parameters
    ----------
    w : (n + 1,) array
        ``w = M̄ V̄̇ + C̄ V̄`` with ``V̄̇ = (∂V̄/∂q̄) q̄̇``.
    P : (n + 1,) array
        Desired momentum ``M̄ V̄``.
    p : (n + 1,) array
        Momentum ``M̄ q̄̇``.
    qbar_dot : (n + 1,) array
        Augmented velocity ``q̄̇ = (q̇, q̇_F)``.
    energy : float or scalar array
        Desired total energy ``Ē > 0`` (J).
    gamma : float or scalar array
        Convergence gain ``γ > 0`` (1/(J s)).

    Returns
    -------
    (n + 1,) array
        ``τ̄ = (τ, τ_F)``: the plant's generalized forces and the flywheel torque;
        ``q̄̇ᵀ τ̄ = 0`` (P1).
    """
    return coupling_term(w, P, qbar_dot, energy) + gamma * (
        P * vdot(p, qbar_dot) - p * vdot(P, qbar_dot)
    )


class PVFC:
    """PVFC for a mechanical system augmented with a virtual flywheel.

    Parameters
    ----------
    system
        The plant ``M(q) q̈ + C q̇ = τ + F_e``.
    field
        Desired velocity field ``V(q)`` on the configuration space.
    energy
        Desired total energy ``Ē > sup ½ VᵀMV`` over the region of operation (J).
    flywheel_inertia
        ``M_F > 0`` of the virtual flywheel.
    gamma
        Convergence gain ``γ > 0`` (P4: the angle to the field decays at
        ``2γ sqrt(kĒ)``).

    Notes
    -----
    Augmented system (eq. 2): ``M̄ = diag(M, M_F)``, ``V̄ = (V, V_F)``,
    ``V_F = sqrt((2/M_F)(Ē − ½VᵀMV))``. Control law (eq. 3 in matrix form)::

        w = M̄ V̄̇ + C̄ V̄,   P = M̄ V̄,   p = M̄ q̄̇
        τ̄ = (w Pᵀ − P wᵀ) q̄̇ / (2Ē) + γ (P pᵀ − p Pᵀ) q̄̇

    Both matrices are skew, so ``q̄̇ᵀ τ̄ = 0`` (P1) and the closed loop is passive (P2).
    """

    def __init__(
        self,
        system: MechanicalSystem,
        field: VelocityField,
        energy: float,
        flywheel_inertia: float = 1.0,
        gamma: float = 1.0,
    ):
        if not isinstance(system, MechanicalSystem):
            raise TypeError(f"system must be a MechanicalSystem, got {type(system)!r}")
        ensure_x64()
        for name, value in (
            ("energy", energy),
            ("flywheel_inertia", flywheel_inertia),
            ("gamma", gamma),
        ):
            if not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        self.system = system
        self.field = as_field(field)
        self.energy = float(energy)
        self.flywheel_inertia = float(flywheel_inertia)
        self.gamma = float(gamma)

    # -- the augmented field ------------------------------------------------------
    def field_energy(self, q: Array) -> Array:
        """``½ V(q)ᵀ M(q) V(q)``.

        Parameters
        ----------
        q : (n,) array
            Configuration.

        Returns
        -------
        scalar array
            Kinetic energy of the plant moving at the field's velocity (J).
        """
        q = as_float64(q)
        V = self.field(q)
        return 0.5 * V @ self.system.mass_matrix(q) @ V

    def flywheel_field(self, q: Array) -> Array:
        """``V_F(q) = sqrt((2/M_F)(Ē − ½VᵀMV))``; NaN where the energy is short.

        Parameters
        ----------
        q : (n,) array
            Configuration.

        Returns
        -------
        scalar array
            The flywheel component of the augmented field ``V̄``.
        """
        q = as_float64(q)
        return jnp.sqrt((2.0 / self.flywheel_inertia) * (self.energy - self.field_energy(q)))

    def augmented_field(self, q: Array) -> Array:
        """``V̄(q) = (V(q), V_F(q))`` with ``½ V̄ᵀ M̄ V̄ ≡ Ē``.

        Parameters
        ----------
        q : (n,) array
            Configuration.

        Returns
        -------
        (n + 1,) array
            The augmented field (eq. 2, MODEL.md §1).

        Raises
        ------
        ValueError
            When called with a concrete ``q`` where ``Ē <= ½ VᵀMV`` (under ``jit``
            the flywheel component is NaN instead).
        """
        q = as_float64(q)
        self._check_energy(q)
        return jnp.concatenate([self.field(q), self.flywheel_field(q)[None]])

    def _check_energy(self, q: Array) -> None:
        if isinstance(q, jax.core.Tracer):
            return
        need = float(self.field_energy(q))
        if not self.energy > need:
            raise ValueError(
                f"PVFC energy Ē = {self.energy:.6g} J is not above ½VᵀMV = {need:.6g} J at "
                f"q = {tuple(float(v) for v in q)}: shortfall {need - self.energy:.6g} J; "
                "raise `energy` (with a margin: V_F → 0 makes ∂V_F/∂q blow up)"
            )

    def augmented_mass(self, q: Array) -> Array:
        """``M̄(q) = diag(M(q), M_F)``.

        Parameters
        ----------
        q : (n,) array
            Configuration.

        Returns
        -------
        (n + 1, n + 1) array
            The augmented mass matrix of eq. 2.
        """
        M = self.system.mass_matrix(as_float64(q))
        n = M.shape[0]
        Mbar = jnp.zeros((n + 1, n + 1)).at[:n, :n].set(M)
        return Mbar.at[n, n].set(self.flywheel_inertia)

    # -- the control law -------------------------------------------------------------
    def torque(self, q: Array, qdot: Array, flywheel_velocity: Array) -> tuple[Array, Array]:
        """PVFC torques ``(τ, τ_F)`` (eq. 3).

        Parameters
        ----------
        q, qdot
            Plant configuration and velocity, shape ``(n,)``.
        flywheel_velocity
            ``q̇_F`` of the controller's virtual flywheel (scalar).

        Returns
        -------
        tau : (n,) array
            Generalized forces for the plant.
        tau_F : scalar array
            Torque on the flywheel (``M_F q̈_F = τ_F``), integrated by the caller.

        Raises
        ------
        ValueError
            When ``Ē <= ½ VᵀMV`` at a concrete ``q``.
        """
        q, qdot = as_float64(q), as_float64(qdot)
        self._check_energy(q)
        tau_bar = self.augmented_torque(
            q, jnp.concatenate([qdot, jnp.reshape(as_float64(flywheel_velocity), (1,))])
        )
        return tau_bar[:-1], tau_bar[-1]

    def augmented_torque(self, q: Array, qbar_dot: Array) -> Array:
        """``τ̄`` for the augmented velocity ``q̄̇ = (q̇, q̇_F)``.

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qbar_dot : (n + 1,) array
            Augmented velocity ``(q̇, q̇_F)``.

        Returns
        -------
        (n + 1,) array
            ``τ̄ = (τ, τ_F)`` of eq. 3.
        """
        q, qbar_dot = as_float64(q), as_float64(qbar_dot)
        w, P, p = self.augmented_terms(q, qbar_dot)
        return pvfc_law(w, P, p, qbar_dot, self.energy, self.gamma)

    def coupling(self, w: Array, P: Array, qbar_dot: Array) -> Array:
        """``(w Pᵀ − P wᵀ) q̄̇ / (2Ē)``: the part that transports ``q̄̇`` with ``V̄``.

        Parameters
        ----------
        w : (n + 1,) array
            ``M̄ V̄̇ + C̄ V̄``.
        P : (n + 1,) array
            Desired momentum ``M̄ V̄``.
        qbar_dot : (n + 1,) array
            Augmented velocity ``(q̇, q̇_F)``.

        Returns
        -------
        (n + 1,) array
            :func:`coupling_term` with this controller's ``Ē``.
        """
        w, P, qbar_dot = as_float64(w), as_float64(P), as_float64(qbar_dot)
        return coupling_term(w, P, qbar_dot, self.energy)

    def augmented_terms(self, q: Array, qbar_dot: Array) -> tuple[Array, Array, Array]:
        """``(w, P, p)`` of eq. 3 at ``(q, q̄̇)``.

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qbar_dot : (n + 1,) array
            Augmented velocity ``(q̇, q̇_F)``.

        Returns
        -------
        w : (n + 1,) array
            ``M̄ V̄̇ + C̄ V̄`` with ``V̄̇ = (∂V̄/∂q) q̇`` and
            ``∂V_F/∂q = −(1/(M_F V_F)) ∂(½ VᵀMV)/∂q``.
        P : (n + 1,) array
            Desired momentum ``M̄ V̄``.
        p : (n + 1,) array
            Momentum ``M̄ q̄̇``.
        """
        q, qbar_dot = as_float64(q), as_float64(qbar_dot)
        n = q.shape[0]
        qdot = qbar_dot[:n]
        M = self.system.mass_matrix(q)
        V, dV = self.field(q), self.field.jacobian(q)
        VF = self.flywheel_field(q)
        # ∂V_F/∂q = −(1/(M_F V_F)) ∂(½ VᵀMV)/∂q  (MODEL.md §1)
        dKE = jax.grad(self.field_energy)(q)
        dVF = -dKE / (self.flywheel_inertia * VF)
        Vdot = dV @ qdot
        VFdot = dVF @ qdot
        C = self.system.coriolis(q, qdot)
        w = jnp.concatenate([M @ Vdot + C @ V, (self.flywheel_inertia * VFdot)[None]])
        P = jnp.concatenate([M @ V, (self.flywheel_inertia * VF)[None]])
        p = jnp.concatenate([M @ qdot, (self.flywheel_inertia * qbar_dot[n])[None]])
        return w, P, p

    def initial_flywheel_velocity(self, q: Array, qdot: Array) -> Array:
        """``q̇_F(0) = sqrt(2(Ē − ½ q̇ᵀMq̇)/M_F)``: the flywheel holds the missing energy.

        Parameters
        ----------
        q : (n,) array
            Initial configuration.
        qdot : (n,) array
            Initial velocity.

        Returns
        -------
        scalar array
            The flywheel velocity that makes the total energy ``Ē`` (β = 1).

        Raises
        ------
        ValueError
            When the plant's kinetic energy already exceeds ``Ē``.
        """
        q, qdot = as_float64(q), as_float64(qdot)
        ke = self.system.kinetic_energy(q, qdot)
        if not isinstance(ke, jax.core.Tracer) and float(ke) > self.energy:
            raise ValueError(
                f"initial kinetic energy {float(ke):.6g} J exceeds Ē = {self.energy:.6g} J"
            )
        return jnp.sqrt(2.0 * (self.energy - ke) / self.flywheel_inertia)

    def total_energy(self, q: Array, qdot: Array, flywheel_velocity: Array) -> Array:
        """``H = ½ q̄̇ᵀ M̄ q̄̇`` (eq. 4).

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Plant velocity.
        flywheel_velocity : scalar array
            ``q̇_F``.

        Returns
        -------
        scalar array
            Plant plus flywheel kinetic energy (J); constant without external force (P2).
        """
        q, qdot, qF = as_float64(q), as_float64(qdot), as_float64(flywheel_velocity)
        return self.system.kinetic_energy(q, qdot) + 0.5 * self.flywheel_inertia * qF**2

    def alpha(self, q: Array, qdot: Array, flywheel_velocity: Array) -> Array:
        """Angle ``α`` between ``q̄̇`` and ``V̄`` in the ``M̄`` metric (MODEL.md P4).

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Plant velocity.
        flywheel_velocity : scalar array
            ``q̇_F``.

        Returns
        -------
        scalar array
            ``α ∈ [0, π]`` (rad); ``tan(α/2)`` decays as ``exp(−2γ sqrt(kĒ) t)``.
        """
        q, qdot, qF = as_float64(q), as_float64(qdot), as_float64(flywheel_velocity)
        qbar_dot = jnp.concatenate([qdot, jnp.reshape(qF, (1,))])
        Mbar = self.augmented_mass(q)
        Vbar = jnp.concatenate([self.field(q), self.flywheel_field(q)[None]])
        # atan2 of the M̄-orthogonal and parallel parts: accurate for α near 0 and π
        along = (qbar_dot @ Mbar @ Vbar) / (Vbar @ Mbar @ Vbar)
        perp = qbar_dot - along * Vbar
        return jnp.arctan2(
            jnp.sqrt(jnp.maximum(perp @ Mbar @ perp, 0.0)),
            along * jnp.sqrt(Vbar @ Mbar @ Vbar),
        )
