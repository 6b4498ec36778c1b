"""The report pages that tests/test_report.py checks and benchmarks/report_open.py times:
a tiny study, a 10-minute run's page and a 1000-variant study's page."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import pvfc
from pvfc.sim.result import Result
from pvfc.study.html import study_html_report
from pvfc.viz.report import html_report

#: 2 × 2 grid points × 2 random draws of the paper, 0.5 s each
STUDY = {
    "name": "tiny_html",
    "base": "paper",
    "set": {"duration": 0.5, "metrics.last": 0.5},
    "grid": {"controller.mu": [0.5, 2.0], "robots.each.1.m_b": [23.0, 25.0]},
    "random": {"payload.mass": {"type": "uniform", "low": 0.9, "high": 1.1, "relative": True}},
    "samples": 2,
    "chunk_size": 8,
}


def long_run_page(folder: Path, duration: float = 600.0) -> tuple[Result, Path]:
    """The paper preset run for ``duration`` seconds and its HTML report in ``folder``."""
    run = pvfc.simulate(pvfc.load_scenario("paper", duration=duration))
    return run, html_report(run, folder / "long.html")


def study_1000_page(folder: Path) -> Path:
    """The HTML report of a 1000-variant study (5 × 5 grid × 40 random draws) in
    ``folder/study``. The page's size and opening time depend on the study's table only:
    the table is laid out by the study's own plan and writers, its metric values are
    made up, since the real sweep takes ~150 s on two cores (measured once on the real
    one: 5.3 MB, load event at 3.0 s)."""
    from pvfc.study import plan
    from pvfc.study.run import METRICS, _new_manifest, _write_manifest, _write_parquet

    p = plan({**STUDY, "grid": {"controller.mu": [0.25, 0.5, 1.0, 2.0, 4.0],
                                "robots.overrides.I_b": [0.1, 0.2, 0.4, 0.8, 1.6]},
              "samples": 40, "chunk_size": 250})  # fmt: skip
    assert len(p.variants) == 1000
    rng = np.random.default_rng(0)
    rows = []
    for vid, over in enumerate(p.variants):
        ok = over["controller.mu"] >= over["robots.overrides.I_b"]
        rows.append({"id": vid, **over, "status": "ok" if ok else "diverged",
                     "diverged_at": None if ok else 0.1, "reason": "", "warnings": "",
                     "predicted_stable": bool(ok or rng.uniform() < 0.1),
                     "contour_error_rms": rng.uniform(0.29, 0.3),
                     "orientation_error_rms": rng.uniform(0.004, 0.009),
                     "energy_drift_0": rng.normal(0, 0.002),
                     "energy_drift_1": rng.normal(0, 0.002)})  # fmt: skip
    out = folder / "study"
    out.mkdir()
    _write_manifest(out, _new_manifest(p))
    _write_parquet(out / METRICS, rows, p.keys)
    return study_html_report(out, out / "report.html")
