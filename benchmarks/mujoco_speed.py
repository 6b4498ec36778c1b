"""Speed of the paper run (60 s simulated) on the MuJoCo plant.

Run: ``python benchmarks/mujoco_speed.py [--repeats 3] [--timestep 0.001 0.002]``.
For each MuJoCo timestep: the compilation (first run), then ``repeats`` full runs
reusing the driver's compiled period map (wall and CPU time, min and median), and the
cost of one control period split into its parts: the engine (``advance``: MuJoCo's
substeps) and the compiled Sensors ∘ Controller call. The machine's load average is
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
from pvfc.sim.driver import PIECE, Driver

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
        "| MuJoCo timestep | compile (s) | 60 s run, wall min / median (s) | CPU (s) "
        "| engine per period (µs) | compiled call per period (µs) |\n|---|---|---|---|---|---|"
    )
    for dt in a.timestep:
        s = pvfc.load_scenario("paper", "plant.type=mujoco", f"plant.mujoco.timestep={dt}")
        driver = Driver(build(s).loop)
        first = driver.run()
        walls, cpus = [], []
        for _ in range(a.repeats):
            c0 = time.process_time()
            r = driver.run()
            cpus.append(time.process_time() - c0)
            walls.append(r.timings["run_s"])
            assert r.status["status"] == "ok", r.status
        engine, call = per_period(driver)
        print(
            f"| {dt * 1e3:g} ms | {first.timings['compile_s']:.2f} | {min(walls):.2f} / "
            f"{statistics.median(walls):.2f} | {min(cpus):.2f} | {engine:.0f} | {call:.0f} |",
            flush=True,
        )
    print(f"\nLoad average {os.getloadavg()[0]:.1f} at the end.")


if __name__ == "__main__":
    main()
