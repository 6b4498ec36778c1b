"""Peak memory of long runs (issue 15: a 1-hour run at full rate within 1 GB).

    PYTHONPATH=src python benchmarks/memory.py [--hours 1]

Each run is a fresh process (its peak RSS is ``ru_maxrss``): the paper preset at full
rate (2 ms, every sample logged) for 10 min in memory, 10 min streamed into its result
file (``pvfc.simulate(stream_to=…)``, ``pvfc run --stream``), and ``--hours`` streamed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time, warnings
warnings.simplefilter("ignore")
import pvfc
dur, path = float(sys.argv[1]), sys.argv[2]
t0 = time.perf_counter()
r = pvfc.simulate("paper", duration=dur, stream_to=path or None)
print(json.dumps({"samples": len(r.time), "status": r.status, "call_s": time.perf_counter() - t0,
                  "loop_s": r.wall_time_s,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run(duration: float, streamed: bool) -> dict:
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "result.nc") if streamed else ""
        out = subprocess.run([sys.executable, "-c", CHILD, str(duration), path],
                             capture_output=True, text=True, check=True)  # fmt: skip
        res = json.loads(out.stdout.strip().splitlines()[-1])
        if streamed:
            res["file_mb"] = os.path.getsize(path) / 1024**2
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    a = ap.parse_args()
    print(f"{platform.node()}: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print("| run | samples | peak RSS (MB) | file (MB) | whole call (s) | loop (s) |")
    print("|---|---|---|---|---|---|")
    for label, dur, st in (("10 min, in memory", 600.0, False), ("10 min, streamed", 600.0, True),
                           (f"{a.hours:g} h, streamed", 3600.0 * a.hours, True)):  # fmt: skip
        r = run(dur, st)
        print(f"| {label} | {r['samples']} | {r['peak_mb']:.0f} | "
              f"{r.get('file_mb', float('nan')):.0f} | {r['call_s']:.1f} | {r['loop_s']:.1f} |")


if __name__ == "__main__":
    main()
