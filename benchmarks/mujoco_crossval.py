"""Cross-validation of the MuJoCo plant against the minimal-coordinate plant (no slip).

Run: ``python benchmarks/mujoco_crossval.py [--set key=value ...] [--figures DIR]``.
Prints markdown (``--figures``: both closed-loop runs' overlaid figures, e.g. the
virtual energy, ``compare_energy.png``):

* **open loop**: the torques logged by a MuJoCo paper run, played through both plants
  (MuJoCo; minimal coordinates by RK4 at 0.25 ms, far more accurate than either
  comparison needs): the largest difference of the object's centre, φ and the
  headings, and the rms difference of the joint forces, over 5, 10 and 60 s;
* **closed loop**: the paper scenario on both plants, the same differences over 10 and
  60 s, and both plants' metrics side by side;
* **contact softness**: the 5 s open-loop difference against the contacts' time
  constant (``plant.mujoco.solref``), the residual's main cause.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import pvfc
from pvfc.plants.minimal import MinimalPlant
from pvfc.scenarios.build import build

pvfc.configure()
T_C = 0.002


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def minimal_open_loop(plant, initial, u):
    """``(xo, phi, theta, lam)`` of the minimal plant under the torques ``u`` (K, N, 2)."""
    mp = MinimalPlant(plant.model, substeps=8)
    pp = mp.params()

    def body(st, uk):
        st, _, log = mp.step(pp, st, uk, 0.0, T_C)
        return st, (log["xo"], log["phi"], log["theta"], log["lam"])

    out = jax.jit(lambda st, u: jax.lax.scan(body, st, u)[1])(mp.init(pp, initial), jnp.asarray(u))
    return [np.asarray(a) for a in out]


def differences(t, a, b, spans):
    """Markdown rows of the largest differences of two runs' signals over ``spans``."""
    rows = []
    for T in spans:
        m = t < T - 1e-9
        e = np.linalg.norm(a["xo"][m] - b["xo"][m], axis=-1)
        ephi = np.abs(wrap(a["phi"][m] - b["phi"][m]))
        eth = np.abs(wrap(a["theta"][m] - b["theta"][m]))
        ef = np.linalg.norm(a["lam"][m] - b["lam"][m], axis=-1)
        fm = np.linalg.norm(a["lam"][m], axis=-1)
        rows.append(
            f"| {T:g} s | {e.max() * 1e3:.3f} | {ephi.max():.2e} | {eth.max():.2e} "
            f"| {np.sqrt(np.mean(ef**2)) * 1e3:.2f} | {np.sqrt(np.mean(fm**2)):.3f} |"
        )
    return rows


HEAD = (
    "| span | object centre, max (mm) | φ, max (rad) | headings, max (rad) "
    "| joint forces, rms (mN) | joint forces, rms size (N) |\n|---|---|---|---|---|---|"
)


def signals(r):
    d = r.data
    return {
        "xo": np.stack([d["object_x"], d["object_y"]], -1),
        "phi": d["object_phi"],
        "theta": d["robot_theta"],
        "lam": np.stack([d["force_x"], d["force_y"]], -1),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--figures", type=Path, help="write both runs' overlaid figures here")
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    runs = {
        p: pvfc.simulate(pvfc.load_scenario("paper", f"plant.type={p}", *a.sets, duration=a.duration))
        for p in ("minimal", "mujoco")
    }
    spans = [s for s in (5.0, 10.0, 60.0) if s <= a.duration]
    if a.figures:
        from pvfc.viz.figures import compare_figures

        compare_figures([runs["minimal"], runs["mujoco"]], ["minimal plant", "MuJoCo plant"], a.figures)

    print("### Open loop: the MuJoCo run's torques through both plants\n")
    print(HEAD)
    r = runs["mujoco"]
    u = np.stack([r["torque_right"], r["torque_left"]], -1)
    b = build(pvfc.load_scenario("paper", "plant.type=mujoco", *a.sets))
    mj, ini = b.loop.plant, b.loop.initial.plant
    o = mj.open_loop(ini, u)
    xo, phi, th, lam = minimal_open_loop(mj, ini, u)
    t = np.arange(u.shape[0]) * T_C
    for line in differences(t, o, {"xo": xo, "phi": phi, "theta": th, "lam": lam}, spans):
        print(line)

    print("\n### Closed loop: the paper scenario on both plants\n")
    print(HEAD)
    for line in differences(runs["minimal"].time, signals(runs["minimal"]), signals(r), spans):
        print(line)
    print("\n| metric | minimal | MuJoCo |\n|---|---|---|")
    for k in ("contour_error_rms", "orientation_error_rms", "speed_ratio", "internal_force_rms",
              "max_torque", "controller_energy"):  # fmt: skip
        print(f"| {k} | {runs['minimal'].metrics[k]:.4g} | {r.metrics[k]:.4g} |")
    ed = [runs[p].metrics["energy_drift"] for p in ("minimal", "mujoco")]
    print(f"| energy_drift | {', '.join(f'{e:+.3%}' for e in ed[0])} "
          f"| {', '.join(f'{e:+.3%}' for e in ed[1])} |")  # fmt: skip

    print("\n### Contact softness: the 5 s open-loop difference against solref's time constant\n")
    print("| solref time constant (s) | object centre, max (mm) | headings, max (rad) |\n|---|---|---|")
    K = round(5.0 / T_C)
    for tc in (0.002, 0.004, 0.008, 0.02):
        b = build(pvfc.load_scenario("paper", "plant.type=mujoco", f"plant.mujoco.solref=[{tc},1]"))
        o = b.loop.plant.open_loop(ini, u[:K])
        e = np.linalg.norm(o["xo"] - xo[:K], axis=-1).max()
        eth = np.abs(wrap(o["theta"] - th[:K])).max()
        print(f"| {tc:g} | {e * 1e3:.3f} | {eth:.2e} |")


if __name__ == "__main__":
    main()
