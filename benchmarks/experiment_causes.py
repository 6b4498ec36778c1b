"""What each imperfection of the `experiment` preset does (docs/experiment.md, issue 28).

Runs the preset for 60 s as shipped and with one mechanism switched off or back to the
preset of commit 2986df8 at a time, and prints per run: each robot's virtual energy at
60 s against E(0), its largest rise after 1 s, the contour error rms and the speed
ratio (over the last 20 s), the internal force ``λ_I`` rms, its rms low-passed at 1 Hz
(2nd-order Butterworth, zero phase) and its median power frequency (Welch)::

    python3 benchmarks/experiment_causes.py            # every row (~10 runs)
    python3 benchmarks/experiment_causes.py friction   # the rows whose name contains it
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
from scipy import signal

import pvfc
from pvfc.scenarios.build import build_payload
from pvfc.sim.metrics import _internal_force

#: the preset of 2986df8 (guard on, 2 ms difference, 0.2 N force noise, 4096-count joint
#: encoder, friction 100× too small, compensated at 80 %)
OLD = (
    "controller.energy_guard=true", "sensors.encoders.velocity=difference",
    "sensors.force.noise_std=0.2", "sensors.joint_encoder.counts_per_rev=4096",
    "plant.viscous=0.0002", "plant.coulomb=0.0004", "plant.castor_rolling=0",
    "controller.model.friction.viscous=0.0002", "controller.model.friction.coulomb=0.0004",
    "controller.compensation=0.8",
)  # fmt: skip

ROWS = {
    "preset": (),
    "friction off (plant and compensation)": (
        "plant.coulomb=0", "plant.viscous=0", "plant.castor_rolling=0", "controller.compensation=0",
    ),
    "friction compensated exactly (believed = true totals)": (
        "controller.model.friction.coulomb=0.075", "controller.model.friction.viscous=0.005",
    ),
    "castor resistance off (believed = the wheels' true)": (
        "plant.castor_rolling=0", "controller.model.friction.coulomb=0.05",
        "controller.model.friction.viscous=0.005",
    ),
    "2 ms difference instead of the tracking loop": ("sensors.encoders.velocity=difference",),
    "force noise off": ("sensors.force.noise_std=0",),
    "force noise off, 2 ms difference": (
        "sensors.force.noise_std=0", "sensors.encoders.velocity=difference",
    ),
    "4096-count joint encoder": ("sensors.joint_encoder.counts_per_rev=4096",),
    "dead reckoning off": ("sensors.dead_reckoning=false",),
    "energy guard on": ("controller.energy_guard=true",),
    "old preset (2986df8)": OLD,
    "old preset, guard off": (*OLD, "controller.energy_guard=false"),
}  # fmt: skip


def measure(*sets: str) -> dict:
    """One 60 s run of `experiment` with ``sets``: the numbers of the module docstring."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = pvfc.load_scenario("experiment", *sets)
        r = pvfc.simulate(s)
    t, E = np.asarray(r.time), np.asarray(r.data["energy"])
    lam = _internal_force(r.data, np.ones(len(t), bool), build_payload(s).attachments)
    fs = 1.0 / s.timing.period
    w = t >= t[-1] - s.metrics.last
    low = signal.sosfiltfilt(signal.butter(2, 1.0, fs=fs, output="sos"), lam)
    nu, P = signal.welch(lam[w] - lam[w].mean(), fs=fs, nperseg=1024)
    c = np.cumsum(P)
    return {
        "energy_60s": E[-1] / E[0] - 1.0,
        "rise_after_1s": np.max(E[t >= 1.0], axis=0) / E[0] - 1.0,
        "contour_rms": r.metrics["contour_error_rms"],
        "speed_ratio": r.metrics["speed_ratio"],
        "internal_rms": float(np.sqrt(np.mean(lam[w] ** 2))),
        "internal_low_rms": float(np.sqrt(np.mean(low[w] ** 2))),
        "median_hz": float(nu[np.searchsorted(c, c[-1] / 2)]),
    }


def main(argv) -> None:
    pick = [k for k in ROWS if not argv or any(a in k for a in argv)]
    print("| run | energy at 60 s | largest rise after 1 s | contour rms (m) | speed ratio "
          "| λ_I rms (N) | λ_I < 1 Hz rms (N) | λ_I median frequency (Hz) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name in pick:
        m = measure(*ROWS[name])
        pct = lambda x: ", ".join(f"{100 * v:+.1f} %" for v in x)  # noqa: E731
        print(f"| {name} | {pct(m['energy_60s'])} | {pct(m['rise_after_1s'])} | "
              f"{m['contour_rms']:.2e} | {m['speed_ratio']:.3f} | {m['internal_rms']:.2f} | "
              f"{m['internal_low_rms']:.3f} | {m['median_hz']:.0f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
