"""What a user waits for, whole commands in new processes (issue 15).

    PYTHONPATH=src python benchmarks/endtoend.py [--repeats 3] [--batch 256]

* ``pvfc run paper --out DIR``: with an empty compilation cache (a fresh
  ``PVFC_CACHE_DIR``), then warm (min of ``repeats``), with and without figures;
* two ``pvfc run paper`` started at once (warm cache), ``repeats`` pairs: the slower
  loop's time (``summary.json``'s ``wall_time_s``), median over the pairs, against the
  median of ``repeats`` lone runs' (``two_at_once.py`` keeps two loops overlapping for
  seconds; here they overlap only as the start-ups line up);
* ``pvfc.simulate_batch`` of ``--batch`` paper-length variants in chunks of 64, in this
  process and over 2 worker processes (``workers=2``): seconds per run.

Every figure is measured in this one invocation; the machine and its load are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def pvfc_run(out: Path, env: dict, *extra: str) -> tuple[float, dict]:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pvfc", "run", "paper", "--out", str(out), "-q",
                    *extra], env=env, check=True, capture_output=True)  # fmt: skip
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "summary.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=256)
    a = ap.parse_args()
    info = Path("/proc/cpuinfo").read_text().splitlines()
    cpu = next((ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name")), "?")
    print(f"{platform.node()}: {cpu}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.2f}")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        cold_env = {**env, "PVFC_CACHE_DIR": str(d / "cache")}
        w, _ = pvfc_run(d / "cold", cold_env)
        rows.append(("`pvfc run paper`, empty cache", w))
        for label, extra in (("warm cache", ()), ("warm cache, `--no-figures`",
                                                  ("--no-figures",))):  # fmt: skip
            ws = [pvfc_run(d / f"w{i}", cold_env, *extra)[0] for i in range(a.repeats)]
            rows.append((f"`pvfc run paper`, {label} (min of {a.repeats})", min(ws)))
        lones = [pvfc_run(d / f"l{i}", cold_env, "--no-figures")[1]["wall_time_s"]
                 for i in range(a.repeats)]  # fmt: skip
        pairs = []  # each pair's two loop times
        for r in range(a.repeats):
            procs = [subprocess.Popen([sys.executable, "-m", "pvfc", "run", "paper", "--out",
                                       str(d / f"c{r}{i}"), "-q", "--no-figures"], env=cold_env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                     for i in range(2)]  # fmt: skip
            for p in procs:
                p.wait()
            pairs.append([json.loads((d / f"c{r}{i}" / "summary.json").read_text())["wall_time_s"]
                          for i in range(2)])  # fmt: skip
    print("| command | wall (s) |")
    print("|---|---|")
    for name, t in rows:
        print(f"| {name} | {t:.2f} |")
    print()
    lone = statistics.median(lones)
    slower = statistics.median(max(p) for p in pairs)
    print(f"loop time: lone runs {', '.join(f'{t:.3f}' for t in lones)} s (median {lone:.3f}); "
          f"two at once, {a.repeats} pairs: "
          f"{'; '.join(f'{p[0]:.3f} and {p[1]:.3f}' for p in pairs)} s (the slower's median "
          f"{slower:.3f} s, {slower / lone - 1:+.0%})")  # fmt: skip
    print()

    import pvfc

    pvfc.configure()
    over = {"controller.mu": [1.0 + 0.001 * i for i in range(a.batch)]}
    print()
    print(f"| simulate_batch, {a.batch} paper runs of 60 s | wall (s) | s per run |")
    print("|---|---|---|")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pvfc.simulate_batch("paper", {"controller.mu": over["controller.mu"][:64]},
                            chunk_size=64, check=False)  # compile / fill the cache
        for workers in (1, 2):
            t0 = time.perf_counter()
            pvfc.simulate_batch("paper", over, chunk_size=64, check=False, workers=workers)
            t = time.perf_counter() - t0
            print(f"| workers={workers} | {t:.1f} | {t / a.batch:.3f} |")


if __name__ == "__main__":
    main()
