"""The loop's sampled period cut at the wire (issue 30, deliver 2–3; docs/deploy.md).

:meth:`pvfc.sim.loop.ClosedLoop.step` is one compiled program: the sensors, the
controllers and the plant fused together. Cut where a network would cut it, the period
is three compiled programs, each run by whoever owns that part:

1. :meth:`PlantSide.sample` (the plant): the truth at the sample and what every robot's
   devices read of it (:meth:`pvfc.sensors.suite.SensorSuite.read`);
2. :meth:`pvfc.deploy.RobotController.step_logged` (robot ``i``, once per robot): its
   readings processed and its torques;
3. :meth:`PlantSide.advance` (the plant): the environment, the physics over the period
   with the torques held, the divergence check.

:func:`run_split` runs the cut period with an ``exchange`` that carries the readings to
the robots and their commands back: :class:`InProcess` calls the robots' steps in this
process, :class:`pvfc.deploy.network.Wire` sends them over eclipse-zenoh to robot
processes. Both call the same three compiled programs with the same inputs, so their
arrays are the same bit for bit. With FMA off (``PVFC_FMA=0``, :mod:`pvfc.runtime`)
they are also ``pvfc run``'s, bit for bit: the parameters are arguments of the cut
programs as of the loop's scan, and the derived signals are computed sample by sample
as in the scan. With FMA on (the default) the uncut scan rounds differently (XLA fuses
the parts into one kernel and contracts ``a·b + c`` there, docs/deploy.md): the cut run
differs from ``pvfc run`` by rounding only (1e-11 of the torques' scale).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pvfc.deploy.controller import (
    RobotController,
    RobotMeasurement,
    _deployable,
    compile_once,
    flat_params,
)
from pvfc.parts import Analog
from pvfc.scenarios.build import build
from pvfc.scenarios.load import load_scenario
from pvfc.sensors.suite import Reading
from pvfc.sim.streams import RunOutput

__all__ = ["Exchanged", "InProcess", "PlantCarry", "PlantSide", "measurement_of", "run_in_process", "run_split"]


class Exchanged(NamedTuple):
    """What the plant has of the robots after one sample's exchange.

    Attributes
    ----------
    u : (N, 2) ndarray
        The torques it applies over the period (N m).
    telemetry : (N, W) ndarray
        Each robot's log row (:attr:`RobotController.log_layout`); NaN where none came.
    """

    u: np.ndarray
    telemetry: np.ndarray


class PlantCarry(NamedTuple):
    """The plant's side of the loop's carry between periods.

    Attributes
    ----------
    flat : (C,) array
        The plant's, the analog filters', the environment's and the divergence check's
        states as one vector (:meth:`PlantSide.carry` gives the loop's
        :class:`~pvfc.sim.loop.Carry`).
    net : ChannelState or None
        The command channel's state.
    alive : bool
        The divergence check's verdict so far.
    """

    flat: jax.Array
    net: object
    alive: bool


class PlantSide:
    """The plant's two halves of the loop's period (the robots' halves are
    :class:`~pvfc.deploy.RobotController`), each compiled ahead of time with the
    parameters and the carry as flat vectors (the dispatch dominates halves this small:
    with the carry as one vector 620 µs against 1790 µs the advance, 128 against 520 µs
    the sample, measured in one process under a load average of 21).

    Parameters
    ----------
    loop : ClosedLoop
        A sampled loop with the deployable sensors and controller
        (:meth:`RobotController.from_scenario`'s conditions).
    """

    def __init__(self, loop):
        self.loop = loop
        self.params = p = loop.params()
        c0 = loop.initial_carry()
        flat, self._unravel = ravel_pytree(c0._replace(sensors=None, controller=None, net=None))
        self.initial = PlantCarry(flat, c0.net, True)
        k = jnp.asarray(0, dtype=jnp.int64)
        u = jnp.zeros((loop.n, 2))
        shapes = jax.eval_shape(lambda c: self._sample_fn(p, c, k), self._unravel(flat))
        self._reading = [None if x is None else x.shape for x in shapes]
        shapes = jax.eval_shape(lambda c: self._advance_fn(p, c, k, u)[1], self._unravel(flat))
        self._plog = {n: x.shape for n, x in shapes.items()}
        # where each entry lies in the programs' flat outputs, worked out once: a period's
        # slicing, by np.prod each time, took 150 µs (session 14, cProfile)
        self._reading_at = _offsets(self._reading)
        self._plog_at = [(n, *at) for n, at in zip(self._plog, _offsets(self._plog.values()), strict=True)]

        # the parameters as arguments, as in the loop's scan (RobotController's note)
        pflat, pint, rebuild = flat_params(p)

        def sample(pf, pi, f, kk):
            r = self._sample_fn(rebuild(pf, pi), self._unravel(f), kk)
            return jnp.concatenate([jnp.ravel(x) for x in r if x is not None])

        def advance(pf, pi, f, kk, uu):
            c, plog = self._advance_fn(rebuild(pf, pi), self._unravel(f), kk, uu)
            alive = jnp.asarray(c.health.alive, jnp.float64)[None]
            out = jnp.concatenate([jnp.ravel(plog[n]) for n in self._plog] + [alive])
            return ravel_pytree(c)[0], out

        self._sample = compile_once(sample, pflat, pint, flat, k)
        self._advance = compile_once(advance, pflat, pint, flat, k, u)
        #: the command channel (:mod:`pvfc.sim.channel`), its own compiled program
        self.channel = loop.network
        self._channel = None
        if self.channel is not None:
            self._channel = (
                jax.jit(self.channel.step).lower(self.params.network, c0.net, u, k).compile()
            )

    def _sample_fn(self, p, c, k):
        loop = self.loop
        s = loop.sensors
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if s.noisy else None
        return s.read(p.sensors, loop.plant.truth(p.plant, c.plant), c.analog, s.keys(key))

    def _advance_fn(self, p, c, k, u):
        loop = self.loop
        T = loop.timing.period
        truth = loop.plant.truth(p.plant, c.plant)
        env = loop.environment.step(c.env, k * T, truth.object_pose[:2])
        wrench = loop.environment.wrench(env)
        rate = loop.sensors.analog(p.sensors)
        analog = None if rate is None else Analog(rate, c.analog)
        ps, y, plog = loop.plant.step(p.plant, c.plant, u, k * T, T, wrench, analog)
        wp = loop._watch[0]
        # the robots' states are theirs: a robot gone non-finite sends non-finite torques
        # (refused on the wire, NaN in the plant in one process), seen in the plant's
        watched = (loop.plant.watched(ps) if wp else ps, y)
        health = loop.divergence.step(c.health, k, watched, loop.plant.truth(p.plant, ps))
        return c._replace(plant=ps, analog=y, env=env, health=health), plog

    def sample(self, c: PlantCarry, k: int):
        """The sample's readings, every robot's row (step 1).

        Parameters
        ----------
        c : PlantCarry
            The plant's carry.
        k : int
            The period's index.

        Returns
        -------
        Reading
            Rows ``(N, …)`` as NumPy arrays.
        """
        flat = np.asarray(self._sample(c.flat, np.int64(k)))
        return Reading(*(None if s is None else flat[s[0] : s[1]].reshape(s[2])
                         for s in self._reading_at))  # fmt: skip

    def through_channel(self, c: PlantCarry, k: int, u):
        """The robots' commands of sample ``k`` through the channel: the torques held
        over period ``k`` (``u`` itself without a channel).

        Parameters
        ----------
        c : PlantCarry
            The plant's carry (its ``net`` the channel's state).
        k : int
            The period.
        u : (N, 2) array
            The commands received for sample ``k``.

        Returns
        -------
        c : PlantCarry
        u : (N, 2) array
        age : (N,) array or None
            Periods since the applied command's sample.
        """
        if self._channel is None:
            return c, u, None
        net, held, age = self._channel(self.params.network, c.net, u, np.int64(k))
        return c._replace(net=net), np.asarray(held), np.asarray(age)

    def advance(self, c: PlantCarry, k: int, u):
        """The period after the sample with the torques ``u`` held (step 3).

        Parameters
        ----------
        c : PlantCarry
            The plant's carry at the sample.
        k : int
            The period's index.
        u : (N, 2) array
            The torques applied (N m).

        Returns
        -------
        c : PlantCarry
            At the period's end.
        plog : dict
            The plant's log entries at the period's start (NumPy arrays).
        """
        flat, row = self._advance(c.flat, np.int64(k), u)
        row = np.asarray(row)  # the log, then the verdict: one transfer
        plog = {name: row[i:j].reshape(shape) for name, i, j, shape in self._plog_at}
        return PlantCarry(flat, c.net, bool(row[-1])), plog

    def carry(self, c: PlantCarry):
        """The loop's :class:`~pvfc.sim.loop.Carry` of a plant carry (its sensors and
        controller ``None``: the robots hold them).

        Parameters
        ----------
        c : PlantCarry
        """
        return self._unravel(c.flat)._replace(net=c.net)


def robot_entries(loop) -> list[str]:
    """The loop's log entries a robot reports (its sensors' and controller's), in the
    loop's order.

    Parameters
    ----------
    loop : ClosedLoop
    """
    names = [*loop.sensors.log_layout(), *loop.controller.log_layout()]
    for n in names:
        if loop.layout[n][:1] != (loop.n,):
            raise ValueError(f"log entry {n!r} has no row per robot: {loop.layout[n]}")
    return names


def measurement_of(t: float, reading, i: int) -> RobotMeasurement:
    """Robot ``i``'s :class:`RobotMeasurement` from the readings' rows (float64).

    Parameters
    ----------
    t : float
        The sample's time (s).
    reading : Reading
        Every robot's rows (:meth:`PlantSide.sample`).
    i : int
        The robot.
    """
    return RobotMeasurement(
        np.float64(t), np.asarray(reading.wheel_angles[i], np.float64),
        np.asarray(reading.wheel_rates[i], np.float64), np.asarray(reading.force[i], np.float64),
        np.float64(reading.joint_angle[i]),
    )  # fmt: skip


class InProcess:
    """The exchange of :func:`run_split` inside one process: every robot's
    :class:`RobotController` called on its measurement.

    Parameters
    ----------
    controllers : list of RobotController
        One per robot, in order.
    """

    def __init__(self, controllers: list[RobotController]):
        self.controllers = controllers
        self.states = [rc.init() for rc in controllers]

    def __call__(self, k: int, t: float, reading) -> Exchanged:
        """Robot ``i``'s step on row ``i`` of the readings, for every ``i``.

        Parameters
        ----------
        k : int
            The period.
        t : float
            Its time (s).
        reading : Reading
            Every robot's rows.
        """
        us, logs = [], []
        for i, rc in enumerate(self.controllers):
            self.states[i], u, log = rc.step_logged(self.states[i], measurement_of(t, reading, i))
            us.append(np.asarray(u))
            logs.append(np.asarray(log))
        return Exchanged(np.stack(us), np.stack(logs))


def run_split(loop, exchange, plant: PlantSide | None = None) -> RunOutput:
    """Run a loop's period cut at the wire (the module docstring), the robots' halves
    reached through ``exchange``.

    Parameters
    ----------
    loop : ClosedLoop
        The scenario's loop (sampled timing, deployable parts).
    exchange : callable
        ``exchange(k, t, reading) -> Exchanged``: the readings to the robots, their
        torques and log rows back (:class:`InProcess`, or over the network). An
        exchange with a ``finish()`` has it called after the last period; until then
        it may still fill in the telemetry rows it returned
        (:meth:`pvfc.deploy.network.Wire.finish`).
    plant : PlantSide, optional
        The plant's compiled halves (built when not given).

    Returns
    -------
    RunOutput
        As :meth:`pvfc.sim.loop.ClosedLoop.run`'s: the same variables, from the same log.
    """
    plant = plant or PlantSide(loop)
    T, every = loop.timing.period, loop.timing.log_every
    columns = _columns(loop, robot_entries(loop))
    c = plant.initial
    rows: dict[str, list] = {n: [] for n in loop.layout}
    # each sample's (N, W) telemetry as the exchange gave it, split into the robots'
    # entries at the end: an exchange may fill in a row that came after its period
    # (the real-time wire, Wire.finish)
    telemetry: list[np.ndarray] = []
    t0 = time.perf_counter()
    for k in range(loop.timing.n_periods):
        t = k * T
        got = exchange(k, t, plant.sample(c, k))
        c, u, age = plant.through_channel(c, k, got.u)
        c, plog = plant.advance(c, k, u)
        if k % every == 0:
            _append(rows, plog, u)
            telemetry.append(got.telemetry)
            if age is not None:
                rows["net_command_age"].append(age)
        if k % every == every - 1 and not c.alive:
            break
    wall = time.perf_counter() - t0
    if hasattr(exchange, "finish"):
        exchange.finish()
    for n, a, b, shape in columns:
        rows[n] = [tm[:, a:b].reshape(shape) for tm in telemetry]
    K = len(rows["u"])
    logs = {n: np.stack(v) if v else np.zeros((0, *loop.layout[n])) for n, v in rows.items()}
    if loop.n_logs > K:  # diverged: the samples not run are NaN, as the compiled run's
        logs = {n: np.concatenate([v, np.full((loop.n_logs - K, *v.shape[1:]), np.nan)])
                for n, v in logs.items()}  # fmt: skip
    c = plant.carry(c)
    times, logs, status = loop.finish(logs, c)
    data = loop.derive(_with_signals(loop, logs), loop.params())
    return RunOutput(times, data, c, status, {"compile_s": 0.0, "run_s": wall})


def _with_signals(loop, logs: dict) -> dict:
    """The log with the derived signals of every sample, computed as the loop's scan
    computes them: one sample at a time in a scan (:meth:`ClosedLoop._signals`), not
    the vmapped blocks of :meth:`~pvfc.sim.streams.Streams.derive`, whose vector loop
    rounds differently (session 14: ``robot_zeta`` from the second sample, by 1e-16)."""
    inputs = {k: jnp.asarray(v) for k, v in loop._signal_inputs(logs).items()}
    if not next(iter(inputs.values())).shape[0]:
        return logs

    def signals(p, xs):
        return jax.lax.scan(lambda z, row: (z, loop._signals(p, row)), 0, xs)[1]

    out = jax.jit(signals)(loop.params(), inputs)
    return {**logs, **{k: np.asarray(v) for k, v in out.items()}}


def _offsets(shapes) -> list:
    """``(start, stop, shape)`` of each shape's values in one flat vector, in order
    (``None`` for a ``None`` shape, which takes no values)."""
    out, i = [], 0
    for shape in shapes:
        if shape is None:
            out.append(None)
            continue
        n = math.prod(shape)
        out.append((i, i + n, tuple(shape)))
        i += n
    return out


def _columns(loop, names: list[str]) -> list:
    """``(name, first column, last column, shape)`` of each robot entry in a telemetry
    row (:func:`robot_entries`' order)."""
    out, col = [], 0
    for n in names:
        shape = loop.layout[n]
        w = math.prod(shape[1:])
        out.append((n, col, col + w, shape))
        col += w
    return out


def _append(rows: dict, plog: dict, u) -> None:
    for n in plog:
        rows[n].append(plog[n])
    rows["u"].append(np.asarray(u))


def run_in_process(built, progress=None) -> RunOutput:
    """A built scenario's run with the period cut at the wire and every robot's step in
    this process (``network.split``; :func:`pvfc.scenarios.run.run_loop` hands off here).

    Parameters
    ----------
    built : Built
        The built scenario.
    progress : callable, optional
        ``progress(stage, done, total)``: ``("compile", 0, 1)`` before compiling.

    Returns
    -------
    RunOutput
    """
    loop = built.loop
    for i in range(loop.n):
        _deployable(loop, i)
    if progress:
        progress("compile", 0.0, 1.0)
    rcs = [RobotController.from_scenario(built.scenario, i) for i in range(loop.n)]
    out = run_split(loop, InProcess(rcs))
    if progress:
        progress("run", loop.timing.n_periods * loop.timing.period,
                 loop.timing.n_periods * loop.timing.period)  # fmt: skip
    return out


def split_loop(scenario, duration: float | None = None, controllers: bool = True):
    """The built loop of a scenario (preset name, file or ``Scenario``) and its robots'
    controllers, for a cut run.

    Parameters
    ----------
    scenario : str, path or Scenario
    duration : float, optional
        Override of the simulated time (s).
    controllers : bool
        Build the robots' controllers (else an empty list).

    Returns
    -------
    built : Built
    controllers : list of RobotController
    """
    s = scenario if hasattr(scenario, "model_dump") else load_scenario(scenario)
    if duration is not None:
        s = load_scenario(s, duration=duration)
    built = build(s)
    for i in range(built.loop.n):
        _deployable(built.loop, i)  # refused before anything is compiled
    rcs = [RobotController.from_scenario(s, i) for i in range(built.loop.n)] if controllers else []
    return built, rcs
