"""Mechanical systems described by their mass matrix (MODEL.md §1).

Constructing a :class:`MechanicalSystem` calls :func:`pvfc.runtime.ensure_x64` (float64
without a prior :func:`pvfc.configure`); its methods take ``q``, ``q̇`` and ``τ`` in
float64 (:func:`pvfc.fields.base.as_float64`: float32 inputs are promoted).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from pvfc.fields.base import as_float64
from pvfc.runtime import ensure_x64

Array = jax.Array


class MechanicalSystem:
    """A mechanical system ``M(q) q̈ + C(q, q̇) q̇ = τ + F_e`` (paper eq. 1).

    Parameters
    ----------
    mass_matrix
        Plain JAX function ``q -> M(q)`` returning a symmetric positive-definite
        ``(n, n)`` array. Nothing else is asked of the user: the Coriolis matrix is
        the Christoffel form derived from it by automatic differentiation.

    Notes
    -----
    ``C_ij = Σ_k Γ_ijk q̇_k`` with ``Γ_ijk = ½(∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i)``
    (MODEL.md §1). Only this factorisation makes ``Ṁ − 2C`` skew, which PVFC's
    convergence (P3) relies on.
    """

    def __init__(self, mass_matrix: Callable[[Array], Array]):
        if not callable(mass_matrix):
            raise TypeError(f"mass_matrix must be callable q -> M(q), got {type(mass_matrix)!r}")
        ensure_x64()
        self.mass_matrix = mass_matrix

    def mass_matrix_derivative(self, q: Array) -> Array:
        """``dM[i, j, k] = ∂M_ij/∂q_k``.

        Parameters
        ----------
        q : (n,) array
            Configuration (generalized coordinates: m or rad).

        Returns
        -------
        (n, n, n) array
            The mass matrix's derivative, by ``jax.jacfwd``.
        """
        return jax.jacfwd(self.mass_matrix)(as_float64(q))

    def mass_matrix_dot(self, q: Array, qdot: Array) -> Array:
        """``Ṁ = Σ_k ∂M/∂q_k q̇_k``.

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Velocity ``q̇``.

        Returns
        -------
        (n, n) array
            ``Ṁ(q, q̇)``.
        """
        return self.mass_matrix_derivative(q) @ as_float64(qdot)

    def coriolis(self, q: Array, qdot: Array) -> Array:
        """Christoffel Coriolis matrix ``C(q, q̇)`` (MODEL.md §1).

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Velocity ``q̇``.

        Returns
        -------
        (n, n) array
            ``C_ij = Σ_k Γ_ijk q̇_k``; ``Ṁ − 2C`` is skew-symmetric.
        """
        dM = self.mass_matrix_derivative(q)
        qdot = as_float64(qdot)
        t1 = dM @ qdot  # Σ_k ∂M_ij/∂q_k q̇_k
        t2 = jnp.einsum("ikj,k->ij", dM, qdot)  # Σ_k ∂M_ik/∂q_j q̇_k
        t3 = jnp.einsum("jki,k->ij", dM, qdot)  # Σ_k ∂M_jk/∂q_i q̇_k
        return 0.5 * (t1 + t2 - t3)

    def kinetic_energy(self, q: Array, qdot: Array) -> Array:
        """``½ q̇ᵀ M(q) q̇``.

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Velocity ``q̇``.

        Returns
        -------
        scalar array
            Kinetic energy (J when ``M`` and ``q`` are in SI units).
        """
        q, qdot = as_float64(q), as_float64(qdot)
        return 0.5 * qdot @ self.mass_matrix(q) @ qdot

    def acceleration(self, q: Array, qdot: Array, tau: Array) -> Array:
        """``q̈ = M⁻¹ (τ − C q̇)`` for a generalized force ``τ`` (control plus external).

        Parameters
        ----------
        q : (n,) array
            Configuration.
        qdot : (n,) array
            Velocity ``q̇``.
        tau : (n,) array
            Generalized force ``τ + F_e`` (N or N m per coordinate).

        Returns
        -------
        (n,) array
            The acceleration ``q̈`` of eq. 1.
        """
        q, qdot, tau = as_float64(q), as_float64(qdot), as_float64(tau)
        M = self.mass_matrix(q)
        return jnp.linalg.solve(M, tau - self.coriolis(q, qdot) @ qdot)
