"""The paper run's loop and compile time, this tree against another one (e.g. the commit
before a refactor), measured alternately on the same machine in fresh processes.

    git worktree add /tmp/old <commit>
    python3 benchmarks/versions.py /tmp/old [--rounds 5]

Each round runs one process per tree with an empty compilation cache: it compiles the
60 s paper loop once, then times 5 runs of the compiled loop (min). Prints the medians
over rounds and their ratio. Works for the engine of 845c7ca and the closed loop after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

PROBE = r"""
import json, time, jax, jax.numpy as jnp, pvfc
if hasattr(pvfc, "configure"):
    pvfc.configure()
s = pvfc.load_scenario("paper")
try:
    from pvfc.scenarios.build import build
    loop = build(s).loop
except ImportError:  # the engine before the closed loop
    from pvfc.scenarios.build import build_setup
    from pvfc.sim.engine import Engine
    loop = Engine(build_setup(s))
fn = jax.jit(loop.build(loop.n_logs))
c0, p = loop.initial_carry(), loop.params()
t0 = time.perf_counter()
comp = fn.lower(p, c0, jnp.asarray(0)).compile()
t_compile = time.perf_counter() - t0
jax.block_until_ready(comp(p, c0, jnp.asarray(0)))
runs = []
for _ in range(5):
    t0 = time.perf_counter()
    jax.block_until_ready(comp(p, c0, jnp.asarray(0)))
    runs.append(time.perf_counter() - t0)
print(json.dumps({"run": min(runs), "compile": t_compile}))
"""


def probe(src: Path) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, PYTHONPATH=str(src), PVFC_CACHE_DIR=cache)
        out = subprocess.run(
            [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("other", type=Path, help="the other tree (its src/ is imported)")
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    trees = {"this": HERE.parent / "src", "other": a.other / "src"}
    res: dict = {k: [] for k in trees}
    for _ in range(a.rounds):
        for k, src in trees.items():
            res[k].append(probe(src))
    for q in ("run", "compile"):
        this = statistics.median(r[q] for r in res["this"])
        other = statistics.median(r[q] for r in res["other"])
        print(f"{q:8s} this {this:.3f} s   other {other:.3f} s   this/other {this / other:.3f}")


if __name__ == "__main__":
    main()
