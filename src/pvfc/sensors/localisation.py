"""Localisation each robot has on its own (issue 31): an external pose sensor fused
with the robot's dead reckoning by the robot's own extended Kalman filter.

The sensor (motion capture, UWB, markers) reports robot ``i``'s axle pose
``z = (x, y, θ) + v``, ``v ~ N(0, diag(σ_p², σ_p², σ_θ²))``, once every ``m`` control
periods (``rate = 1/(m T_c)``), ``d`` periods late (``latency = d T_c``), and each fix is
lost with probability ``dropout``. Between fixes the filter predicts with the dead
reckoning of :func:`pvfc.sensors.encoders.dead_reckoning` (MODEL.md §6) from the wheel
increments ``Δϕ = (Δϕ_R, Δϕ_L)``; its covariance grows as

``P⁻ = F P Fᵀ + G Q Gᵀ``, ``F = ∂p⁺/∂p``, ``G = ∂p⁺/∂Δϕ``, ``Q = diag((κ Δϕ_R)², (κ Δϕ_L)²)``

(``κ``: ``odometry_std``, the relative error of an increment, which covers the wheel
radius and track calibration errors as a random walk). A fix taken at ``k − d`` is
compared with the estimate at ``k − d`` reconstructed from the present one by the
odometry displacement since then (an uncorrected copy of the dead reckoning, ``o``):

``p_c = p ⊖ (o_{k−d}⁻¹ ∘ o_k)``, ``H = ∂p_c/∂p``, ``S = H P⁻ Hᵀ + R``, ``K = P⁻ Hᵀ S⁻¹``,
``p = p⁻ + K (z − p_c)`` (heading innovation wrapped to ``(−π, π]``),
``P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ`` (Joseph form).

With ``d = 0``, ``H = I``: the textbook EKF update. Nothing passes between robots: row
``i`` reads only robot ``i``'s encoders, its own fixes and its own filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pvfc.params import pytree_dataclass
from pvfc.sensors.encoders import dead_reckoning

Array = jax.Array


@pytree_dataclass
class LocalisationParams:
    """The localisation's traced values (leaves of :class:`pvfc.sensors.suite.SensorParams`).

    Attributes
    ----------
    noise : (2,) array
        The fixes' standard deviations: position (m, per axis) and heading (rad).
    dropout : scalar array
        Probability that a fix is lost.
    odometry_std : scalar array
        ``κ``: the filter's relative standard deviation of a wheel increment.
    """

    noise: Any
    dropout: Any
    odometry_std: Any


class LocalisationState(NamedTuple):
    """Each robot's filter (leaves stacked over robots).

    Attributes
    ----------
    cov : (N, 3, 3) array
        The filter's covariance ``P`` of the pose estimate (m², m rad, rad²).
    odometry : (N, d + 1, 3) array
        The uncorrected dead reckoning ``o`` at the last ``d + 1`` samples, oldest first.
    fixes : (N, d + 1, 3) array
        The fixes taken at those samples (zero where none was taken).
    taken : (N, d + 1) array
        Whether a fix was taken (and not lost) at those samples.
    count : (N,) int array
        Control periods since ``t = 0``.
    """

    cov: Array
    odometry: Array
    fixes: Array
    taken: Array
    count: Array


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _rot(th):
    c, s = jnp.cos(th), jnp.sin(th)
    return jnp.array([[c, -s], [s, c]])


def at_capture(pose: Array, o_then: Array, o_now: Array) -> Array:
    """The pose estimate at a past sample: ``pose`` less the odometry displacement
    ``o_then⁻¹ ∘ o_now`` since then (in SE(2)).

    Parameters
    ----------
    pose : (3,) array
        The present estimate ``(x, y, θ)``.
    o_then, o_now : (3,) arrays
        The uncorrected dead reckoning then and now.

    Returns
    -------
    (3,) array
        ``p_c`` with ``p_c ∘ (o_then⁻¹ ∘ o_now) = pose``.
    """
    local = _rot(o_then[2]).T @ (o_now[:2] - o_then[:2])
    th = pose[2] - (o_now[2] - o_then[2])
    return jnp.concatenate([pose[:2] - _rot(th) @ local, th[None]])


@dataclass(frozen=True)
class Localisation:
    """The external pose sensor and the filter (structure: rate and latency in periods).

    Parameters
    ----------
    period
        The control period ``T_c`` (s).
    rate
        Fixes per second (Hz); ``1/(rate T_c)`` must be a whole number of periods.
    latency
        The fixes' age when they arrive (s), a whole number of periods.
    noise
        Default standard deviations (position m, heading rad).
    dropout
        Default probability that a fix is lost, in ``[0, 1)``.
    odometry_std
        Default ``κ`` of the prediction's covariance.
    """

    period: float
    rate: float = 20.0
    latency: float = 0.0
    noise: tuple[float, float] = (0.005, 0.01)
    dropout: float = 0.0
    odometry_std: float = 0.005

    def __post_init__(self):
        for name, ratio in (("rate", 1.0 / (self.rate * self.period)),
                            ("latency", self.latency / self.period)):  # fmt: skip
            if abs(ratio - round(ratio)) > 1e-6 or (name == "rate" and round(ratio) < 1):
                raise ValueError(
                    f"sensors.localisation.{name}: {'1/rate' if name == 'rate' else name} "
                    f"must be a whole number of control periods ({self.period:g} s), "
                    f"got {ratio:.6g} periods"
                )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"sensors.localisation.dropout must be in [0, 1), got {self.dropout}")

    @property
    def every(self) -> int:
        """Control periods between fixes ``m``."""
        return round(1.0 / (self.rate * self.period))

    @property
    def delay(self) -> int:
        """The fixes' latency in control periods ``d``."""
        return round(self.latency / self.period)

    def params(self) -> LocalisationParams:
        """The default :class:`LocalisationParams` (this sensor's values).

        Returns
        -------
        LocalisationParams
        """
        f = partial(jnp.asarray, dtype=float)
        return LocalisationParams(f(self.noise), f(self.dropout), f(self.odometry_std))

    def init(self, pose: Array) -> LocalisationState:
        """The filters at ``t = 0``: the estimate starts exact (``P = 0``), no fix taken.

        Parameters
        ----------
        pose : (N, 3) array
            The true poses at ``t = 0``.

        Returns
        -------
        LocalisationState
        """
        N, D = pose.shape[0], self.delay + 1
        hist = jnp.broadcast_to(pose[:, None, :], (N, D, 3))
        return LocalisationState(
            cov=jnp.zeros((N, 3, 3)), odometry=hist, fixes=jnp.zeros((N, D, 3)),
            taken=jnp.zeros((N, D), bool), count=jnp.zeros(N, jnp.int32),
        )  # fmt: skip

    @staticmethod
    def read(params: LocalisationParams, pose: Array, key) -> tuple[Array, Array]:
        """The sensor's reading of every robot's true pose this period: the noisy pose
        (heading wrapped) and whether the fix survives the dropout (the filter keeps
        one every :attr:`every` periods).

        Parameters
        ----------
        params : LocalisationParams
            Noise and dropout.
        pose : (N, 3) array
            The true poses.
        key : PRNG key
            This period's key.

        Returns
        -------
        fix : (N, 3) array
        ok : (N,) bool array
        """
        kn, kd = jax.random.split(key)
        sigma = jnp.stack([params.noise[0], params.noise[0], params.noise[1]])
        z = pose + sigma * jax.random.normal(kn, pose.shape)
        z = z.at[:, 2].set(_wrap(z[:, 2]))
        return z, jax.random.uniform(kd, pose.shape[:1]) >= params.dropout

    def step(self, params: LocalisationParams, robots, state: LocalisationState, pose: Array,
             delta: Array, fix: Array, ok: Array):  # fmt: skip
        """One period of every robot's filter: predict with the increments, store this
        period's fix, fuse the fix taken ``d`` periods ago.

        Parameters
        ----------
        params : LocalisationParams
            The filter's and sensor's values.
        robots : RobotParams
            The robots as they know themselves (``r_w``, ``b``; leaves ``(N,)``).
        state : LocalisationState
            The filters after the previous period.
        pose : (N, 3) array
            The estimates after the previous period.
        delta : (N, 2) array
            This period's wheel increments (rad).
        fix, ok : (N, 3), (N,) arrays
            :meth:`read`'s output.

        Returns
        -------
        state : LocalisationState
        pose : (N, 3) array
            The fused estimates.
        fused : (N,) bool array
            Whether a fix was fused this period.
        """
        one = partial(self._one, params)
        return jax.vmap(one)(robots, state, pose, delta, fix, ok)

    def _one(self, params, robot, st: LocalisationState, pose, delta, fix, ok):
        """Robot ``i``'s filter (module docstring)."""
        dr = partial(dead_reckoning, robot)
        p_pred = dr(pose, delta)
        F = jax.jacfwd(dr, argnums=0)(pose, delta)
        G = jax.jacfwd(dr, argnums=1)(pose, delta)
        Q = jnp.diag((params.odometry_std * delta) ** 2)
        P = F @ st.cov @ F.T + G @ Q @ G.T
        count = st.count + 1
        o_now = dr(st.odometry[-1], delta)
        take = ok & (count % self.every == 0)
        odo = jnp.concatenate([st.odometry[1:], o_now[None]])
        fixes = jnp.concatenate([st.fixes[1:], jnp.where(take, fix, 0.0)[None]])
        taken = jnp.concatenate([st.taken[1:], take[None]])
        # the oldest entry was taken d periods ago (d = 0: this period's)
        z, use, o_then = fixes[0], taken[0], odo[0]
        cap = partial(at_capture, o_then=o_then, o_now=o_now)
        H = jax.jacfwd(cap)(p_pred)
        R = jnp.diag(jnp.stack([params.noise[0], params.noise[0], params.noise[1]]) ** 2)
        S = H @ P @ H.T + R
        K = jnp.linalg.solve(S.T, H @ P.T).T  # P Hᵀ S⁻¹ (S symmetric)
        y = z - cap(p_pred)
        y = y.at[2].set(_wrap(y[2]))
        IKH = jnp.eye(3) - K @ H
        P_upd = IKH @ P @ IKH.T + K @ R @ K.T
        pose = jnp.where(use, p_pred + K @ y, p_pred)
        P = jnp.where(use, 0.5 * (P_upd + P_upd.T), P)
        return LocalisationState(P, odo, fixes, taken, count), pose, use


def covariance_entries(cov: Array) -> Array:
    """The logged entries of the covariances: ``(P_xx, P_yy, P_θθ, P_xy, P_xθ, P_yθ)``.

    Parameters
    ----------
    cov : (N, 3, 3) array
        The filters' covariances.

    Returns
    -------
    (N, 6) array
    """
    return jnp.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2],
                      cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]], axis=1)  # fmt: skip


def steady_heading_std(sigma_theta: float, kappa: float, dtheta: float, m: int) -> float:
    """The heading's steady-state standard deviation after a fix for a robot turning
    ``dtheta`` rad per period: the scalar Riccati fixed point of the heading alone
    (``q = 2 (κ r Δϕ/(2b))²`` per period, ``m`` periods between fixes): with
    ``P⁻ = P⁺ + m q`` and ``P⁺ = P⁻ R/(P⁻ + R)``,
    ``P⁺ = (−m q + √((m q)² + 4 m q R))/2``.

    Parameters
    ----------
    sigma_theta : float
        The fixes' heading noise (rad).
    kappa : float
        ``κ``.
    dtheta : float
        The heading's increment per period from one wheel's increment
        ``r_w Δϕ/(2b)`` (rad).
    m : int
        Periods between fixes.

    Returns
    -------
    float
        ``√P⁺`` (rad).
    """
    q = 2.0 * (kappa * dtheta) ** 2
    R = sigma_theta**2
    mq = m * q
    return math.sqrt(0.5 * (-mq + math.sqrt(mq * mq + 4.0 * mq * R)))
