"""Speed of the paper run (60 s simulated) on the MuJoCo plant, both drivers.

Run: ``python benchmarks/mujoco_speed.py [--repeats 3] [--timestep 0.001 0.002]``.
For each MuJoCo timestep and each driver — ``compiled`` (:class:`CompiledDriver`: the
whole run one XLA program, MuJoCo's period an FFI call; what ``pvfc run`` uses) and
``python`` (:class:`Driver`: one compiled call per period from Python) — the
compilation (first run), then ``repeats`` full runs reusing the compiled programs (wall
and CPU time, min and median), the whole ``pvfc.simulate`` call after compilation, and
for the Python driver the cost of one control period split into its parts: the engine
(``advance``: MuJoCo's substeps) and the compiled Sensors ∘ Controller call. The machine's load average is
printed with the numbers: the wall times are only comparable at the same load; the
CPU time of the process is the steadier figure on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import numpy as np

import pvfc
from pvfc.scenarios.build import build
from pvfc.sim.driver import PIECE, CompiledDriver, Driver

pvfc.configure()


def per_period(driver: Driver, n: int = 3000) -> tuple[float, float]:
    """Mean wall time (µs) of the engine's period and of the compiled call, separately."""
    plant = driver.plant
    obs = plant.reset(driver.loop.initial.plant)
    step, fp, fc, _ = driver.compile(obs)
    S, n_obs = plant.substeps, obs.shape[0]
    n_in = (S + 1) * n_obs + 2
    inp = np.zeros(n_in)
    buf = inp[:-2].reshape(S + 1, n_obs)
    buf[S] = obs
    views = tuple(inp[i : i + PIECE] for i in range(0, n_in, PIECE))
    u = np.zeros(2 * plant.n)
    t = time.perf_counter()
    for _ in range(n):
        plant.advance(u, None, out=buf)
    engine = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    for _ in range(n):
        fc, out = step(fp, fc, views)
        out = [np.asarray(o) for o in out]
    call = (time.perf_counter() - t) / n * 1e6
    return engine, call


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timestep", type=float, nargs="+", default=[0.001, 0.002])
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    print(
        f"Machine: {os.cpu_count()} cores ({platform.machine()}), Python "
        f"{platform.python_version()}, load average {os.getloadavg()[0]:.1f} at the start.\n"
    )
    print(
        "| MuJoCo timestep | driver | compile (s) | 60 s run, wall min / median (s) | CPU (s) "
        "| engine per period (µs) | compiled call per period (µs) |\n|---|---|---|---|---|---|---|"
    )
    for dt, kind in [(dt, kind) for dt in a.timestep for kind in ("compiled", "python")]:
        s = pvfc.load_scenario("paper", "plant.type=mujoco", f"plant.mujoco.timestep={dt}")
        driver = (CompiledDriver if kind == "compiled" else Driver)(build(s).loop)
        first = driver.run()
        walls, cpus = [], []
        for _ in range(a.repeats):
            c0 = time.process_time()
            r = driver.run()
            cpus.append(time.process_time() - c0)
            walls.append(r.timings["run_s"])
            assert r.status["status"] == "ok", r.status
        parts = "| |"
        if kind == "python":
            engine, call = per_period(driver)
            parts = f"| {engine:.0f} | {call:.0f} |"
        print(
            f"| {dt * 1e3:g} ms | {kind} | {first.timings['compile_s']:.2f} | {min(walls):.2f} / "
            f"{statistics.median(walls):.2f} | {min(cpus):.2f} {parts}",
            flush=True,
        )
    whole = []
    for _ in range(a.repeats + 1):
        t = time.perf_counter()
        r = pvfc.simulate(pvfc.load_scenario("paper", "plant.type=mujoco"))
        whole.append(time.perf_counter() - t)
    print(
        f"\n`pvfc.simulate(paper, plant.type=mujoco)` (default timestep, compiled driver), "
        f"whole call after compilation: min {min(whole[1:]):.2f} s, loop {r.wall_time_s:.2f} s."
    )
    print(f"\nLoad average {os.getloadavg()[0]:.1f} at the end.")


if __name__ == "__main__":
    main()
