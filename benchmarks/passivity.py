"""Passivity under sensor noise (docs/passivity.md): each robot's virtual-energy growth
over 60 s of the paper preset against joint-encoder noise and resolution, with and
without the energy guard, and against a slower observer (the other remedy measured).

    python3 benchmarks/passivity.py        # writes benchmarks/passivity.md
"""

from __future__ import annotations

import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

import pvfc

HERE = Path(__file__).resolve().parent


def row(*sets):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(pvfc.load_scenario("paper", *sets))
    m = r.metrics
    return (
        max(m["energy_excess"]), float(np.mean(m["energy_drift"])), m["speed_ratio"],
        m["contour_error_rms"], m["orientation_error_rms"], r.status,
    )  # fmt: skip


def fmt(v):
    ex, dr, sr, ce, oe, st = v
    return f"{ex:+.1%} | {dr:+.1%} | {sr:.3f} | {ce:.1e} | {oe:.1e}" + ("" if st == "ok" else " (diverged)")


def main():
    pvfc.configure()
    lines = [
        "# Passivity under sensor noise",
        "",
        f"Machine: {os.cpu_count()} cores ({platform.machine()}), {time.strftime('%Y-%m-%d')}. "
        "Written by `benchmarks/passivity.py`: the `paper` preset, 60 s, sampled at 2 ms, "
        "observer poles −50 unless said. Columns: the largest rise of a robot's virtual "
        "energy above E_i(0) (`energy_excess`), the mean drift at 60 s, the speed ratio, "
        "the contour and orientation errors over the last 20 s.",
        "",
        "| joint encoder | remedy | energy excess | drift | speed ratio | contour (m) | orientation (rad) |",
        "|---|---|---|---|---|---|---|",
    ]
    cases = [(f"noise {s * 1e3:g} mrad", [f"sensors.joint_encoder.noise_std={s}"])
             for s in (0.0, 0.0001, 0.0003, 0.001, 0.003)]
    cases += [(f"{c} counts/rev", [f"sensors.joint_encoder.counts_per_rev={c}"])
              for c in (65536, 16384, 4096)]
    for name, sets in cases:
        for label, extra in (("none", []), ("energy guard", ["controller.energy_guard=true"]),
                             ("observer poles −20", ["sensors.observer.poles=[-20,-20]"])):
            v = row(*sets, *extra)
            lines.append(f"| {name} | {label} | {fmt(v)} |")
            print(lines[-1], flush=True)
    lines.append("")
    (HERE / "passivity.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
