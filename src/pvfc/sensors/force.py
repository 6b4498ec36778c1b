"""Joint force sensor with a first-order filter (paper §5.1; MODEL.md §6)."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import cos, sin

Array = jax.Array


def to_robot_frame(theta: Array, force_world: Array) -> Array:
    """``R(θ)ᵀ λ``: the sensor is fixed to the robot body.

    Parameters
    ----------
    theta : scalar array
        The robot's heading ``θ`` (rad).
    force_world : (2,) array
        Joint force ``λ_i`` in the world frame (N).

    Returns
    -------
    (2,) array
        The same force in the robot's body frame (N).
    """
    c, s = cos(theta), sin(theta)
    return jnp.stack(
        [c * force_world[0] + s * force_world[1], -s * force_world[0] + c * force_world[1]]
    )


def to_world_frame(theta: Array, force_body: Array) -> Array:
    """``R(θ) y`` with the robot's own heading estimate.

    Parameters
    ----------
    theta : scalar array
        The robot's heading estimate ``θ̂`` (rad, dead reckoning).
    force_body : (2,) array
        A force in the robot's body frame (N), e.g. the filtered sensor output ``y``.

    Returns
    -------
    (2,) array
        The force in the world frame as the robot estimates it (N).
    """
    c, s = cos(theta), sin(theta)
    return jnp.stack([c * force_body[0] - s * force_body[1], s * force_body[0] + c * force_body[1]])


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FilterRate:
    """The filter's rate ``ẏ = ω_f e``, ``e = λ_body − y``, kept as its two factors.

    An integrator multiplies a stage's rate by a step coefficient ``c = h a_ij`` (or
    ``h b_i``); this rate multiplies ``c ω_f`` first and then ``e``, ``(c ω_f) e``. That
    is the product XLA formed when ``ω_f`` was a compile-time constant (it folds
    ``c (10 e)`` into ``(10 c) e``, seen in the HLO), so the traced ``ω_f`` rounds as
    the constant did: with ``ω_f · e`` formed first the first sample moved by one ulp
    and a 60 s closed loop by up to 1.6e-9 of a variable's scale (issue 27; the check
    is ``tools/baseline.py`` against f345e7a). A pytree (leaves ``gain``, ``error``),
    shaped like ``y`` where the integrator maps over the state.

    Attributes
    ----------
    gain : scalar array
        ``ω_f`` (rad/s), possibly traced.
    error : (..., 2) array
        ``e = λ_body − y`` (N).
    """

    gain: Array
    error: Array

    @property
    def value(self) -> Array:
        """``ẏ = ω_f e`` as one array (N/s)."""
        return self.gain * self.error

    def __rmul__(self, c) -> Array:
        """``(c ω_f) e``: a step coefficient times the rate (the class docstring)."""
        return (c * self.gain) * self.error

    __mul__ = __rmul__

    def __array__(self, dtype=None, copy=None):
        """The rate's value as a NumPy array (concrete leaves only)."""
        return np.asarray(self.value, dtype=dtype)


def filter_rate(bandwidth: float, state: Array, force_body: Array) -> FilterRate:
    """``ẏ = ω_f (λ_body − y)``: the filter ``ω_f/(s + ω_f)`` (default ``10/(s+10)``).

    Parameters
    ----------
    bandwidth : float or scalar array
        ``ω_f > 0`` (rad/s); 10 in the paper (§5.1); may be traced.
    state : (..., 2) array
        Filter output ``y`` (N, body frame).
    force_body : (..., 2) array
        True joint force in the body frame (N).

    Returns
    -------
    FilterRate
        ``ẏ`` (N/s) as its factors ``ω_f`` and ``λ_body − y`` (a step coefficient
        multiplies ``ω_f`` first, :class:`FilterRate`); integrated with the plant
        (MODEL.md §6); ``.value`` is the array.
    """
    return FilterRate(jnp.asarray(bandwidth, dtype=float), force_body - state)
