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

Every number of the sensors (bandwidth, bias, noise levels, range, resolutions, the
observer's poles) is a leaf of :class:`SensorParams`, the loop's traced argument, so a
batch, a study or a tuning varies it without recompiling; :class:`SensorSuite` holds
only the shapes and the branches (which sensors, which noises, which estimator).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import rot
from pvfc.models import robot as rb
from pvfc.params import pytree_dataclass
from pvfc.parts import Measurement, Truth
from pvfc.sensors.encoders import dead_reckoning, quantize
from pvfc.sensors.force import filter_rate, to_robot_frame, to_world_frame
from pvfc.sensors.localisation import Localisation, covariance_entries
from pvfc.sensors.observer import (
    ObserverState,
    PhiObserver,
    expm_matrices,
    observer_arrays,
    observer_init,
    observer_update,
)
from pvfc.sensors.observer import gains as gains_of_poles
from pvfc.sensors.velocity import ESTIMATORS, SOURCES, estimator_init, estimator_update
from pvfc.sensors.velocity import gains as wheel_rate_gains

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
    loc : LocalisationState or None
        Each robot's localisation filter (:mod:`pvfc.sensors.localisation`), ``None``
        without an external pose sensor.
    wheel_rate : WheelRateState or None
        The wheel-velocity estimators (:mod:`pvfc.sensors.velocity`), ``None`` with a
        tachometer or the difference.
    """

    pose_hat: Array
    enc_prev: Array
    observer: ObserverState
    loc: Any = None
    wheel_rate: Any = None

    # -- what the analysis needs of this state (pvfc.analysis.carry.SymmetricState) --
    def rotated(self, psi, center, gains) -> SensorState:
        """The estimates in the world rotated by ``psi`` about ``center``: the poses'
        positions turn, their headings and the observer's previous sample shift by
        ``psi``, and ``z = ŵ − Lφ`` by ``−L psi`` (the estimate ``ŵ`` is unchanged);
        the encoder readings and the wheel-rate estimators (body) stay.

        Parameters
        ----------
        psi : scalar array
            The angle (rad).
        center : (2,) array
            The centre (m).
        gains : (2,) array
            The observer's ``L``.
        """
        center = jnp.asarray(center)
        ph, ob = self.pose_hat, self.observer
        xy = center + (ph[:, :2] - center) @ rot(psi).T
        return self._replace(
            pose_hat=jnp.concatenate([xy, ph[:, 2:] + psi], axis=1),
            observer=ob._replace(z=ob.z - jnp.asarray(gains) * psi, phi_prev=ob.phi_prev + psi),
        )

    def cyclic(self) -> dict:
        """The encoder readings move with the plant's wheel angles (the direction
        ``"wheel angles"``, whose coordinate the plant declares)."""
        N = np.shape(self.enc_prev)[0]
        tan = jax.tree.map(lambda x: np.zeros((2 * N, *np.shape(x)), jnp.result_type(x)), self)
        eye = np.eye(2 * N).reshape(2 * N, N, 2)
        if self.wheel_rate is not None:  # the estimators' angles move with the wheels'
            tan = tan._replace(wheel_rate=tan.wheel_rate._replace(angle=eye))
        return {"wheel angles": (tan._replace(enc_prev=eye), None)}

    def on_slice(self) -> SensorState:
        """No coordinate of the estimates is fixed on the slice."""
        return jax.tree.map(lambda x: np.zeros(np.shape(x), bool), self)

    def against(self, truth: Truth, gains) -> SensorState:
        """The estimates against the truth: pose errors ``p̂_i − p_i``, encoder readings
        less the true wheel angles, the observer at the true φ (``z + Lφ``, ``φ_prev −
        φ``).

        Parameters
        ----------
        truth : Truth
            The plant's true signals.
        gains : (2,) array
            The observer's ``L``.
        """
        phi, ob, wr = truth.object_pose[2], self.observer, self.wheel_rate
        if wr is not None:
            wr = wr._replace(angle=wr.angle - truth.wheel_angles, rate=wr.rate - truth.wheel_rates)
        return self._replace(
            wheel_rate=wr,
            pose_hat=self.pose_hat - truth.robot_pose,
            enc_prev=self.enc_prev - truth.wheel_angles,
            observer=ob._replace(z=ob.z + jnp.asarray(gains) * phi, phi_prev=ob.phi_prev - phi),
        )

    def labels(self) -> SensorState:
        """The group names of the leaves."""
        loc = None if self.loc is None else jax.tree.map(lambda _: "localisation", self.loc)
        wr = None if self.wheel_rate is None else jax.tree.map(lambda _: "wheel rates",
                                                               self.wheel_rate)  # fmt: skip
        return SensorState(
            "pose estimates",
            "encoder readings",
            ObserverState("observer", "observer", ""),
            loc,
            wr,
        )

    @staticmethod
    def object_position():
        """The estimates do not hold the object's centre: ``None``."""
        return None


class Reading(NamedTuple):
    """What robot ``i``'s hardware reads at a sample (leaves stacked over robots in the
    loop): the raw half of a :class:`~pvfc.parts.Measurement` (MODEL.md §6).

    Attributes
    ----------
    wheel_angles : (2,) array
        The wheel encoders ``(ϕ_R, ϕ_L)`` (rad: counts × 2π / counts_per_rev, or the
        exact angle where ``counts_per_rev = 0``), noise included.
    wheel_rates : (2,) array
        The tachometers (rad/s; read only with ``wheel_velocity = "rate"``).
    force : (2,) array
        The force sensor (N, robot frame): filtered, biased, noisy, saturated.
    joint_angle : scalar array
        The joint encoder ``φ − θ_i`` (rad, quantised as its counts say).
    fix : ((3,) array, bool array) or None
        The external pose sensor's reading and whether it survived the dropout
        (:meth:`pvfc.sensors.localisation.Localisation.read`), ``None`` without one.
    """

    wheel_angles: Array
    wheel_rates: Array
    force: Array
    joint_angle: Array
    fix: Any = None


@pytree_dataclass
class SensorParams:
    """The sensors' parameter values: every number of the ``sensors`` section is a leaf
    (traced: a batch or a tuning varies it without recompiling).

    Attributes
    ----------
    robots : RobotParams
        The robots as the robots themselves know them (stacked, leaves ``(N,)``, the
        believed model): ``r_w`` and ``b`` for dead reckoning, ``η`` from wheel rates.
    force_bandwidth : scalar array
        ``ω_f`` of the force filter ``ω_f/(s+ω_f)`` (rad/s).
    force_bias : (2,) array
        Constant force bias (N, robot frame).
    force_noise, phi_noise, rate_noise, angle_noise, slip : scalar arrays
        Noise standard deviations: force (N), ``φ`` (rad), wheel rates (rad/s), wheel
        angles (rad), the odometry's relative slip.
    force_saturation : scalar array
        The force sensor's range (N, per axis; ``inf``: unlimited).
    counts_per_rev, joint_counts : scalar arrays
        Wheel and joint encoder resolutions (counts per revolution).
    observer_poles : (2,) array
        The φ observer's poles (1/s).
    observer_matrices : ObserverMatrices or None
        The observer's ``(L, Φ, Γ0, Γ1)`` of ``observer_poles``, derived from them
        where the parameters are made (SciPy's ``expm``,
        :func:`~pvfc.sensors.observer.expm_matrices`); whoever sets ``observer_poles``
        to other (traced) values sets these with them
        (:func:`~pvfc.sensors.observer.observer_matrices`). ``None``: the loop computes
        them from the poles in closed form (and without an observer).
    localisation : LocalisationParams or None
        The external pose sensor's noise and dropout and the filter's ``κ``
        (:mod:`pvfc.sensors.localisation`), ``None`` without one.
    velocity_bandwidth, velocity_accel_std : scalar arrays or None
        The wheel-velocity tracking loop's bandwidth ``ω_b`` (rad/s) and the Kalman
        filter's acceleration noise ``σ_a`` (rad/s²) (:mod:`pvfc.sensors.velocity`),
        ``None`` with a tachometer or the difference.

    A value whose branch is off in the :class:`SensorSuite` (the filter of an
    ``ideal`` force sensor, the noise of a noiseless one, the poles without an
    observer) is carried but not read.
    """

    robots: Any
    force_bandwidth: Any
    force_bias: Any
    force_noise: Any
    phi_noise: Any
    rate_noise: Any
    angle_noise: Any
    slip: Any
    force_saturation: Any
    counts_per_rev: Any
    joint_counts: Any
    observer_poles: Any
    observer_matrices: Any = None
    localisation: Any = None
    velocity_bandwidth: Any = None
    velocity_accel_std: Any = None


#: SensorParams' scalar leaves a noise branch reads, by the suite's field that switches it
NOISES = ("force_noise", "phi_noise", "rate_noise", "angle_noise", "slip")


@dataclass(frozen=True)
class SensorSuite:
    """:class:`pvfc.parts.Sensors` of every robot.

    The suite is the structure (shapes and branches, compiled in); its numeric fields
    are the default values of :meth:`params` (a :class:`SensorParams`, the loop's
    traced argument) and decide the branches: the filter is on when
    ``force_bandwidth`` is not ``None``, the observer when ``observer`` is not
    ``None``, each noise when its default is non-zero, quantisation when a count is
    non-zero, saturation when ``force_saturation`` is not ``None`` (:attr:`branches`).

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
        The φ observer (its default poles), or ``None`` for the exact ``φ̇`` and the
        previous ``φ̈``.
    dead_reckoning
        Pose from the wheel encoders (else the true pose).
    counts_per_rev
        Encoder resolution (0 = exact angles).
    wheel_velocity
        ``"rate"`` (tachometer), ``"difference"`` (encoder increments / period), or an
        estimator on the counts, ``"tracking_loop"`` or ``"kalman"``
        (:mod:`pvfc.sensors.velocity`).
    velocity_bandwidth
        The tracking loop's bandwidth ``ω_b`` (rad/s).
    velocity_accel_std
        The Kalman filter's acceleration noise ``σ_a`` (rad/s² per wheel).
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
    localisation
        Each robot's external pose sensor and filter (issue 31), ``None``: dead
        reckoning alone.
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
    localisation: Localisation | None = None
    velocity_bandwidth: float = 100.0
    velocity_accel_std: float = 10.0

    def __post_init__(self):
        if self.wheel_velocity not in SOURCES:
            raise ValueError(
                f"sensors.encoders.velocity must be one of {SOURCES}, "
                f"got {self.wheel_velocity!r}"
            )
        if self.wheel_velocity == "kalman" and not self.counts_per_rev:
            raise ValueError(
                "sensors.encoders.velocity = 'kalman' needs counts_per_rev > 0 (its "
                "measurement variance is the quantisation's, q²/12)"
            )
        if self.observer is not None and self.observer.period != self.period:
            raise ValueError(
                f"the observer's period {self.observer.period!r} s differs from the "
                f"sampling period {self.period!r} s"
            )

    @property
    def branches(self) -> dict:
        """The static switches the compiled loop depends on (with :attr:`n` and
        :attr:`period`), by field: the filter, the observer, dead reckoning, the wheel
        velocity's source, each noise, each encoder's quantisation, the saturation."""
        return {
            "filter": self.force_bandwidth is not None,
            "observer": self.observer is not None,
            "dead_reckoning": self.dead_reckoning,
            "wheel_velocity": self.wheel_velocity,
            **{k: bool(getattr(self, k)) for k in NOISES},
            "counts_per_rev": bool(self.counts_per_rev),
            "joint_counts": bool(self.joint_counts),
            "force_saturation": self.force_saturation is not None,
            **({"localisation": (self.localisation.every, self.localisation.delay)}
               if self.localisation is not None else {}),
        }  # fmt: skip

    def params(self, robots) -> SensorParams:
        """The default :class:`SensorParams` (this suite's values) for ``robots``.

        Parameters
        ----------
        robots : RobotParams
            The robots as they know themselves (stacked, leaves ``(N,)``).

        Returns
        -------
        SensorParams
        """
        sat = self.force_saturation
        poles = (-50.0, -50.0) if self.observer is None else self.observer.poles
        f = partial(jnp.asarray, dtype=float)
        return SensorParams(
            robots=robots,
            force_bandwidth=f(0.0 if self.force_bandwidth is None else self.force_bandwidth),
            force_bias=f(self.force_bias),
            force_noise=f(self.force_noise), phi_noise=f(self.phi_noise),
            rate_noise=f(self.rate_noise), angle_noise=f(self.angle_noise), slip=f(self.slip),
            force_saturation=f(np.inf if sat is None else sat),
            counts_per_rev=f(self.counts_per_rev), joint_counts=f(self.joint_counts),
            observer_poles=f(poles),
            observer_matrices=None if self.observer is None
            else expm_matrices(poles, self.period),
            localisation=None if self.localisation is None else self.localisation.params(),
            **({"velocity_bandwidth": f(self.velocity_bandwidth),
                "velocity_accel_std": f(self.velocity_accel_std)}
               if self.wheel_velocity in ESTIMATORS else {}),
        )  # fmt: skip

    @property
    def noisy(self) -> bool:
        """Whether any sensor draws random numbers (the loop then passes a key)."""
        return any(getattr(self, k) for k in NOISES) or self.localisation is not None

    def analog(self, params: SensorParams):
        """The force filters' rate ``ẏ = ω_f (R(θ)ᵀλ − y)`` with ``ω_f`` of ``params``,
        or ``None`` (unfiltered).

        Parameters
        ----------
        params : SensorParams
            The sensors' parameters (``force_bandwidth``).

        Returns
        -------
        callable or None
            ``rate(y, truth) -> ẏ`` (the rate of :class:`~pvfc.parts.Analog`).
        """
        if self.force_bandwidth is None:
            return None
        bw = params.force_bandwidth

        def rate(y, truth: Truth):
            return filter_rate(bw, y, jax.vmap(to_robot_frame)(truth.robot_pose[:, 2],
                                                               truth.joint_force))

        return rate

    def observer_gains(self, params: SensorParams) -> Array:
        """The φ observer's ``L`` of ``params`` (traced or not), zeros without an
        observer. Implements :meth:`pvfc.parts.EstimatingSensors.observer_gains`.

        Parameters
        ----------
        params : SensorParams
            The sensors' parameters (``observer_poles``).
        """
        if self.observer is None:
            return jnp.zeros(2)
        return gains_of_poles(params.observer_poles)

    def free_headings(self) -> int:
        """``N`` with dead reckoning (each robot's heading estimate drifts freely),
        else 0. Implements :meth:`pvfc.parts.EstimatingSensors.free_headings`."""
        return self.n if self.dead_reckoning else 0

    def margin_inputs(self, params: SensorParams) -> dict:
        """``{"force_bandwidth", "observer_poles"}`` for MODEL.md §7's margins (``None``
        where the branch is off).

        Parameters
        ----------
        params : SensorParams
            Concrete parameter values.
        """
        return {
            "force_bandwidth": None
            if self.force_bandwidth is None
            else float(params.force_bandwidth),
            "observer_poles": None
            if self.observer is None
            else tuple(float(x) for x in np.asarray(params.observer_poles)),
        }

    def init(self, params, truth: Truth):
        """The sensors' state at ``t = 0``: pose estimates and observers start exact.

        Parameters
        ----------
        params : SensorParams
            The sensors' parameters (the observer's poles, the encoder resolution).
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
            obs = observer_init(params.observer_poles, N, phi0, phid0)
        else:
            obs = ObserverState(jnp.zeros((N, 2)), jnp.full(N, phi0), jnp.array(False))
        state = SensorState(
            pose_hat=truth.robot_pose,
            enc_prev=self._quantize(truth.wheel_angles, self.counts_per_rev, params.counts_per_rev),
            observer=obs,
            loc=None if self.localisation is None else self.localisation.init(truth.robot_pose),
        )
        if self.wheel_velocity in ESTIMATORS:
            state = state._replace(wheel_rate=estimator_init(state.enc_prev, truth.wheel_rates))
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
            **({"pose_cov": (N, 6), "pose_fix": (N,)} if self.localisation else {}),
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
        params : SensorParams
            The sensors' parameters; its ``robots`` (the robots as they know themselves)
            give ``r_w`` and ``b`` for dead reckoning and ``η`` from wheel rates.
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
        keys = self.keys(key)
        return self.process(params, state, self.read(params, truth, analog_y, keys), keys, truth)

    def keys(self, key) -> dict:
        """One period's keys by noise (``f`` force, ``p`` joint, ``r`` rates, ``a``
        angles, ``s`` slip), from the period's key; empty unless :attr:`noisy`.

        Parameters
        ----------
        key : PRNG key or None
            The period's key.
        """
        if not self.noisy:
            return {}
        # the first three keys as before the odometry model (same seed, same bits)
        kf, kp, kr = jax.random.split(key, 3)
        return {"f": kf, "p": kp, "r": kr, "a": jax.random.fold_in(key, 3),
                "s": jax.random.fold_in(key, 4), "l": jax.random.fold_in(key, 5)}  # fmt: skip

    def read(self, params: SensorParams, truth: Truth, analog_y, keys) -> Reading:
        """What the robots' hardware reads at the sample (the encoders' noise and
        quantisation, the tachometers, the force sensors' bias, noise and range): the
        half of :meth:`step` a real robot's devices do.

        Parameters
        ----------
        params : SensorParams
            The sensors' parameters.
        truth : Truth
            The plant's true signals now.
        analog_y : (N, 2) array or None
            The force filters' output (N, body frame).
        keys : dict
            This period's keys by noise (empty unless :attr:`noisy`).

        Returns
        -------
        Reading
            One row per robot.
        """
        angles = truth.wheel_angles
        if self.angle_noise:
            angles = angles + params.angle_noise * jax.random.normal(keys["a"], angles.shape)
        enc = self._quantize(angles, self.counts_per_rev, params.counts_per_rev)
        rates = truth.wheel_rates
        if self.rate_noise:
            rates = rates + params.rate_noise * jax.random.normal(keys["r"], rates.shape)
        if self.force_bandwidth is not None:
            f_body = analog_y
        else:
            f_body = jax.vmap(to_robot_frame)(truth.robot_pose[:, 2], truth.joint_force)
        f_body = f_body + params.force_bias
        if self.force_noise:
            f_body = f_body + params.force_noise * jax.random.normal(keys["f"], f_body.shape)
        if self.force_saturation is not None:
            f_body = jnp.clip(f_body, -params.force_saturation, params.force_saturation)
        joint = self._quantize(truth.joint_angle, self.joint_counts, params.joint_counts)
        fix = None
        if self.localisation is not None:
            fix = self.localisation.read(params.localisation, truth.robot_pose, keys["l"])
        return Reading(enc, rates, f_body, joint, fix)

    def process(self, params: SensorParams, state: SensorState, reading: Reading, keys,
                truth: Truth | None):  # fmt: skip
        """The robots' own processing of their readings (dead reckoning, ``η``, the force
        in the world frame, the observer): the half of :meth:`step` a robot's computer
        does, row by row (robot ``i``'s row reads only robot ``i``'s reading and state;
        :mod:`pvfc.deploy` runs it on one robot's row).

        Parameters
        ----------
        params : SensorParams
            The sensors' parameters (``robots`` holding the rows processed).
        state : SensorState
            State after the previous sample (the same rows).
        reading : Reading
            :meth:`read`'s output (the same rows).
        keys : dict
            The keys of the simulated odometry slip and joint noise (empty unless
            :attr:`noisy`).
        truth : Truth or None
            The true signals, read only by the ideal branches (no dead reckoning, no
            observer); ``None`` where they are off.

        Returns
        -------
        state : SensorState
        meas : Measurement
        log : dict
        """
        pose_hat, eta_m, delta, wheel_rate = self._odometry(params, state, reading, keys, truth)
        loc, extra = state.loc, {}
        if self.localisation is not None:
            predicted = pose_hat
            loc, pose_hat, fused = self.localisation.step(
                params.localisation, params.robots, state.loc, state.pose_hat, delta, *reading.fix
            )
            extra = {"pose_cov": covariance_entries(loc.cov), "pose_fix": fused.astype(float)}
            shift = self._fix_shift(params, state.observer, pose_hat[:, 2] - predicted[:, 2])
            state = state._replace(observer=shift)
        force_w = jax.vmap(to_world_frame)(pose_hat[:, 2], reading.force)
        obs, phi_m, phi_dot, phi_ddot = self._orientation(
            params, state, reading, pose_hat, keys, truth
        )
        meas = Measurement(
            pose=pose_hat, eta=eta_m, force=force_w, phi=phi_m, phi_dot=phi_dot, phi_ddot=phi_ddot
        )
        log = {
            "force_meas": force_w, "pose_hat": pose_hat, "phi_meas": phi_m,
            "phi_dot_hat": phi_dot, "phi_ddot_hat": phi_ddot, **extra,
        }  # fmt: skip
        return SensorState(pose_hat, reading.wheel_angles, obs, loc, wheel_rate), meas, log

    @staticmethod
    def _quantize(angles, counts, traced):
        """:func:`quantize` by the traced resolution where the static one switches it on."""
        return quantize(angles, traced) if counts else angles

    def _odometry(self, params: SensorParams, state: SensorState, reading: Reading, keys, truth):
        """Wheel encoder readings → dead-reckoned poses and ``η`` (steps 1–2)."""
        robots = params.robots
        delta = reading.wheel_angles - state.enc_prev
        if self.slip:
            delta = delta * (1.0 + params.slip * jax.random.normal(keys["s"], delta.shape))
        if self.dead_reckoning:
            pose_hat = jax.vmap(dead_reckoning)(robots, state.pose_hat, delta)
        else:
            pose_hat = truth.robot_pose
        wheel_rate = state.wheel_rate
        if self.wheel_velocity == "difference":
            rates = delta / self.period
        elif self.wheel_velocity in ESTIMATORS:
            alpha, beta = wheel_rate_gains(
                self.wheel_velocity, params.velocity_bandwidth, params.velocity_accel_std,
                params.counts_per_rev, self.period,
            )  # fmt: skip
            wheel_rate = estimator_update(
                alpha, beta, self.period, wheel_rate, reading.wheel_angles
            )
            rates = wheel_rate.rate
        else:
            rates = reading.wheel_rates
        eta = jax.vmap(rb.eta_from_wheel_rates)(robots, rates)
        return pose_hat, eta, delta, wheel_rate

    def _fix_shift(self, params: SensorParams, obs: ObserverState, dtheta):
        """The observer moved with a fix's heading correction ``dtheta`` (N,): the measured
        ``φ = (φ − θ_i) + θ̂_i`` jumps by it with no motion of the object, so ``φ_prev``
        and ``z = ŵ − Lφ`` move with it and ``ŵ = (φ̂̇, φ̂̈)`` does not (as
        :meth:`SensorState.rotated` for a rotation); without it the step reaches ``φ̂̇``
        and heats the virtual energy (docs/robustness.md)."""
        obs = obs._replace(phi_prev=obs.phi_prev + dtheta)
        if self.observer is None:
            return obs
        return obs._replace(z=obs.z - dtheta[:, None] * gains_of_poles(params.observer_poles))

    def _orientation(self, params: SensorParams, state: SensorState, reading: Reading, pose_hat,
                     keys, truth):  # fmt: skip
        """The joint encoder plus the own heading, then the observer (step 4)."""
        N = pose_hat.shape[0]
        phi_m = reading.joint_angle + pose_hat[:, 2]
        if self.phi_noise:
            phi_m = phi_m + params.phi_noise * jax.random.normal(keys["p"], phi_m.shape)
        if self.observer is not None:
            m = params.observer_matrices
            arrays = observer_arrays(params.observer_poles, self.period) if m is None else m.arrays
            obs, w_hat = observer_update(arrays, state.observer, phi_m)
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
