"""Many variants of one scenario as one ``vmap``-ed computation."""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import mmap
import multiprocessing
import os
import tempfile
import threading
import time as _time
import warnings
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# the lowering table of a primitive per platform: no public API swaps a rule for the
# lowering of one program (_vector_trig)
from jax._src.interpreters import mlir

from pvfc.lanes import vmap_last
from pvfc.runtime import Cache, on_xla_core
from pvfc.safeio.atomic import pid_alive, write_text
from pvfc.scenarios.build import structure_of
from pvfc.scenarios.checks import field_speed, run_checks
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.scenarios.run import build_checked, result_of
from pvfc.sim import aot
from pvfc.sim.loop import RunOutput
from pvfc.sim.result import Result

#: variants per vmap call: per-run cost flattens out by 64 (benchmarks/results.md), and
#: a chunk of 64 paper-length runs keeps its logs under ~0.7 GB
DEFAULT_CHUNK = 64

@dataclass
class BatchResult:
    """One :class:`Result` per variant and a metrics table (one row per variant).

    Attributes
    ----------
    results : list of Result
        One per variant, in the order given.
    overrides : list of dict
        Each variant's ``{"key.path": value}`` overrides.
    wall_time_s : float
        Wall time of all the runs after compilation (s).
    compile_time_s : float
        Compilation time of the one shared loop (s).
    chunk_size : int
        Variants per ``vmap`` call actually used.
    table : list of dict
        One row per variant: its index, overrides, status and scalar metrics
        (``energy_drift_<robot>`` per robot).
    """

    results: list[Result]
    overrides: list[dict]
    wall_time_s: float
    compile_time_s: float
    chunk_size: int
    table: list[dict] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, i: int) -> Result:
        return self.results[i]

    def to_dataframe(self):
        """The metrics table as a ``pandas.DataFrame`` (energy drift per robot split)."""
        import pandas as pd  # an optional dependency: imported only when asked for

        return pd.DataFrame(self.table)

    def write_table(self, path) -> None:
        """Write the metrics table as JSON, atomically.

        Parameters
        ----------
        path : str or path-like
            Target file.
        """
        write_text(path, json.dumps(self.table, indent=2, default=float) + "\n")


def _variants(overrides) -> list[dict]:
    if isinstance(overrides, Mapping):
        keys = list(overrides)
        lengths = {k: len(v) for k, v in overrides.items()}
        if len(set(lengths.values())) > 1:
            raise ScenarioError(f"overrides: every list must have the same length, got {lengths}")
        n = next(iter(lengths.values()), 0)
        return [{k: overrides[k][i] for k in keys} for i in range(n)]
    if isinstance(overrides, Sequence) and not isinstance(overrides, str):
        out = [dict(o) for o in overrides]
        return out
    raise ScenarioError(
        "overrides must be a list of {key.path: value} or a {key.path: [values]} mapping"
    )


def _structure(s) -> dict:
    """What the variants must share (:func:`pvfc.scenarios.build.structure_of`) and the
    simulated time."""
    return {**structure_of(s), "duration": s.duration}


# -- sines and cosines over lanes ------------------------------------------------------
# XLA:CPU lowers a float64 ``sin``/``cos`` to one libm call per element, also inside a
# vectorised loop (``llvm.sin.v4f64`` is four calls of ``sin``): in a vmapped chunk of 64
# paper lanes those calls took 42 % of the run (perf, benchmarks/results.md "Session
# 10"). The batch program computes them instead with musl's (FreeBSD's) own algorithm
# written as array arithmetic, which LLVM vectorises with the rest of the period: the
# Cody-Waite reduction by π/2 (musl ``__rem_pio2``, its two-step medium case for every
# argument) and the kernels ``__sin``/``__cos`` on [−π/4, π/4]. It is within 1 ulp of
# glibc's (tests/test_batch.py), not bit for bit: a batch rounds like no single run, as
# it did before (``simulate_batch``'s ``pad``).
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)  # fmt: skip
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)  # fmt: skip
_INVPIO2 = 6.36619772367581382433e-01
#: π/2 in three parts, the first two of 33 bits (n · part exact for |n| < 2²⁰)
_PIO2_1, _PIO2_1T = 1.57079632673412561417e00, 6.07710050650619224932e-11
_PIO2_2, _PIO2_2T = 6.07710050630396597660e-11, 2.02226624879595063154e-21
#: the largest |x| the reduction is accurate for (2²⁰ · π/2); beyond, 1 ulp is not kept
VECTOR_TRIG_RANGE = 2.0**20 * 1.5707963267948966
#: names the sine and cosine of the batch program in its cache key (pvfc.sim.aot)
VECTOR_TRIG = "musl-rem_pio2-3"
#: names the batching transform of the batch program in its cache key
LANES = "vmap_last-1"


def _reduce_pio2(x):
    """``(y0, y1, q)``: ``x = (n π/2) + y0 + y1`` with ``|y0 + y1| ≤ π/4`` (``y1`` the
    tail of ``y0``) and ``q = n mod 4`` (musl ``__rem_pio2``, medium case)."""
    fn = lax.round(x * _INVPIO2, lax.RoundingMethod.TO_NEAREST_EVEN)
    r = x - fn * _PIO2_1  # exact: fn · _PIO2_1 has at most 53 bits
    w = fn * _PIO2_1T
    t = r  # the second step (good to 118 bits), always: no branch across lanes
    w = fn * _PIO2_2
    r = t - w
    w = fn * _PIO2_2T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    return y0, y1, fn - 4.0 * jnp.floor(fn * 0.25)


def _kernel_sin(x, y):
    """musl ``__sin(x, y, 1)``: ``sin(x + y)`` on [−π/4, π/4]."""
    s1, s2, s3, s4, s5, s6 = _S
    z = x * x
    w = z * z
    r = s2 + z * (s3 + z * s4) + z * w * (s5 + z * s6)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * s1)


def _kernel_cos(x, y):
    """musl ``__cos(x, y)``: ``cos(x + y)`` on [−π/4, π/4]."""
    c1, c2, c3, c4, c5, c6 = _C
    z = x * x
    w = z * z
    r = z * (c1 + z * (c2 + z * c3)) + w * w * (c4 + z * (c5 + z * c6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def _quadrant(q, a, b, c, d):
    return jnp.where(q == 0.0, a, jnp.where(q == 1.0, b, jnp.where(q == 2.0, c, d)))


def _kernels(x):
    """``(s, c, q)``: :func:`_kernel_sin` and :func:`_kernel_cos` of ``x`` reduced by
    π/2, and the quadrant ``q``, each kernel divided by a one computed at run time.

    ``vector_sin(a)`` and ``vector_cos(a)`` lower to the same operations on ``a`` up to
    their last select, and XLA's common-subexpression pass merges them; but the merged
    kernels are cheap elementwise operations, so its fusion copies them into every
    consumer again (each of :func:`pvfc.linalg.sin`'s and ``cos``'s divides computed the
    reduction and both polynomials). A divide is an operation XLA does not copy: the
    kernels are computed once per angle and read by both. (Inferred from the compiled
    program, not traced through XLA's passes: before, each sampled sine loop ended in
    one divide and held the reduction and both polynomials; the divides removed the
    multiplies below.) Dividing by exactly 1.0 is
    exact, so the values are unchanged. A chunk of 64 ``paper`` lanes: 842 → 687
    multiplies, 50 → 68 divides, the rows identical bit for bit, 0.94× the time a lane;
    16 ``experiment`` lanes 0.82× (one process, 7 interleaved runs each, minima;
    benchmarks/results.md, session 20)."""
    y0, y1, q = _reduce_pio2(x)
    one = x * 0.0 + 1.0  # NaN for ±inf and NaN, as sin and cos are
    return _kernel_sin(y0, y1) / one, _kernel_cos(y0, y1) / one, q


def vector_sin(x):
    """``sin x`` as array arithmetic that vectorises (within 1 ulp of libm's for
    ``|x| ≤`` :data:`VECTOR_TRIG_RANGE`; NaN for ±inf and NaN).

    Parameters
    ----------
    x : array
        Angles (rad), float64.

    Returns
    -------
    array
        ``sin x``, the shape of ``x``.
    """
    s, c, q = _kernels(x)
    return _quadrant(q, s, c, -s, -c)


def vector_cos(x):
    """``cos x`` as array arithmetic that vectorises (:func:`vector_sin`'s accuracy).

    Parameters
    ----------
    x : array
        Angles (rad), float64.

    Returns
    -------
    array
        ``cos x``, the shape of ``x``.
    """
    s, c, q = _kernels(x)
    return _quadrant(q, c, -s, -c, s)


_TRIG_LOCK = threading.Lock()


@contextlib.contextmanager
def _vector_trig():
    """While open, float64 ``sin``/``cos`` lower on CPU to :func:`vector_sin` and
    :func:`vector_cos` (the batch program's lowering only: the table is restored after,
    and the lock keeps another thread's lowering out meanwhile). A float32 or complex
    operand keeps XLA's own."""

    def rule(f, prim):
        fast = mlir.lower_fun(lambda x, **_: f(x), multiple_results=False)
        own = (saved[prim] or mlir._lowerings[prim]).rule  # XLA's sine (cosine)

        def lower(ctx, x, **params):
            return (fast if ctx.avals_in[0].dtype == np.float64 else own)(ctx, x, **params)

        return lower

    table = mlir._platform_specific_lowerings["cpu"]
    with _TRIG_LOCK:
        saved = {p: table.get(p) for p in (lax.sin_p, lax.cos_p)}
        mlir.register_lowering(lax.sin_p, rule(vector_sin, lax.sin_p), platform="cpu")
        mlir.register_lowering(lax.cos_p, rule(vector_cos, lax.cos_p), platform="cpu")
        try:
            yield
        finally:
            for p, r in saved.items():
                if r is None:
                    table.pop(p, None)
                else:
                    table[p] = r


#: vmapped chunks compiled in this process, by (structure key, samples per chunk, lanes):
#: a second batch of one structure skips tracing and lowering (≈ 1 s); the oldest is
#: dropped beyond COMPILED_MAX
COMPILED_MAX = 8
_COMPILED = Cache(COMPILED_MAX)


def simulate_batch(
    scenario,
    overrides,
    chunk_size: int = DEFAULT_CHUNK,
    check: bool = True,
    progress=None,
    workers: int | None = 1,
    pad: bool = False,
) -> BatchResult:
    """Run variants of one scenario as one ``vmap``-ed computation.

    The chunks are spread over ``workers`` spawned processes, each with XLA's threads on
    a core of its own (a pvfc loop runs on one core). Every chunk is the same vmapped
    program of ``chunk_size`` variants wherever it runs, so the results are the same
    bits with any number of workers.

    Parameters
    ----------
    scenario
        Base scenario (preset name, file or :class:`Scenario`).
    overrides
        Either a list of ``{"key.path": value}`` (one mapping per variant) or a mapping
        ``{"key.path": [values…]}`` of equal-length lists. Any number may vary
        (robots, payload mass/inertia/size, gains, ``rho``, initial state, seed, the
        sensors' bandwidth, noise levels, observer poles, resolutions, bias, range),
        but not the structure (:func:`~pvfc.scenarios.build.structure_of`): ``field``,
        ``timing``, ``plant``, ``metrics``, ``duration``, the controller's type,
        ``v_I`` and switches, the payload's type, the robot count, castor dynamics,
        and the sensors' branches (a filter or observer type, a noise or resolution
        switched between zero and non-zero).
    chunk_size
        Variants per ``vmap`` call (the last chunk is padded, so one compilation
        serves them all).
    check
        Pre-run checks per variant (the field once): errors raise, warnings warn.
    progress
        Optional ``(done_variants, total)`` callback, after every chunk (with workers:
        as each chunk's results arrive, in the chunks' order).
    workers
        Worker processes (at most one per chunk); ``None``: one per core this process
        may use; ``1`` (the default) runs every chunk in this process. Workers are
        spawned, so a script calling this with ``workers != 1`` needs the
        ``if __name__ == "__main__":`` guard; each costs its start-up (importing JAX,
        loading the compiled loop from the cache: a few seconds), so a batch of one
        chunk always runs here.
    pad
        Run even a batch of fewer than ``chunk_size`` variants at ``chunk_size`` lanes
        (the last variant repeated), so that calls of any length run one compiled
        program and give the same bits: the vectorised program for ``B ≥ 2`` lanes
        rounds differently from the one-lane program (its sines within 1 ulp of
        libm's, :func:`vector_sin`: ≤ 5e-12 in the positions, φ and torques over 2 s of
        the paper), and chunks of 2, 3 or 4 lanes differently from chunks of 8 or 16
        (which give the same bits: tests/test_batch.py), so a variant is reproduced bit
        for bit only at a lane count that computed it. Studies use this.

    Returns
    -------
    BatchResult
    """
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    base = load_scenario(scenario) if not hasattr(scenario, "model_dump") else scenario
    variants = _variants(overrides)
    if not variants:
        raise ScenarioError("overrides: no variants given")
    scenarios = []
    for i, o in enumerate(variants):
        try:
            scenarios.append(load_scenario(base, *(f"{k}={json.dumps(v)}" for k, v in o.items())))
        except ScenarioError as e:
            raise ScenarioError(f"variant {i} ({o}): {e}") from None
    ref = _structure(scenarios[0])
    for i, s in enumerate(scenarios[1:], start=1):
        st = _structure(s)
        for k in ref:
            if st[k] != ref[k]:
                raise ScenarioError(
                    f"variant {i}: {k} differs from variant 0 ({st[k]!r} vs {ref[k]!r}); "
                    "a batch varies values, not structure: run such variants separately"
                )
    B = chunk_size if pad else min(chunk_size, len(scenarios))
    groups = [list(range(g0, min(g0 + B, len(scenarios)))) for g0 in range(0, len(scenarios), B)]
    workers = _worker_count(workers, len(groups))
    # the workers start (importing JAX, ~2 s) while this process builds and checks
    pool = _start_pool(workers) if workers > 1 else None
    try:
        out = _checked_batch(scenarios, variants, check, B, groups, pool, progress)
    except BaseException:
        if pool is not None:  # a variant's error is reported now, not after the start-up
            pool.shutdown(wait=False, cancel_futures=True)
        raise
    if pool is not None:
        pool.shutdown(wait=True)
    return out


def _checked(scenarios, check: bool):
    """Build and check the variants in order: yields ``(i, built, margins)``, warns each
    warning as it is found, raises :class:`ScenarioError` for the first variant with an
    error (or whose robot count or castor dynamics differ from variant 0's)."""
    ref, vmax = None, None
    for i, s in enumerate(scenarios):
        b = build_checked(s)
        shape = (b.loop.n, b.loop.plant.model.castor)
        if ref is None:
            ref, vmax = shape, field_speed(b)
        elif shape != ref:
            raise ScenarioError("variants differ in the number of robots or in castor dynamics")
        findings, m = run_checks(b, field_speed=vmax)
        if check:
            errors = [f for f in findings if f.level == "error"]
            if errors:
                raise ScenarioError(
                    f"variant {i}: " + "; ".join(f"{f.check}: {f.message}" for f in errors)
                )
            for f in findings:
                warnings.warn(f"variant {i}: {f.check}: {f.message}", UserWarning, stacklevel=4)
        yield i, b, m


def _checked_batch(scenarios, variants, check: bool, B: int, groups, pool, progress):
    """:func:`simulate_batch` once the variants are loaded and the workers started:
    build and check every variant, run the chunks here, or in ``pool`` each as soon as
    its variants are checked (the checks of the next chunks run beside it)."""
    created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    checked = _checked(scenarios, check)
    builts, margins = [None] * len(scenarios), [None] * len(scenarios)
    t_start = _time.perf_counter()
    if pool is None:
        for i, b, m in checked:
            builts[i], margins[i] = b, m
        t_start = _time.perf_counter()
        results, t_compile = _run_groups(builts, margins, groups, B, created, progress)
    else:
        futures, plan = [], None
        for g in groups:
            for i in g:
                _, builts[i], margins[i] = next(checked)
            if B == 1:  # the single-run program, as in one process (_run_one_lane)
                futures.append((g, pool.submit(_worker_one, scenarios[g[0]])))
                continue
            if plan is None:
                plan = _Plan(builts, groups[0][0], B)
            params, c = plan.lanes([builts[i].loop for i in g])
            task = (plan.key, scenarios[groups[0][0]], plan.trees, params, c, len(g))
            futures.append((g, pool.submit(_worker, *task)))
        results, t_compile = _collect(futures, plan, builts, margins, created, progress)
    wall = _time.perf_counter() - t_start - t_compile
    table = []
    for i, res in enumerate(results):
        # the batch's wall time is shared: simulated time of all variants per second
        sim = float(res.time[-1]) if len(res.time) else 0.0
        res.realtime_factor = sim * len(scenarios) / max(wall, 1e-12)
        row = {"variant": i, **variants[i], "status": res.status, "diverged_at": res.diverged_at}
        for k, v in res.metrics.items():
            if k == "energy_drift":
                row.update({f"energy_drift_{r}": d for r, d in enumerate(v)})
            elif k != "window":
                row[k] = v
        table.append(row)
    return BatchResult(results, variants, wall, t_compile, B, table)


def _worker_count(workers: int | None, n_groups: int) -> int:
    """Worker processes for ``n_groups`` chunks: ``workers``, else one per core of this
    process's affinity, never more than the chunks."""
    if workers is None:
        try:
            workers = len(os.sched_getaffinity(0))
        except AttributeError:  # not Linux
            workers = os.cpu_count() or 1
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return max(1, min(workers, n_groups))


#: the most bytes of rows one compiled call of a batch returns: below glibc's largest
#: mmap threshold (32 MiB), so that XLA's output buffer of one call is reused by the next
#: instead of being mapped afresh, page by page (a chunk of 64 paper runs in 40 calls
#: rather than 10: 0.7-1.3 s of system time against 1.6-1.9 s)
CALL_BYTES = 24 * 2**20


def _chunk_target(e0, B: int) -> int:
    """The :meth:`ClosedLoop.chunking` target of a batch of ``B`` lanes of ``e0``: at
    least 10 calls, and calls of at most :data:`CALL_BYTES` of rows."""
    return max(10, -(-B * e0.n_logs * e0.row_width * 8 // CALL_BYTES))


class _Plan:
    """What the chunks of one batch share: the first variant's loop (``e0``), which
    traces the vmapped program, stacks the variants' initial carries, unpacks their rows
    and derives their variables, and the key of that program in :data:`_COMPILED`.

    Parameters
    ----------
    builts
        The built variants (indexable).
    first
        The index of the batch's first variant.
    B
        Lanes per chunk.
    """

    def __init__(self, builts, first: int, B: int):
        e0 = builts[first].loop
        _, per = e0.chunking(_chunk_target(e0, B))
        # what the vmapped program depends on: the batch's structure (every variant
        # shares it, and each runs this one program with its own parameters), the run's
        # length
        s0 = builts[first].scenario
        p0 = e0.params()
        shapes = tuple(np.shape(x) for x in jax.tree.leaves(p0))
        self.key = (json.dumps(_structure(s0), sort_keys=True, default=str), s0.duration, per,
                    B, e0.n, e0.plant.model.castor, str(jax.tree.structure(p0)), shapes)  # fmt: skip
        cached = _COMPILED.get(self.key)
        self.e0 = e0 if cached is None else cached[0]  # its derive is compiled too
        self.B = B

    def lanes(self, loops) -> tuple[list, list]:
        """The leaves (NumPy, stacked) of the parameters and of the initial carries of
        ``loops``, the last repeated to fill the ``B`` lanes; their tree structures are
        :attr:`trees`."""
        group = loops + [loops[-1]] * (self.B - len(loops))
        ps = [e.params() for e in group]
        cs = [self.e0.initial_carry(p, e.initial) for p, e in zip(ps, group, strict=True)]
        self.trees = (jax.tree.structure(ps[0]), jax.tree.structure(cs[0]))
        # stacked in numpy (an eager jnp.stack compiles once per leaf shape, ~0.5 s in
        # all), the lanes last: the program's layout (batch_program)
        return [[np.stack(xs, axis=-1) for xs in zip(*map(jax.tree.leaves, t), strict=True)]
                for t in (ps, cs)]  # fmt: skip

    def results(self, builts, margins, idx, rows, c_host, timings: dict, created: str):
        """The :class:`Result` of each variant of ``idx`` from its lane of ``rows``
        ``(lanes, samples, width)`` and of the final carry ``c_host`` (NumPy, the lanes
        last)."""
        out = []
        for j, i in enumerate(idx):
            loop = builts[i].loop
            cK = jax.tree.map(lambda x, j=j: x[..., j], c_host)
            # e0's layouts: every variant's loop has them, e0 knows them already
            times, logs, status = loop.finish(self.e0.unpack(rows[j]), cK)
            data = self.e0.derive(logs, loop.params())  # one compiled derive for the batch
            run = RunOutput(times, data, cK, status, timings)
            out.append(result_of(run, builts[i], margins[i].to_dict(), created=created))
        return out


def batch_program(e0, logs_per_chunk: int):
    """The batch's chunk: ``(params, carry, j0) -> (carry, rows)`` of ``e0``'s
    :meth:`~pvfc.sim.compiled.Compiled.build` over lanes, computed by
    :func:`pvfc.lanes.vmap_last`: every leaf of ``params`` and ``carry`` (in and out)
    carries the lanes on its *last* axis, the rows ``(lanes, samples, width)``.

    With the lanes the trailing, contiguous axis of every value in the loop, each
    elementwise operation of the period is a loop over contiguous lanes: a chunk of 64
    paper lanes cost 0.32× a single run's period per lane against 0.52× with
    :func:`jax.vmap`'s lanes first, in one sitting (benchmarks/results.md, session 15).

    Parameters
    ----------
    e0 : ClosedLoop
        The loop that traces the program (every variant of the batch shares its
        structure).
    logs_per_chunk : int
        Samples per call.

    Returns
    -------
    callable
        Not jitted.
    """
    chunk = vmap_last(e0.build(logs_per_chunk), in_axes=(-1, -1, None), out_axes=-1)

    def program(params, c, j0):
        c, rows = chunk(params, c, j0)
        return c, jnp.moveaxis(rows, -1, 0)

    return program


def _program(key, e0, params, c):
    """``(e0, compiled vmapped chunk, compile time)`` of ``key``: from :data:`_COMPILED`,
    else from :mod:`pvfc.sim.aot` (stored by an earlier process), else traced from
    ``e0`` and compiled now (and kept in both)."""
    cached = _COMPILED.get(key)
    if cached is not None:
        return cached[0], cached[1], 0.0
    fn = jax.jit(batch_program(e0, key[2]))
    start = jnp.asarray(0)
    t0 = _time.perf_counter()
    # kept on disk like a single run's chunk: a worker, or the next process, loads it
    # without tracing and lowering the vmapped loop (~1.3 s a process)
    structure = None if e0.structure is None else f"{e0.structure}\0{LANES}\0{VECTOR_TRIG}"
    args = (params, c, start)
    compiled = aot.compiled_chunk(structure, key[2], args, lambda: _lower_batch(fn, args))
    t_compile = _time.perf_counter() - t0
    _COMPILED[key] = (e0, compiled)
    return e0, compiled, t_compile


def _lower_batch(fn, args):
    """The vmapped chunk ``fn`` lowered for ``args``, its sines and cosines vectorised
    (:func:`_vector_trig`)."""
    with _vector_trig():
        return fn.lower(*args)


def _run_lanes(key, e0, trees, params, c, out):
    """Run one chunk's lanes (the leaves of :meth:`_Plan.lanes` and their ``trees``) over
    the whole run, their rows into ``out`` ``(lanes, samples, width)``, by the program of
    ``key`` (:func:`_program`). Returns ``(final carry (NumPy), e0, compile time)``."""
    params = jax.tree.unflatten(trees[0], [jnp.asarray(x) for x in params])
    c = jax.tree.unflatten(trees[1], [jnp.asarray(x) for x in c])
    e0, compiled, t_compile = _program(key, e0, params, c)
    with on_xla_core():
        c, _ = e0.run_chunks(compiled, params, c, out=out, target=_chunk_target(e0, key[3]))
    return jax.tree.map(np.asarray, c), e0, t_compile


def _rows_in(buffer, shape: tuple) -> np.ndarray:
    """``buffer`` (a mapping) seen as float64 rows of ``shape`` (no copy)."""
    return np.frombuffer(buffer, np.float64, count=math.prod(shape)).reshape(shape)


def _private_rows(shape: tuple) -> np.ndarray:
    """An array of ``shape`` float64 values (zeros) in anonymous memory of its own.

    Not ``np.empty``: NumPy asks the kernel for transparent huge pages for an array this
    large, and where free memory is fragmented the kernel compacts it for each huge page
    (THP ``defrag = madvise``, a common default). A chunk's ~1 GB of rows took 0.5-1.5 s
    more of system time that way than in small pages (64 paper runs on the 2-core
    machine: 7.4-8.7 s against 7.0-7.1 s in all)."""
    return _rows_in(mmap.mmap(-1, max(8 * math.prod(shape), 1)), shape)


def _run_groups(builts, margins, groups, B: int, created: str, progress=None):
    """Run chunks of variants (``groups``: variant indices, each at most ``B`` long, the
    last padded to ``B`` so one compilation serves them all) in this process.

    Returns
    -------
    results : list of Result
        One per variant of ``groups``, in their order.
    t_compile : float
        The compilation time (s).
    """
    if B == 1:
        return _run_one_lane(builts, margins, groups, created, progress)
    plan = _Plan(builts, groups[0][0], B)
    e0, t_compile = plan.e0, 0.0
    done = []  # (variant indices, rows, final carry)
    n = sum(len(g) for g in groups)
    t_start = _time.perf_counter()
    for idx in groups:
        params, c = plan.lanes([builts[i].loop for i in idx])
        rows = _private_rows((len(idx), e0.n_logs, e0.row_width))
        c_host, e0, tc = _run_lanes(plan.key, e0, plan.trees, params, c, rows)
        t_compile += tc
        done.append((idx, rows, c_host))
        if progress:
            progress(sum(len(g) for g, _, _ in done), n)
    wall = _time.perf_counter() - t_start - t_compile
    timings = {"compile_s": t_compile, "run_s": wall / max(1, n)}
    results = []
    for idx, rows, c_host in done:
        results += plan.results(builts, margins, idx, rows, c_host, timings, created)
    return results, t_compile


def _run_one_lane(builts, margins, groups, created: str, progress=None):
    """Chunks of one variant: each runs the single-run program (:meth:`ClosedLoop.run`,
    compiled once per structure and process), which is faster than a vmapped program
    of one lane and gives the same bits (tests/test_sweep.py)."""
    results, t_compile = [], 0.0
    n = sum(len(g) for g in groups)
    for idx in groups:
        for i in idx:
            run = builts[i].loop.run()
            t_compile = max(t_compile, run.timings["compile_s"])
            results.append(result_of(run, builts[i], margins[i].to_dict(), created=created))
            if progress:
                progress(len(results), n)
    return results, t_compile


def _init_worker(cores) -> None:
    """A worker process's start: XLA's threads, and the thread that runs the compiled
    loop, on a core of its own (taken from the shared queue ``cores``)."""
    # hand-off: a spawned worker configures its own JAX before anything else runs it
    from pvfc.runtime import configure, keep_freed_memory, pin_thread

    cpu = cores.get()
    keep_freed_memory()
    configure(cpu=cpu)
    pin_thread(cpu)


#: where a worker leaves a chunk's rows for the parent (tmpfs: memory, not a disk)
SHARED_FOLDER = "/dev/shm"


def _shared_rows(shape: tuple) -> tuple[str, mmap.mmap, np.ndarray] | None:
    """A new file in :data:`SHARED_FOLDER` of ``shape`` float64 values, mapped:
    ``(path, mapping, array)``; ``None`` where that folder is missing, not writable or
    without the room.

    A worker's chunk writes its rows there as they come (:meth:`ClosedLoop.run_chunks`'s
    ``out``), and the parent maps the file (:func:`_map_rows`): the chunk's ~1 GB of
    rows is copied once, not pickled through the pool's pipe (~4 s a chunk, with the
    parent's GIL) nor packed again after the run (~2 s)."""
    folder = SHARED_FOLDER
    if not (os.path.isdir(folder) and os.access(folder, os.W_OK)):
        return None
    # named by the parent, so that a parent killed before it took the file lets the next
    # batch remove it (_clean_shared)
    fd, path = tempfile.mkstemp(prefix=f"pvfc-batch-{os.getppid()}-", dir=folder)
    try:
        size = max(8 * math.prod(shape), 1)
        os.ftruncate(fd, size)
        # the space taken now: a full tmpfs is then an error here, which sends the rows
        # through the pipe, not a SIGBUS in the middle of the run (the parent's results
        # keep their chunks' pages: a batch of ~1000 paper runs holds ~15 GB)
        if hasattr(os, "posix_fallocate"):
            os.posix_fallocate(fd, 0, size)
        mm = mmap.mmap(fd, size)
    except OSError:
        os.unlink(path)
        return None
    except BaseException:
        os.unlink(path)
        raise
    finally:
        os.close(fd)
    return path, mm, _rows_in(mm, shape)


def _map_rows(path: str, shape: tuple) -> np.ndarray:
    """The rows a worker left in ``path`` (:func:`_shared_rows`), as one private
    (copy-on-write) mapping of the file; the file is removed at once (the mapping stays
    while an array uses it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        mm = mmap.mmap(fd, os.fstat(fd).st_size, access=mmap.ACCESS_COPY)
    finally:
        os.close(fd)
        os.unlink(path)
    return _rows_in(mm, shape)


def _worker_one(s) -> RunOutput:
    """One variant in a worker process, by the single-run program (a batch of
    ``chunk_size = 1``, as :func:`_run_one_lane`); the final carry as NumPy."""
    run = build_checked(s).loop.run()
    return run._replace(carry=jax.tree.map(np.asarray, run.carry))


def _worker(key, s0, trees, params, c, n: int):
    """One chunk in a worker process: the same vmapped program of ``B`` lanes as in one
    process (so the same bits), on the lanes the parent stacked (:meth:`_Plan.lanes`),
    ``n`` of them real. The process keeps its compiled program (and the loop ``s0``
    built to trace it) for the next chunks.

    Returns
    -------
    (path, rows, carry, compile_s, run_s)
        The rows in the shared file ``path`` (:func:`_map_rows`) and ``rows`` ``None``,
        or ``path`` ``None`` and the rows themselves; the final carry (NumPy).
    """
    cached = _COMPILED.get(key)
    e0 = cached[0] if cached is not None else build_checked(s0).loop
    shape = (n, e0.n_logs, e0.row_width)
    path, mm, rows = _shared_rows(shape) or (None, None, _private_rows(shape))
    t0 = _time.perf_counter()
    try:
        cK, _, t_compile = _run_lanes(key, e0, trees, params, c, rows)
    except BaseException:
        if path is not None:
            os.unlink(path)
        raise
    run_s = _time.perf_counter() - t0 - t_compile
    if path is None:
        return None, rows, cK, t_compile, run_s
    del rows  # the mapping closes only once no array uses it
    mm.close()
    return path, None, cK, t_compile, run_s


def _clean_shared() -> list[str]:
    """Remove the files :func:`_shared_rows` left for a parent that no longer runs (killed
    between a worker's write and its own read); returns them."""
    gone = []
    try:
        names = os.listdir(SHARED_FOLDER)
    except OSError:
        return gone
    for name in names:
        parts = name.split("-")
        if len(parts) < 4 or parts[:2] != ["pvfc", "batch"] or not parts[2].isdigit():
            continue
        if pid_alive(int(parts[2])):
            continue  # its parent runs (this process, another batch, another user's)
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(SHARED_FOLDER, name))
            gone.append(name)
    return gone


def _start_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes, one core each (:func:`_init_worker`), started now
    (after :func:`_clean_shared`)."""
    _clean_shared()
    try:
        cores = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = list(range(workers))
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    for w in range(workers):
        queue.put(cores[w % len(cores)])
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(queue,)
    )
    for _ in range(workers):
        pool.submit(int)  # a process is spawned per task while none is idle
    return pool


def _collect(futures, plan: _Plan, builts, margins, created: str, progress=None):
    """The chunks' results from the pool (``futures``: (variant indices, future)), in the
    variants' order: each chunk's rows through :func:`_map_rows`, and its variables and
    metrics computed here while the workers run the next chunks. The compile time
    reported is the longest."""
    by_variant, t_compile = {}, 0.0
    n = sum(len(g) for g, _ in futures)
    for g, f in futures:
        if plan is None:  # chunks of one variant (_worker_one)
            run = f.result()
            t_compile = max(t_compile, run.timings["compile_s"])
            by_variant[g[0]] = result_of(run, builts[g[0]], margins[g[0]].to_dict(),
                                         created=created)  # fmt: skip
            if progress:
                progress(len(by_variant), n)
            continue
        path, rows, cK, tc, run_s = f.result()
        if path is not None:
            rows = _map_rows(path, (len(g), plan.e0.n_logs, plan.e0.row_width))
        t_compile = max(t_compile, tc)
        timings = {"compile_s": tc, "run_s": run_s / len(g)}
        by_variant.update(
            zip(g, plan.results(builts, margins, g, rows, cK, timings, created), strict=True)
        )
        if progress:
            progress(len(by_variant), n)
    return [by_variant[i] for i in range(len(by_variant))], t_compile
