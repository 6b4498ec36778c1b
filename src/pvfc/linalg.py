"""Closed forms for the small matrices of the run loop (ARCHITECTURE.md: ~4× faster than
``jnp.linalg`` inside the compiled loop)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def solve3(A: Array, b: Array) -> Array:
    """``A⁻¹ b`` for 3×3 ``A`` by Cramer's rule with cross products (``b``: vector)."""
    c0, c1, c2 = A[:, 0], A[:, 1], A[:, 2]
    r0 = jnp.cross(c1, c2)
    r1 = jnp.cross(c2, c0)
    r2 = jnp.cross(c0, c1)
    det = c0 @ r0
    return jnp.stack([r0 @ b, r1 @ b, r2 @ b]) / det


E2 = jnp.array([[0.0, -1.0], [1.0, 0.0]])


def rot(a: Array) -> Array:
    """2-D rotation matrix ``R(a)``."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, -s], [s, c]])


def wrap(a: Array) -> Array:
    """Angle wrapped to ``(−π, π]``."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)
