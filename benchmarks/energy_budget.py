"""The exact energy budget of ``Σ_i E_i`` by cause (docs/passivity.md, pvfc.sim.budget).

Runs each row's scenario with :func:`pvfc.scenarios.run.energy_budget` and prints, per
term of :data:`pvfc.sim.budget.TERMS`, its value at the end of the run (J), and the
change of ``Σ E_i`` it must sum to with the identity's residual::

    python3 benchmarks/energy_budget.py                # every row
    python3 benchmarks/energy_budget.py experiment     # the rows whose name contains it
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

import pvfc
from pvfc.scenarios.run import energy_budget
from pvfc.sim.budget import TERMS

IDEAL = ("timing.mode=continuous", "sensors.force.filter=ideal", "sensors.observer.type=exact",
         "sensors.dead_reckoning=false")  # fmt: skip

ROWS = {
    "experiment 60 s (guard off, the preset)": ("experiment", ()),
    "experiment 60 s, guard on": ("experiment", ("controller.energy_guard=true",)),
    "experiment 60 s, continuous (ideal sensing)": ("experiment", IDEAL),
    "push 30 s": ("push", ()),
    "push 30 s, guard on": ("push", ("controller.energy_guard=true",)),
    "push 30 s, continuous": ("push", IDEAL),
}


def measure(name: str, sets) -> dict:
    """One run's budget at its end: each term (J), ``ΔΣE``, ``ΣE(0)`` and the largest
    ``|Σ terms − ΔΣE|`` over the run."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = energy_budget(pvfc.load_scenario(name, *sets))
    E = np.asarray(r.data["energy"]).sum(axis=1)
    B = np.stack([np.asarray(r.data[f"budget_{k}"]) for k in TERMS], axis=1)
    return {
        "terms": dict(zip(TERMS, B[-1], strict=True)), "dE": E[-1] - E[0], "E0": E[0],
        "residual": float(np.max(np.abs(B.sum(axis=1) - (E - E[0])))),
    }


def main(argv) -> None:
    pick = [k for k in ROWS if not argv or any(a in k for a in argv)]
    print("| run | ΔΣE (J) | " + " | ".join(TERMS) + " | residual (J) |")
    print("|---|---|" + "---|" * len(TERMS) + "---|")
    for row in pick:
        m = measure(*ROWS[row])
        cells = " | ".join(f"{m['terms'][k]:+.4f}" for k in TERMS)
        print(f"| {row} | {m['dE']:+.4f} ({100 * m['dE'] / m['E0']:+.2f} %) | {cells} | "
              f"{m['residual']:.1e} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
