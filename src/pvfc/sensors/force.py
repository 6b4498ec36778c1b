"""Joint force sensor with a first-order filter (paper §5.1; MODEL.md §6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def to_robot_frame(theta: Array, force_world: Array) -> Array:
    """``R(θ)ᵀ λ``: the sensor is fixed to the robot body."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack(
        [c * force_world[0] + s * force_world[1], -s * force_world[0] + c * force_world[1]]
    )


def to_world_frame(theta: Array, force_body: Array) -> Array:
    """``R(θ) y`` with the robot's own heading estimate."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * force_body[0] - s * force_body[1], s * force_body[0] + c * force_body[1]])


def filter_rate(bandwidth: float, state: Array, force_body: Array) -> Array:
    """``ẏ = ω_f (λ_body − y)``: the filter ``ω_f/(s + ω_f)`` (default ``10/(s+10)``)."""
    return bandwidth * (force_body - state)
