"""One robot's controller as a program of its own (issue 30, deliver 1).

:class:`RobotController` is robot ``i``'s half of the loop's period: its sensors'
processing (:meth:`pvfc.sensors.suite.SensorSuite.process`: dead reckoning from its
encoder readings, ``η`` from its tachometers, its force reading turned to the world
frame by its own heading, its φ observer) and its PVFC law
(:class:`~pvfc.control.decentralized.DecentralizedController`'s ``step``), both the
very functions the simulation's period calls, here on robot ``i``'s row alone (a batch
of one; the decentralized law never reads another row, MODEL.md §5). Its input is a
:class:`RobotMeasurement`, what the robot's hardware reads
(:class:`~pvfc.sensors.suite.Reading`) and the sample's time; its output the two wheel
torques. The step is compiled ahead of time (``jax.jit(...).lower(...).compile()``).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pvfc.control.decentralized import DecentralizedController
from pvfc.scenarios.build import build
from pvfc.scenarios.load import load_scenario
from pvfc.sensors.suite import Reading, SensorSuite

Array = jax.Array

__all__ = ["RobotController", "RobotMeasurement", "RobotState", "record_readings"]

#: the sensor branches that read the truth or simulator-only noise: no robot has them
_NOT_DEPLOYABLE = {
    "slip": "sensors.encoders.slip_std (a simulated odometry error, no reading)",
    "phi_noise": "sensors.joint_encoder.noise_std (added after the heading, not a reading)",
}


class RobotMeasurement(NamedTuple):
    """What robot ``i``'s hardware gives at one sample.

    Attributes
    ----------
    t : scalar array
        The sample's time ``k T_c`` (s).
    wheel_angles : (2,) array
        Wheel encoders ``(ϕ_R, ϕ_L)`` (rad: counts × 2π / counts_per_rev).
    wheel_rates : (2,) array
        Tachometers (rad/s; read only with ``sensors.encoders.velocity: rate``).
    force : (2,) array
        The force sensor's reading (N, robot frame).
    joint_angle : scalar array
        The joint encoder ``φ − θ_i`` (rad).
    """

    t: Array
    wheel_angles: Array
    wheel_rates: Array
    force: Array
    joint_angle: Array


class RobotState(NamedTuple):
    """Robot ``i``'s own state: its sensors' (pose estimate, last encoder reading,
    observer) and its controller's (flywheel, copy of the task's state), rows of one.

    Attributes
    ----------
    sensors : SensorState
    controller : FlywheelState
    """

    sensors: Any
    controller: Any


def _row(tree, i: int):
    return jax.tree.map(lambda x: jnp.asarray(x)[i : i + 1], tree)


def _sensor_rows(state, i: int):
    ob = state.observer
    return state._replace(
        pose_hat=state.pose_hat[i : i + 1], enc_prev=state.enc_prev[i : i + 1],
        observer=ob._replace(z=ob.z[i : i + 1], phi_prev=ob.phi_prev[i : i + 1]),
        wheel_rate=None if state.wheel_rate is None else _row(state.wheel_rate, i),
    )  # fmt: skip


class RobotController:
    """Robot ``i``'s deployable controller: ``init() → state``,
    ``step(state, measurement) → (state, torques)``.

    Build with :meth:`from_scenario`.

    Parameters
    ----------
    suite : SensorSuite
        The sensors' structure for one robot.
    sensor_params : SensorParams
        Robot ``i``'s sensor parameters (its own ``robots`` row).
    controller : DecentralizedController
        The law for one robot.
    controller_params : RobotController
        Robot ``i``'s row of the controller's parameters.
    initial : RobotState
        Its state at ``t = 0``.
    robot : int
        Its index.
    """

    def __init__(self, suite, sensor_params, controller, controller_params, initial, robot):
        self.suite = suite
        self.sensor_params = sensor_params
        self.controller = controller
        self.controller_params = controller_params
        self.initial = initial
        self.robot = robot
        self.log_layout = {
            **suite.log_layout(), **controller.log_layout()
        }  # robot i's row of each log entry (shapes (1, …))
        m = RobotMeasurement(jnp.zeros(()), jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.zeros(()))
        # the state and the parameters as flat vectors: two argument buffers instead of
        # 60 pytree leaves, 126 µs a step against 330 µs (measured under a load average
        # of 21; the dispatch dominates a step this small). The parameters are
        # arguments, not constants, as in the loop's compiled scan: XLA folds constants
        # into their neighbours (docs/extending.md), so compiled in they round
        # differently from the simulation's traced ones (session 14, paper 0.2 s:
        # 32 of 38 arrays differed from the scan's, from the first sample; 22 with the
        # parameters as arguments; none with that and FMA off, pvfc.runtime)
        flat, self._unravel = ravel_pytree(initial)
        self._flat_initial = flat
        pflat, pint, rebuild = flat_params((sensor_params, controller_params))

        def flat_step(pf, pi, f, mm):
            sp, cp = rebuild(pf, pi)
            st, u, row = self._step(sp, cp, self._unravel(f), mm)
            return ravel_pytree(st)[0], u, row

        self._compiled = compile_once(flat_step, pflat, pint, flat, m)

    @classmethod
    def from_scenario(cls, scenario, robot: int) -> RobotController:
        """Robot ``robot``'s controller of a scenario (a preset name, file or
        :class:`~pvfc.scenarios.Scenario`), as the scenario's simulation runs it.

        Parameters
        ----------
        scenario : str, path or Scenario
            The scenario (its decentralized controller and sensors).
        robot : int
            The robot's index ``i`` (0 … N−1).

        Returns
        -------
        RobotController

        Raises
        ------
        ValueError
            Where no robot could run it: continuous timing, a controller other than
            ``decentralized``, sensors that read the truth (no dead reckoning, no
            observer) or simulator-only noise, a robot index out of range.
        """
        s = scenario if hasattr(scenario, "model_dump") else load_scenario(scenario)
        loop = build(s).loop
        _deployable(loop, robot)
        p = loop.params()
        c0 = loop.initial_carry()
        suite = dataclasses.replace(loop.sensors, n=1)
        sp = dataclasses.replace(p.sensors, robots=_row(p.sensors.robots, robot))
        cp = _row(p.controller, robot)
        ctrl = loop.controller
        law = DecentralizedController(
            ctrl.reference, cp, ctrl.period, ctrl.v_I, ctrl.compensate, ctrl.guard
        )
        initial = RobotState(_sensor_rows(c0.sensors, robot), _row(c0.controller, robot))
        return cls(suite, sp, law, cp, initial, robot)

    def _step(self, sp, cp, state: RobotState, m: RobotMeasurement):
        reading = Reading(
            m.wheel_angles[None], m.wheel_rates[None], m.force[None], m.joint_angle[None]
        )
        sens, meas, slog = self.suite.process(sp, state.sensors, reading, {}, None)
        ctrl, u, clog = self.controller.step(cp, state.controller, meas, m.t)
        log = {**slog, **clog}
        # the loop's layout only (the controller's log holds diagnostics beyond it), flat
        flat = jnp.concatenate([jnp.ravel(log[k]) for k in self.log_layout])
        return RobotState(sens, ctrl), u[0], flat

    def state_from(self, sensors, controller) -> RobotState:
        """Robot ``i``'s rows of the loop's (all robots') sensor and controller states.

        Parameters
        ----------
        sensors : SensorState
            The loop's sensor state (rows ``(N, …)``).
        controller : FlywheelState
            The loop's controller state (rows ``(N, …)``).
        """
        return RobotState(_sensor_rows(sensors, self.robot), _row(controller, self.robot))

    def init(self):
        """The robot's state at ``t = 0`` (pose estimate exact, flywheel full), as the
        flat vector :meth:`step` takes fastest (:meth:`unflatten` gives its
        :class:`RobotState`)."""
        return self._flat_initial

    def unflatten(self, state) -> RobotState:
        """A flat state (:meth:`init`, :meth:`step`) as its :class:`RobotState`.

        Parameters
        ----------
        state : (S,) array
        """
        return self._unravel(state)

    def step(self, state: RobotState, measurement: RobotMeasurement) -> tuple[RobotState, Array]:
        """One period: the robot's sensors processed, its torques ``(τ_R, τ_L)`` (N m).

        Parameters
        ----------
        state : (S,) array or RobotState
            After the previous sample (:meth:`init`'s flat vector, or a
            :class:`RobotState`: the same program, the state raveled and unraveled).
        measurement : RobotMeasurement
            This sample's readings (float64).

        Returns
        -------
        state : (S,) array or RobotState
            Of the kind given.
        torques : (2,) array
        """
        state, u, _ = self.step_logged(state, measurement)
        return state, u

    def step_logged(self, state: RobotState, measurement: RobotMeasurement):
        """:meth:`step` and the robot's row of the loop's sensor and controller log
        entries (one compiled program: ``step`` is this one, its log dropped).

        Parameters
        ----------
        state : (S,) array or RobotState
            After the previous sample (:meth:`init`'s flat vector, or a
            :class:`RobotState`: the same program, the state raveled and unraveled).
        measurement : RobotMeasurement
            This sample's readings (float64).

        Returns
        -------
        state : (S,) array or RobotState
            Of the kind given.
        torques : (2,) array
        log : (W,) array
            The entries of :attr:`log_layout`, each raveled, in order (what the robot
            reports to the plant: :class:`pvfc.deploy.message.Telemetry`).
        """
        if isinstance(state, RobotState):  # the same program: raveled and unraveled exactly
            f, u, row = self._compiled(ravel_pytree(state)[0], measurement)
            return self._unravel(f), u, row
        return self._compiled(state, measurement)

    def cost(self, calls: int = 10_000) -> float:
        """The median wall time of one :meth:`step` call (µs) over ``calls`` calls at
        the initial state, each waited for.

        Parameters
        ----------
        calls : int
            How many calls are timed.

        Returns
        -------
        float
            The median (µs).
        """
        m = RobotMeasurement(jnp.zeros(()), jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.zeros(()))
        state = self.init()
        times = np.empty(calls)
        for j in range(calls):
            t0 = time.perf_counter()
            out = self.step(state, m)
            jax.block_until_ready(out)
            times[j] = time.perf_counter() - t0
        return float(np.median(times) * 1e6)


def compile_once(f, params, rest, *args):
    """``f(params, rest, *args)`` compiled ahead of time, with ``params`` and ``rest``
    bound: ``call(*args)``.

    Wrapping the body in a one-trip loop, so that XLA:CPU compiles it into one kernel as
    it does the scan's, measured no faster (session 14, interleaved, one sitting: the
    robot's step 37–53 µs with it, 20–51 µs without; the plant's advance 80–83 against
    64–83 µs): what made these calls slow was the thread pool (:data:`PIECE`).

    Parameters
    ----------
    f : callable
        ``f(params, rest, *args) -> outputs`` (a pytree).
    params, rest
        :func:`flat_params`' pieces and other leaves, passed on every call.
    *args
        Example arguments (their shapes and dtypes are compiled for).

    Returns
    -------
    callable
    """
    compiled = jax.jit(f).lower(params, rest, *args).compile()
    return functools.partial(compiled, params, rest)


def flat_params(params):
    """A parameter tree as compiled-program arguments: its floating-point leaves as one
    float64 vector, its other leaves (a seed) as a tuple, and ``rebuild(vector, rest)``,
    which gives the tree back inside the program by slicing alone (the values exact).

    Parameters
    ----------
    params : pytree
        Parameter values (:class:`~pvfc.sim.loop.LoopParams`, or a part's).

    Returns
    -------
    vector : (P,) array
    rest : tuple of arrays
    rebuild : callable
    """
    leaves, tree = jax.tree.flatten(params)
    floating = [jnp.issubdtype(jnp.result_type(x), jnp.floating) for x in leaves]
    vector, unravel = ravel_pytree([jnp.asarray(x) for x, f in zip(leaves, floating, strict=True) if f])
    rest = tuple(jnp.asarray(x) for x, f in zip(leaves, floating, strict=True) if not f)

    def rebuild(v, r):
        fs, rs = iter(unravel(join(v))), iter(r)
        return jax.tree.unflatten(tree, [next(fs) if f else next(rs) for f in floating])

    return pieces(vector), rest, rebuild


#: float64 values per argument piece (:func:`pieces`): XLA:CPU runs a program on the
#: calling thread when every buffer its kernels touch is at most 512 bytes, or it has at
#: most 8 kernels (``ThunkExecutor::Options`` in xla/backends/cpu/runtime/
#: thunk_executor.h, fixed: no flag); otherwise its thread pool runs it, a switch of
#: threads each way (session 14: the robot's step 175–240 µs with its 66 parameters as
#: one 528-byte vector, 36–58 µs in pieces; perf showed the pool's threads switching)
PIECE = 64


def pieces(vector) -> tuple:
    """A vector as a tuple of consecutive slices of at most :data:`PIECE` values.

    Parameters
    ----------
    vector : (P,) array
    """
    vector = jnp.asarray(vector)
    return tuple(vector[i : i + PIECE] for i in range(0, max(vector.shape[0], 1), PIECE))


def join(parts) -> jax.Array:
    """:func:`pieces` undone (inside a program: one concatenation).

    Parameters
    ----------
    parts : tuple of arrays
    """
    parts = tuple(parts)
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts)


def _deployable(loop, robot: int) -> None:
    if loop.timing.mode != "sampled":
        raise ValueError("a deployed controller needs timing.mode = sampled")
    if not isinstance(loop.controller, DecentralizedController):
        raise ValueError(
            f"a deployed controller needs controller.type = decentralized, got "
            f"{type(loop.controller).__name__} (one robot's law must read its own row only)"
        )
    sensors = loop.sensors
    if not isinstance(sensors, SensorSuite):
        raise ValueError(f"a deployed controller needs the sensor suite, got {type(sensors)}")
    if not sensors.dead_reckoning or sensors.observer is None:
        raise ValueError(
            "a deployed controller needs sensors.dead_reckoning and an observer "
            "(without them the simulation reads the true pose or φ̇)"
        )
    for k, name in _NOT_DEPLOYABLE.items():
        if getattr(sensors, k):
            raise ValueError(f"a deployed controller cannot read {name}")
    if not 0 <= robot < loop.n:
        raise ValueError(f"--robot must be in 0..{loop.n - 1}, got {robot}")


def record_readings(loop, periods: int):
    """Every robot's hardware readings at each of ``periods`` samples of the loop's
    own period (:meth:`~pvfc.sim.loop.ClosedLoop.step`), and the torques it applied.

    Parameters
    ----------
    loop : ClosedLoop
        A sampled loop.
    periods : int
        How many periods.

    Returns
    -------
    t : (K,) array
        The samples' times ``k T_c`` (s).
    readings : Reading
        Leaves ``(K, N, …)``.
    torques : (K, N, 2) array
    states : tuple
        The sensors' and the controller's states at each sample, before it (leaves
        ``(K, …)``).
    """
    p = loop.params()
    sensors = loop.sensors

    def body(c, k):
        truth = loop.plant.truth(p.plant, c.plant)
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if sensors.noisy else None
        reading = sensors.read(p.sensors, truth, c.analog, sensors.keys(key))
        states = (c.sensors, c.controller)
        c, log = loop.step(p, c, k)
        return c, (k * loop.timing.period, reading, log["u"], states)

    ks = jnp.arange(periods)
    _, (t, readings, u, states) = jax.jit(lambda c: jax.lax.scan(body, c, ks))(loop.initial_carry())
    return t, readings, u, states
