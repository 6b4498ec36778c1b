"""pvfc's loop against its floor and against MuJoCo, measured side by side (issue 15).

Run: ``PYTHONPATH=src python benchmarks/floor.py [--repeats 5] [--pvfc-repeats 3]
[--mujoco-repeats 3]`` (needs ``pip install numba``; MuJoCo's column needs
``pip install mujoco``). For a quiet number pin it: ``taskset -c 1 ...``.

What it compares, all in one process, on the ``paper`` preset (60 s, 30 000 sampled
control periods of 2 ms, 2 RK4 substeps each, force filter 10/(s+10), φ observer with
poles −50, dead reckoning):

* **pvfc**: ``pvfc.simulate("paper")`` after its compilation; the loop's own time
  (``Result.wall_time_s``) and the whole call, per control period.
* **the floor**: the same sampled period written as scalar code and compiled with
  ``numba.njit`` (:mod:`floor_kernels`): dead reckoning, the filtered force sensor, the
  observer, every robot's PVFC law and minor loop, the flywheels, the plant's
  evaluation at the period's start and the 2 × 4 RK4 stages (force filters and work
  integrals integrated with the physics), the divergence check and pvfc's full log row,
  for the whole run in one call writing into a preallocated array. Every parameter and
  the initial carry are read from pvfc's own built loop (``build(...).loop``). It is the
  floor because it is what the period costs with nothing around the arithmetic: no
  dispatch, no kernels, no arrays, plain floats in registers. Before it is timed, its
  trajectory is checked against pvfc's: the object's centre, ``φ`` and the robots'
  positions must agree to 1e-9 (m, rad), or the benchmark fails. Timed twice: taking
  RK4's first stage from the evaluation at the period's start (8 evaluations per period,
  the floor, and what pvfc does since session 18: its log reads the period's start from
  the first stage) and evaluating it again as pvfc did before (9).
* **MuJoCo**: the comparable two-robot model from pvfc's own generator
  (``plant.type=mujoco``, :mod:`pvfc.plants.mjcf`) at pvfc's physics step (1 ms),
  stepped with ``mujoco.mj_step`` through the same simulated 60 s, the floor's torques
  replayed period by period (the physics alone, no controller, no sensors; the open-loop
  replay stays on pvfc's path, and how far from it it ends is printed).

It prints the machine, the agreement, and a table of µs per control period with the
ratios pvfc ÷ floor and pvfc ÷ MuJoCo (the issue's targets: pvfc ÷ floor ≤ 2.5, MuJoCo
÷ pvfc ≥ 4); timings are reported, not asserted. On a shared machine compare ratios
from one run, not absolute times from different runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - the benchmark's one requirement beyond pvfc
    sys.exit("benchmarks/floor.py needs numba: pip install numba")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import floor_kernels as fk

import pvfc
from pvfc.control.decentralized import DecentralizedController
from pvfc.fields.circle import CircleField
from pvfc.integrators import RK4
from pvfc.plants.minimal import MinimalPlant
from pvfc.scenarios.build import build
from pvfc.sensors.observer import observer_arrays

PRESET = "paper"
TOLERANCE = 1e-9  # m (positions) and rad (φ)


def machine() -> str:
    """Host, CPU model, cores (and this process's), load average."""
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = os.cpu_count()
    mine = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"{platform.node()}: {model}, {cores} cores (this process on {mine}), "
        f"load average {load}; Python {platform.python_version()}, numba {numba.__version__}"
    )


# -- the floor's inputs, all from pvfc's built loop --------------------------------------
def _robots(rp) -> np.ndarray:
    """Stacked RobotParams → ``(N, 9)`` in floor_kernels' column order."""
    return np.stack([np.asarray(getattr(rp, f), float) for f in fk.ROBOT_FIELDS], axis=1)


def check_structure(loop) -> None:
    """The floor implements this structure only (the ``paper`` preset's); say so if the
    preset changes."""
    pl, se, co, ti = loop.plant, loop.sensors, loop.controller, loop.timing
    opts = pl.model.options
    need = {
        "sampled timing, logging every period": ti.mode == "sampled" and ti.log_every == 1,
        "the minimal plant with RK4": isinstance(pl, MinimalPlant) and pl.method == RK4,
        "no friction, no torque limit, massless castor": (
            float(opts.viscous) == 0 and float(opts.coulomb) == 0
            and float(opts.torque_limit) == float("inf") and not pl.model.castor
        ),
        "no environment": not loop.environment,
        "filtered force, observer, dead reckoning, ideal rate encoders, no noise": (
            se.force_bandwidth is not None and se.observer is not None and se.dead_reckoning
            and not se.counts_per_rev and se.wheel_velocity == "rate" and not se.noisy
            and se.force_saturation is None and not se.joint_counts
            and tuple(se.force_bias) == (0.0, 0.0)
        ),
        "decentralized PVFC, radial, no guard, no compensation": (
            isinstance(co, DecentralizedController) and co.reference.kind == "radial"
            and not co.guard and not co.compensate
        ),
        "the circle field": isinstance(loop.controller.reference.field, CircleField),
    }  # fmt: skip
    missing = [k for k, ok in need.items() if not ok]
    if missing:
        raise SystemExit(f"the floor does not implement this scenario: {missing}")


def floor_inputs(loop) -> dict:
    """Every argument of :func:`floor_kernels.run` (the state ones as fresh copies)."""
    check_structure(loop)
    p = loop.params()
    ctl = p.controller
    f = loop.controller.reference.field
    sign = -1.0 if f.clockwise else 1.0
    F = np.zeros(8)
    F[fk.F_CX], F[fk.F_CY] = f.center
    F[fk.F_R2], F[fk.F_E2] = f.radius**2, f.epsilon**2
    F[fk.F_MV0] = -f.speed
    F[fk.F_HNUM] = sign * 2.0 * f.speed * f.radius  # as CircleField computes it
    F[fk.F_OX], F[fk.F_OY] = loop.controller.reference.center
    K = np.zeros((loop.n, 16))
    K[:, fk.K_ATT : fk.K_ATT + 2] = np.asarray(ctl.attachment)
    K[:, fk.K_TR : fk.K_TR + 2] = np.asarray(ctl.torque_row)
    K[:, fk.K_SQ : fk.K_SQ + 2] = np.asarray(ctl.squeeze)
    for col, name in [
        (fk.K_C, "c"), (fk.K_EN, "energy"), (fk.K_MF, "flywheel"), (fk.K_GAM, "gamma"),
        (fk.K_MU, "mu"), (fk.K_KP, "Kp"), (fk.K_KD, "Kd"), (fk.K_POFF, "phi_off"),
        (fk.K_FF, "feedforward"), (fk.K_INER, "inertia"),
    ]:  # fmt: skip
        K[:, col] = np.asarray(getattr(ctl, name))
    arrays = observer_arrays(p.sensors.observer_poles, loop.timing.period)
    Lg, Phi, G0, G1 = (np.asarray(a, float) for a in arrays)
    O = np.concatenate([Lg, Phi.ravel(), G0, G1])
    pay = p.plant.payload
    S = np.zeros(7)
    S[fk.S_T], S[fk.S_SUB] = loop.timing.period, loop.plant.substeps
    S[fk.S_BW] = float(p.sensors.force_bandwidth)
    S[fk.S_VMAX] = loop.divergence.runaway_speed
    S[fk.S_FMAX] = loop.divergence.runaway_force
    S[fk.S_M], S[fk.S_IO] = float(pay.mass), float(pay.inertia)
    n = loop.timing.n_periods
    t = np.arange(n) * loop.timing.period
    vI = np.broadcast_to(np.asarray(loop.controller.v_I(t), float), (n,)).copy()
    c0 = loop.initial_carry()
    q = c0.plant.q
    y = np.concatenate([
        np.asarray(q.xo), np.asarray(q.phi)[None], np.asarray(q.theta), np.asarray(q.beta),
        np.asarray(q.wheels).ravel(), np.asarray(q.nu), np.asarray(c0.analog).ravel(),
        np.asarray(c0.plant.work),
    ])  # fmt: skip
    obs = c0.sensors.observer
    return {
        "y": y,
        "pose": np.array(c0.sensors.pose_hat),
        "enc": np.array(c0.sensors.enc_prev),
        "z": np.array(obs.z),
        "phip": np.array(obs.phi_prev),
        "started": bool(obs.started),
        # the flywheels' velocities (FlywheelState; the radial reference keeps no state)
        "qF": np.array(getattr(c0.controller, "flywheel", c0.controller)),
        "R": _robots(p.plant.robots),
        "RS": _robots(p.sensors.robots),  # the believed robots (dead reckoning, η)
        "C": _robots(ctl.robot),
        "K": K,
        "PA": np.asarray(pay.attachments, float),
        "F": F,
        "O": O,
        "S": S,
        "vI": vI,
        "rows": np.zeros((n, 11 + 23 * loop.n)),
    }


def run_floor(inputs: dict, reuse_k1: bool = True) -> tuple[np.ndarray, int, float, np.ndarray]:
    """``(log rows, first diverged period or −1, seconds, final plant state)`` of one whole
    floor run."""
    a = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in inputs.items()}
    order = ("y", "pose", "enc", "z", "phip", "started", "qF", "R", "RS", "C", "K", "PA",
             "F", "O", "S", "vI", "rows")  # fmt: skip
    t0 = time.perf_counter()
    k_dead = fk.run(*(a[k] for k in order), reuse_k1)
    wall = time.perf_counter() - t0
    return a["rows"], int(k_dead), wall, a["y"]


def compare(res, rows: np.ndarray, n: int) -> dict[str, float]:
    """Max |pvfc − floor| per compared variable."""
    o = 11 + 20 * n  # the floor's true robot poses
    u = 11 + 18 * n
    e = 11 + 12 * n
    pairs = {
        "object_x": rows[:, 0], "object_y": rows[:, 1], "object_phi": rows[:, 2],
        "robot_x": rows[:, o : o + 3 * n : 3], "robot_y": rows[:, o + 1 : o + 3 * n : 3],
        "robot_theta": rows[:, o + 2 : o + 3 * n : 3],
        "torque_right": rows[:, u : u + 2 * n : 2], "torque_left": rows[:, u + 1 : u + 2 * n : 2],
        "energy": rows[:, e : e + n],
    }  # fmt: skip
    out = {}
    for name, mine in pairs.items():
        theirs = np.asarray(res[name])
        if theirs.shape != mine.shape:
            raise SystemExit(f"{name}: pvfc {theirs.shape} against the floor's {mine.shape}")
        out[name] = float(np.max(np.abs(theirs - mine)))
    return out


# -- timings -------------------------------------------------------------------------
def time_pvfc(repeats: int):
    """``(result, min whole-call s, min loop s)`` of ``pvfc.simulate`` after compiling."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = pvfc.simulate(PRESET)  # compiles (or loads the persistent cache)
        whole, loop = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = pvfc.simulate(PRESET)
            whole.append(time.perf_counter() - t0)
            loop.append(res.wall_time_s)
    return res, min(whole), min(loop)


def time_mujoco(loop, torques: np.ndarray, xo_end: np.ndarray, repeats: int):
    """MuJoCo on pvfc's generated model at pvfc's physics step, the torques ``(K, 2N)``
    replayed per control period: ``(min s, steps per period, instability warnings, final
    distance of MuJoCo's object from ``xo_end``)``, or ``None`` without mujoco."""
    try:
        import mujoco
    except ImportError:
        return None
    step = loop.timing.physics_step
    s = pvfc.load_scenario(PRESET, "plant.type=mujoco", f"plant.mujoco.timestep={step}")
    plant = build(s).loop.plant
    m, d = plant.mj_model, plant.mj_data
    sub = plant.substeps
    best, bad = float("inf"), 0
    for _ in range(repeats):
        plant.reset(loop.initial.plant)
        t0 = time.perf_counter()
        for u in torques:
            d.ctrl[:] = u
            mujoco.mj_step(m, d, sub)
        best = min(best, time.perf_counter() - t0)
        bad = max(bad, int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number))
    q = plant._qadr["object"][0]
    return best, sub, bad, float(np.hypot(*(d.qpos[q : q + 2] - xo_end)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="floor runs timed (best of)")
    ap.add_argument("--pvfc-repeats", type=int, default=3, help="pvfc.simulate calls timed")
    ap.add_argument("--mujoco-repeats", type=int, default=3, help="MuJoCo runs timed")
    a = ap.parse_args(argv)
    pvfc.configure()
    print(f"Machine: {machine()}\n")

    loop = build(pvfc.load_scenario(PRESET)).loop
    n, K = loop.n, loop.timing.n_periods
    inputs = floor_inputs(loop)
    t0 = time.perf_counter()
    run_floor(inputs)  # JIT compilation
    jit_s = time.perf_counter() - t0

    res, whole_s, loop_s = time_pvfc(a.pvfc_repeats)
    if not res.success:
        raise SystemExit(f"pvfc's run failed: {res.message}")
    rows, k_dead, _, y_end = run_floor(inputs)
    if k_dead >= 0:
        raise SystemExit(f"the floor diverged at period {k_dead}")
    diff = compare(res, rows, n)
    print(f"Agreement over {K} periods, max |pvfc − floor|:")
    print(", ".join(f"{k} {v:.2e}" for k, v in diff.items()))
    worst = max(diff[k] for k in ("object_x", "object_y", "object_phi", "robot_x", "robot_y"))
    if not worst <= TOLERANCE:
        raise SystemExit(f"the floor differs from pvfc by {worst:.3e} > {TOLERANCE:g}")
    print(f"positions and φ agree to {worst:.2e} ≤ {TOLERANCE:g} (m, rad)\n")

    floor_s = min(run_floor(inputs)[2] for _ in range(a.repeats))
    floor9_s = min(run_floor(inputs, reuse_k1=False)[2] for _ in range(a.repeats))
    u = 11 + 18 * n
    mj = time_mujoco(
        loop, np.ascontiguousarray(rows[:, u : u + 2 * n]), y_end[:2], a.mujoco_repeats
    )

    per = 1e6 / K  # s per run → µs per period
    sim_s = K * loop.timing.period
    table = [
        ("pvfc loop (`Result.wall_time_s`)", loop_s),
        ("pvfc.simulate, whole call", whole_s),
        ("floor, numba (8 plant evaluations)", floor_s),
        ("floor, numba (9, RK4's first stage again, as pvfc before session 18)", floor9_s),
    ]
    if mj is not None:
        table.append(
            (f"MuJoCo, {mj[1]} × `mj_step` at {loop.timing.physics_step * 1e3:g} ms", mj[0])
        )
    print(f"| {PRESET}, {sim_s:g} s simulated | µs per control period | µs per simulated s |")
    print("|---|---|---|")
    for name, s in table:
        print(f"| {name} | {s * per:.2f} | {s / sim_s * 1e6:.0f} |")
    print()
    print(
        f"pvfc ÷ floor = {loop_s / floor_s:.2f} (target ≤ 2.5; against the 9-evaluation "
        f"floor {loop_s / floor9_s:.2f}); whole call ÷ loop = {whole_s / loop_s:.2f}"
    )
    if mj is not None:
        print(
            f"pvfc ÷ MuJoCo = {loop_s / mj[0]:.2f}, i.e. pvfc {mj[0] / loop_s:.2f}× faster "
            f"per simulated second (target ≥ 4×); MuJoCo instability warnings: {mj[2]}; "
            f"the open-loop replay ends {mj[3] * 1e3:.1f} mm from the floor's object"
        )
    else:
        print("pvfc ÷ MuJoCo: mujoco is not installed (pip install mujoco)")
    print(
        f"(floor JIT compilation {jit_s:.1f} s; best of {a.repeats} floor runs, "
        f"{a.pvfc_repeats} pvfc calls, {a.mujoco_repeats} MuJoCo runs; "
        f"load average now {os.getloadavg()[0]:.2f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
