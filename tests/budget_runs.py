"""Shared by tests/test_budget.py and tests/test_plant_lag.py: the settings their energy
budget runs use, and one budget run with its residual."""

import warnings

import numpy as np

import pvfc
from pvfc.scenarios.run import energy_budget
from pvfc.sim.budget import TERMS

#: continuous timing needs ideal sensing (the schema refuses it otherwise)
IDEAL = (
    "timing.mode=continuous", "sensors.force.filter=ideal", "sensors.observer.type=exact",
    "sensors.dead_reckoning=false",
)  # fmt: skip
#: push's pulse moved to t = 1 s, so that 2 s hold it whole
EARLY_PUSH = ("disturbances.0.start=1.0",)


def budget_run(name, *sets, duration):
    """``energy_budget`` of preset ``name`` with ``sets``: the result, each term's array
    and the largest ``|Σ terms − (ΣE(t) − ΣE(0))|`` over the run (J)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = energy_budget(pvfc.load_scenario(name, *sets), duration=duration)
    E = np.asarray(r.data["energy"]).sum(axis=1)
    B = np.stack([np.asarray(r.data[f"budget_{k}"]) for k in TERMS], axis=1)
    return r, dict(zip(TERMS, B.T, strict=True)), np.max(np.abs(B.sum(axis=1) - (E - E[0])))
