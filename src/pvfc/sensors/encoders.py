"""Wheel encoders and dead reckoning of the pose (paper §5.1; MODEL.md §6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pvfc.models import robot as rb
from pvfc.models.robot import RobotParams

Array = jax.Array


def quantize(angles: Array, counts_per_rev: float) -> Array:
    """Encoder reading: the angle floored to whole counts (``counts_per_rev = 0``: exact).

    Parameters
    ----------
    angles : array
        True wheel angles (rad), any shape.
    counts_per_rev : float or scalar array
        Encoder resolution (counts per revolution); 0 for an ideal encoder. A traced
        resolution is applied as given (the caller decides whether to quantise).

    Returns
    -------
    array
        ``floor(angle/q) q`` with ``q = 2π/counts_per_rev`` (rad), same shape.
    """
    if not isinstance(counts_per_rev, jax.Array) and not counts_per_rev:
        return angles
    q = 2.0 * jnp.pi / counts_per_rev
    return jnp.floor(angles / q) * q


def dead_reckoning(p: RobotParams, pose: Array, delta_wheels: Array) -> Array:
    """Advance the pose estimate by one period's wheel increments (exact arc).

    With ``Δs = r_w (Δϕ_R + Δϕ_L)/2`` and ``Δθ = r_w (Δϕ_R − Δϕ_L)/(2b)``, the axle
    midpoint moves along a circular arc of constant curvature; in the forward direction
    ``f`` taken at the mid-heading, the chord is ``Δs · sinc(Δθ/2)``.

    Parameters
    ----------
    p : RobotParams
        The robot as the estimator knows it (``r_w``, ``b``).
    pose : (3,) array
        Pose estimate ``(x, y, θ)`` of the axle midpoint at the period's start (m, m, rad).
    delta_wheels : (2,) array
        Encoder increments ``(Δϕ_R, Δϕ_L)`` over the period (rad).

    Returns
    -------
    (3,) array
        The pose estimate at the period's end.
    """
    ds = 0.5 * p.r_w * (delta_wheels[0] + delta_wheels[1])
    dth = 0.5 * p.r_w * (delta_wheels[0] - delta_wheels[1]) / p.b
    chord = ds * jnp.sinc(dth / (2.0 * jnp.pi))  # jnp.sinc(x) = sin(πx)/(πx)
    th_mid = pose[2] + 0.5 * dth
    f = rb.forward(th_mid)
    return jnp.stack([pose[0] + chord * f[0], pose[1] + chord * f[1], pose[2] + dth])
