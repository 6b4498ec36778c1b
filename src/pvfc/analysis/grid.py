"""The stability map: analysis, simulation and MODEL.md §7 over a grid of two parameters.

For every cell of a two-parameter grid (by default the body inertia ``I_b`` × the virtual
joint mass ``μ`` of the paper preset) three verdicts:

* **analysis**: all non-symmetry multipliers inside the unit circle (:mod:`.floquet`),
  the steady state followed from cell to cell by continuation (through unstable cells
  too: Newton does not care), so one set of compiled maps serves the grid;
* **simulation**, two runs per cell (all cells of each as one ``vmap``-ed batch): from the
  scenario's own initial condition (``from_rest``), and from the cell's steady motion
  (``from_steady``: the object, its twist, the headings and castors as found; the force
  filters and the flywheels start as any run starts, which perturbs it slightly). The
  analysis is small-signal, so ``from_steady`` is the run it predicts; a large
  transient from rest can leave the region of attraction of a stable steady motion;
* **§7**: the approximate margins of ``pvfc check`` (force loop and orientation loop).

A run's verdict (:func:`verdict`) is ``diverged`` when the loop's divergence check
stopped it, ``unstable`` when it did not stop but lost the task (the object spinning,
``|φ − φ_d| > 0.5`` rad, or off the contour by more than 0.1 m, in the last tenth) or its
errors grow (the last tenth's peak more than twice that of the tenth before the middle),
else ``ok``. The orientation loop's instability at large μ is slow (e-folding in
seconds) and never runs away: the object just spins, which the divergence check does
not count.
"""

from __future__ import annotations

import itertools
import json
import time as _time
import warnings
from dataclasses import dataclass, field

import numpy as np

from pvfc.analysis.analyze import analyze, check_analysable, without_noise
from pvfc.analysis.floquet import multipliers
from pvfc.analysis.steady import (
    SteadyStateError,
    continuation,
    neutral_on_slice,
    steady_from,
)
from pvfc.safeio.atomic import write_text
from pvfc.scenarios.batch import simulate_batch
from pvfc.scenarios.checks import margins_of
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import build_checked

#: the default grid: I_b (kg m²) × μ (kg) about the paper preset (both §7 boundaries)
DEFAULT_AXES = {
    "robots.overrides.I_b": [0.25, 0.5, 0.75, 1.0, 1.5, 2.0],
    "controller.mu": [0.5, 1.0, 2.0, 4.0, 8.0, 16.0],
}


@dataclass
class StabilityMap:
    """Three verdicts per cell (module notes).

    Attributes
    ----------
    axes : the two parameter keys and their values
    cells : one dict per cell: ``values``, ``analysis`` (``stable``, ``spectral_radius``,
        ``dominant`` multiplier, where it lives, the steady-state ``residual``),
        ``simulation`` (``status``, ``diverged_at``), ``margins`` (``stable``, the force
        loop's poles, the orientation loop's largest real part)
    duration : the simulated time of each run (s)
    timings : seconds spent on the analysis, the batch and in all
    """

    axes: dict
    cells: list
    duration: float
    timings: dict = field(default_factory=dict)

    def agreement(self) -> dict:
        """For each pair of verdicts: the fraction of cells where they agree (over the
        cells that have both) and the cells where they differ. A run counts as stable
        when its :func:`verdict` is ``ok``."""

        def ok(c, k):
            if k.startswith("simulation"):
                v = c.get("simulation", {}).get(k.split(":")[1])
                return None if v is None else v["verdict"] == "ok"
            v = c.get(k)
            return None if v is None else v.get("stable")

        out = {}
        pairs = [("analysis", "simulation:from_steady"), ("analysis", "simulation:from_rest"),
                 ("margins", "simulation:from_steady"), ("margins", "simulation:from_rest"),
                 ("analysis", "margins")]  # fmt: skip
        for a, b in pairs:
            both = [c for c in self.cells if ok(c, a) is not None and ok(c, b) is not None]
            if not both:
                continue
            differ = [c["values"] for c in both if ok(c, a) != ok(c, b)]
            out[f"{a} vs {b}"] = {
                "agree": (len(both) - len(differ)) / len(both),
                "cells": len(both),
                "differ": differ,
            }
        return out

    def to_dict(self) -> dict:
        """The map as plain JSON types: axes, duration (s), cells, :meth:`agreement`
        and timings (s)."""
        return {
            "axes": self.axes,
            "duration_s": self.duration,
            "cells": self.cells,
            "agreement": self.agreement(),
            "timings_s": self.timings,
        }

    def write_json(self, path) -> None:
        """Write :meth:`to_dict` as JSON, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The file to (over)write; its parent folders are created.
        """
        write_text(path, json.dumps(self.to_dict(), indent=2, default=float) + "\n")


def _assign(key, value) -> str:
    return f"{key}={json.dumps(value)}"


def verdict(result) -> str:
    """``ok``, ``unstable`` or ``diverged`` for a run of the circle field (module notes).

    Parameters
    ----------
    result
        A :class:`~pvfc.sim.result.Result`.
    """
    if result.status == "diverged":
        return "diverged"
    d = result.data
    f = result.scenario.field
    dist = np.abs(np.hypot(d["object_x"] - f.center[0], d["object_y"] - f.center[1]) - f.radius)
    e = np.abs(np.angle(np.exp(1j * (d["phi_desired"] - d["object_phi"]))))
    n = len(result.time)
    late = slice(int(0.9 * n), n)
    mid = slice(int(0.4 * n), int(0.5 * n))
    if np.max(e[late]) > 0.5 or np.max(dist[late]) > 0.1:
        return "unstable"
    for x in (e, dist):
        if np.max(x[late]) > 2.0 * np.max(x[mid]) and np.max(x[late]) > 1e-6:
            return "unstable"
    return "ok"


def steady_initial(ss) -> dict:
    """The ``initial`` section that starts a run at the steady motion ``ss``.

    Parameters
    ----------
    ss : SteadyState
        The steady motion (:class:`~pvfc.analysis.steady.SteadyState`); its carry's
        plant coordinates are used.

    Returns
    -------
    dict
        ``object`` (``x``, ``y`` in m, ``phi`` in rad), ``velocity`` (the object's twist,
        m/s and rad/s), ``heading`` and ``castor`` (per robot, rad).
    """
    q = ss.carry.plant.q
    return {
        "object": {"x": float(q.xo[0]), "y": float(q.xo[1]), "phi": float(q.phi)},
        "velocity": [float(v) for v in np.asarray(q.nu)],
        "heading": [float(v) for v in np.asarray(q.theta)],
        "castor": [float(v) for v in np.asarray(q.beta)],
    }


def stability_map(
    scenario="paper",
    axes: dict | None = None,
    *,
    duration: float = 30.0,
    settle: float | None = None,
    simulate: bool = True,
    progress=None,
) -> StabilityMap:
    """Analysis, simulation and §7 verdicts over a two-parameter grid.

    Parameters
    ----------
    scenario
        The base scenario (preset name, file or :class:`~pvfc.scenarios.schema.Scenario`).
    axes
        ``{key: values}`` for exactly two scenario keys that are values, not structure
        (default :data:`DEFAULT_AXES`).
    duration
        Simulated time of each cell's run (s).
    settle
        Warm-up of the base scenario's analysis (s; default its duration).
    simulate
        Run the batch (else only the analysis and §7).
    progress
        Optional ``(stage, done, total)`` callback.

    Returns
    -------
    StabilityMap
    """
    t0 = _time.perf_counter()
    axes = dict(DEFAULT_AXES if axes is None else axes)
    if len(axes) != 2:
        raise ValueError(f"axes must name two keys, got {list(axes)}")
    base = load_scenario(scenario) if not hasattr(scenario, "model_dump") else scenario
    check_analysable(base)
    base, _ = without_noise(base)
    (k1, v1), (k2, v2) = axes.items()
    # serpentine order: each cell's steady state continues from its neighbour's
    order = []
    for i, a in enumerate(v1):
        row = [(i, j, a, b) for j, b in enumerate(v2)]
        order += row if i % 2 == 0 else row[::-1]
    a0 = analyze(base, settle=settle)
    maps = a0.maps
    n_null = neutral_on_slice(maps.loop)
    p_prev, r_prev = maps.loop.params(), a0.steady.reduced
    cells: dict = {}
    steadies: dict = {}
    for done, (i, j, a, b) in enumerate(order):
        s = load_scenario(base, _assign(k1, a), _assign(k2, b))
        built = build_checked(s)
        p = built.loop.params()
        m = margins_of(built)
        cell = {
            "index": [i, j],
            "values": {k1: a, k2: b},
            "margins": {
                "stable": bool(m.stable),
                "pole_forward": float(m.robots[0].pole_forward),
                "pole_sideways": float(m.robots[0].pole_sideways),
                "phi_loop_max_real_pole": m.phi_loop_max_real_pole,
            },
        }
        try:
            r, err, steps, iters, hist = continuation(maps, p_prev, r_prev, p, n_null, 1e-11)
            ss = steady_from(maps, p, r, err, hist, iters, steps=steps)
            mu = multipliers(maps, p, ss)
            dom = mu.dominant
            cell["analysis"] = {
                "stable": bool(mu.stable),
                "spectral_radius": float(mu.spectral_radius),
                "dominant": [float(dom.multiplier.real), float(dom.multiplier.imag)],
                "lives_in": dom.lives_in(),
                "residual": float(err),
                "symmetry_deviation": float(max(g.deviation for g in mu.symmetry)),
            }
            p_prev, r_prev = p, r
            steadies[(i, j)] = ss
        except SteadyStateError as e:
            cell["analysis"] = {"stable": None, "error": str(e)}
        cells[(i, j)] = cell
        if progress:
            progress("analysis", done + 1, len(order))
    t1 = _time.perf_counter()
    if simulate:
        idx = list(itertools.product(range(len(v1)), range(len(v2))))
        sim_base = load_scenario(base, duration=duration)
        runs = {
            "from_rest": [{k1: v1[i], k2: v2[j]} for i, j in idx],
            "from_steady": [
                {k1: v1[i], k2: v2[j], "initial": steadies.get((i, j), a0.steady)} for i, j in idx
            ],
        }
        for name, variants in runs.items():
            for o in variants:
                if "initial" in o:
                    o["initial"] = steady_initial(o["initial"])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                batch = simulate_batch(
                    sim_base,
                    variants,
                    progress=(lambda d, t, n=name: progress(n, d, t)) if progress else None,
                )
            for (i, j), res in zip(idx, batch.results, strict=True):
                cells[(i, j)].setdefault("simulation", {})[name] = {
                    "verdict": verdict(res),
                    "status": res.status,
                    "diverged_at": res.diverged_at,
                }
    t2 = _time.perf_counter()
    out = [cells[(i, j)] for i in range(len(v1)) for j in range(len(v2))]
    return StabilityMap(
        axes={k1: list(v1), k2: list(v2)},
        cells=out,
        duration=duration,
        timings={"analysis": t1 - t0, "simulation": t2 - t1, "total": t2 - t0},
    )
