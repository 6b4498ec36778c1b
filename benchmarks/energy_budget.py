"""The exact energy budget of ``Σ_i E_i`` by cause (docs/passivity.md, pvfc.sim.budget).

Runs each row's scenario with :func:`pvfc.scenarios.run.energy_budget` and prints, per
term of :data:`pvfc.sim.budget.TERMS`, its value at the end of the run (J), and the
change of ``Σ E_i`` it must sum to with the identity's residual::

    python3 benchmarks/energy_budget.py                # every row
    python3 benchmarks/energy_budget.py experiment     # the rows whose name contains it
    python3 benchmarks/energy_budget.py --rates        # the noise's power against a push's

``--rates``: each robot's virtual energy's rate of change averaged over 0.25 s (a
first-order filter), its mean and largest after 2 s for 20 s of ``paper`` with 1 mrad of
joint noise (guard off), and its largest during ``push``'s pulse (no noise).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
from scipy import signal

import pvfc
from pvfc.scenarios.run import energy_budget
from pvfc.sim.budget import TERMS

IDEAL = ("timing.mode=continuous", "sensors.force.filter=ideal", "sensors.observer.type=exact",
         "sensors.dead_reckoning=false")  # fmt: skip

NOISE = "sensors.joint_encoder.noise_std=0.001"

ROWS = {
    "experiment 60 s (guard off, the preset)": ("experiment", ()),
    "experiment 60 s, guard on": ("experiment", ("controller.energy_guard=true",)),
    "experiment 60 s, continuous (ideal sensing)": ("experiment", IDEAL),
    "push 30 s": ("push", ()),
    "push 30 s, guard on": ("push", ("controller.energy_guard=true",)),
    "push 30 s, continuous": ("push", IDEAL),
    "push 30 s, continuous, guard on": ("push", (*IDEAL, "controller.energy_guard=true")),
    "paper 60 s, 1 mrad joint noise": ("paper", (NOISE,)),
    "paper 60 s, 1 mrad joint noise, guard on": ("paper", (NOISE, "controller.energy_guard=true")),
    "push 30 s, 1 mrad joint noise": ("push", (NOISE,)),
    "push 30 s, 1 mrad joint noise, guard on": ("push", (NOISE, "controller.energy_guard=true")),
}


def measure(name: str, sets) -> dict:
    """One run's budget at its end: each term (J), ``ΔΣE``, ``ΣE(0)`` and the largest
    ``|Σ terms − ΔΣE|`` over the run."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = energy_budget(pvfc.load_scenario(name, *sets))
    E = np.asarray(r.data["energy"]).sum(axis=1)
    B = np.stack([np.asarray(r.data[f"budget_{k}"]) for k in TERMS], axis=1)
    Ei = np.asarray(r.data["energy"])
    return {
        "terms": dict(zip(TERMS, B[-1], strict=True)), "dE": E[-1] - E[0], "E0": E[0],
        "residual": float(np.max(np.abs(B.sum(axis=1) - (E - E[0])))),
        "per_robot": Ei[-1] / Ei[0] - 1.0,
    }


def rates(window: float = 0.25) -> None:
    """The ``--rates`` numbers (module docstring)."""

    def lp_rate(name, *sets, duration):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = pvfc.simulate(pvfc.load_scenario(name, *sets), duration=duration)
        t, E = np.asarray(r.time), np.asarray(r.data["energy"])
        T = t[1] - t[0]
        a = T / window
        return t[1:], signal.lfilter([a], [1.0, a - 1.0], np.diff(E, axis=0) / T, axis=0)

    t, p = lp_rate("paper", NOISE, duration=20.0)
    w = t > 2.0
    print(f"paper, 1 mrad, guard off: mean {p[w].mean(axis=0)} W, largest {p[w].max(axis=0)} W")
    t, p = lp_rate("push", duration=14.0)
    w = (t > 9.5) & (t < 11.5)
    print(f"push's pulse: largest {p[w].max(axis=0)} W")


def main(argv) -> None:
    if argv == ["--rates"]:
        rates()
        return
    pick = [k for k in ROWS if not argv or any(a in k for a in argv)]
    print("| run | ΔΣE (J) | " + " | ".join(TERMS) + " | residual (J) | E_i(end)/E_i(0) − 1 |")
    print("|---|---|" + "---|" * len(TERMS) + "---|---|")
    for row in pick:
        m = measure(*ROWS[row])
        cells = " | ".join(f"{m['terms'][k]:+.4f}" for k in TERMS)
        pct = ", ".join(f"{100 * x:+.1f} %" for x in m["per_robot"])
        print(f"| {row} | {m['dE']:+.4f} ({100 * m['dE'] / m['E0']:+.2f} %) | {cells} | "
              f"{m['residual']:.1e} | {pct} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
