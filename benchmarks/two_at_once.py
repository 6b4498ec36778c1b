"""Two loops at once against one alone, for pvfc and for its scalar floor (issue 15).

    PYTHONPATH=src python benchmarks/two_at_once.py [--seconds 6]

`endtoend.py` starts two ``pvfc run paper`` at once and compares their loop times with a
lone run's; but a warm run's loop is ~0.08 s of a ~2 s command, so whether the two loops
overlap at all depends on how the start-ups line up. Here each process runs its loop
again and again over the same window of wall time (they wait for a common start), so
the loops do overlap for the whole window, and the median of each process's runs is
compared with a lone process's median:

* **pvfc**: ``pvfc.simulate("paper")``'s loop (``Result.wall_time_s``), after compiling;
* **the floor**: the numba kernel of :mod:`floor` on the same run (no JAX, no XLA
  threads: plain scalar code on one core), which shows what the machine itself does to
  two CPU-bound processes (shared caches, memory, the hypervisor).

If pvfc's slowdown is the floor's, pvfc's placement of its threads costs nothing more.
Every figure comes from this one invocation; the machine and its load are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def _child(kind: str, start: float, seconds: float) -> None:
    """One process: warm up, wait for ``start`` (epoch s), run until ``start + seconds``,
    print the runs' times as JSON."""
    warnings.simplefilter("ignore")
    import pvfc

    pvfc.configure()
    if kind == "pvfc":

        def once() -> float:
            return pvfc.simulate("paper").wall_time_s

    else:
        sys.path.insert(0, str(ROOT))
        import floor

        from pvfc.scenarios.build import build

        inputs = floor.floor_inputs(build(pvfc.load_scenario("paper")).loop)

        def once() -> float:
            return floor.run_floor(inputs)[2]

    once()  # compiles (or loads the caches)
    while time.time() < start:
        time.sleep(0.001)
    times = []
    while time.time() < start + seconds or len(times) < 3:
        times.append(once())
    print(json.dumps(times))


def _run(kind: str, n: int, seconds: float) -> list[float]:
    """The median loop time of each of ``n`` processes running at once."""
    start = time.time() + 12.0  # after every process's start-up and warm-up
    env = {**os.environ, "PYTHONPATH": str(ROOT.parent / "src")}
    procs = [subprocess.Popen([sys.executable, __file__, "--child", kind, str(start),
                               str(seconds)], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(n)]  # fmt: skip
    out = []
    for p in procs:
        text, _ = p.communicate()
        if p.returncode:
            raise SystemExit(f"{kind} child failed ({p.returncode})")
        out.append(statistics.median(json.loads(text.strip().splitlines()[-1])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child[0], float(a.child[1]), float(a.child[2]))
        return
    info = Path("/proc/cpuinfo").read_text().splitlines()
    cpu = next((ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name")), "?")
    print(f"{os.uname().nodename}: {cpu}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    print()
    print("| loop | one process (median, s) | two at once (medians, s) | slower ÷ lone |")
    print("|---|---|---|---|")
    for kind in ("pvfc", "floor"):
        (lone,) = _run(kind, 1, a.seconds)
        both = _run(kind, 2, a.seconds)
        label = "pvfc `simulate(\"paper\")`" if kind == "pvfc" else "numba floor"
        print(f"| {label} | {lone:.4f} | {both[0]:.4f}, {both[1]:.4f} | "
              f"{max(both) / lone:.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
