"""The closed loop: Plant, Sensors and Controller composed into one pure period map.

:class:`ClosedLoop` composes the three parts of :mod:`pvfc.parts` with an
:class:`~pvfc.models.environment.Environment` (external wrenches) and a
:class:`~pvfc.sim.divergence.Divergence` check into ``step(params, carry, k)``, one
control period, which a ``jax.lax.scan`` runs in chunks. Each part's state is opaque
to the loop. Two timings (MODEL.md §6):

* ``sampled``: the sensors sample the plant's truth, the controller computes torques
  from the measurement, the plant integrates the period with the torques held (and the
  analog sensor filters with it);
* ``continuous``: the controller runs at every integrator stage with exact signals
  (ideal sensors). Its torques are affine in the joint forces ``λ`` and in ``φ̈``, and
  so are the plant's outputs in the torques, so the algebraic loop closes exactly with
  one small linear solve.

The parameter values (:class:`LoopParams`) are arguments of the compiled loop, so every
run of one structure shares one compilation (and one entry of the persistent cache).
This module is the period; the chunks, their compilation and sharing are
:mod:`pvfc.sim.compiled`, the rows' result variables and sinks :mod:`pvfc.sim.streams`
(both mixins of :class:`ClosedLoop`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.integrators import RK4, keep_first, zeros_like
from pvfc.models.environment import Environment
from pvfc.parts import Analog, ContinuousPlant, ContinuousSensors, Guarding, Watched
from pvfc.runtime import require_x64
from pvfc.sensors.suite import ideal_measurement
from pvfc.sim import variables
from pvfc.sim.compiled import Compiled
from pvfc.sim.divergence import Divergence, Health
from pvfc.sim.streams import RunOutput, Streams
from pvfc.sim.timing import Timing

Array = jax.Array

__all__ = ["Carry", "ClosedLoop", "Decision", "Initial", "LoopParams", "RunOutput", "StageOutputs"]


class LoopParams(NamedTuple):
    """The values a compiled run takes as arguments: one pytree per part, and the seed.

    Attributes
    ----------
    plant : pytree
        The plant's parameters (e.g. :class:`~pvfc.plants.minimal.PlantParams`).
    sensors : pytree
        The sensors' parameters: the robots as they know themselves.
    controller : pytree
        The controller's parameters (e.g. the stacked
        :class:`~pvfc.control.decentralized.RobotController`).
    seed : () int array
        Seed of the sensor noise (one PRNG key per period is folded from it).
    network : ChannelParams or None
        The command channel's values (:mod:`pvfc.sim.channel`); ``None`` without one.
    """

    plant: Any
    sensors: Any
    controller: Any
    seed: Array
    network: Any = None


class Initial(NamedTuple):
    """The run's initial condition: the plant's initial state and the object's twist
    (the latter is what the controller is told at ``t = 0``).

    Attributes
    ----------
    plant : pytree
        The plant's initial condition (e.g. a :class:`~pvfc.models.plant.PlantState`).
    twist : (3,) array
        The object's initial twist ``(ẋ_o, ẏ_o, φ̇)`` (m/s, m/s, rad/s).
    """

    plant: Any
    twist: Array


class Carry(NamedTuple):
    """What the scan carries from one period to the next; each part's state is opaque.

    Attributes
    ----------
    plant : pytree
        The plant's state.
    analog : pytree or None
        The analog sensor filters' state (integrated by the plant).
    sensors : pytree
        The sensors' state.
    controller : pytree
        The controller's state (e.g. the flywheel velocities).
    env : (4,) array
        The environment's state (:class:`~pvfc.models.environment.Environment`).
    health : Health
        The divergence check's record.
    net : ChannelState or None
        The command channel's state (:mod:`pvfc.sim.channel`); ``None`` without one.
    """

    plant: Any
    analog: Any
    sensors: Any
    controller: Any
    env: Array
    health: Health
    net: Any = None


class Decision(NamedTuple):
    """What one period decides at its sample (:meth:`ClosedLoop.sense_and_control`).

    Attributes
    ----------
    sensors : pytree
        The sensors' new state.
    controller : pytree
        The controller's new state.
    env : (4,) array
        The environment's state at the sample.
    u : (N, 2) array
        The wheel torques held over the period (N m).
    wrench : Wrench or None
        The external wrench model over the period.
    log : dict
        The sensors' and the controller's log entries and ``u``.
    """

    sensors: Any
    controller: Any
    env: Array
    u: Array
    wrench: Any
    log: dict


class StageOutputs(NamedTuple):
    """The loop closed exactly at one instant (:meth:`ClosedLoop.continuous_control`):
    the torques, the controller's state rate and log, the plant's state derivative, the
    truth under those torques (``joint_force``, ``object_accel``), the wrench and the
    (ideal) measurement.

    Attributes
    ----------
    u : (N, 2) array
        Wheel torques (N m).
    rate : pytree
        The controller's state derivative.
    log : dict
        The controller's log entries.
    derivative : pytree
        The plant's state derivative.
    truth : Truth
        The true signals under ``u``.
    wrench : (3,) array or None
        The external wrench at that instant (N, N, N m).
    meas : Measurement
        The ideal measurement the controller saw.
    """

    u: Array
    rate: Any
    log: dict
    derivative: Any
    truth: Any
    wrench: Any
    meas: Any


def at_start(out: StageOutputs) -> tuple:
    """What a continuous period logs of its start, of one stage's outputs.

    Parameters
    ----------
    out : StageOutputs
        The loop closed at one stage (:meth:`ClosedLoop.continuous_control`).

    Returns
    -------
    tuple
        ``(u, log, truth, wrench, meas)``.
    """
    return out.u, out.log, out.truth, out.wrench, out.meas


def start_zeros(control, *args) -> tuple:
    """Zeros shaped like :func:`at_start` of ``control(*args)``, traced, not run: the
    substep loop's slot for the period's start.

    Parameters
    ----------
    control : callable
        ``control(*args) -> StageOutputs`` (:meth:`ClosedLoop.continuous_control`).
    *args
        Its arguments.

    Returns
    -------
    tuple
        Zero arrays in :func:`at_start`'s structure.
    """
    return zeros_like(jax.eval_shape(lambda: at_start(control(*args))))


class ClosedLoop(Compiled, Streams):
    """One run's parts and timing, composed into a compiled loop.

    Parameters
    ----------
    plant, sensors, controller
        The parts (:class:`pvfc.parts.Plant`, :class:`~pvfc.parts.Sensors`,
        :class:`~pvfc.parts.Controller`). For ``continuous`` timing the plant must be a
        :class:`~pvfc.parts.ContinuousPlant` and the sensors
        :class:`~pvfc.parts.ContinuousSensors` (as :class:`pvfc.plants.MinimalPlant`
        and :class:`pvfc.sensors.suite.SensorSuite` are); a plant that steps itself
        (:class:`~pvfc.parts.SteppingPlant`) runs through :mod:`pvfc.sim.driver`. Parts
        that are :class:`~pvfc.parts.Watched` have part of their state watched.
    timing
        :class:`~pvfc.sim.timing.Timing`; the control period is ``substeps`` physics steps.
    initial
        :class:`Initial` condition.
    environment
        External wrenches (default none).
    divergence
        The divergence check (default :class:`Divergence`).
    params
        Default :class:`LoopParams` (default: each part's own ``params()`` and seed 0).
    structure
        A key naming everything compiled into the loop (not its :class:`LoopParams`
        values): loops with equal keys share one compilation in the process
        (:meth:`run`). ``None`` (the default) shares nothing.
    network
        The command channel between the controllers and the wheels
        (:class:`pvfc.sim.channel.Channel`, sampled timing), or ``None`` (the default:
        the torques reach the wheels in the period they are computed).
    """

    def __init__(
        self,
        plant,
        sensors,
        controller,
        timing: Timing,
        initial: Initial,
        *,
        environment: Environment | None = None,
        divergence: Divergence | None = None,
        params: LoopParams | None = None,
        structure: str | None = None,
        network=None,
    ):
        require_x64()
        self.structure = structure
        self.network = network
        self.plant = plant
        self.sensors = sensors
        self.controller = controller
        self.timing = timing
        self.initial = initial
        self.environment = environment or Environment()
        self.divergence = divergence or Divergence()
        self.n = plant.n
        if params is None:
            params = LoopParams(
                plant.params(), sensors.params(plant.params().robots), controller.params(),
                jnp.asarray(0),
            )
        self._params = params
        if timing.mode == "continuous" and not isinstance(plant, ContinuousPlant):
            raise ValueError(
                f"timing.mode = continuous needs a plant with a derivative; "
                f"{type(plant).__name__} steps itself (use timing.mode = sampled)"
            )
        if timing.mode == "continuous" and not isinstance(sensors, ContinuousSensors):
            raise ValueError(
                f"timing.mode = continuous needs sensors with a continuous_log; "
                f"{type(sensors).__name__} has none (use timing.mode = sampled)"
            )
        # the capabilities, read once: the period only asks these flags
        self._watch = tuple(isinstance(part, Watched) for part in (plant, controller, sensors))
        self._guard = isinstance(controller, Guarding) and controller.guarding()
        self._layout = self._merge_layouts()
        self._signal_shapes: dict | None = None  # derived signal -> shape (signal_layout)
        self._carry_fn = None
        self._signals_fn = None
        self._chunk_fn: dict = {}  # logs per chunk -> compiled chunk

    @property
    def layout(self) -> dict[str, tuple[int, ...]]:
        """Log entry → shape: every part's log and ``u``, in the rows' order."""
        return self._layout

    def _merge_layouts(self) -> dict[str, tuple[int, ...]]:
        out: dict[str, tuple[int, ...]] = {}
        for part in (self.plant, self.sensors, self.controller):
            for k, shape in part.log_layout().items():
                if k in out:
                    raise ValueError(f"log entry {k!r} is declared by two parts")
                out[k] = tuple(shape)
        out["u"] = (self.n, 2)
        if self.network is not None:
            out["net_command_age"] = (self.n,)
        missing = variables.logged_signals() - set(out)
        if missing:
            raise ValueError(
                f"the parts log no {sorted(missing)}; every result variable needs its signal "
                "(pvfc.sim.variables.REGISTRY)"
            )
        return out

    def params(self) -> LoopParams:
        """The default parameter values of this run."""
        return self._params

    # -- one control period ------------------------------------------------------------
    def sense_and_control(self, p: LoopParams, c: Carry, truth, analog_y, k) -> Decision:
        """The period's sample: the sensors read the truth, the controller computes the
        torques from the measurement alone, the environment's wrench for the period.

        The one sequence of every sampled period, the compiled scan's
        (:meth:`step`) and the engine driver's (:meth:`pvfc.sim.driver.Driver.period`).

        Parameters
        ----------
        p : LoopParams
            The parameter values.
        c : Carry
            The carry at the period's start (its sensors', controller's and
            environment's states).
        truth : Truth
            The plant's true signals at the sample.
        analog_y : pytree or None
            The analog sensor filters' state at the sample.
        k : int array
            The period's index (``t = k T_c``).

        Returns
        -------
        Decision
        """
        t = k * self.timing.period
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if self.sensors.noisy else None
        sens, meas, slog = self.sensors.step(p.sensors, c.sensors, truth, analog_y, key)
        ctrl, u, clog = self.controller.step(p.controller, c.controller, meas, t)
        env = self.environment.step(c.env, t, truth.object_pose[:2])
        wrench = self.environment.wrench(env)
        return Decision(sens, ctrl, env, u, wrench, {**slog, **clog, "u": u})

    def _sampled_period(self, p: LoopParams, c: Carry, k, with_log: bool):
        T = self.timing.period
        d = self.sense_and_control(p, c, self.plant.truth(p.plant, c.plant), c.analog, k)
        rate = self.sensors.analog(p.sensors)
        analog = None if rate is None else Analog(rate, c.analog)
        u, net, nlog = d.u, c.net, {}
        if self.network is not None:  # the commands cross the channel (pvfc.sim.channel)
            net, u, age = self.network.step(p.network, c.net, d.u, k)
            nlog = {"u": u, "net_command_age": age}
        ps, y, plog = self.plant.step(p.plant, c.plant, u, k * T, T, d.wrench, analog)
        health = self.divergence.step(
            c.health, k, self.watched(ps, d.controller, y, d.sensors), self.plant.truth(p.plant, ps)
        )
        log = {**plog, **d.log, **nlog} if with_log else None
        return Carry(ps, y, d.sensors, d.controller, d.env, health, net), log

    def continuous_control(self, p: LoopParams, t, ps, cs, wrench=None) -> StageOutputs:
        """The controller and the plant at one instant with the algebraic loop in
        ``(λ, φ̈)`` closed exactly (continuous timing, ideal sensing).

        Parameters
        ----------
        p
            The parameters.
        t
            Time (s).
        ps, cs
            The plant's and the controller's states.
        wrench
            The external :class:`~pvfc.parts.Wrench`, or ``None``.
        """
        N = self.n
        truth = self.plant.stage_truth(p.plant, ps)

        def measure(z):
            return ideal_measurement(truth, z[: 2 * N].reshape(N, 2), z[2 * N])

        def ctrl(z):
            return self.controller.law(p.controller, cs, measure(z), t)

        def residual(z):
            _, tr, _ = self.plant.derivative(p.plant, ps, ctrl(z)[0], t, wrench)
            return jnp.concatenate([tr.joint_force.reshape(-1), tr.object_accel[2:]]) - z

        z0 = jnp.zeros(2 * N + 1)
        r0, J = jax.linearize(residual, z0)
        Jm = jax.vmap(J)(jnp.eye(2 * N + 1)).T
        z = jnp.linalg.solve(Jm, -r0)
        u, rate, log = ctrl(z)
        ds, tr, w = self.plant.derivative(p.plant, ps, u, t, wrench)
        return StageOutputs(u, rate, log, ds, tr, w, measure(z))

    def _continuous_period(self, p: LoopParams, c: Carry, k, with_log: bool):
        T = self.timing.period
        h = self.timing.physics_step
        t = k * T
        env = self.environment.step(c.env, t, self.plant.truth(p.plant, c.plant).object_pose[:2])
        wrench = self.environment.wrench(env)

        def f(tt, y):
            ps, cs = y
            out = self.continuous_control(p, tt, ps, cs, wrench)
            return (out.derivative, out.rate), at_start(out)

        def sub(i, y):
            y, first = y[:2], y[2]
            y, at = RK4.step(f, t + i * h, y, h, has_aux=True)
            return (*y, keep_first(i, first, at))

        cs0 = self.guarded(p, t, c.plant, c.controller)
        ps1, cs1, (u0, clog, tr0, w0, meas0) = jax.lax.fori_loop(
            0, self.timing.substeps, sub,
            (c.plant, cs0, start_zeros(self.continuous_control, p, t, c.plant, cs0, wrench)),
        )  # fmt: skip
        ps1 = self.plant.with_outputs(ps1, tr0)
        health = self.divergence.step(
            c.health, k, self.watched(ps1, cs1, c.analog, c.sensors),
            self.plant.truth(p.plant, ps1),
        )  # fmt: skip
        new = c._replace(plant=ps1, controller=cs1, env=env, health=health)
        log = None
        if with_log:
            plog = self.plant.continuous_log(c.plant, tr0, w0)
            log = {**plog, **self.sensors.continuous_log(tr0, meas0), **clog, "u": u0}
        return new, log

    def guarded(self, p: LoopParams, t, ps, cs):
        """The controller's state at a continuous period's start after its energy guard
        (:class:`~pvfc.parts.Guarding`, when on), as its sampled :meth:`step` applies
        it (docs/passivity.md); ``cs`` itself without one.

        Parameters
        ----------
        p : LoopParams
            The parameters.
        t : scalar array
            The period's start (s).
        ps, cs
            The plant's and the controller's states there.
        """
        if not self._guard:
            return cs
        # the guard reads the exact velocities only (not λ or φ̈: zeros stand for them)
        meas = ideal_measurement(
            self.plant.stage_truth(p.plant, ps), jnp.zeros((self.n, 2)), jnp.zeros(())
        )  # fmt: skip
        return self.controller.guard_state(p.controller, cs, meas, t)

    def watched(self, ps, cs, y, ss):
        """The states the divergence check watches: what each :class:`~pvfc.parts.Watched`
        part names (its own dynamics), else its whole state. Every leaf checked costs a
        kernel a period; quantities driven by others need no check.

        Parameters
        ----------
        ps, cs, y, ss
            The plant's, the controller's, the analog filters' and the sensors' states.

        Returns
        -------
        tuple
            ``(plant, controller, analog, sensors)`` leaves to check.
        """
        wp, wc, ws = self._watch
        return (
            self.plant.watched(ps) if wp else ps,
            self.controller.watched(cs) if wc else cs,
            y,
            self.sensors.watched(ss) if ws else ss,
        )

    def step(self, params: LoopParams, carry: Carry, k, with_log: bool = True):
        """One control period ``k``: ``(carry, log)`` (the log at the period's start).

        Parameters
        ----------
        params : LoopParams
            The parameter values.
        carry : Carry
            The carry at the period's start.
        k : int array
            The period's index (``t = k T_c``).
        with_log : bool
            Build the log (``False`` on periods that are not logged).

        Returns
        -------
        carry : Carry
            The carry at the period's end.
        log : dict or None
            Every part's log entries and ``u``.
        """
        if self.timing.mode == "sampled":
            return self._sampled_period(params, carry, k, with_log)
        return self._continuous_period(params, carry, k, with_log)

    # -- the initial state -------------------------------------------------------------
    def initial_carry(self, params: LoopParams | None = None, initial: Initial | None = None):
        """The carry at ``t = 0``.

        Compiled once per loop: run eagerly it would dispatch (and compile) some forty
        small operations one by one, about 0.7 s on first use. A batch passes every
        variant's ``params`` and ``initial`` to the first variant's loop.

        Parameters
        ----------
        params : LoopParams, optional
            Parameter values; default :meth:`params`.
        initial : Initial, optional
            Initial condition; default the loop's own.

        Returns
        -------
        Carry
        """
        if self._carry_fn is None:
            self._carry_fn = jax.jit(self._initial_carry)
        return self._carry_fn(
            self.params() if params is None else params,
            self.initial if initial is None else initial,
        )

    def _initial_carry(self, p: LoopParams, initial: Initial) -> Carry:
        ps = self.plant.init(p.plant, initial.plant)
        truth = self.plant.truth(p.plant, ps)
        sens, y = self.sensors.init(p.sensors, truth)
        ctrl = self.controller.init(p.controller, initial.twist)
        net = None if self.network is None else self.network.init()
        return Carry(ps, y, sens, ctrl, self.environment.init(), self.divergence.init(), net)


    # -- the result variables ------------------------------------------------------------
    def _signals(self, p: LoopParams, row: dict) -> dict:
        """The derived signals at one logged sample (:data:`variables.DERIVED_SIGNALS`):
        the plant's, and the task's ``phi_desired`` and ``field`` (its reference's)."""
        off = self.controller.phi_offset(p.controller)
        return {
            **self.plant.signals(p.plant, row),
            **self.controller.reference.signals(row, off),
        }

    def _signal_inputs(self, log: dict) -> dict:
        """What :meth:`_signals` reads of a log (a sample's, or the whole log's)."""
        names = (*self.plant.log_layout(), *self.controller.reference.signal_inputs)
        return {k: log[k] for k in names}

    @property
    def signal_layout(self) -> dict[str, tuple[int, ...]]:
        """Derived signal → shape: what :meth:`build`'s rows hold after the parts' log
        (traced once per structure, by the loop compiled first)."""
        donor = self._donor()
        if donor._signal_shapes is None:
            one = {
                k: jax.ShapeDtypeStruct(self._layout[k], jnp.float64)
                for k in self._signal_inputs(self._layout)
            }
            shapes = jax.eval_shape(self._signals, self.params(), one)
            donor._signal_shapes = {k: tuple(v.shape) for k, v in shapes.items()}
        return donor._signal_shapes

    @property
    def row_width(self) -> int:
        """Values in one row of :meth:`build`: the parts' log, then :attr:`signal_layout`."""
        shapes = (*self._layout.values(), *self.signal_layout.values())
        return int(sum(int(np.prod(s)) for s in shapes))


