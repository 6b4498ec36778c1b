"""Driving a plant that steps itself (an external engine such as MuJoCo) period by period.

:class:`pvfc.sim.loop.ClosedLoop` composes a traceable plant with the sensors and the
controller into one scanned function. A plant that cannot be traced (MuJoCo) is driven
from Python instead; everything else is the loop's own: its sensors, controller,
environment, divergence check, log layout, :meth:`~pvfc.sim.loop.ClosedLoop.finish`
and :meth:`~pvfc.sim.loop.ClosedLoop.derive`, so the run returns the same
:class:`~pvfc.sim.loop.RunOutput` (same variables, metrics, figures, divergence
status). Per control period ``k``:

1. one compiled call ``period(params, carry, pending, obs_k, rec_{k−1}, k, h)``: the
   plant absorbs MuJoCo's records of period ``k − 1`` (the analog sensor filters
   integrated over its substeps, the castor, the work), gives the truth at ``t_k``;
   the divergence check of period ``k − 1``; the sensors sample, the controller
   computes ``u_k``; the environment's wrench at ``t_k``; the row of period ``k − 1`` is
   completed with the entries the plant knows only after stepping (the joint force at
   ``t_{k−1}`` under ``u_{k−1}``, the minimal plant's ``lam`` convention);
2. the plant advances the period in Python with ``u_k`` and the wrench held.

A plant that steps itself provides, besides ``n``, ``params()``, ``log_layout()`` and
``signals(params, row)`` of :class:`pvfc.parts.Plant`: ``steps_itself = True``,
``late_entries`` (log names filled from the next period), ``substeps``, and
``reset(initial) -> obs``, ``advance(u, wrench) -> (obs, rec)`` (Python),
``start(params, initial, obs)``, ``absorb(params, state, obs, rec, h, analog)``,
``truth(params, state)``, ``hold(params, state, u, wrench)``, ``log(params, state)``
(traced); see :class:`pvfc.plants.mujoco.MujocoPlant`.

Same seed, same bits: the engine is deterministic and the noise keys are those of the
loop (``fold_in(PRNGKey(seed), k)``).
"""

from __future__ import annotations

import time as _time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pvfc.parts import Analog
from pvfc.sim.loop import Carry, ClosedLoop, RunOutput


def steps_itself(plant) -> bool:
    """True for a plant that the :class:`Driver` must run (``plant.steps_itself``)."""
    return bool(getattr(plant, "steps_itself", False))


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
        self._names = list(loop._layout)
        self._sizes = [int(np.prod(loop._layout[k])) for k in self._names]
        self._offsets = np.cumsum([0, *self._sizes])
        self._late = {
            k: (int(self._offsets[i]), int(self._offsets[i + 1]))
            for i, k in enumerate(self._names)
            if k in self.plant.late_entries
        }
        self.width = int(self._offsets[-1])
        self._fn = None
        #: the raw log of the last run (every logged signal, diagnostics included)
        self.raw: dict | None = None

    # -- the compiled period map ----------------------------------------------------------
    def _row(self, log: dict) -> jax.Array:
        return jnp.concatenate([jnp.ravel(log[k]) for k in self._names])

    def period(self, p, c: Carry, pending, obs, rec, k, h):
        """One control period ``k`` (see the module docstring).

        Parameters
        ----------
        p
            The :class:`~pvfc.sim.loop.LoopParams`.
        c
            The :class:`~pvfc.sim.loop.Carry` at the start of period ``k − 1`` (the
            plant's state holding that period's torques).
        pending
            The flat log row of period ``k − 1`` without its late entries.
        obs, rec
            The engine's observation at ``t_k`` and its records of period ``k − 1``.
        k
            The period's index.
        h
            The engine's substep (s); 0 at ``k = 0`` (no period before).

        Returns
        -------
        (Carry, pending, row, out)
            The carry at ``t_k``, this period's pending row, the complete row of period
            ``k − 1``, and ``out = (u (2N), wrench (3), alive)`` for the engine.
        """
        loop, plant = self.loop, self.plant
        T = loop.timing.period
        t = k * T
        rate = loop.sensors.analog
        analog = None if rate is None else Analog(rate, c.analog)
        ps, y, late = plant.absorb(p.plant, c.plant, obs, rec, h, analog)
        truth = plant.truth(p.plant, ps)
        checked = loop.divergence.step(c.health, k - 1, (ps, c.controller, y, c.sensors), truth)
        first = k == 0
        health = jax.tree.map(lambda a, b: jnp.where(first, a, b), c.health, checked)
        row = pending
        for name, (i0, i1) in self._late.items():
            row = row.at[i0:i1].set(jnp.ravel(late[name]))
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if loop.sensors.noisy else None
        sens, meas, slog = loop.sensors.step(p.sensors, c.sensors, truth, y, key)
        ctrl, u, clog = loop.controller.step(p.controller, c.controller, meas, t)
        env = loop.environment.step(c.env, t, truth.object_pose[:2])
        wrench = loop.environment.wrench(env)
        w = None
        if wrench is not None:
            w = wrench.fn(t, truth.object_pose[:2], truth.object_twist, wrench.state)
        ps = plant.hold(p.plant, ps, u, w)
        log = {**plant.log(p.plant, ps), **slog, **clog, "u": u}
        out = jnp.concatenate(
            [jnp.ravel(u), jnp.zeros(3) if w is None else w, health.alive.astype(float)[None]]
        )
        return Carry(ps, y, sens, ctrl, env, health), self._row(log), row, out

    def _initial(self, p, initial, obs):
        loop = self.loop
        ps = self.plant.start(p.plant, initial.plant, obs)
        truth = self.plant.truth(p.plant, ps)
        sens, y = loop.sensors.init(p.sensors, truth)
        ctrl = loop.controller.init(p.controller, initial.twist)
        c = Carry(ps, y, sens, ctrl, loop.environment.init(), loop.divergence.init())
        return c, jnp.zeros(self.width)

    def compile(self, obs0: np.ndarray):
        """The compiled period map on flat arrays, and the flat initial carry.

        A call's cost is dominated by its argument count (about 4.5 µs per array in
        and out on this project's machine, against ~10 µs of arithmetic per period), so
        the parameters, the carry (with the pending row) and the engine's input each
        travel as one flat float64 array (``jax.flatten_util.ravel_pytree``; integer
        and boolean leaves are exact in float64) and the outputs as one.

        Returns
        -------
        (step, flat_params, flat_carry, unravel_carry)
            ``step(flat_params, flat_carry, inp) -> (flat_carry, out)`` with ``inp`` the
            engine's records and observation (S + 1 rows of ``sensordata``) followed by
            ``(k, h)``, and ``out = (u (2N), wrench (3), alive, row of period k − 1)``.
        """
        p = self.loop.params()
        c0 = jax.jit(self._initial)(p, self.loop.initial, obs0)
        fp, unravel_p = ravel_pytree(p)
        fc, unravel_c = ravel_pytree(c0)
        S, n_obs = self.plant.substeps, obs0.shape[0]

        def step(fp, fc, inp):
            p = unravel_p(fp)
            c, pending = unravel_c(fc)
            buf = inp[:-2].reshape(S + 1, n_obs)
            k = inp[-2].astype(jnp.int64)
            c, pending, row, out = self.period(p, c, pending, buf[S], buf[:S], k, inp[-1])
            return ravel_pytree((c, pending))[0], jnp.concatenate([out, row])

        inp = np.zeros((S + 1) * n_obs + 2)
        compiled = jax.jit(step).lower(fp, fc, inp).compile()
        return compiled, fp, fc, unravel_c

    # -- the run -----------------------------------------------------------------------
    def run(self, progress=None) -> RunOutput:
        """Run to the end (or to divergence): the same :class:`RunOutput` as
        :meth:`ClosedLoop.run`.

        ``progress(stage, done, total)`` is called with ``("compile", 0, 1)``, then
        ``("run", simulated_s, total_s)`` about every tenth of the run.
        """
        loop, plant = self.loop, self.plant
        timing = loop.timing
        every = timing.log_every
        n_logs = timing.n_logs
        K = n_logs * every
        T = timing.period
        h = T / plant.substeps
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        obs = plant.reset(loop.initial.plant)
        step, fp, fc, unravel_c = self.compile(obs)
        t1 = _time.perf_counter()
        S, n_obs = plant.substeps, obs.shape[0]
        inp = np.zeros((S + 1) * n_obs + 2)
        buf = inp[:-2].reshape(S + 1, n_obs)  # the engine writes its records here
        buf[S] = obs
        N2 = 2 * plant.n
        rows = np.full((n_logs, self.width), np.nan)
        report = max(1, K // 10)
        for k in range(K + 1):
            inp[-2] = k
            fc, out = step(fp, fc, inp)
            out = np.asarray(out)
            if k >= 1 and (k - 1) % every == 0:
                rows[(k - 1) // every] = out[N2 + 4 :]
            if out[N2 + 3] < 0.5 or k == K:
                break  # diverged in period k − 1 (or the run is complete)
            plant.advance(out[:N2], out[N2 : N2 + 3] if loop.environment else None, out=buf)
            inp[-1] = h
            if progress and (k + 1) % report == 0:
                progress("run", (k + 1) * T, K * T)
        c, _ = unravel_c(fc)
        jax.block_until_ready(c)
        t2 = _time.perf_counter()
        logs = loop.unpack(rows)
        self.raw = logs
        times, logs, status = loop.finish(logs, c)
        if status["status"] == "diverged" and getattr(plant, "reason", None):
            status["reason"] = f"{status['reason']} ({plant.reason})"
        data = loop.derive(logs)
        return RunOutput(times, data, c, status, {"compile_s": t1 - t0, "run_s": t2 - t1})
