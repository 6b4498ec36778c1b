"""Throughput of `pvfc sweep` (issue 17): variants per second with 1 and 2 local Dask
workers, and `simulate_batch` in one process, on the robustness study's continuous keys.

    PYTHONPATH=src python benchmarks/sweep.py [--samples N] [--duration S] [--chunk C]

Each configuration runs once after a warm-up that fills the compilation cache, into a
temporary folder (nothing is written elsewhere). The study's samples are of one
structure group (the friction and noise levels are fixed), so every configuration
compiles the same program.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
import warnings

import pvfc
from pvfc.study import plan, sweep


def study(samples: int, duration: float, chunk: int) -> dict:
    rel = {"type": "uniform", "low": 0.8, "high": 1.2, "relative": True}
    return {
        "name": "robustness_bench",
        "base": "experiment",
        "set": {"duration": duration, "metrics.last": min(20.0, duration / 2)},
        "random": {
            **{f"robots.each.{i}.{k}": rel for i in (0, 1) for k in ("m_b", "I_b", "I_w")},
            "payload.mass": rel,
            "initial.object.x": {"type": "uniform", "low": 1.2, "high": 1.4},
            "initial.object.y": {"type": "uniform", "low": -0.1, "high": 0.1},
        },
        "samples": samples,
        "seed": 17,
        "chunk_size": chunk,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--chunk", type=int, default=16)
    a = ap.parse_args()
    st = study(a.samples, a.duration, a.chunk)
    n = len(plan(st).variants)
    print(f"{platform.node()}: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"{n} variants of {a.duration:g} s, chunks of {a.chunk}")  # fmt: skip
    pvfc.configure()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        # warm-up: fills the persistent compilation cache for B = chunk
        warm = {**st, "samples": a.chunk, "name": "warm"}
        sweep(warm, f"{d}/warm", workers=0)
        p = plan(st)
        over = [p.variants[i] for i in range(n)]
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pvfc.simulate_batch(p.base, over, chunk_size=a.chunk, check=False)
        rows.append(("simulate_batch, one process", time.perf_counter() - t0))
        for w in (1, 2):
            t0 = time.perf_counter()
            sweep(st, f"{d}/w{w}", workers=w)
            rows.append((f"pvfc sweep, {w} worker{'s' * (w > 1)}", time.perf_counter() - t0))
    print("| configuration | wall (s) | variants/s |")
    print("|---|---|---|")
    for name, t in rows:
        print(f"| {name} | {t:.1f} | {n / t:.2f} |")
    print(f"2 workers / 1 worker: {rows[1][1] / rows[2][1]:.2f}x")


if __name__ == "__main__":
    main()
