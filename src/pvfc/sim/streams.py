"""The closed loop's rows turned into result variables, kept or streamed to a sink.

:class:`Streams` is the part of :class:`pvfc.sim.loop.ClosedLoop` that reads the rows of
the compiled chunks (:mod:`pvfc.sim.compiled`): the truncation at divergence
(:meth:`Streams.finish`), the public result variables (:meth:`Streams.derive`, pointwise
in time) and a run whose log goes chunk by chunk to a sink instead of memory
(:meth:`Streams._run_streamed`, the sink contract of
:meth:`pvfc.sim.compiled.Compiled.run`).
"""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING, NamedTuple

import jax
import numpy as np

from pvfc.runtime import on_xla_core
from pvfc.sim import variables
from pvfc.sim.divergence import REASONS

if TYPE_CHECKING:
    from pvfc.sim.loop import Carry, LoopParams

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


class Streams:
    """Result variables from a :class:`~pvfc.sim.loop.ClosedLoop`'s rows (a mixin of
    it: it uses the loop's ``timing``, ``n_logs``, ``signal_layout``, ``_signals``,
    ``_signal_inputs``, ``params``, ``initial``, ``unpack``, ``cuts``, ``_call`` and
    ``_compiled_chunk``)."""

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

    def _run_streamed(self, progress, sink) -> RunOutput:
        """:meth:`run` with the log handed to ``sink`` chunk by chunk."""
        donor = self._donor()
        # the sink gets chunks of STREAM_CHUNK samples (a chunk's rows and derived
        # variables are all the log held at once), each run by the single run's one
        # compiled chunk (pvfc.sim.compiled.CHUNK): no program of its own
        per = min(self.n_logs, STREAM_CHUNK)
        params = self.params()
        c = donor.initial_carry(params, self.initial)
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        fn = donor._compiled_chunk(params, c)
        t1 = _time.perf_counter()
        sample_s = self.timing.log_every * self.timing.period
        for start in range(0, self.n_logs, per):
            n = min(per, self.n_logs - start)
            rows = np.empty((n, self.row_width))
            with on_xla_core():
                for s0, m in self.cuts(start, n):
                    c, rows[s0 - start : s0 - start + m] = self._call(fn, params, c, s0, m)
            sink.write(start, donor.derive(self.unpack(rows), params))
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
