"""Regions of attraction (issue 31, deliver 3): which steady motions the loop reaches.

The exact small-signal analysis (:mod:`.floquet`, :mod:`.steady`) says whether the
steady motion along the circle is stable; it says nothing of how far from it a run may
start. For each cell of a two-parameter grid this module sets the analysis beside two
runs of the sampled loop (:func:`pvfc.analysis.grid.stability_map`): one started at the
cell's steady motion (the run the analysis predicts) and one from the scenario's own
start (at rest, 0.3 m off the circle on ``paper``), and classifies the cell as

* ``unstable steady motion``: a non-symmetry multiplier outside the unit circle;
* ``stable but not reached from rest``: all multipliers inside, yet the run from the
  start fails (:func:`pvfc.analysis.grid.verdict`: diverged, the task lost or the
  errors growing), so the start lies outside the steady motion's region of attraction;
* ``reached from rest``: stable, and the run from the start converges.

A cell is *confirmed* when the run from its steady motion agrees with the analysis
(converges where it is stable, fails where it is not); a cell whose steady motion
Newton did not find has no class (``None``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from pvfc.analysis.grid import DEFAULT_AXES, StabilityMap, stability_map
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import written
from pvfc.scenarios.load import ScenarioError

UNSTABLE = "unstable steady motion"
NOT_REACHED = "stable but not reached from rest"
REACHED = "reached from rest"
#: the classes, in the order of the maps' legends
CLASSES = (UNSTABLE, NOT_REACHED, REACHED)

#: the two maps of the issue: the body inertia and the joint offset against μ
AXES = {
    "I_b,mu": DEFAULT_AXES,
    "h,mu": {
        "robots.overrides.h": [0.05, 0.07, 0.1, 0.15, 0.2],
        "controller.mu": [0.5, 1.0, 2.0, 4.0, 8.0],
    },
}


def classify(cell: dict) -> tuple[str | None, bool | None]:
    """A stability-map cell's class and whether the run from its steady motion confirms
    the analysis.

    Parameters
    ----------
    cell : dict
        One cell of :class:`~pvfc.analysis.grid.StabilityMap` (``analysis`` and
        ``simulation`` with ``from_rest`` and ``from_steady`` verdicts).

    Returns
    -------
    cls : str or None
        One of :data:`CLASSES`; ``None`` where the analysis has no verdict.
    confirmed : bool or None
        The run from the steady motion agrees with the analysis; ``None`` without runs.
    """
    stable = cell.get("analysis", {}).get("stable")
    if stable is None:
        return None, None
    sim = cell.get("simulation", {})
    rest, steady = sim.get("from_rest"), sim.get("from_steady")
    confirmed = None if steady is None else (steady["verdict"] == "ok") == stable
    if not stable:
        return UNSTABLE, confirmed
    if rest is None:
        return None, confirmed
    return (REACHED if rest["verdict"] == "ok" else NOT_REACHED), confirmed


@dataclass
class RegionMap:
    """The classes of a grid (module notes).

    Attributes
    ----------
    stability : StabilityMap
        The analysis, runs and §7 margins of every cell.
    """

    stability: StabilityMap

    @property
    def axes(self) -> dict:
        """The two parameter keys and their values."""
        return self.stability.axes

    def cells(self) -> list[dict]:
        """Per cell: ``index``, ``values``, ``class``, ``confirmed``, the spectral radius
        and the run from rest's verdict and divergence time (s)."""
        out = []
        for c in self.stability.cells:
            cls, ok = classify(c)
            rest = c.get("simulation", {}).get("from_rest", {})
            out.append({
                "index": c["index"], "values": c["values"], "class": cls, "confirmed": ok,
                "spectral_radius": c.get("analysis", {}).get("spectral_radius"),
                "from_rest": rest.get("verdict"), "diverged_at": rest.get("diverged_at"),
            })  # fmt: skip
        return out

    def cell(self, **values) -> dict:
        """The cell at the given values (by the keys' last part: ``I_b=2.0, mu=2.0``).

        Parameters
        ----------
        **values
            One value per axis, named by the key's last component.

        Returns
        -------
        dict
            As in :meth:`cells`.
        """
        for c in self.cells():
            if all(
                np.isclose(c["values"][k], values[k.rsplit(".", 1)[-1]]) for k in c["values"]
            ):
                return c
        raise KeyError(f"no cell at {values}")

    def table(self) -> str:
        """The map as a Markdown table: rows the first axis, columns the second, each
        entry the class's initial (U unstable, S stable but not reached, R reached), a
        ``?`` where the run from the steady motion contradicts the analysis."""
        (k1, v1), (k2, v2) = self.axes.items()
        short = {UNSTABLE: "U", NOT_REACHED: "S", REACHED: "R", None: "–"}
        grid = {tuple(c["index"]): c for c in self.cells()}
        head = f"| {k1} \\ {k2} | " + " | ".join(f"{b:g}" for b in v2) + " |"
        rows = [head, "|---" * (len(v2) + 1) + "|"]
        for i, a in enumerate(v1):
            e = [short[grid[(i, j)]["class"]] + ("?" if grid[(i, j)]["confirmed"] is False
                                                 else "") for j in range(len(v2))]  # fmt: skip
            rows.append(f"| {a:g} | " + " | ".join(e) + " |")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        """The classes with the stability map's record (plain JSON types)."""
        return {"classes": list(CLASSES), "cells": self.cells(), "table": self.table(),
                "stability_map": self.stability.to_dict()}  # fmt: skip

    def write_json(self, path) -> None:
        """Write :meth:`to_dict` as JSON, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The file to (over)write.
        """
        with written(path, "--json"):  # a full disk: an OutputError, nothing written
            write_text(path, json.dumps(self.to_dict(), indent=2, default=float) + "\n")


def region_map(scenario="paper", axes: str | dict = "I_b,mu", *, duration: float = 30.0,
               progress=None) -> RegionMap:  # fmt: skip
    """The region-of-attraction map of ``scenario`` over two parameters.

    Parameters
    ----------
    scenario
        The base scenario (a circle field: the analysis needs its steady motion).
    axes : str or dict
        ``"I_b,mu"`` or ``"h,mu"`` (:data:`AXES`), or ``{key: values}`` of two keys.
    duration : float
        Simulated time of each cell's two runs (s).
    progress
        Optional ``(stage, done, total)`` callback.

    Returns
    -------
    RegionMap
    """
    if isinstance(axes, str):
        if axes not in AXES:
            raise ScenarioError(f"--roa: unknown map {axes!r}; known: {', '.join(AXES)}")
        axes = AXES[axes]
    return RegionMap(stability_map(scenario, axes, duration=duration, progress=progress))
