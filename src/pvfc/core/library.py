"""Ready-made mechanical systems and joint-space fields for examples and tests."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from pvfc.core.system import MechanicalSystem
from pvfc.fields.base import FieldBase, VelocityField, as_field, as_float64

Array = jax.Array


def point_mass(mass: float = 1.0, dim: int = 2) -> MechanicalSystem:
    """A point mass ``M = m I`` in ``dim`` dimensions.

    Parameters
    ----------
    mass : float
        ``m > 0`` (kg).
    dim : int
        Number of coordinates (m each).

    Returns
    -------
    MechanicalSystem
        With the constant mass matrix ``m I`` (``C = 0``).
    """
    if not mass > 0:
        raise ValueError(f"mass must be > 0 kg, got {mass!r}")
    return MechanicalSystem(lambda q: mass * jnp.eye(dim))


def two_link_arm(
    m1: float = 1.0,
    m2: float = 1.0,
    l1: float = 1.0,
    l2: float = 1.0,
    I1: float = 0.1,
    I2: float = 0.1,
) -> tuple[MechanicalSystem, Callable[[Array], Array]]:
    """Planar two-link arm (centres of mass at mid-links) and its end-point kinematics.

    Returns ``(system, forward_kinematics)``; ``q = (q1, q2)`` are the joint angles.

    Parameters
    ----------
    m1, m2 : float
        Link masses (kg), each at its link's midpoint.
    l1, l2 : float
        Link lengths (m).
    I1, I2 : float
        Link inertias about their centres of mass (kg m²).

    Returns
    -------
    system : MechanicalSystem
        ``M(q)`` of the arm (``q1`` from the base's ``x`` axis, ``q2`` relative to
        link 1, rad, CCW).
    forward_kinematics : callable
        ``q -> (x, y)`` of the end point (m), in float64 (a float32 ``q`` is promoted).
    """
    for name, v in (("m1", m1), ("m2", m2), ("l1", l1), ("l2", l2), ("I1", I1), ("I2", I2)):
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")
    c1, c2 = 0.5 * l1, 0.5 * l2

    def mass(q):
        cq2 = jnp.cos(q[1])
        m11 = m1 * c1**2 + I1 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * cq2) + I2
        m12 = m2 * (c2**2 + l1 * c2 * cq2) + I2
        m22 = m2 * c2**2 + I2
        return jnp.array([[m11, m12], [m12, m22]])

    def fk(q):
        q = as_float64(q)
        return jnp.stack(
            [
                l1 * jnp.cos(q[0]) + l2 * jnp.cos(q[0] + q[1]),
                l1 * jnp.sin(q[0]) + l2 * jnp.sin(q[0] + q[1]),
            ]
        )

    return MechanicalSystem(mass), fk


class TaskSpaceField(FieldBase):
    """Pull a task-space field back to joint space: ``V(q) = J(q)⁻¹ V_x(fk(q))``.

    Valid away from kinematic singularities (``det J ≠ 0``).

    Parameters
    ----------
    forward_kinematics : callable
        JAX-traceable ``q -> x`` from joint space to task space, of equal dimension
        (``J = ∂x/∂q`` square).
    task_field : VelocityField or callable
        The desired velocity ``V_x(x)`` in task space.
    """

    def __init__(self, forward_kinematics: Callable[[Array], Array], task_field: VelocityField):
        self.fk = forward_kinematics
        self.task_field = as_field(task_field)

    def __call__(self, q: Array) -> Array:
        J = jax.jacfwd(self.fk)(q)
        return jnp.linalg.solve(J, self.task_field(self.fk(q)))
