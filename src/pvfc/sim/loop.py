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
"""

from __future__ import annotations

import time as _time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.integrators import RK4
from pvfc.models.environment import Environment
from pvfc.parts import Analog
from pvfc.runtime import Cache, on_xla_core, require_x64
from pvfc.sensors.suite import ideal_measurement
from pvfc.sim import aot, variables
from pvfc.sim.divergence import REASONS, Divergence, Health
from pvfc.sim.timing import Timing

Array = jax.Array

#: control periods per scan iteration (2 and 3 measured no faster with XLA's workers on one core)
UNROLL = 1

#: loops already compiled in this process, by structure key (:class:`ClosedLoop`'s
#: ``structure``): a second run of one structure reuses the first one's traced and
#: compiled chunk, initial carry and derive (tracing and lowering the loop again costs
#: more than the run itself); the oldest is dropped beyond :data:`SHARED_MAX`
SHARED_MAX = 8
_SHARED = Cache(SHARED_MAX)
#: samples per call of the derived signals' compiled map (:meth:`ClosedLoop.derive`)
DERIVE_BLOCK = 4096
#: samples per chunk of a run that streams its log (ClosedLoop.run with a sink): about
#: 20 MB of rows and derived variables for two robots
STREAM_CHUNK = 20_000


def _pad_rows(a, n: int):
    """``a`` (time first) padded to ``n`` rows by repeating its last row."""
    a = np.asarray(a)
    if a.shape[0] == n:
        return a
    return np.concatenate([a, np.repeat(a[-1:], n - a.shape[0], axis=0)])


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
    """

    plant: Any
    sensors: Any
    controller: Any
    seed: Array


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
    """

    plant: Any
    analog: Any
    sensors: Any
    controller: Any
    env: Array
    health: Health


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


class RunOutput(NamedTuple):
    """What :meth:`ClosedLoop.run` returns.

    Attributes
    ----------
    time : (K,) ndarray
        Sample times (s), truncated at divergence.
    data : dict of str to ndarray
        The public result variables (:mod:`pvfc.sim.variables`).
    carry : Carry
        The final carry.
    status : dict
        ``status`` (``"ok"`` or ``"diverged"``), ``diverged_at`` (s or ``None``) and
        ``reason`` (:data:`~pvfc.sim.divergence.REASONS`).
    timings : dict
        Wall-clock ``compile_s`` and ``run_s`` (s).
    """

    time: np.ndarray
    data: dict
    carry: Carry
    status: dict
    timings: dict


class ClosedLoop:
    """One run's parts and timing, composed into a compiled loop.

    Parameters
    ----------
    plant, sensors, controller
        The parts (:class:`pvfc.parts.Plant`, :class:`~pvfc.parts.Sensors`,
        :class:`~pvfc.parts.Controller`). For ``continuous`` timing the plant must also
        provide ``derivative``, ``stage_truth``, ``with_outputs`` and ``continuous_log``
        (as :class:`pvfc.plants.MinimalPlant` does).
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
    ):
        require_x64()
        self.structure = structure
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
        if timing.mode == "continuous" and not hasattr(plant, "derivative"):
            raise ValueError(
                f"timing.mode = continuous needs a plant with a derivative; "
                f"{type(plant).__name__} steps itself (use timing.mode = sampled)"
            )
        self._layout = self._merge_layouts()
        self._signal_shapes: dict | None = None  # derived signal -> shape (signal_layout)
        self._carry_fn = None
        self._signals_fn = None
        self._chunk_fn: dict = {}  # logs per chunk -> compiled chunk

    def _merge_layouts(self) -> dict[str, tuple[int, ...]]:
        out: dict[str, tuple[int, ...]] = {}
        for part in (self.plant, self.sensors, self.controller):
            for k, shape in part.log_layout().items():
                if k in out:
                    raise ValueError(f"log entry {k!r} is declared by two parts")
                out[k] = tuple(shape)
        out["u"] = (self.n, 2)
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
    def _sampled_period(self, p: LoopParams, c: Carry, k, with_log: bool):
        T = self.timing.period
        t = k * T
        truth = self.plant.truth(p.plant, c.plant)
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if self.sensors.noisy else None
        sens, meas, slog = self.sensors.step(p.sensors, c.sensors, truth, c.analog, key)
        ctrl, u, clog = self.controller.step(p.controller, c.controller, meas, t)
        env = self.environment.step(c.env, t, truth.object_pose[:2])
        rate = self.sensors.analog(p.sensors)
        analog = None if rate is None else Analog(rate, c.analog)
        wrench = self.environment.wrench(env)
        ps, y, plog = self.plant.step(p.plant, c.plant, u, t, T, wrench, analog)
        health = self.divergence.step(
            c.health, k, self._watched(ps, ctrl, y, sens), self.plant.truth(p.plant, ps)
        )
        log = {**plog, **slog, **clog, "u": u} if with_log else None
        return Carry(ps, y, sens, ctrl, env, health), log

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
            return out.derivative, out.rate

        def sub(i, y):
            return RK4.step(f, t + i * h, y, h)

        ps1, cs1 = jax.lax.fori_loop(0, self.timing.substeps, sub, (c.plant, c.controller))
        u0, _, clog, _, tr0, w0, meas0 = self.continuous_control(
            p, t, c.plant, c.controller, wrench
        )
        ps1 = self.plant.with_outputs(ps1, tr0)
        health = self.divergence.step(
            c.health, k, self._watched(ps1, cs1, c.analog, c.sensors),
            self.plant.truth(p.plant, ps1),
        )  # fmt: skip
        new = c._replace(plant=ps1, controller=cs1, env=env, health=health)
        log = None
        if with_log:
            plog = self.plant.continuous_log(c.plant, tr0, w0)
            log = {**plog, **self.sensors.continuous_log(tr0, meas0), **clog, "u": u0}
        return new, log

    def _watched(self, ps, cs, y, ss):
        """The states the divergence check watches: what each part's optional
        ``watched(state)`` names (its own dynamics), else its whole state. Every leaf
        checked costs a kernel a period; quantities driven by others need no check."""

        def pick(part, st):
            f = getattr(part, "watched", None)
            return st if f is None else f(st)

        return (pick(self.plant, ps), pick(self.controller, cs), y, pick(self.sensors, ss))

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
        return Carry(ps, y, sens, ctrl, self.environment.init(), self.divergence.init())

    # -- the run in chunks -----------------------------------------------------------
    @property
    def n_logs(self) -> int:
        """Logged samples of the run (:attr:`Timing.n_logs`)."""
        return self.timing.n_logs

    def chunking(self, target: int = 10) -> tuple[int, int]:
        """``(n_chunks, logs_per_chunk)``: a divisor of the log count near ``target``
        chunks, so one compiled chunk serves the whole run (progress, bounded memory).

        Parameters
        ----------
        target : int
            Wanted number of chunks.

        Returns
        -------
        n_chunks, logs_per_chunk : int
            With ``n_chunks · logs_per_chunk = n_logs``; ``(1, n_logs)`` when no divisor
            up to ``4 target`` exists.
        """
        n = self.n_logs
        for d in sorted(range(1, min(n, 4 * target) + 1), key=lambda d: abs(d - target)):
            if n % d == 0:
                return d, n // d
        return 1, n

    def build(self, logs_per_chunk: int | None = None):
        """``(params, carry, j0) -> (carry, log rows)`` over ``logs_per_chunk`` samples.

        Not yet jitted (``jax.jit`` it, or ``jax.vmap`` it for a batch).

        Parameters
        ----------
        logs_per_chunk : int, optional
            Logged samples per call; default the whole run.

        Returns
        -------
        callable
            ``run(params, carry, j0) -> (carry, rows)``, ``j0`` the first sample's index
            and ``rows`` of shape ``(logs_per_chunk, width)`` (flat log rows: the parts'
            log, then the derived signals of :attr:`signal_layout`; :meth:`unpack`).
        """
        every = self.timing.log_every
        n = self.n_logs if logs_per_chunk is None else logs_per_chunk
        layout, signals = self._layout, self.signal_layout

        def sample(p, c, j):
            k0 = j * every
            c, log = self.step(p, c, k0, True)
            if every > 1:
                c = jax.lax.fori_loop(1, every, lambda i, cc: self.step(p, cc, k0 + i, False)[0], c)
            # the derived signals of the sample too: inside the loop's one kernel they cost
            # a fraction of a separate pass over the log (pvfc.runtime)
            sig = self._signals(p, self._signal_inputs(log))
            # one flat row per sample: one write per period instead of one per variable
            return c, jnp.concatenate(
                [jnp.ravel(log[k]) for k in layout] + [jnp.ravel(sig[k]) for k in signals]
            )

        def run(params, c0, j0):
            return jax.lax.scan(
                lambda c, j: sample(params, c, j), c0, j0 + jnp.arange(n), unroll=UNROLL
            )

        return run

    def unpack(self, rows: np.ndarray) -> dict:
        """Split flat log rows ``(K, width)`` back into named arrays.

        Parameters
        ----------
        rows : (K, width) ndarray
            Log rows of :meth:`build`.

        Returns
        -------
        dict of str to ndarray
            Log entry → ``(K, *shape)`` in the parts' merged layout, and the derived
            signals when the rows hold them.
        """
        out, i = {}, 0
        layout = dict(self._layout)
        if rows.shape[-1] > sum(int(np.prod(v)) for v in layout.values()):
            layout.update(self.signal_layout)  # rows of build(), not of a driver
        for name, shape in layout.items():
            n = int(np.prod(shape))
            out[name] = rows[:, i : i + n].reshape((rows.shape[0], *shape))
            i += n
        return out

    def run_chunks(
        self, compiled, params: LoopParams, c: Carry, on_chunk=None, out=None, target: int = 10
    ):
        """Run a compiled chunk of :meth:`build` over the whole run, from carry ``c``.

        Stops after the first chunk in which every run has diverged (one run, or every
        variant of a batch); the rows of the chunks not run are NaN, so sample indices
        stay aligned. ``on_chunk(i, carry)`` is called after chunk ``i``. Returns
        ``(final carry, rows)``, rows ``(…, samples, width)``.

        Parameters
        ----------
        compiled : callable
            A compiled (jitted, or vmapped and jitted) :meth:`build` over
            ``logs_per_chunk`` of :meth:`chunking`.
        params : LoopParams
            Parameter values (stacked for a batch).
        c : Carry
            The initial carry.
        on_chunk : callable, optional
            ``on_chunk(i, carry)`` after chunk ``i``.
        out : ndarray, optional
            Where the rows go, ``(samples, width)``, or for a batch ``(lanes, samples,
            width)`` with ``lanes`` at most the compiled lanes (the others, padding,
            are dropped). Each chunk's rows are copied there as they come, instead of
            being joined at the end: one copy of the log, into memory of the caller's
            choosing (a batch worker's shared file).
        target : int
            The :meth:`chunking` target the chunk was compiled for.

        Returns
        -------
        carry : Carry
        rows : ndarray
            ``out`` when given.
        """
        n_chunks, per = self.chunking(target)
        parts, ran = [], 0
        for i in range(n_chunks):
            c, rows = compiled(params, c, jnp.asarray(i * per))
            if out is None:
                parts.append(rows)
            else:
                r = np.asarray(rows)
                out[..., i * per : (i + 1) * per, :] = r[: out.shape[0]] if out.ndim == 3 else r
            ran = i + 1
            if on_chunk:
                on_chunk(i, c)
            if not np.any(np.asarray(c.health.alive)):
                break
        jax.block_until_ready(c)
        if out is not None:
            out[..., ran * per :, :] = np.nan
            return c, out
        rows = np.concatenate([np.asarray(p) for p in parts], axis=-2)
        if len(parts) < n_chunks:
            shape = list(rows.shape)
            shape[-2] = (n_chunks - len(parts)) * per
            rows = np.concatenate([rows, np.full(shape, np.nan)], axis=-2)
        return c, rows

    def finish(self, logs: dict, cK: Carry):
        """Truncate at divergence; ``(times, logs, status)``.

        Parameters
        ----------
        logs : dict of str to ndarray
            The unpacked log (:meth:`unpack`).
        cK : Carry
            The final carry (its ``health``).

        Returns
        -------
        times : (K,) ndarray
            Sample times (s), up to and including the first diverged period's sample.
        logs : dict of str to ndarray
            Truncated likewise.
        status : dict
            ``status``, ``diverged_at`` (s) and ``reason``.
        """
        k_dead = int(cK.health.k_dead)
        T = self.timing.period
        every = self.timing.log_every
        times = np.arange(self.n_logs) * every * T
        status = {"status": "ok", "diverged_at": None, "reason": None}
        if k_dead >= 0:
            keep = k_dead // every + 1
            logs = {k: v[:keep] for k, v in logs.items()}
            times = times[:keep]
            status = {
                "status": "diverged",
                "diverged_at": float((k_dead + 1) * T),
                "reason": REASONS[int(cK.health.why)],
            }
        return times, logs, status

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

    def derive(self, raw: dict, params: LoopParams | None = None) -> dict:
        """The public result variables (:mod:`pvfc.sim.variables`) from the raw log.

        ``params``: the run's parameter values (default: this loop's), so one loop (and
        one compilation) serves every variant of a batch.

        Parameters
        ----------
        raw : dict of str to ndarray
            The (truncated) log.
        params : LoopParams, optional
            The run's parameter values.

        Returns
        -------
        dict of str to ndarray
            Result variable name → array (time first).
        """
        if all(k in raw for k in self.signal_layout):  # computed in the loop (build)
            return variables.from_signals(dict(raw))
        p = self.params() if params is None else params
        inputs = self._signal_inputs(raw)
        K = raw["xo"].shape[0]
        if self._signals_fn is None:
            self._signals_fn = jax.jit(jax.vmap(self._signals, in_axes=(None, 0)))
        if K:
            # in blocks of DERIVE_BLOCK samples, the last padded: XLA compiles a
            # pointwise map differently for different lengths (its vector loop and its
            # remainder round differently, by an ulp), so one block length makes every
            # sample's value independent of the run's length and of how a streamed run
            # is chunked
            parts = []
            for s0 in range(0, K, DERIVE_BLOCK):
                n = min(DERIVE_BLOCK, K - s0)
                blk = {k: _pad_rows(v[s0 : s0 + n], DERIVE_BLOCK) for k, v in inputs.items()}
                out = self._signals_fn(p, blk)
                parts.append({k: np.asarray(v)[:n] for k, v in out.items()})
            derived = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
        else:
            shapes = jax.eval_shape(self._signals, p, jax.tree.map(lambda a: a[0], inputs))
            derived = {k: np.zeros((0, *s.shape)) for k, s in shapes.items()}
        signals = {**raw, **{k: np.asarray(v) for k, v in derived.items()}}
        return variables.from_signals(signals)

    def run(self, progress=None, sink=None) -> RunOutput:
        """Run to the end (or to divergence) in chunks of one compiled scan.

        ``progress(stage, done, total)`` is called with ``("compile", 0, 1)``, then
        ``("run", simulated_s, total_s)`` after every chunk.

        With a ``sink`` the log is not kept: each chunk's rows are turned into the result
        variables (:meth:`derive` is pointwise in time) and handed to the sink, so the
        memory does not grow with the duration. The sink's contract:

        * ``sink.write(start, data)``: samples ``start, start + 1, …`` of every result
          variable (``data``: name → array, time first), in order, chunk by chunk;
        * ``sink.truncate(n)``: keep the first ``n`` samples (a diverged run);
        * ``sink.data()``: the variables as a read-only mapping (name → array), what
          :attr:`RunOutput.data` then holds.

        :class:`pvfc.io.stream.ResultStream` writes them into a result file as they come.

        Parameters
        ----------
        progress : callable, optional
            ``progress(stage, done, total)``.
        sink : object, optional
            Where the log goes chunk by chunk (see above); ``None`` keeps it in memory.

        Returns
        -------
        RunOutput
        """
        if sink is not None:
            return self._run_streamed(progress, sink)
        donor = self._donor()
        _, per = self.chunking()
        params = self.params()
        c = donor.initial_carry(params, self.initial)
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        compiled = donor._compiled_chunk(per, params, c)
        t1 = _time.perf_counter()
        sample_s = self.timing.log_every * self.timing.period

        def on_chunk(i, c):
            jax.block_until_ready(c)
            progress("run", (i + 1) * per * sample_s, self.n_logs * sample_s)

        with on_xla_core():
            c, rows = self.run_chunks(compiled, params, c, on_chunk if progress else None)
        t2 = _time.perf_counter()
        times, logs, status = self.finish(self.unpack(rows), c)
        data = donor.derive(logs, params)
        return RunOutput(times, data, c, status, {"compile_s": t1 - t0, "run_s": t2 - t1})

    def _run_streamed(self, progress, sink) -> RunOutput:
        """:meth:`run` with the log handed to ``sink`` chunk by chunk."""
        donor = self._donor()
        # chunks of STREAM_CHUNK samples and one shorter last chunk (its own compiled
        # length): a chunk's rows and derived variables are all the log held at once
        per = min(self.n_logs, STREAM_CHUNK)
        n_full, rem = divmod(self.n_logs, per)
        params = self.params()
        c = donor.initial_carry(params, self.initial)
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        full = donor._compiled_chunk(per, params, c)
        plan = [(full, i * per, per) for i in range(n_full)]
        if rem:
            plan.append((donor._compiled_chunk(rem, params, c), n_full * per, rem))
        t1 = _time.perf_counter()
        sample_s = self.timing.log_every * self.timing.period
        for fn, start, n in plan:
            with on_xla_core():
                c, rows = fn(params, c, jnp.asarray(start))
            sink.write(start, donor.derive(self.unpack(np.asarray(rows)), params))
            del rows
            if progress:
                progress("run", (start + n) * sample_s, self.n_logs * sample_s)
            if not bool(np.asarray(c.health.alive)):
                break
        jax.block_until_ready(c)
        t2 = _time.perf_counter()
        times, _, status = self.finish({}, c)
        sink.truncate(len(times))
        return RunOutput(times, sink.data(), c, status, {"compile_s": t1 - t0, "run_s": t2 - t1})

    def _donor(self) -> ClosedLoop:
        """The loop of this structure compiled first in the process (or this one)."""
        if self.structure is None:
            return self
        donor = _SHARED.get(self.structure)
        if donor is None:
            donor = _SHARED.put(self.structure, self)
        return donor

    def _compiled_chunk(self, per: int, params: LoopParams, c: Carry):
        """The chunk of :meth:`build` over ``per`` samples, compiled once per loop; a
        loop with a ``structure`` loads it from :mod:`pvfc.sim.aot` when another process
        compiled it before (no tracing, no lowering) and stores it there otherwise."""
        if per not in self._chunk_fn:
            start = jnp.asarray(0)
            self._chunk_fn[per] = aot.compiled_chunk(
                self.structure,
                per,
                (params, c, start),
                lambda: jax.jit(self.build(per)).lower(params, c, start),
            )
        return self._chunk_fn[per]
