"""Closed forms for the small matrices of the run loop.

``solve3`` replaces ``jnp.linalg.solve`` (ARCHITECTURE.md: ~4× faster inside the
compiled loop). The products ``vdot``, ``mv``, ``mtv``, ``mm`` and ``mtm`` replace ``@``
and ``einsum`` on 2×2 and 2×3 blocks: XLA:CPU runs every ``dot`` as a library call of
its own, which for these sizes costs far more than the arithmetic, while a broadcast
product and a sum fuse with the element-wise work around them. On the paper run this
took the loop from 455 kernels per control period to 293 and the run from
0.34 s to 0.26 s (benchmarks/results.md). The sums stay ``jnp.sum`` reductions: spelt
out as adds of slices they make fewer kernels but a slower run (0.30 s), as XLA then
copies shared producers (sines, cosines) into every consumer. Each works on the last
axes, so the same code serves one robot, ``vmap`` over robots and batches.

``sin`` and ``cos`` replace ``jnp.sin`` and ``jnp.cos`` in the loop's code. XLA:CPU's
fusion counts real sines and cosines as cheap (``CpuInstructionFusion::IsExpensive``),
so it computes them again inside every fused kernel that reads them, once per element
of that kernel's output: the paper's period evaluated up to 528 sines and cosines for
about 50 angles, a third of the loop's time once the loop is one kernel
(:mod:`pvfc.runtime`). Divided by a one that XLA cannot fold, they are ``divide``
results, which XLA counts as expensive and so computes once (at most 104 a period).
``x / 1.0`` is ``x`` exactly in IEEE arithmetic, so no value changes (tested); 3.4 →
2.3 µs a paper control period (benchmarks/results.md, "Session 7").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


def vdot(a: Array, b: Array) -> Array:
    """``a · b`` over the last axis.

    Parameters
    ----------
    a, b : (..., n) array
        Vectors along the last axis; leading axes broadcast.

    Returns
    -------
    (...) array
        ``Σ_k a[..., k] b[..., k]``.
    """
    return jnp.sum(a * b, axis=-1)


def mv(A: Array, x: Array) -> Array:
    """``A x`` over the last two axes of ``A`` as a broadcast product and sum.

    Parameters
    ----------
    A : (..., m, n) array
        Matrix (or stack of matrices).
    x : (..., n) array
        Vector; leading axes broadcast with those of ``A``.

    Returns
    -------
    (..., m) array
        ``A x``.
    """
    return jnp.sum(A * x[..., None, :], axis=-1)


def mtv(A: Array, x: Array) -> Array:
    """``Aᵀ x`` over the last two axes of ``A``.

    Parameters
    ----------
    A : (..., m, n) array
        Matrix (or stack of matrices).
    x : (..., m) array
        Vector; leading axes broadcast with those of ``A``.

    Returns
    -------
    (..., n) array
        ``Aᵀ x``.
    """
    return jnp.sum(A * x[..., :, None], axis=-2)


def mm(A: Array, B: Array) -> Array:
    """``A B`` over the last two axes.

    Parameters
    ----------
    A : (..., m, k) array
        Left factor.
    B : (..., k, n) array
        Right factor; leading axes broadcast with those of ``A``.

    Returns
    -------
    (..., m, n) array
        ``A B``.
    """
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def mtm(A: Array, B: Array) -> Array:
    """``Aᵀ B`` over the last two axes.

    Parameters
    ----------
    A : (..., k, m) array
        Left factor, used transposed.
    B : (..., k, n) array
        Right factor; leading axes broadcast with those of ``A``.

    Returns
    -------
    (..., m, n) array
        ``Aᵀ B``.
    """
    return jnp.sum(A[..., :, :, None] * B[..., :, None, :], axis=-3)


def solve3(A: Array, b: Array) -> Array:
    """``A⁻¹ b`` for 3×3 ``A`` by Cramer's rule with cross products (``b``: vector).

    Parameters
    ----------
    A : (3, 3) array
        Non-singular matrix (no batch axes: ``vmap`` for those).
    b : (3,) array
        Right-hand side.

    Returns
    -------
    (3,) array
        ``x`` with ``A x = b``.
    """
    c0, c1, c2 = A[:, 0], A[:, 1], A[:, 2]
    r0 = jnp.cross(c1, c2)
    r1 = jnp.cross(c2, c0)
    r2 = jnp.cross(c0, c1)
    det = vdot(c0, r0)
    return jnp.stack([vdot(r0, b), vdot(r1, b), vdot(r2, b)]) / det


# A NumPy constant, not a jax.Array: a jax.Array made at import time would create
# JAX's CPU client before pvfc.configure() can place its threads (and in float32).
E2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def perp(v: Array) -> Array:
    """``E v = (−v_y, v_x)``, ``v`` turned by +90° (``E = R(π/2)``, MODEL.md §2).

    Parameters
    ----------
    v : (..., 2) array
        Plane vector(s).

    Returns
    -------
    (..., 2) array
        ``E v``, same length as ``v``, turned counter-clockwise.
    """
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def _once(f, a: Array) -> Array:
    """``f(a)`` (``jnp.sin`` or ``jnp.cos``) divided by a one computed at run time: 1.0
    for every finite ``a`` (NaN where ``a`` is ±inf or NaN, as is ``f(a)``), as XLA does
    not fold ``a · 0`` for floats (module docstring). Run eagerly, plain ``f(a)``:
    nothing to fuse, and two operations fewer."""
    if not isinstance(a, jax.core.Tracer):
        return f(a)
    a = jnp.asarray(a, dtype=jnp.result_type(a, 1.0))
    return f(a) / (a * 0.0 + 1.0)


def sin(a: Array) -> Array:
    """``sin a``, computed once however many fused kernels read it (module docstring).

    Parameters
    ----------
    a : array
        Angle(s) (rad), any shape.

    Returns
    -------
    array
        ``jnp.sin(a)``, bit for bit.
    """
    return _once(jnp.sin, a)


def cos(a: Array) -> Array:
    """``cos a``, computed once however many fused kernels read it (module docstring).

    Parameters
    ----------
    a : array
        Angle(s) (rad), any shape.

    Returns
    -------
    array
        ``jnp.cos(a)``, bit for bit.
    """
    return _once(jnp.cos, a)


def rot(a: Array) -> Array:
    """2-D rotation matrix ``R(a)``.

    Parameters
    ----------
    a : float or scalar array
        Rotation angle (rad, counter-clockwise positive).

    Returns
    -------
    (2, 2) array
        ``[[cos a, −sin a], [sin a, cos a]]``.
    """
    c, s = cos(a), sin(a)
    return jnp.array([[c, -s], [s, c]])


def wrap(a: Array) -> Array:
    """Angle wrapped to ``(−π, π]``.

    Parameters
    ----------
    a : array
        Angle(s) (rad), any shape.

    Returns
    -------
    array
        ``a + 2πk`` in ``(−π, π]``, same shape as ``a``.
    """
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)
