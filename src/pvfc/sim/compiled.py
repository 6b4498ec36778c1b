"""Compiling the closed loop's period into scanned chunks, and sharing them.

:class:`Compiled` is the part of :class:`pvfc.sim.loop.ClosedLoop` that turns its
period (:meth:`~pvfc.sim.loop.ClosedLoop.step`) into a program: a ``jax.lax.scan`` over
one chunk of logged samples, each row the parts' log and the derived signals
(:meth:`Compiled.build`); the chunk run over the whole run (:meth:`Compiled.run_chunks`,
:meth:`Compiled.run`); one compilation per loop structure in the process (the first
loop of a structure is the donor of the others, :data:`_SHARED`) and across processes
(:mod:`pvfc.sim.aot`). The rows are turned into result variables by
:class:`pvfc.sim.streams.Streams`.
"""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.runtime import Cache, on_xla_core
from pvfc.sim import aot
from pvfc.sim.streams import RunOutput

if TYPE_CHECKING:
    from pvfc.sim.loop import Carry, ClosedLoop, LoopParams

#: control periods per scan iteration (2 and 3 measured no faster with XLA's workers on one core)
UNROLL = 1
#: loops already compiled in this process, by structure key (:class:`ClosedLoop`'s
#: ``structure``): a second run of one structure reuses the first one's traced and
#: compiled chunk, initial carry and derive (tracing and lowering the loop again costs
#: more than the run itself); the oldest is dropped beyond :data:`SHARED_MAX`
SHARED_MAX = 8
_SHARED = Cache(SHARED_MAX)
#: logged samples one compiled chunk of a single run holds (:meth:`Compiled.plan`,
#: :meth:`Compiled.build_counted`): the chunk runs a sample count given at each call, so
#: one program serves every duration of a structure and a run's remainder. Cutting runs
#: into chunks of fixed lengths instead (2500 and 25 samples, and a shorter remainder)
#: compiled two or three programs a structure, each costing what the whole run's chunk
#: costs: a chunk's compile time does not depend on its length (issue 37)
CHUNK = 2500


class Compiled:
    """The compiled run of a :class:`~pvfc.sim.loop.ClosedLoop` (a mixin of it: it uses
    the loop's ``timing``, ``step``, ``layout``, ``signal_layout``, ``structure``,
    ``initial`` and the streams' ``finish``, ``derive`` and ``_run_streamed``)."""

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

    def plan(self) -> list[tuple[int, int]]:
        """The single run's chunks, ``[(first sample, samples), …]`` in order: chunks of
        :data:`CHUNK` samples, then the remainder, all run by one compiled chunk.

        Returns
        -------
        list of (int, int)
            Covering ``0 … n_logs − 1`` exactly.
        """
        return self.cuts(0, self.n_logs)

    @staticmethod
    def cuts(start: int, n: int) -> list[tuple[int, int]]:
        """Samples ``start … start + n − 1`` as ``[(first sample, samples), …]``, each
        at most :data:`CHUNK` (one call of :meth:`build_counted`'s chunk).

        Parameters
        ----------
        start, n : int
            The first sample and the count.

        Returns
        -------
        list of (int, int)
        """
        return [(s, min(CHUNK, start + n - s)) for s in range(start, start + n, CHUNK)]

    def _sample_fn(self):
        """``sample(params, carry, j) -> (carry, row)``: logged sample ``j``'s periods and
        its flat row (the parts' log, then the derived signals of :attr:`signal_layout`)."""
        every = self.timing.log_every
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

        return sample

    def build(self, logs_per_chunk: int | None = None):
        """``(params, carry, j0) -> (carry, log rows)`` over ``logs_per_chunk`` samples.

        Not yet jitted (``jax.jit`` it, or ``jax.vmap`` it for a batch); a ``scan`` of
        fixed length, so it is differentiable in both modes (the single run calls
        :meth:`build_counted` instead).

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
        n = self.n_logs if logs_per_chunk is None else logs_per_chunk
        sample = self._sample_fn()

        def run(params, c0, j0):
            return jax.lax.scan(
                lambda c, j: sample(params, c, j), c0, j0 + jnp.arange(n), unroll=UNROLL
            )

        return run

    def build_counted(self, capacity: int = CHUNK):
        """``(params, carry, j0, count) -> (carry, rows)``: :meth:`build`'s chunk over a
        sample count given at the call, ``count ≤ capacity``.

        One program of a structure so runs every duration (:meth:`plan`). The periods are
        :meth:`build`'s, in a ``while`` loop bounded by ``count`` instead of a ``scan``
        of fixed length; the rows are the same bits in the one-kernel loop
        (tests/test_sim.py; every preset's discrete timing and ``figure_eight``'s
        continuous one, ``tools/baseline.py``); ``paper``'s continuous timing rounds
        within 2.2e-13 of a variable's scale of the scan's (why is not measured).
        Forward mode only: reverse-mode differentiation needs :meth:`build`'s fixed
        length.

        Parameters
        ----------
        capacity : int
            Rows of the chunk's output.

        Returns
        -------
        callable
            ``run(params, carry, j0, count) -> (carry, rows)``, ``rows`` of shape
            ``(capacity, width)``: the first ``count`` are samples ``j0 …
            j0 + count − 1``, the others zero.
        """
        sample = self._sample_fn()
        width = self.row_width  # known from the layouts: no second trace of the period

        def run(params, c0, j0, count):
            def body(i, state):
                c, row = sample(params, state[0], j0 + i)
                return c, jax.lax.dynamic_update_index_in_dim(state[1], row, i, 0)

            return jax.lax.fori_loop(0, count, body, (c0, jnp.zeros((capacity, width))))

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
        plan = self.plan()
        params = self.params()
        c = donor.initial_carry(params, self.initial)
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        compiled = donor._compiled_chunk(params, c)
        t1 = _time.perf_counter()
        sample_s = self.timing.log_every * self.timing.period
        rows = np.full((self.n_logs, self.row_width), np.nan)
        with on_xla_core():
            for start, n in plan:
                c, rows[start : start + n] = self._call(compiled, params, c, start, n)
                if progress:
                    jax.block_until_ready(c)
                    progress("run", (start + n) * sample_s, self.n_logs * sample_s)
                if not np.any(np.asarray(c.health.alive)):
                    break  # the samples not run stay NaN, their indices aligned
            jax.block_until_ready(c)
        t2 = _time.perf_counter()
        times, logs, status = self.finish(self.unpack(rows), c)
        data = donor.derive(logs, params)
        return RunOutput(times, data, c, status, {"compile_s": t1 - t0, "run_s": t2 - t1})

    @staticmethod
    def _call(fn, params: LoopParams, c: Carry, start: int, n: int):
        """One call of :meth:`build_counted`'s compiled chunk ``fn``: ``(carry, rows)``
        of samples ``start … start + n − 1`` (``n ≤`` :data:`CHUNK`), rows ``(n, width)``."""
        c, rows = fn(params, c, jnp.asarray(start), jnp.asarray(n))
        return c, np.asarray(rows)[:n]

    def _donor(self) -> ClosedLoop:
        """The loop of this structure compiled first in the process (or this one)."""
        if self.structure is None:
            return self
        donor = _SHARED.get(self.structure)
        if donor is None:
            donor = _SHARED.put(self.structure, self)
        return donor

    def _compiled_chunk(self, params: LoopParams, c: Carry):
        """:meth:`build_counted`'s chunk of :data:`CHUNK` samples, compiled once per loop;
        a loop with a ``structure`` loads it from :mod:`pvfc.sim.aot` when another
        process compiled it before (no tracing, no lowering) and stores it there
        otherwise."""
        if CHUNK not in self._chunk_fn:
            args = (params, c, jnp.asarray(0), jnp.asarray(0))
            self._chunk_fn[CHUNK] = aot.compiled_chunk(
                self.structure,
                CHUNK,  # the count argument tells this program from a scan of CHUNK samples
                args,
                lambda: jax.jit(self.build_counted(CHUNK)).lower(*args),
            )
        return self._chunk_fn[CHUNK]
