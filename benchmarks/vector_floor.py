"""pvfc's batch per lane against a single run, the scalar floor and the floor over lanes
(issue 35), all in one process.

Run: ``PYTHONPATH=src python benchmarks/vector_floor.py [--lanes 64] [--duration 10]
[--chunks 8,64] [--repeats 3]`` (needs numba, ``pip install -e ".[bench]"``).

The variants are the ``paper`` preset's with ``controller.mu = 1 + 0.001 i`` (as
``benchmarks/endtoend.py``), ``--duration`` simulated seconds each. Printed, in µs per
lane and control period (a single run: per period):

* **pvfc, single run**: ``pvfc.simulate`` after compiling, the loop's own time
  (``Result.wall_time_s``), min of ``--repeats``;
* **pvfc batch, the chunk alone**, ``--lanes`` lanes, three builds of the same program
  compiled here (:data:`PROGRAMS`): :func:`jax.vmap`'s lanes first with XLA's sines and
  cosines (one libm call per element, the program before issue 35), the same with
  :func:`pvfc.scenarios.batch.vector_sin`/``cos`` (session 10), and the lanes last
  (:func:`pvfc.scenarios.batch.batch_program`, what ``simulate_batch`` runs):
  ``ClosedLoop.run_chunks`` timed, min of ``--repeats``, the three interleaved;
* **pvfc batch, ``simulate_batch``** for each chunk size of ``--chunks`` (a batch of
  one chunk, ``check=False``): the variants' loop time (``Result.wall_time_s``, the
  lanes' stacking included), the second of two calls (the first compiles);
* **the scalar floor** (:mod:`floor_kernels`' ``run``, one lane after the other) and
  **the floor over lanes** (``run_lanes``: the lanes spread over numba's threads with
  ``prange``, each lane the scalar period; numba's libm sines do not vectorise, so this
  is the parallel floor, not a SIMD one), min of ``--repeats``. Before timing, every
  lane of the floor is checked against the same lane of pvfc's batch: the object's
  centre, ``φ`` and the robots' positions to 1e-9 (m, rad), or the benchmark fails.

The ratios are the issue's acceptance figures (batch per lane ≤ 0.25 × a single run's
loop; within 2 × of the floor over lanes); timings are reported, not asserted. On a
shared machine compare ratios from one run, not absolute times from different runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - the benchmark's one requirement beyond pvfc
    sys.exit("benchmarks/vector_floor.py needs numba: pip install numba")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import floor as fl
import floor_kernels as fk

import pvfc
from pvfc.runtime import on_xla_core
from pvfc.scenarios import batch as bt

ORDER = ("y", "pose", "enc", "z", "phip", "started", "qF", "R", "RS", "C", "K", "PA", "F",
         "O", "S", "vI", "rows")  # fmt: skip


def variants(lanes: int) -> dict:
    return {"controller.mu": [1.0 + 0.001 * i for i in range(lanes)]}


def lane_inputs(base, lanes: int) -> dict:
    """:func:`floor.floor_inputs` of every variant, stacked along a leading lane axis."""
    per = []
    for mu in variants(lanes)["controller.mu"]:
        loop = fl.build(pvfc.load_scenario(base, f"controller.mu={mu}")).loop
        per.append(fl.floor_inputs(loop))
    return {k: np.array([p[k] for p in per]) for k in ORDER}


def run_floor_lanes(inputs: dict, parallel: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """``(rows (lanes, K, width), first diverged period per lane, seconds)``."""
    a = {k: v.copy() for k, v in inputs.items()}
    t0 = time.perf_counter()
    if parallel:
        dead = fk.run_lanes(*(a[k] for k in ORDER), True)
    else:
        dead = np.array([fk.run(*(a[k][j] for k in ORDER), True) for j in range(len(a["y"]))])
    return a["rows"], dead, time.perf_counter() - t0


#: the chunk programs timed against each other: (name, label, lanes last, vector sines)
PROGRAMS = (
    ("libm", "`jax.vmap`, XLA's sines: before issue 35", False, False),
    ("vector", "`jax.vmap`, vector sines: session 10", False, True),
    ("last", "lanes last, vector sines: what `simulate_batch` runs", True, True),
)


def chunk_programs(base, lanes: int):
    """The chunk of ``lanes`` variants compiled three ways (:data:`PROGRAMS`) and a
    runner of each: ``(run(name) -> seconds, K)``."""
    import jax
    import jax.numpy as jnp

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        builts = [bt.build_checked(pvfc.load_scenario(base, f"controller.mu={mu}"))
                  for mu in variants(lanes)["controller.mu"]]  # fmt: skip
    plan = bt._Plan(builts, 0, lanes)
    params, c = plan.lanes([b.loop for b in builts])  # the lanes last
    last = [jax.tree.unflatten(t, [jnp.asarray(x) for x in xs])
            for t, xs in zip(plan.trees, (params, c), strict=True)]  # fmt: skip
    first = [jax.tree.map(lambda x: jnp.moveaxis(x, -1, 0), t) for t in last]
    e0, per, target = plan.e0, plan.key[2], bt._chunk_target(plan.e0, lanes)
    progs, inputs = {}, {}
    for name, _, lanes_last, vector in PROGRAMS:
        P, C = last if lanes_last else first
        if lanes_last:
            fn = jax.jit(bt.batch_program(e0, per))
        else:
            fn = jax.jit(jax.vmap(e0.build(per), in_axes=(0, 0, None)))
        args = (P, C, jnp.asarray(0))
        lowered = bt._lower_batch(fn, args) if vector else fn.lower(*args)
        progs[name], inputs[name] = lowered.compile(), (P, C)
    rows = np.zeros((lanes, e0.n_logs, e0.row_width))

    def run(name: str) -> float:
        with on_xla_core():
            t0 = time.perf_counter()
            e0.run_chunks(progs[name], *inputs[name], out=rows, target=target)
            return time.perf_counter() - t0

    return run, e0.timing.n_periods


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes", type=int, default=64, help="lanes of the floor and the chunk")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per variant")
    ap.add_argument("--chunks", default="8,64", help="simulate_batch chunk sizes, commas")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    chunks = [int(x) for x in a.chunks.split(",") if x]
    pvfc.configure()
    print(f"Machine: {fl.machine()}; numba threads {numba.get_num_threads()}\n")
    base = pvfc.load_scenario("paper", duration=a.duration)
    L = a.lanes

    inputs = lane_inputs(base, L)
    K = inputs["rows"].shape[1]
    small = {k: v[:2] for k, v in inputs.items()}
    run_floor_lanes(small, False)  # JIT compilation
    run_floor_lanes(small, True)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pvfc.simulate(base)  # compiles
        single = min(pvfc.simulate(base).wall_time_s for _ in range(a.repeats))
        batch = pvfc.simulate_batch(base, variants(L), chunk_size=L, check=False)
    rows, dead, _ = run_floor_lanes(inputs, True)
    if np.any(dead >= 0):
        raise SystemExit(f"the floor diverged in lanes {np.flatnonzero(dead >= 0)}")
    n = fl.build(base).loop.n
    worst = 0.0
    for j in range(L):
        diff = fl.compare(batch[j], rows[j], n)
        worst = max(worst, *(diff[k] for k in ("object_x", "object_y", "object_phi",
                                               "robot_x", "robot_y")))  # fmt: skip
    if not worst <= fl.TOLERANCE:
        raise SystemExit(f"the floor differs from pvfc's batch by {worst:.3e} > {fl.TOLERANCE:g}")
    print(f"Floor against pvfc's batch, {L} lanes × {K} periods: positions and φ agree to "
          f"{worst:.2e} ≤ {fl.TOLERANCE:g} (m, rad)\n")  # fmt: skip

    scalar = min(run_floor_lanes(inputs, False)[2] for _ in range(a.repeats))
    lanes_s = min(run_floor_lanes(inputs, True)[2] for _ in range(a.repeats))
    run, _ = chunk_programs(base, L)
    chunk_t = {name: [] for name, *_ in PROGRAMS}
    for _ in range(a.repeats):
        for name in chunk_t:
            chunk_t[name].append(run(name))
    sweep = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for B in chunks:
            pvfc.simulate_batch(base, variants(B), chunk_size=B, check=False)  # compiles
            b = pvfc.simulate_batch(base, variants(B), chunk_size=B, check=False)
            sweep[B] = b[0].wall_time_s

    us = 1e6 / K
    single_us = single * us
    floor_us = lanes_s / L * us
    table = [("pvfc, single run (the loop)", single_us)]
    for name, label, *_ in PROGRAMS:
        table.append((f"pvfc batch, chunk of {L} ({label})", min(chunk_t[name]) / L * us))
    for B, t in sweep.items():
        table.append((f"pvfc `simulate_batch`, chunk of {B}", t * us))
    table += [("floor, scalar (one lane after another)", scalar / L * us),
              (f"floor over lanes (`prange`, {numba.get_num_threads()} threads)", floor_us)]  # fmt: skip
    print(f"| paper, {a.duration:g} s, µs per lane-period | µs | ÷ single run | ÷ floor over lanes |")
    print("|---|---|---|---|")
    for name, v in table:
        print(f"| {name} | {v:.3f} | {v / single_us:.2f} | {v / floor_us:.2f} |")
    for num, den in (("vector", "libm"), ("last", "vector")):
        ratios = [v / s for v, s in zip(chunk_t[num], chunk_t[den], strict=True)]
        print(f"\n{num} ÷ {den}, the same chunk, {a.repeats} interleaved runs: "
              f"{min(ratios):.2f}–{max(ratios):.2f}")  # fmt: skip
    print(f"(load average now {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
