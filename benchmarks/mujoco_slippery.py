"""What only MuJoCo can show: the paper's decentralized PVFC on a slippery floor.

Run: ``python benchmarks/mujoco_slippery.py [--duration 60] [--mu 1.0 0.5 ...]``. For
each ground friction coefficient μ the paper scenario runs on the MuJoCo plant
(``plant.type = mujoco``, ``plant.mujoco.friction = μ``) and the script prints one
markdown row: the run's status, the contour error (rms over the last 20 s and at the
end, true object centre), the orientation error, the virtual energy's drift, the
actuators' work, the wheels' slip (rms over the run: longitudinal ``r_w ϕ̇ − (ζ1 ± bζ2)``
and the axle's side velocity) and the dead-reckoning drift at the end (distance and
heading error of robot 1's pose estimate, which its controller believes).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import pvfc
from pvfc.scenarios.build import build
from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.run import result_of
from pvfc.sim.driver import Driver

pvfc.configure()

HEADER = (
    "| μ | status | contour rms, last 20 s (m) | contour at end (m) | orientation rms (rad) "
    "| energy drift | actuator work (J) | slip rms long / side (mm/s) | DR drift at end (m, rad) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def study(mu: float, duration: float, sets: list[str]) -> dict:
    """One run of the paper on MuJoCo at ground friction ``mu``; its figures.

    Parameters
    ----------
    mu
        The ground's friction coefficient.
    duration
        Simulated time (s).
    sets
        More ``key=value`` overrides.
    """
    s = pvfc.load_scenario(
        "paper", "plant.type=mujoco", f"plant.mujoco.friction={mu}", *sets, duration=duration
    )
    built = build(s)
    _, margins = run_checks(built)
    driver = Driver(built.loop)
    t0 = time.perf_counter()
    out = driver.run()
    wall = time.perf_counter() - t0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = result_of(out, built, margins.to_dict())
    d = res.data
    cx, cy = s.field.center
    dist = np.abs(np.hypot(d["object_x"] - cx, d["object_y"] - cy) - s.field.radius)
    slip = driver.raw["slip"][: len(res.time)]
    plant = built.loop.plant
    truth = plant.truth(built.loop.params().plant, out.carry.plant)
    pose_hat = np.asarray(out.carry.sensors.pose_hat)
    pose = np.asarray(truth.robot_pose)
    dr = np.hypot(*(pose_hat[0, :2] - pose[0, :2]))
    dth = float(pose_hat[0, 2] - pose[0, 2])
    ed = res.metrics["energy_drift"]
    return {
        "mu": mu,
        "status": res.status if res.status == "ok" else f"diverged at {res.diverged_at:.2f} s",
        "contour": res.metrics["contour_error_rms"],
        "contour_end": float(dist[-1]),
        "orient": res.metrics["orientation_error_rms"],
        "energy": max(abs(e) for e in ed) if ed and None not in ed else float("nan"),
        "work": float(d["actuator_work"][-1]),
        "slip_long": float(np.sqrt(np.nanmean(slip[..., :2] ** 2)) * 1e3),
        "slip_side": float(np.sqrt(np.nanmean(slip[..., 2] ** 2)) * 1e3),
        "dr": (float(dr), dth),
        "wall": wall,
    }


def row(r: dict) -> str:
    """The markdown row of one :func:`study`."""
    return (
        f"| {r['mu']:g} | {r['status']} | {r['contour']:.2e} | {r['contour_end']:.2e} "
        f"| {r['orient']:.2e} | {r['energy']:.2%} | {r['work']:.3g} "
        f"| {r['slip_long']:.3g} / {r['slip_side']:.3g} | {r['dr'][0]:.2e}, {r['dr'][1]:+.2e} |"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--mu", type=float, nargs="+", default=[1.0, 0.5, 0.3, 0.2, 0.15, 0.1, 0.05])
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    print(HEADER, flush=True)
    for mu in a.mu:
        r = study(mu, a.duration, a.sets)
        print(row(r), f"<!-- {r['wall']:.1f} s -->", flush=True)


if __name__ == "__main__":
    main()
