"""Exact stability of the sampled closed loop, and gains tuned through the simulation.

Two uses of the loop as a pure, differentiable function of its parameters and state
(:meth:`pvfc.sim.loop.ClosedLoop.step`):

* :func:`analyze`: the steady motion along the circle field as a fixed point of the
  one-period map in the frame rotating with the object (:mod:`.steady`), and the
  eigenvalues of that map's Jacobian over the full carry (:mod:`.floquet`): the
  multipliers of plant, filters, observer, dead reckoning and flywheels sampled at the
  control period together, with the symmetry multipliers set apart;
* :func:`tune`: gradient descent through a whole run (:mod:`.tune`).

:func:`stability_map` sets the analysis beside the simulation and MODEL.md §7 over a
grid of two parameters (:mod:`.grid`).
"""

from __future__ import annotations

from pvfc.analysis.analyze import Analysis, AnalysisError, analyze, contour_rate, measured_rate
from pvfc.analysis.floquet import Mode, Multipliers, SymmetryGroup
from pvfc.analysis.grid import StabilityMap, stability_map
from pvfc.analysis.steady import SteadyState, SteadyStateError

# after the submodules: the function ``tune`` shadows the module ``pvfc.analysis.tune``
from pvfc.analysis.tune import Objective, TuneResult, tune

__all__ = [
    "Analysis",
    "AnalysisError",
    "Mode",
    "Multipliers",
    "Objective",
    "StabilityMap",
    "SteadyState",
    "SteadyStateError",
    "SymmetryGroup",
    "TuneResult",
    "analyze",
    "contour_rate",
    "measured_rate",
    "stability_map",
    "tune",
]
