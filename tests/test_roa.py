"""Regions of attraction (issue 31, deliver 3): the analysis's verdict on the steady
motion beside the runs from it and from rest (pvfc.analysis.roa)."""

import pytest

from pvfc.analysis.grid import StabilityMap
from pvfc.analysis.roa import (
    AXES,
    CLASSES,
    NOT_REACHED,
    REACHED,
    UNSTABLE,
    RegionMap,
    classify,
    region_map,
)


def _cell(i, j, stable, rest, steady):
    sim = {}
    if rest is not None:
        sim["from_rest"] = {"verdict": rest, "status": "ok", "diverged_at": None}
    if steady is not None:
        sim["from_steady"] = {"verdict": steady, "status": "ok", "diverged_at": None}
    return {"index": [i, j], "values": {"robots.overrides.I_b": [1.0, 2.0][i],
                                        "controller.mu": [1.0, 2.0][j]},
            "analysis": {"stable": stable, "spectral_radius": 0.99 if stable else 1.01},
            "simulation": sim}  # fmt: skip


def test_the_three_classes_and_the_confirmation():
    """Unstable whatever the runs say; stable splits by the run from rest; the run
    from the steady motion confirms or contradicts the analysis."""
    assert classify(_cell(0, 0, False, "ok", "diverged")) == (UNSTABLE, True)
    assert classify(_cell(0, 0, False, "diverged", "ok")) == (UNSTABLE, False)
    assert classify(_cell(0, 0, True, "diverged", "ok")) == (NOT_REACHED, True)
    assert classify(_cell(0, 0, True, "unstable", "ok")) == (NOT_REACHED, True)
    assert classify(_cell(0, 0, True, "ok", "ok")) == (REACHED, True)
    assert classify(_cell(0, 0, True, "ok", "diverged")) == (REACHED, False)
    assert classify(_cell(0, 0, None, "ok", "ok")) == (None, None)
    assert classify(_cell(0, 0, True, None, None)) == (None, None)
    assert set(CLASSES) == {UNSTABLE, NOT_REACHED, REACHED}


def test_the_map_table_and_cell_lookup():
    cells = [_cell(0, 0, True, "ok", "ok"), _cell(0, 1, False, "diverged", "diverged"),
             _cell(1, 0, True, "diverged", "ok"), _cell(1, 1, True, "ok", "diverged")]  # fmt: skip
    axes = {"robots.overrides.I_b": [1.0, 2.0], "controller.mu": [1.0, 2.0]}
    m = RegionMap(StabilityMap(axes, cells, 30.0))
    assert m.cell(I_b=2.0, mu=1.0)["class"] == NOT_REACHED
    rows = m.table().splitlines()
    assert rows[2] == "| 1 | R | U |" and rows[3] == "| 2 | S | R? |"
    assert m.to_dict()["cells"][1]["class"] == UNSTABLE
    with pytest.raises(KeyError):
        m.cell(I_b=3.0, mu=1.0)
    with pytest.raises(ValueError, match="unknown map"):
        region_map("paper", "m_b,mu")
    assert set(AXES) == {"I_b,mu", "h,mu"}


@pytest.mark.long  # the warm-up, a continuation and two 30 s runs: 15 min under load
def test_ib_2_mu_2_is_stable_but_not_reached_from_rest():
    """The issue's cell, checked by runs (slow: the paper's warm-up, continuation to the
    cell and two 30 s runs): the steady motion is stable, the run started there
    converges, the run from the preset's start diverges (measured at 5.7 s)."""
    m = region_map("paper", {"robots.overrides.I_b": [2.0], "controller.mu": [2.0]})
    c = m.cell(I_b=2.0, mu=2.0)
    assert c["class"] == NOT_REACHED and c["confirmed"] is True
    assert c["spectral_radius"] < 1.0
    assert c["from_rest"] == "diverged" and 4.0 < c["diverged_at"] < 8.0


def test_the_cli_flag_refuses_an_unknown_map_before_work():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "pvfc", "analyze", "paper", "--roa", "m_b,mu"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 2 and "unknown map" in out.stderr + out.stdout
