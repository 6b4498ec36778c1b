"""How long the HTML reports take to open in headless Chromium (issue 34), against a
reference page loaded by the same browser in the same sitting.

    python benchmarks/report_open.py [--loads 5]

Issue 34 asks that a 10-minute run's report and a 1000-variant study's report each reach
the load event within 5 s. A load time is the machine's as much as the page's (the CI
machine loaded both pages in 5.7–8.4 s where this project's machine took 2–3 s), so it is
measured here and not asserted in a test; ``tests/test_report.py`` checks what the pages
hold (size, traces, points per trace, rows). The reference is plotly.js alone, embedded
the way the reports embed it, with one empty plot: the part of the load no report can
avoid. Loads are interleaved (reference, run page, study page, reference, ...) so that a
change in the machine's speed during the sitting reaches each page alike; the minimum
and the median of ``--loads`` loads are printed, with each page's ratio to the
reference's.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _reference_page(path: Path) -> Path:
    """plotly.js embedded once and one empty plot, inside the reports' own page frame."""
    from plotly.offline import get_plotlyjs

    path.write_text(
        '<!DOCTYPE html><html><head><meta charset="utf-8"><title>reference</title>'
        f"<script>{get_plotlyjs()}</script></head><body>"
        '<div id="plot-empty"></div><script>Plotly.newPlot("plot-empty", [], {});</script>'
        "</body></html>", encoding="utf-8")  # fmt: skip
    return path


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(exe: str) -> str:
    import subprocess

    out = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
    words = out.split()
    return words[1] if len(words) > 1 else "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loads", type=int, default=5, help="loads of each page (default 5)")
    ap.add_argument("--duration", type=float, default=600.0, help="the run page's seconds")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from browser import CHROMIUM, probe
    from report_pages import long_run_page, study_1000_page

    if CHROMIUM is None:
        sys.exit("Debian's chromium is not installed")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        pages = {
            "reference (plotly.js, one empty plot)": _reference_page(folder / "ref.html"),
            f"run report, paper {args.duration:g} s": long_run_page(folder, args.duration)[1],
            "study report, 1000 variants": study_1000_page(folder),
        }
        times: dict[str, list[float]] = {k: [] for k in pages}
        for _ in range(args.loads):
            for name, page in pages.items():
                r = probe(page, folder)
                assert r["errors"] == [], (name, r["errors"])
                times[name].append(r["load_ms"] / 1e3)
        ref = statistics.median(next(iter(times.values())))
        print(f"machine: {_cpu()}, {os.cpu_count()} cores; chromium {_version(CHROMIUM)}; "
              f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
        print(f"{'page':40s} {'MB':>6s} {'min s':>7s} {'median s':>9s} {'× reference':>12s}")
        for name, page in pages.items():
            t = times[name]
            print(f"{name:40s} {page.stat().st_size / 1e6:6.2f} {min(t):7.2f} "
                  f"{statistics.median(t):9.2f} {statistics.median(t) / ref:12.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
