"""Speed and scaling of pvfc; writes benchmarks/results.md.

Run: ``python benchmarks/run.py [--quick]``. Ratios are against baselines measured in
the same run (real time; the batch of size 1), never asserted in the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import pvfc
from pvfc.scenarios.batch import simulate_batch
from pvfc.scenarios.build import build

pvfc.configure()

HERE = Path(__file__).resolve().parent


def single_run(scenario, repeats: int = 5):
    """Compile once, then time ``repeats`` full runs of the compiled loop."""
    loop = build(scenario).loop
    fn = jax.jit(loop.build(loop.n_logs))
    c0, p = loop.initial_carry(), loop.params()
    t0 = time.perf_counter()
    comp = fn.lower(p, c0, jnp.asarray(0)).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(comp(p, c0, jnp.asarray(0)))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(comp(p, c0, jnp.asarray(0)))
        times.append(time.perf_counter() - t0)
    return times, t_compile, loop.timing.n_periods, kernels_per_period(comp.as_text())


#: HLO instructions that run no kernel of their own
_FREE = {"parameter", "get-tuple-element", "bitcast", "constant", "tuple", "while"}


def kernels_per_period(hlo_text: str) -> dict[str, int]:
    """Kernels one control period runs, by kind, read from the compiled loop's HLO.

    The outer ``while`` (one trip per logged period) is the control period; a ``while``
    inside it (the RK4 substeps) counts its body times its known trip count.
    """
    bodies: dict[str, list[str]] = {}
    name = None
    for line in hlo_text.splitlines():
        m = re.match(r"^(?:ENTRY )?%?(\S+) \(.*\{$", line)
        if m:
            name = m.group(1)
            bodies[name] = []
        elif name is not None and line.startswith("  "):
            bodies[name].append(line)

    def loops(lines):
        for ln in lines:
            if " while(" in ln:
                body = re.search(r"body=%?([^,\s]+)", ln).group(1)
                trips = re.search(r'known_trip_count":\{"n":"(\d+)"', ln)
                yield body, int(trips.group(1)) if trips else 1

    def count(body):
        out: dict[str, int] = {}
        for ln in bodies[body]:
            m = re.search(r"= \S+ ([\w-]+)\(", ln)
            if m and m.group(1) not in _FREE:
                out[m.group(1)] = out.get(m.group(1), 0) + 1
        for inner, trips in loops(bodies[body]):
            for k, v in count(inner).items():
                out[k] = out.get(k, 0) + trips * v
        return out

    entry = next(n for n in bodies if n.startswith("main"))
    outer = max(loops(bodies[entry]), key=lambda bt: bt[1])[0]
    return count(outer)


def cold_and_cached_compile(tmp: Path) -> list[tuple[float, float]]:
    """``(compile, end to end)`` of ``pvfc.simulate('paper')`` in a new process, first
    with an empty cache, then with it filled (end to end: the call, not the import)."""
    env = dict(os.environ, PVFC_CACHE_DIR=str(tmp / "cache"))
    code = (
        "import time, json, pvfc; t0 = time.perf_counter(); r = pvfc.simulate('paper'); "
        "print(json.dumps([r.compile_time_s, time.perf_counter() - t0]))"
    )
    out = []
    for _ in range(2):
        p = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        out.append(tuple(json.loads(p.stdout.strip().splitlines()[-1])))
    return out


def peak_memory_paper() -> float:
    code = (
        "import resource, pvfc; pvfc.simulate('paper'); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(p.stdout.strip().splitlines()[-1]) / 1024.0


def batch_cost(sizes, duration):
    # warm-up: the first call in a process pays one-time costs (imports, small compiles)
    # that would otherwise be charged to whichever batch size runs first
    simulate_batch(pvfc.load_scenario("paper", duration=1.0), {"seed": [0]}, check=False)
    rows = []
    for B in sizes:
        seeds = list(range(B))
        b = (
            simulate_batch(
                "paper",
                {"seed": seeds, "controller.Kp": [2.0 + 0.001 * i for i in seeds]},
                chunk_size=B,
                check=False,
            )
            if duration is None
            else simulate_batch(
                pvfc.load_scenario("paper", duration=duration),
                {"seed": seeds, "controller.Kp": [2.0 + 0.001 * i for i in seeds]},
                chunk_size=B,
                check=False,
            )
        )
        rows.append((B, b.wall_time_s, b.wall_time_s / B, b.compile_time_s))
    return rows


def robots_cost():
    out = []
    for n in (2, 3, 4):
        if n == 2:
            s = pvfc.load_scenario("paper", duration=10.0)
        else:
            s = pvfc.load_scenario(
                "paper",
                payload={"type": "polygon", "n": n, "radius": 0.45, "mass": 3.0},
                controller={"rho": None},
                duration=10.0,
            )
        times, _, periods, _ = single_run(s, repeats=5)
        out.append((n, min(times) / periods * 1e6))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller batches (a smoke run)")
    args = ap.parse_args()
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"pvfc-bench-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)

    paper = pvfc.load_scenario("paper")
    times, t_compile, periods, kernels = single_run(paper)
    tmin, tmed, tmax = min(times), statistics.median(times), max(times)
    (cold, cold_e2e), (cached, cached_e2e) = cold_and_cached_compile(tmp)
    mem = peak_memory_paper()
    sizes = (1, 8, 64) if args.quick else (1, 8, 64, 256)
    rob = robots_cost()
    print("robots", rob, flush=True)
    batch = batch_cost(sizes, None)
    t256 = next((w for B, w, _, _ in batch if B == 256), None)

    cpu = platform.processor() or platform.machine()
    lines = [
        "# pvfc benchmarks",
        "",
        f"Machine: {os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
        f"JAX {jax.__version__}, {time.strftime('%Y-%m-%d')}. Written by `benchmarks/run.py`.",
        "",
        "## The paper run (60 s simulated, T_c = 2 ms, 2 RK4 substeps per period)",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| wall time after compilation, min / median / max of 5 | {tmin:.3f} / {tmed:.3f} / {tmax:.3f} s |",
        f"| control steps per second | {periods / tmin:,.0f} |",
        f"| real-time factor (60 s / wall) | {60.0 / tmin:.0f}× |",
        f"| compilation (in process) | {t_compile:.2f} s |",
        f"| `pvfc.simulate` compile, empty cache → cached (new process) | {cold:.2f} s → {cached:.2f} s |",
        f"| `pvfc.simulate('paper')` end to end, empty cache → cached (new process) "
        f"| {cold_e2e:.2f} s → {cached_e2e:.2f} s |",
        f"| peak memory of a paper run (max RSS) | {mem:.0f} MB |",
        "",
        "## Profile: kernels one control period runs (from the compiled HLO)",
        "",
        "A period costs about 30 ns a kernel: the loop is bound by the number of kernels,",
        "not by arithmetic. `dot` kernels are library calls that do not fuse.",
        "",
        "| kind | kernels per period |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in sorted(kernels.items(), key=lambda kv: -kv[1])],
        f"| all | {sum(kernels.values())} |",
        "",
        "## Batches (`pvfc.simulate_batch`, paper-length runs, one vmap chunk of size B)",
        "",
        "| batch size B | wall (s) | per run (s) | vs B = 1 | compile (s), cache as found |",
        "|---|---|---|---|---|",
    ]
    base = batch[0][2]
    for B, w, per, comp in batch:
        lines.append(f"| {B} | {w:.2f} | {per:.3f} | {base / per:.1f}× faster | {comp:.1f} |")
    if t256 is not None:
        lines += ["", f"256 paper-length runs: {t256:.1f} s (target 60 s)."]
    lines += [
        "",
        "## Cost per control step against the number of robots (10 s runs, min of 5)",
        "",
        "| robots | µs per control period |",
        "|---|---|",
    ]
    lines += [f"| {n} | {us:.1f} |" for n, us in rob]
    lines += [""]
    (HERE / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"(benchmark process peak RSS {ru:.0f} MB)")


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
