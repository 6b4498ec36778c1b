"""Every robot's sensors as one loop part (paper §5.1; MODEL.md §6).

Per control period and per robot, from the plant's :class:`~pvfc.parts.Truth`:

1. wheel encoders (optionally quantised) and dead reckoning of the axle pose;
2. wheel velocities: a tachometer (``rate``) or encoder increments over the period
   (``difference``), optionally noisy, converted to ``η_i`` with the robot's own model;
3. the joint force sensor: the analog filter ``ω_f/(s+ω_f)`` in the robot's frame
   (integrated with the physics, :class:`~pvfc.parts.Analog`) or the sampled force of
   the previous sample, plus bias and noise, reported in the world frame by the
   robot's own heading estimate;
4. the joint encoder ``φ − θ_i`` plus the dead-reckoned heading gives ``φ``, and the
   minimal-order observer (:mod:`pvfc.sensors.observer`) gives ``φ̂̇``, ``φ̂̈`` (or, with
   ``observer=None``, the exact ``φ̇`` and the previous sample's ``φ̈``).

Robot ``i``'s row of the :class:`~pvfc.parts.Measurement` depends only on robot ``i``'s
truth, its own parameters and its own noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pvfc.models import robot as rb
from pvfc.parts import Measurement, Truth
from pvfc.sensors.encoders import dead_reckoning, quantize
from pvfc.sensors.force import to_robot_frame, to_world_frame
from pvfc.sensors.observer import (
    ObserverState,
    PhiObserver,
    observer_arrays,
    observer_init,
    observer_update,
)

Array = jax.Array


class SensorState(NamedTuple):
    """Dead-reckoned poses (N, 3), previous encoder readings (N, 2), the observer.

    Attributes
    ----------
    pose_hat : (N, 3) array
        Each robot's pose estimate ``(x, y, θ)`` of its axle midpoint (m, m, rad).
    enc_prev : (N, 2) array
        Encoder readings ``(ϕ_R, ϕ_L)`` at the previous sample (rad).
    observer : ObserverState
        The φ observers' state.
    """

    pose_hat: Array
    enc_prev: Array
    observer: ObserverState


@dataclass(frozen=True)
class SensorSuite:
    """:class:`pvfc.parts.Sensors` of every robot.

    Parameters
    ----------
    n
        Number of robots.
    period
        Control period ``T_c`` (s), the sampling period of every sensor.
    force_bandwidth
        ``ω_f`` of ``ω_f/(s+ω_f)`` (rad/s), or ``None`` for an unfiltered sampled force
        (one period old).
    observer
        The φ observer, or ``None`` for the exact ``φ̇`` and the previous ``φ̈``.
    dead_reckoning
        Pose from the wheel encoders (else the true pose).
    counts_per_rev
        Encoder resolution (0 = exact angles).
    wheel_velocity
        ``"rate"`` (tachometer) or ``"difference"`` (encoder increments / period).
    force_noise, force_bias, phi_noise, rate_noise
        Noise standard deviations (N; rad; rad/s on each wheel rate) and a constant
        force bias (N, robot frame), seeded per period.
    force_saturation
        The force sensor's range (N, per axis of the robot frame), ``None``: unlimited.
    angle_noise
        White noise (rad) on every wheel-encoder angle, before quantisation and dead
        reckoning.
    slip
        The odometry model's random slip: every period's encoder increments are
        scaled by ``1 + ε``, ``ε ~ N(0, slip²)`` per wheel (real slip needs a contact
        plant).
    joint_counts
        The joint encoder's counts per revolution (0: exact ``φ − θ_i``).

    The sensors' parameters (``params`` of :meth:`step`) are the robots' parameters as
    the robots themselves know them (stacked :class:`~pvfc.models.RobotParams`, the
    believed model): a wheel radius or track that differs from the plant's is an
    odometry calibration error.
    """

    n: int
    period: float
    force_bandwidth: float | None = 10.0
    observer: PhiObserver | None = None
    dead_reckoning: bool = True
    counts_per_rev: float = 0.0
    wheel_velocity: str = "rate"
    force_noise: float = 0.0
    force_bias: tuple[float, float] = (0.0, 0.0)
    phi_noise: float = 0.0
    rate_noise: float = 0.0
    force_saturation: float | None = None
    angle_noise: float = 0.0
    slip: float = 0.0
    joint_counts: float = 0.0

    def __post_init__(self):
        if self.wheel_velocity not in ("rate", "difference"):
            raise ValueError(
                "sensors.encoders.velocity must be 'rate' or 'difference', "
                f"got {self.wheel_velocity!r}"
            )
        if self.observer is not None and self.observer.period != self.period:
            raise ValueError(
                f"the observer's period {self.observer.period!r} s differs from the "
                f"sampling period {self.period!r} s"
            )
        object.__setattr__(
            self, "_obs", None if self.observer is None else observer_arrays(self.observer)
        )

    @property
    def noisy(self) -> bool:
        """Whether any sensor draws random numbers (the loop then passes a key)."""
        return bool(
            self.force_noise or self.phi_noise or self.rate_noise or self.angle_noise
            or self.slip
        )  # fmt: skip

    @property
    def analog(self):
        """The force filters' rate ``ẏ = ω_f (R(θ)ᵀλ − y)``, or ``None`` (unfiltered)."""
        bw = self.force_bandwidth
        if bw is None:
            return None

        def rate(y, truth: Truth):
            return bw * (jax.vmap(to_robot_frame)(truth.robot_pose[:, 2], truth.joint_force) - y)

        return rate

    def margin_inputs(self) -> dict:
        """``{"force_bandwidth", "observer_poles"}`` for MODEL.md §7's margins."""
        obs = self.observer
        return {
            "force_bandwidth": self.force_bandwidth,
            "observer_poles": None if obs is None else obs.poles,
        }

    def init(self, params, truth: Truth):
        """The sensors' state at ``t = 0``: pose estimates and observers start exact.

        Parameters
        ----------
        params : RobotParams
            The robots as they know themselves (stacked, leaves ``(N,)``); unused here.
        truth : Truth
            The plant's true signals at ``t = 0``.

        Returns
        -------
        state : SensorState
        analog_y : (N, 2) array or None
            The force filters' initial output (zero, body frame), ``None`` without
            filter.

        Implements :meth:`pvfc.parts.Sensors.init`.
        """
        N = self.n
        phi0, phid0 = truth.object_pose[2], truth.object_twist[2]
        if self.observer is not None:
            obs = observer_init(self.observer, N, phi0, phid0)
        else:
            obs = ObserverState(jnp.zeros((N, 2)), jnp.full(N, phi0), jnp.array(False))
        state = SensorState(
            pose_hat=truth.robot_pose,
            enc_prev=quantize(truth.wheel_angles, self.counts_per_rev),
            observer=obs,
        )
        return state, (None if self.force_bandwidth is None else jnp.zeros((N, 2)))

    @staticmethod
    def watched(state: SensorState):
        """What the divergence check watches: the observer, the one estimate with
        dynamics of its own (the poses follow the encoders, which follow the plant).

        Parameters
        ----------
        state : SensorState
            The sensors' state.
        """
        return state.observer.z

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Implements :meth:`pvfc.parts.Sensors.log_layout`."""
        N = self.n
        return {
            "force_meas": (N, 2), "pose_hat": (N, 3), "phi_meas": (N,),
            "phi_dot_hat": (N,), "phi_ddot_hat": (N,),
        }  # fmt: skip

    @staticmethod
    def continuous_log(truth: Truth, meas: Measurement) -> dict:
        """The log entries of ideal sensing (continuous timing).

        Parameters
        ----------
        truth : Truth
            The true signals at the sample.
        meas : Measurement
            The ideal measurement at the sample (:func:`ideal_measurement`).
        """
        return {
            "force_meas": truth.joint_force, "pose_hat": meas.pose, "phi_meas": meas.phi,
            "phi_dot_hat": meas.phi_dot, "phi_ddot_hat": meas.phi_ddot,
        }  # fmt: skip

    def step(self, params, state: SensorState, truth: Truth, analog_y, key):
        """Sample every sensor at the period's end (steps 1–4 of the module docstring).

        Parameters
        ----------
        params : RobotParams
            The robots as they know themselves (stacked, leaves ``(N,)``): ``r_w`` and
            ``b`` for dead reckoning and ``η`` from wheel rates.
        state : SensorState
            State after the previous sample.
        truth : Truth
            The plant's true signals now.
        analog_y : (N, 2) array or None
            The force filters' output (N, body frame), integrated by the plant.
        key : PRNG key or None
            This period's key; ``None`` unless :attr:`noisy`.

        Returns
        -------
        state : SensorState
        meas : Measurement
            One row per robot, from that robot's own sensors only.
        log : dict
            The readings and estimates of :meth:`log_layout`.

        Implements :meth:`pvfc.parts.Sensors.step`.
        """
        if self.noisy:
            # the first three keys as before the odometry model (same seed, same bits)
            kf, kp, kr = jax.random.split(key, 3)
            keys = {"f": kf, "p": kp, "r": kr, "a": jax.random.fold_in(key, 3),
                    "s": jax.random.fold_in(key, 4)}  # fmt: skip
        else:
            keys = {}
        pose_hat, enc, eta_m = self._odometry(params, state, truth, keys)
        force_w = self._force(truth, analog_y, pose_hat, keys)
        obs, phi_m, phi_dot, phi_ddot = self._orientation(state, truth, pose_hat, keys)
        meas = Measurement(
            pose=pose_hat, eta=eta_m, force=force_w, phi=phi_m, phi_dot=phi_dot, phi_ddot=phi_ddot
        )
        log = {
            "force_meas": force_w, "pose_hat": pose_hat, "phi_meas": phi_m,
            "phi_dot_hat": phi_dot, "phi_ddot_hat": phi_ddot,
        }  # fmt: skip
        return SensorState(pose_hat, enc, obs), meas, log

    def _odometry(self, params, state: SensorState, truth: Truth, keys):
        """Wheel encoders → dead-reckoned poses and ``η`` (steps 1–2)."""
        angles = truth.wheel_angles
        if self.angle_noise:
            angles = angles + self.angle_noise * jax.random.normal(keys["a"], angles.shape)
        enc = quantize(angles, self.counts_per_rev)
        delta = enc - state.enc_prev
        if self.slip:
            delta = delta * (1.0 + self.slip * jax.random.normal(keys["s"], delta.shape))
        if self.dead_reckoning:
            pose_hat = jax.vmap(dead_reckoning)(params, state.pose_hat, delta)
        else:
            pose_hat = truth.robot_pose
        if self.wheel_velocity == "difference":
            rates = delta / self.period
        else:
            rates = truth.wheel_rates
        if self.rate_noise:
            rates = rates + self.rate_noise * jax.random.normal(keys["r"], rates.shape)
        return pose_hat, enc, jax.vmap(rb.eta_from_wheel_rates)(params, rates)

    def _force(self, truth: Truth, analog_y, pose_hat, keys):
        """The force sensor (robot frame), reported in the world frame by the robot's
        own heading estimate (step 3)."""
        if self.force_bandwidth is not None:
            f_body = analog_y
        else:
            f_body = jax.vmap(to_robot_frame)(truth.robot_pose[:, 2], truth.joint_force)
        f_body = f_body + jnp.asarray(self.force_bias)
        if self.force_noise:
            f_body = f_body + self.force_noise * jax.random.normal(keys["f"], f_body.shape)
        if self.force_saturation is not None:
            f_body = jnp.clip(f_body, -self.force_saturation, self.force_saturation)
        return jax.vmap(to_world_frame)(pose_hat[:, 2], f_body)

    def _orientation(self, state: SensorState, truth: Truth, pose_hat, keys):
        """The joint encoder plus the own heading, then the observer (step 4)."""
        N = self.n
        phi_m = quantize(truth.joint_angle, self.joint_counts) + pose_hat[:, 2]
        if self.phi_noise:
            phi_m = phi_m + self.phi_noise * jax.random.normal(keys["p"], phi_m.shape)
        if self._obs is not None:
            obs, w_hat = observer_update(self._obs, state.observer, phi_m)
            return obs, phi_m, w_hat[:, 0], w_hat[:, 1]
        obs = state.observer._replace(phi_prev=phi_m, started=jnp.array(True))
        return obs, phi_m, jnp.full(N, truth.object_twist[2]), jnp.full(N, truth.object_accel[2])


def ideal_measurement(truth: Truth, force, phi_ddot) -> Measurement:
    """Exact signals for continuous timing: true poses and twists, the joint forces
    ``force`` (N, 2) and the object's ``φ̈`` as unknowns of the algebraic loop.

    Parameters
    ----------
    truth : Truth
        The plant's true signals.
    force : (N, 2) array
        Joint forces ``λ_i`` (N, world frame), as iterated by the loop's solver.
    phi_ddot : scalar array
        The object's ``φ̈`` (rad/s²), likewise.

    Returns
    -------
    Measurement
        Every robot's row with the exact ``φ``, ``φ̇`` and the given ``φ̈``.
    """
    N = truth.robot_pose.shape[0]
    return Measurement(
        pose=truth.robot_pose,
        eta=truth.robot_twist,
        force=force,
        phi=jnp.full(N, truth.object_pose[2]),
        phi_dot=jnp.full(N, truth.object_twist[2]),
        phi_ddot=jnp.full(N, phi_ddot),
    )
