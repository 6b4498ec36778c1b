"""Wheel velocity from encoder counts, as motor drives estimate it (MODEL.md §6).

A drive that only has an incremental encoder does not divide one period's increment by
the period: with 4096 counts per revolution and ``T = 2 ms`` one count is
``q/T ≈ 0.77 rad/s``, and the quantisation error of two readings makes the difference's
noise ``σ_n √2 / T`` with ``σ_n² = q²/12`` (``q = 2π/counts``). Drives track the angle
with a second-order loop and read the velocity from its integrator. Both estimators
here are that loop, the *α–β* form of one period::

    θ⁻_k = θ̂_{k−1} + T ω̂_{k−1}          (prediction)
    r_k  = θ_m,k − θ⁻_k                  (innovation: the count error)
    θ̂_k  = θ⁻_k + α r_k,   ω̂_k = ω̂_{k−1} + (β/T) r_k

with two ways of choosing ``(α, β)``:

``tracking_loop`` (the drives' PLL, type 2, critically damped)
    the closed loop's poles both at ``p = e^{−ω_b T}``, ``ω_b`` the bandwidth (rad/s):
    ``α = 1 − p²``, ``β = (1 − p)²`` (:func:`tracking_loop_gains`);
``kalman`` (the steady-state Kalman filter on counts)
    the constant-velocity model with a piecewise-constant white acceleration of standard
    deviation ``σ_a`` (rad/s²) and the quantisation's variance ``σ_n² = q²/12`` as the
    measurement's: Kalata's tracking index ``λ = σ_a T²/σ_n`` gives
    ``r = (4 + λ − √(λ² + 8λ))/4``, ``α = 1 − r²``, ``β = 2(2 − α) − 4√(1 − α)``
    (:func:`kalman_gains`; Bar-Shalom, Li & Kirubarajan, *Estimation with Applications
    to Tracking and Navigation*, 2001, §6.5.3). Its bandwidth is ``≈ √λ / T``.

Noise transfer (:func:`rate_noise_gain`). From the angle's noise ``n`` to the velocity
estimate the loop is ::

    H(z) = (β/T) z (z − 1) / (z² − (2 − α − β) z + (1 − α))

(a band-pass: zero at DC, so a constant count error leaves no velocity error), and for
white ``n`` of variance ``σ_n²`` the estimate's variance is the sum of ``H``'s squared
impulse response, in closed form (Benedict & Bordner 1962)::

    σ_ω̂² = σ_n² · 2 β² / (T² α (4 − 2α − β)).

For ``ω_b T ≪ 1`` the tracking loop's ``α ≈ 2ω_b T``, ``β ≈ (ω_b T)²`` give
``σ_ω̂² ≈ σ_n² ω_b³ T / 4``, the continuous loop's ``S_n ω_b³/(4ζ)`` at ``ζ = 1`` and
``S_n = σ_n² T``; the difference's is ``2 σ_n²/T²``. A lag comes with it: under a
constant acceleration ``a`` the estimate trails by ``2a/ω_b`` (``2ζ/ω_b`` seconds).

Quantisation error is white only where the angle moves many counts per period
irregularly; at constant speed it is a deterministic saw-tooth whose harmonics the loop
filters as ``H`` says.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

#: the wheel-velocity estimators of ``sensors.encoders.velocity``
ESTIMATORS = ("tracking_loop", "kalman")
#: every source of ``sensors.encoders.velocity``: a tachometer, the 2 ms difference, or
#: an estimator of :data:`ESTIMATORS`
SOURCES = ("rate", "difference", *ESTIMATORS)


class WheelRateState(NamedTuple):
    """The estimators' state per wheel (a pytree).

    Attributes
    ----------
    angle : (N, 2) array
        The angle estimate ``θ̂_k`` after the last sample (rad).
    rate : (N, 2) array
        The velocity estimate ``ω̂_k`` (rad/s).
    """

    angle: Array
    rate: Array


def counts_std(counts_per_rev) -> Array:
    """The quantisation error's standard deviation ``σ_n = q/√12``, ``q = 2π/counts``.

    Parameters
    ----------
    counts_per_rev : float or scalar array
        Counts per revolution (> 0).

    Returns
    -------
    scalar array
        ``σ_n`` (rad).
    """
    return 2.0 * jnp.pi / counts_per_rev / jnp.sqrt(12.0)


def tracking_loop_gains(bandwidth, period) -> tuple[Array, Array]:
    """``(α, β)`` of the critically damped tracking loop: both poles at ``e^{−ω_b T}``.

    The α–β loop's characteristic polynomial is ``z² − (2 − α − β) z + (1 − α)``;
    equal to ``(z − p)²`` for ``α = 1 − p²``, ``β = (1 − p)²``.

    Parameters
    ----------
    bandwidth : float or scalar array
        ``ω_b`` (rad/s), > 0.
    period : float
        Sampling period ``T`` (s).

    Returns
    -------
    alpha, beta : scalar arrays
    """
    p = jnp.exp(-jnp.asarray(bandwidth, dtype=float) * period)
    return 1.0 - p * p, (1.0 - p) ** 2


def kalman_gains(accel_std, meas_std, period) -> tuple[Array, Array]:
    """``(α, β)`` of the steady-state Kalman filter of the constant-velocity model.

    The state ``(θ, ω)`` moves as ``θ ← θ + T ω + T²/2 a``, ``ω ← ω + T a`` with the
    acceleration ``a`` white over periods, standard deviation ``σ_a``; the measurement
    ``θ_m = θ + n``, ``σ_n`` the quantisation's. The Riccati equation's fixed point gives
    the gain ``K = (α, β/T)`` in closed form through the tracking index ``λ = σ_a T²/σ_n``
    (module docstring).

    Parameters
    ----------
    accel_std : float or scalar array
        ``σ_a`` (rad/s²), > 0.
    meas_std : float or scalar array
        ``σ_n`` (rad), > 0 (:func:`counts_std`).
    period : float
        ``T`` (s).

    Returns
    -------
    alpha, beta : scalar arrays
    """
    lam = jnp.asarray(accel_std, dtype=float) * period**2 / meas_std
    r = (4.0 + lam - jnp.sqrt(lam * lam + 8.0 * lam)) / 4.0
    alpha = 1.0 - r * r
    return alpha, 2.0 * (2.0 - alpha) - 4.0 * jnp.sqrt(1.0 - alpha)


def rate_noise_gain(alpha, beta, period) -> Array:
    """``σ_ω̂² / σ_n²`` of the α–β loop for white angle noise (closed form).

    Parameters
    ----------
    alpha, beta : float or scalar array
        The loop's gains (a stable loop: ``0 < α < 2``, ``0 < β < 4 − 2α``).
    period : float
        ``T`` (s).

    Returns
    -------
    scalar array
        ``2 β² / (T² α (4 − 2α − β))`` (1/s²); the difference's is ``2/T²``.
    """
    return 2.0 * beta**2 / (period**2 * alpha * (4.0 - 2.0 * alpha - beta))


def estimator_init(angles: Array, rates: Array) -> WheelRateState:
    """The estimators' state at ``t = 0``: the reading and the true rates (the loop
    starts locked, as the φ observer starts at the true ``φ̇``).

    Parameters
    ----------
    angles : (N, 2) array
        The encoders' first reading (rad).
    rates : (N, 2) array
        The wheels' rates at ``t = 0`` (rad/s).

    Returns
    -------
    WheelRateState
    """
    return WheelRateState(angle=jnp.asarray(angles), rate=jnp.asarray(rates))


def estimator_update(alpha, beta, period: float, state: WheelRateState, measured: Array):
    """One period of the α–β loop (module docstring) on every wheel.

    Parameters
    ----------
    alpha, beta : scalar arrays
        The gains (:func:`tracking_loop_gains` or :func:`kalman_gains`).
    period : float
        ``T`` (s).
    state : WheelRateState
        The state after the previous sample.
    measured : (N, 2) array
        This sample's encoder reading (rad).

    Returns
    -------
    WheelRateState
        The state after this sample; its ``rate`` is the velocity estimate.
    """
    predicted = state.angle + period * state.rate
    r = measured - predicted
    return WheelRateState(predicted + alpha * r, state.rate + (beta / period) * r)


def gains(kind: str, bandwidth, accel_std, counts_per_rev, period: float):
    """``(α, β)`` of the estimator ``kind`` from the sensors' traced values.

    Parameters
    ----------
    kind : {"tracking_loop", "kalman"}
        The estimator.
    bandwidth : scalar array
        The tracking loop's ``ω_b`` (rad/s).
    accel_std : scalar array
        The Kalman filter's ``σ_a`` (rad/s²).
    counts_per_rev : scalar array
        The encoder's resolution (the Kalman filter's ``σ_n``; > 0).
    period : float
        ``T`` (s).

    Returns
    -------
    alpha, beta : scalar arrays
    """
    if kind == "tracking_loop":
        return tracking_loop_gains(bandwidth, period)
    if kind == "kalman":
        return kalman_gains(accel_std, counts_std(counts_per_rev), period)
    raise ValueError(f"wheel-velocity estimator must be one of {ESTIMATORS}, got {kind!r}")
