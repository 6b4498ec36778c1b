"""Tabulate where the test suite's time goes (issue 37).

Usage::

    PVFC_TEST_PROFILE=/tmp/prof python -m pytest -q -n 2   # writes /tmp/prof.gw0.json, …
    python tools/suite_profile.py /tmp/prof [N]

Prints the totals (wall, CPU of the workers, CPU of their subprocesses, XLA backend
compilation, tracing/lowering, persistent-cache retrievals), the N tests with the most
wall time with the same columns, and the N programs (by JAX's name: ``jit(run)`` is a
loop chunk, ``jit(multiply)`` an eager operation) with the most compile seconds, with
how many tests compiled them. The compile and CPU columns are what to compare between
two trees on a shared machine: unlike wall time they hardly move with the load."""

from __future__ import annotations

import glob
import json
import sys

COMPILE = "/jax/core/compile/backend_compile_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
HIT = "/jax/compilation_cache/cache_retrieval_time_sec"


def load(prefix: str) -> list[dict]:
    rows = []
    for f in sorted(glob.glob(prefix + ".*.json")):
        with open(f) as fh:
            rows += json.load(fh)
    return rows


def cols(r: dict) -> tuple:
    e = r["events"]
    return (r["wall"], r["cpu"], r["children_cpu"], e.get(COMPILE, 0.0),
            int(e.get(COMPILE + "#n", 0)), e.get(TRACE, 0.0) + e.get(LOWER, 0.0),
            int(e.get(HIT + "#n", 0)))  # fmt: skip


def main(prefix: str, n: int = 40) -> None:
    rows = load(prefix)
    tot = [sum(c) for c in zip(*(cols(r) for r in rows), strict=True)]
    head = f"{'wall':>8} {'cpu':>8} {'child':>7} {'compile':>8} {'#c':>4} {'trace':>7} {'hits':>4}"
    print(f"{len(rows)} tests")
    print(head + "  test")
    print(f"{tot[0]:8.1f} {tot[1]:8.1f} {tot[2]:7.1f} {tot[3]:8.1f} {tot[4]:4d} {tot[5]:7.1f} "
          f"{tot[6]:4d}  (sum)")  # fmt: skip
    for r in sorted(rows, key=lambda r: -r["wall"])[:n]:
        w, c, ch, co, nc, tr, h = cols(r)
        print(f"{w:8.1f} {c:8.1f} {ch:7.1f} {co:8.1f} {nc:4d} {tr:7.1f} {h:4d}  {r['test']}")
    programs: dict[str, list] = {}
    for r in rows:
        for k, v in r["events"].items():
            if k.startswith("compile:"):
                p = programs.setdefault(k[len("compile:"):], [0.0, 0])
                p[0] += v
                p[1] += 1
    if programs:
        print(f"\n{'compile':>8} {'tests':>5}  program")
        for name, (sec, k) in sorted(programs.items(), key=lambda kv: -kv[1][0])[:n]:
            print(f"{sec:8.1f} {k:5d}  {name}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:3]))
