"""Driving a plant that steps itself (an external engine such as MuJoCo) period by period.

Two drivers: :class:`Driver` steps the engine from Python between one compiled call per
period (described below); :class:`CompiledDriver` runs the same period map inside one
XLA program, the engine's period an FFI call, with the same bits and about a quarter of
the time (:func:`make_driver` picks it where the call is available).

:class:`pvfc.sim.loop.ClosedLoop` composes a traceable plant with the sensors and the
controller into one scanned function. A plant that cannot be traced (MuJoCo) is driven
from Python instead; everything else is the loop's own: its sensors, controller,
environment, divergence check, log layout, :meth:`~pvfc.sim.loop.ClosedLoop.finish`
and :meth:`~pvfc.sim.loop.ClosedLoop.derive`, so the run returns the same
:class:`~pvfc.sim.loop.RunOutput` (same variables, metrics, figures, divergence
status). Per control period ``k``:

1. one compiled call: the plant absorbs the engine's records of period ``k − 1`` (the
   analog sensor filters integrated over its substeps, the castor, the work) and gives
   the truth at ``t_k``; the divergence check of period ``k − 1``; the sensors sample,
   the controller computes ``u_k``; the environment's wrench at ``t_k``; the log of
   period ``k``, and the entries of period ``k − 1``'s log that the plant knows only
   after stepping (the joint force at ``t_{k−1}`` under ``u_{k−1}``: the minimal
   plant's ``lam``), which fill that period's row;
2. the plant advances the period in Python with ``u_k`` and the wrench held.

A plant that steps itself is a :class:`pvfc.parts.SteppingPlant` (checked when the
driver is built): besides ``n``, ``params()``, ``log_layout()`` and
``signals(params, row)`` of :class:`pvfc.parts.Plant`, ``late_entries`` (log names filled
from the next period), ``substeps``, ``reason``, and ``reset(initial) -> obs``,
``advance(u, wrench, out)`` (Python, see :class:`pvfc.plants.mujoco.MujocoPlant`),
``start(params, initial, obs)``, ``absorb(params, state, obs, rec, h, analog)``,
``truth(params, state)``, ``hold(params, state, u, wrench)`` and ``log(params, state)``
(traced), and its FFI call's ``ffi_target()``, ``ffi_unavailable()``, ``ffi_handle()``,
``ffi_attrs(wrench)``. The period's sample is the loop's own
:meth:`~pvfc.sim.loop.ClosedLoop.sense_and_control`.

**Why the arrays are cut into pieces of 64 numbers.** XLA:CPU runs a program's kernels
one after the other only when every buffer they touch is at most 512 bytes; otherwise
it schedules them on its thread pool, which for a period's ~125 small kernels cost
~100 µs of hand-offs per call here, ten times the arithmetic. So the parameters, the
carry and the engine's rows travel as tuples of float64 arrays of at most 64 values
(:class:`Packer`, :class:`RowView`), and no leaf is larger.

Same seed, same bits: the engine is deterministic and the noise keys are those of the
loop (``fold_in(PRNGKey(seed), k)``).
"""

from __future__ import annotations

import gc
import time as _time
import warnings as _warnings

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.parts import Analog, SteppingPlant
from pvfc.runtime import Cache, on_xla_core
from pvfc.sim.loop import Carry, ClosedLoop, RunOutput

#: the most float64 values in one array of the compiled period (512 bytes: XLA:CPU's
#: threshold for running kernels sequentially)
PIECE = 64


def steps_itself(plant) -> bool:
    """True for a plant that the :class:`Driver` must run (a
    :class:`~pvfc.parts.SteppingPlant`).

    Parameters
    ----------
    plant
        Any loop part.
    """
    return isinstance(plant, SteppingPlant)


class Packer:
    """A pytree as a tuple of float64 arrays of at most ``size`` values, and back.

    Leaves are laid end to end and cut at multiples of ``size``; integer and boolean
    leaves are exact in float64 (integers below 2⁵³).

    Parameters
    ----------
    example
        A pytree with the structure, shapes and dtypes to pack.
    size
        The largest piece.
    """

    def __init__(self, example, size: int = PIECE):
        leaves, self.treedef = jax.tree.flatten(example)
        self.meta = [(tuple(jnp.shape(x)), jnp.result_type(x)) for x in leaves]
        self.size = size
        self.total = int(sum(int(np.prod(s)) for s, _ in self.meta))
        big = [s for s, _ in self.meta if int(np.prod(s)) > size]
        if big:
            raise ValueError(f"leaves larger than {size} values: {big}")

    @property
    def n_pieces(self) -> int:
        """How many arrays :meth:`pack` returns."""
        return -(-self.total // self.size)

    def pack(self, tree) -> tuple:
        """The pieces of ``tree``.

        Parameters
        ----------
        tree
            A pytree of the example's structure (traced or concrete).
        """
        flat = [jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(tree)]
        pieces, cur, room = [], [], self.size
        for x in flat:
            i = 0
            while i < x.shape[0]:
                take = min(room, x.shape[0] - i)
                cur.append(x[i : i + take])
                i += take
                room -= take
                if room == 0:
                    pieces.append(jnp.concatenate(cur))
                    cur, room = [], self.size
        if cur:
            pieces.append(jnp.concatenate(cur))
        return tuple(pieces)

    def unpack(self, pieces):
        """The pytree of ``pieces``.

        Parameters
        ----------
        pieces
            A sequence of :attr:`n_pieces` arrays from :meth:`pack`.
        """
        leaves, p, off = [], 0, 0
        for shape, dtype in self.meta:
            n, parts = int(np.prod(shape)), []
            while n:
                take = min(n, self.size - off)
                parts.append(pieces[p][off : off + take])
                n -= take
                off += take
                if off == self.size:
                    p, off = p + 1, 0
            x = parts[0] if len(parts) == 1 else jnp.concatenate(parts)
            leaves.append(x.reshape(shape).astype(dtype))
        return jax.tree.unflatten(self.treedef, leaves)


class RowView:
    """One row of the engine's flat input, seen through pieces of :data:`PIECE` values.

    ``view[idx]`` with a static integer array ``idx`` gathers those entries of the row
    (shape ``idx.shape``) from the pieces with small slices only.

    Parameters
    ----------
    pieces
        The pieces of the flat input (traced arrays of :data:`PIECE` values, the last
        maybe shorter).
    start
        Where the row begins in the flat input.
    """

    def __init__(self, pieces, start: int):
        self.pieces = pieces
        self.start = start

    def __getitem__(self, idx):
        idx = np.asarray(idx)
        g = (self.start + idx.reshape(-1)).tolist()
        parts, i = [], 0
        while i < len(g):
            j = i
            while j + 1 < len(g) and g[j + 1] == g[j] + 1 and g[j + 1] % PIECE != 0:
                j += 1
            p, o = divmod(g[i], PIECE)
            parts.append(self.pieces[p][o : o + j - i + 1])
            i = j + 1
        if not parts:
            return jnp.zeros(idx.shape)
        out = parts[0] if len(parts) == 1 else jnp.concatenate(parts)
        return out.reshape(idx.shape)


class Driver:
    """Runs a :class:`~pvfc.sim.loop.ClosedLoop` whose plant steps itself.

    Parameters
    ----------
    loop
        The closed loop (its plant has ``steps_itself = True``). Its parameters
        (:meth:`~pvfc.sim.loop.ClosedLoop.params`) are arguments of the compiled
        period map, as in the loop; the engine's own model is fixed when the plant is
        built.
    """

    def __init__(self, loop: ClosedLoop):
        if not steps_itself(loop.plant):
            raise TypeError(f"{type(loop.plant).__name__} does not step itself; use ClosedLoop.run")
        if loop.timing.mode != "sampled":
            raise ValueError("a plant that steps itself needs timing.mode = sampled")
        self.loop = loop
        self.plant = loop.plant
        self._names = list(loop.layout)
        self.width = int(sum(int(np.prod(s)) for s in loop.layout.values()))
        #: the raw log of the last run (every logged signal, diagnostics included)
        self.raw: dict | None = None
        self._compiled = None

    # -- the compiled period map ----------------------------------------------------------
    def period(self, p, c: Carry, obs, rec, k, h):
        """One control period ``k`` (see the module docstring).

        Parameters
        ----------
        p
            The :class:`~pvfc.sim.loop.LoopParams`.
        c
            The :class:`~pvfc.sim.loop.Carry` at the start of period ``k − 1`` (the
            plant's state holding that period's torques).
        obs, rec
            The engine's observation at ``t_k`` and its records of period ``k − 1`` (a
            sequence of ``substeps`` rows), each indexable like a ``sensordata`` row.
        k
            The period's index.
        h
            The engine's substep (s); 0 at ``k = 0`` (no period before).

        Returns
        -------
        (Carry, dict, dict, tuple)
            The carry at ``t_k``, this period's log (its late entries not yet known),
            the late entries of period ``k − 1``, and ``(u, wrench, alive)`` for the
            engine.
        """
        loop, plant = self.loop, self.plant
        t = k * loop.timing.period
        rate = loop.sensors.analog(p.sensors)
        analog = None if rate is None else Analog(rate, c.analog)
        ps, y, late = plant.absorb(p.plant, c.plant, obs, rec, h, analog)
        truth = plant.truth(p.plant, ps)
        checked = loop.divergence.step(c.health, k - 1, (ps, c.controller, y, c.sensors), truth)
        first = k == 0
        health = jax.tree.map(lambda a, b: jnp.where(first, a, b), c.health, checked)
        d = loop.sense_and_control(p, c, truth, y, k)
        w = jnp.zeros(3)
        if d.wrench is not None:
            w = d.wrench.fn(t, truth.object_pose[:2], truth.object_twist, d.wrench.state)
        ps = plant.hold(p.plant, ps, d.u, w)
        log = {**plant.log(p.plant, ps), **d.log}
        log = {name: jnp.asarray(log[name]) for name in self._names}
        out = (d.u, w, health.alive.astype(jnp.float64))
        return Carry(ps, y, d.sensors, d.controller, d.env, health), log, late, out

    def _initial(self, p, initial, obs):
        loop = self.loop
        ps = self.plant.start(p.plant, initial.plant, obs)
        truth = self.plant.truth(p.plant, ps)
        sens, y = loop.sensors.init(p.sensors, truth)
        ctrl = loop.controller.init(p.controller, initial.twist)
        return Carry(ps, y, sens, ctrl, loop.environment.init(), loop.divergence.init())

    def compile(self, obs0: np.ndarray, params=None):
        """The compiled period map on small arrays, and the packed start of a run.

        The compiled functions are kept: later runs of this driver (other parameter
        values, another seed) reuse them.

        Parameters
        ----------
        obs0
            The engine's observation at ``t = 0`` (the plant's ``reset``).
        params
            The :class:`~pvfc.sim.loop.LoopParams` (default: the loop's).

        Returns
        -------
        (step, params, carry, packers)
            ``step(params, carry, pieces) -> (carry, out)`` on tuples of small arrays:
            the packed parameters, the packed :class:`~pvfc.sim.loop.Carry`, and the
            pieces of the engine's flat input (``substeps`` record rows and the
            observation, then ``(k, h)``); ``out`` packs ``(u, wrench, alive)``, the log
            of period ``k`` in the loop's layout order (late entries zero) and the late
            entries of period ``k − 1``. ``packers``: the carry's and the output's
            :class:`Packer`, and the compiled unpacking of the carry.
        """
        p = self.loop.params() if params is None else params
        S, n_obs = self.plant.substeps, obs0.shape[0]
        n_in = (S + 1) * n_obs + 2
        inp = np.zeros(n_in)
        inp[S * n_obs : S * n_obs + n_obs] = obs0
        views = tuple(inp[i : i + PIECE] for i in range(0, n_in, PIECE))
        if self._compiled is None or self._compiled[0] != n_obs:
            self._compiled = (n_obs, *self._build(p, views, S, n_obs))
        _, jitted, pack_params, start, packers = self._compiled
        fp = pack_params(p)
        fc = start(p, views)
        # the first calls compile (the step, and the carry's unpacking at the end)
        jax.block_until_ready((jitted(fp, fc, views), packers[2](fc)))
        return jitted, fp, fc, packers

    def _build(self, p, views, S: int, n_obs: int):
        n_in = (S + 1) * n_obs + 2

        def initial(p, pieces):
            return self._initial(p, self.loop.initial, RowView(pieces, S * n_obs))

        pp = Packer(p)
        cp = Packer(jax.eval_shape(initial, p, views))
        shapes = self.loop.layout
        late = self.plant.late_entries
        op = Packer(
            (jnp.zeros((self.plant.n, 2)), jnp.zeros(3), jnp.zeros(()),
             [jnp.zeros(shapes[name]) for name in self._names],
             [jnp.zeros(shapes[name]) for name in late])
        )  # fmt: skip

        def step(fp, fc, pieces):
            params = pp.unpack(fp)
            c = cp.unpack(fc)
            rec = [RowView(pieces, j * n_obs) for j in range(S)]
            obs = RowView(pieces, S * n_obs)
            kh = RowView(pieces, n_in - 2)
            k = kh[np.array(0)].astype(jnp.int64)
            c, log, done, (u, w, alive) = self.period(params, c, obs, rec, k, kh[np.array(1)])
            out = op.pack(
                (u, w, alive, [log[name] for name in self._names], [done[n] for n in late])
            )
            return cp.pack(c), out

        # a jitted function's own dispatch (C++) costs far less per call than calling a
        # lowered-and-compiled ``Compiled`` object (a Python path, ~100 µs more here)
        start = jax.jit(lambda p, pieces: cp.pack(initial(p, pieces)))
        unpack = jax.jit(cp.unpack)
        return jax.jit(step), jax.jit(pp.pack), start, (cp, op, unpack)

    def _late_slots(self, start: int) -> list:
        """``((row from, row to), (out from, out to))`` of each late entry."""
        offsets = np.cumsum([0, *(int(np.prod(self.loop.layout[n])) for n in self._names)])
        where = {n: (int(offsets[i]), int(offsets[i + 1])) for i, n in enumerate(self._names)}
        slots, j = [], start
        for name in self.plant.late_entries:
            i0, i1 = where[name]
            slots.append(((i0, i1), (j, j + i1 - i0)))
            j += i1 - i0
        return slots

    # -- the run -----------------------------------------------------------------------
    def run(self, progress=None, params=None) -> RunOutput:
        """Run to the end (or to divergence): the same :class:`RunOutput` as
        :meth:`ClosedLoop.run`.

        Parameters
        ----------
        progress
            Optional ``progress(stage, done, total)``, called with ``("compile", 0, 1)``,
            then ``("run", simulated_s, total_s)`` about every tenth of the run.
        params
            The :class:`~pvfc.sim.loop.LoopParams` of this run (default: the loop's);
            the same structure reuses the compiled period map.
        """
        loop, plant = self.loop, self.plant
        p = loop.params() if params is None else params
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        obs = plant.reset(loop.initial.plant)
        step, fp, fc, (_, _, unpack) = self.compile(obs, p)
        S, n_obs = plant.substeps, obs.shape[0]
        n_in = (S + 1) * n_obs + 2
        inp = np.zeros(n_in)
        buf = inp[:-2].reshape(S + 1, n_obs)  # the engine writes its records here
        buf[S] = obs
        views = tuple(inp[i : i + PIECE] for i in range(0, n_in, PIECE))
        t1 = _time.perf_counter()
        # the loop allocates a few small objects per period and frees them at once; the
        # cycle collector's passes over the process's objects are pure overhead here
        gc_was = gc.isenabled()
        gc.disable()
        # MuJoCo (this thread) and the compiled call (XLA's worker) take turns every
        # period: on the worker's core they share its caches and the hand-off stays on
        # one core (measured: 160 µs a period against 255 µs unpinned, 390 µs apart)
        try:
            with on_xla_core():
                fc, rows = self._periods(step, fp, fc, views, inp, buf, progress)
        finally:
            if gc_was:
                gc.enable()
        c = unpack(fc)
        jax.block_until_ready(c)
        t2 = _time.perf_counter()
        return self._output(rows, c, p, {"compile_s": t1 - t0, "run_s": t2 - t1})

    def _periods(self, step, fp, fc, views, inp, buf, progress):
        """Every period of :meth:`run`: the compiled call, then the engine in Python;
        ``(packed final carry, raw log rows)``."""
        plant, timing = self.plant, self.loop.timing
        every = timing.log_every
        K = timing.n_logs * every
        T = timing.period
        h = T / plant.substeps
        N2 = 2 * plant.n
        env = bool(self.loop.environment)
        late_slots = self._late_slots(N2 + 4 + self.width)
        rows = np.full((timing.n_logs, self.width), np.nan)
        report = max(1, K // 10)
        for k in range(K + 1):
            inp[-2] = k
            fc, out = step(fp, fc, views)
            out = np.concatenate([np.asarray(o) for o in out])
            if k % every == 0 and k < K:
                rows[k // every] = out[N2 + 4 : N2 + 4 + self.width]
            if k >= 1 and (k - 1) % every == 0:  # the late entries of period k − 1
                row = rows[(k - 1) // every]
                for (i0, i1), (j0, j1) in late_slots:
                    row[i0:i1] = out[j0:j1]
            if out[N2 + 3] < 0.5 or k == K:
                break  # diverged in period k − 1 (or the run is complete)
            plant.advance(out[:N2], out[N2 : N2 + 3] if env else None, out=buf)
            inp[-1] = h
            if progress and (k + 1) % report == 0:
                progress("run", (k + 1) * T, K * T)
        return fc, rows

    def _output(self, rows: np.ndarray, c: Carry, p, timings: dict) -> RunOutput:
        """The :class:`RunOutput` of the raw log ``rows`` and the final carry ``c``."""
        loop, plant = self.loop, self.plant
        logs = loop.unpack(rows)
        self.raw = logs
        times, logs, status = loop.finish(logs, c)
        if status["status"] == "diverged" and plant.reason:
            status["reason"] = f"{status['reason']} ({plant.reason})"
        return RunOutput(times, loop.derive(logs, p), c, status, timings)


def _pieces(flat) -> tuple:
    """``flat`` cut into :data:`PIECE`-value slices (for :class:`RowView`)."""
    return tuple(flat[i : i + PIECE] for i in range(0, flat.shape[0], PIECE))


class CompiledDriver(Driver):
    """A :class:`Driver` whose whole run is one XLA program (MuJoCo inside it).

    The same period map as :class:`Driver` (:meth:`Driver.period`), scanned by XLA; the
    engine's period is an FFI call (:mod:`pvfc.plants.native`: the steps of
    ``MujocoPlant.advance`` in C++ on the plant's own ``MjData``), declared with side
    effects so XLA neither drops nor reorders it. The run is cut into about ten calls of
    one compiled chunk, for the progress report and to stop after divergence. The
    results are :class:`Driver`'s bit for bit (tested).

    Parameters
    ----------
    loop
        As for :class:`Driver`; the plant must provide ``ffi_target()`` (the name of
        its registered FFI call, or ``None`` where it cannot be built),
        ``ffi_handle()`` (the call's first argument) and ``ffi_attrs(wrench)``
        (:class:`pvfc.plants.mujoco.MujocoPlant` does).
    """

    #: the number of compiled calls a run is cut into (progress, early stop)
    CHUNKS = 10

    def __init__(self, loop: ClosedLoop):
        super().__init__(loop)
        target = self.plant.ffi_target()
        if target is None:
            raise RuntimeError(
                f"{type(self.plant).__name__} has no compiled period call here: "
                f"{self.plant.ffi_unavailable() or 'not provided'}"
            )
        self._target = target
        self._start = jax.jit(lambda p, b: self._initial(p, loop.initial, RowView(_pieces(b), 0)))
        #: the compiled chunk of each length
        self._runs: dict = {}

    def _period_step(self, p, handle, state, k):
        """One period: the period map, then the engine (only while the run is live)."""
        plant, timing = self.plant, self.loop.timing
        S = plant.substeps
        c, buf, done = state
        pieces = _pieces(buf.reshape(-1))
        n_obs = buf.shape[1]
        rec = [RowView(pieces, j * n_obs) for j in range(S)]
        obs = RowView(pieces, S * n_obs)
        h = jnp.where(k == 0, 0.0, timing.period / S)
        c2, log, late, (u, w, alive) = self.period(p, c, obs, rec, k, h)
        K = timing.n_logs * timing.log_every
        live = jnp.logical_and(jnp.logical_not(done), k <= K)
        stop = jnp.logical_or(alive < 0.5, k == K)
        done2 = jnp.logical_or(done, jnp.logical_and(live, stop))
        go = jnp.logical_and(live, jnp.logical_not(done2))
        clock = jnp.stack([jnp.asarray(k, jnp.float64), go.astype(jnp.float64)])
        new = jax.ffi.ffi_call(
            self._target, jax.ShapeDtypeStruct(buf.shape, jnp.float64), has_side_effect=True
        )(handle, jnp.ravel(u), w, clock, **plant.ffi_attrs(bool(self.loop.environment)))
        buf2 = jnp.where(go, new, buf)
        c = jax.tree.map(lambda a, b: jnp.where(live, a, b), c2, c)
        row = jnp.concatenate([jnp.ravel(log[name]) for name in self._names])
        lrow = jnp.concatenate([jnp.ravel(late[name]) for name in plant.late_entries])
        return (c, buf2, done2), row, lrow, live

    def _chunk(self, length: int):
        every = self.loop.timing.log_every

        def run(p, handle, state, j0):
            def sample(st, j):
                k0 = j * every
                st, row, lrow, live = self._period_step(p, handle, st, k0)
                if every > 1:  # row j's late entries come from its second period
                    st, _, lrow, live = self._period_step(p, handle, st, k0 + 1)
                    st = jax.lax.fori_loop(
                        2, every, lambda i, s: self._period_step(p, handle, s, k0 + i)[0], st
                    )
                return st, (row, lrow, live)

            return jax.lax.scan(sample, state, j0 + jnp.arange(length))

        return jax.jit(run)

    def run(self, progress=None, params=None) -> RunOutput:
        """As :meth:`Driver.run`, with the periods run by XLA.

        Parameters
        ----------
        progress, params
            As for :meth:`Driver.run`.
        """
        loop, plant = self.loop, self.plant
        p = loop.params() if params is None else params
        timing = loop.timing
        every, n_logs = timing.log_every, timing.n_logs
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        obs = plant.reset(loop.initial.plant)
        S, n_obs = plant.substeps, obs.shape[0]
        buf = np.zeros((S + 1, n_obs))
        buf[S] = obs
        samples = n_logs + 1  # the last one runs period K alone (its late entries, the carry)
        length = -(-samples // self.CHUNKS)
        handle = plant.ffi_handle()
        state = (self._start(p, jnp.asarray(obs)), jnp.asarray(buf), jnp.asarray(False))
        if length not in self._runs:
            self._runs[length] = (
                self._chunk(length).lower(p, handle, state, jnp.asarray(0)).compile()
            )
        chunk = self._runs[length]
        jax.block_until_ready(state)
        t1 = _time.perf_counter()
        rows, lrows, lives = [], [], []
        total = n_logs * every * timing.period
        for j0 in range(0, samples, length):
            state, (r, lr, lv) = chunk(p, handle, state, jnp.asarray(j0))
            rows.append(np.asarray(r))
            lrows.append(np.asarray(lr))
            lives.append(np.asarray(lv))
            if progress:
                progress("run", min(j0 + length, n_logs) * every * timing.period, total)
            if bool(state[2]):
                break
        c = state[0]
        jax.block_until_ready(c)
        t2 = _time.perf_counter()
        full = self._rows(np.concatenate(rows), np.concatenate(lrows), np.concatenate(lives))
        plant.check_stability()
        return self._output(full, c, p, {"compile_s": t1 - t0, "run_s": t2 - t1})

    def _rows(self, rows, lrows, lives) -> np.ndarray:
        """The raw log of the chunks' sample rows, late rows and liveness flags."""
        timing = self.loop.timing
        every, n_logs = timing.log_every, timing.n_logs
        full = np.full((n_logs, self.width), np.nan)
        m = min(n_logs, rows.shape[0])
        ok = lives[:m]
        full[:m][ok] = rows[:m][ok]
        # the late entries of row j: from sample j (its second period) when every > 1,
        # else from sample j + 1 (the next period)
        src = 0 if every > 1 else 1
        lr, lv = lrows[src : src + n_logs], lives[src : src + n_logs]
        for (i0, i1), (j0, j1) in self._late_slots(0):
            cols = full[: lr.shape[0], i0:i1]
            cols[lv] = lr[lv, j0:j1]
            full[: lr.shape[0], i0:i1] = cols
        return full


#: the reasons a warning already gave for falling back to the Python driver
_FALLBACK_SAID = Cache(16)


def make_driver(loop: ClosedLoop) -> Driver:
    """The driver of a loop whose plant steps itself: :class:`CompiledDriver` where the
    plant's compiled period call is available, else :class:`Driver` (the same results,
    slower; a warning says why, once per process).

    Parameters
    ----------
    loop
        The closed loop (its plant steps itself).
    """
    plant = loop.plant
    if not steps_itself(plant):
        raise TypeError(f"{type(plant).__name__} does not step itself; use ClosedLoop.run")
    if plant.ffi_target() is not None:
        return CompiledDriver(loop)
    why = plant.ffi_unavailable()
    if why and why not in _FALLBACK_SAID:
        _FALLBACK_SAID[why] = True
        _warnings.warn(
            f"{type(plant).__name__}: running the engine from Python each period (about 4x "
            f"slower; the results are the same): {why}",
            RuntimeWarning,
            stacklevel=2,
        )
    return Driver(loop)
