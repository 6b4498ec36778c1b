"""The delay/loss study of docs/network.md (issue 30 deliver 5): ``paper`` for 60 s behind
a command channel (``network:``), one-way delay 0–50 ms without loss and Bernoulli loss
0–90 % without delay, for three designs: the paper's (μ = 1), μ = 40 (MODEL.md §7's
choice between the apparent masses) and μ = 40 with the delay-aware orientation loop
(``controller.rotation_compensation`` β*, :func:`pvfc.control.decentralized.rotation_term`),
against the predictions of the force loop (:func:`pvfc.sim.channel.force_loop_poles`,
:func:`~pvfc.sim.channel.force_loop_ms_radius`) and of the orientation loop
(:func:`~pvfc.sim.channel.orientation_loop_poles`,
:func:`~pvfc.sim.channel.orientation_loop_ms_radius`).

    python tools/network_study.py docs/figures/network_study.png

β* is the β that minimises the orientation loop's largest pole over the delays 0–20 ms
(0.01 steps). Every run of one design is one compiled program (the channel's values
are traced). Prints β*, the markdown table the page holds and each design's largest
delay and loss tolerated, predicted and simulated.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import build_checked, simulate_scenario
from pvfc.scenarios.schema import Scenario
from pvfc.sim.channel import (
    force_loop_ms_radius,
    force_loop_poles,
    orientation_loop_ms_radius,
    orientation_loop_poles,
)

DURATION = 60.0
T = 0.002
DELAYS_MS = (0, 2, 4, 6, 10, 20, 30, 50)
LOSSES = (0.0, 0.05, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7, 0.9)
MAX_DELAY = 0.06
#: (label, μ, β or None): the paper's, μ = 40, μ = 40 with β* (set in main)
DESIGNS: list = [("paper (μ = 1)", 1.0, None), ("μ = 40", 40.0, None)]


def scenario(mu: float, delay: float, p: float, beta: float | None = None) -> Scenario:
    d = load_scenario("paper", duration=DURATION).model_dump(mode="json")
    d["controller"]["mu"] = mu
    if beta is not None:
        d["controller"]["rotation_compensation"] = beta
    d["network"] = {"delay": delay, "loss": {"model": "bernoulli", "p": p},
                    "max_delay": MAX_DELAY}  # fmt: skip
    return Scenario.model_validate(d)


def loops(mu: float, beta: float | None):
    """The two loops' inputs: (α, [k…]) of the force loop, the orientation loop's
    arguments but the delay."""
    built = build_checked(scenario(mu, 0.0, 0.0, beta))
    m = run_checks(built)[1].to_dict()
    ks = [k for r in m["robots"] for k in (r["k_forward"], r["k_sideways"])]
    pay = built.believed_payload
    s2 = float(np.sum(np.asarray(pay.attachments) ** 2))
    sens = built.loop.sensors.margin_inputs(built.loop.params().sensors)
    c = built.scenario.controller
    orient = (float(pay.inertia), mu * s2, c.Kp, c.Kd, sens["observer_poles"], T)
    return m["alpha"], ks, orient


def predicted(mu: float, beta: float | None, d: int, p: float) -> tuple[float, float]:
    """The force loop's and the orientation loop's radius (loss: the square root of the
    mean-square radius)."""
    a, ks, orient = loops(mu, beta)
    b = 1.0 if beta is None else beta
    if p == 0:
        rf = max(float(np.max(np.abs(force_loop_poles(a, k, d)))) for k in ks)
        ro = float(np.max(np.abs(orientation_loop_poles(*orient, d, b))))
    else:
        rf = max(force_loop_ms_radius(a, k, d, p) ** 0.5 for k in ks)
        ro = orientation_loop_ms_radius(*orient, d, p, b) ** 0.5
    return rf, ro


def best_beta(mu: float) -> float:
    """β* (the module's docstring)."""
    _, _, orient = loops(mu, None)
    grid = np.round(np.arange(0.5, 1.0 + 1e-9, 0.01), 2)
    worst = [max(float(np.max(np.abs(orientation_loop_poles(*orient, d, b)))) for d in range(11))
             for b in grid]  # fmt: skip
    return float(grid[int(np.argmin(worst))])


def run(mu: float, delay: float, p: float, beta: float | None) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = simulate_scenario(scenario(mu, delay, p, beta))
    m = r.metrics
    drift = m.get("energy_drift") or [np.nan]
    w = np.asarray(r.data["object_omega"])
    e = np.asarray(r.data["object_phi"]) - np.asarray(r.data["phi_desired"])
    e = (e + np.pi) % (2 * np.pi) - np.pi
    last = slice(-int(20.0 / T), None)
    return {
        "status": r.status, "diverged_at": r.diverged_at,
        "contour_rms": m.get("contour_error_rms"),
        "energy_drift": float(np.nanmax(np.abs(drift))),
        "omega_max": float(np.nanmax(np.abs(w))),
        "phi_rms": float(np.sqrt(np.mean(e[last] ** 2))),
    }  # fmt: skip


def _limit(rows, label, axis):
    """The largest delay (ms) or loss (%) of the grid up to which every point is stable,
    predicted and simulated (None: not even the first)."""
    sel = [r for r in rows if r[0] == label and (r[3] == 0.0 if axis == "delay" else r[2] == 0)]
    x = [r[2] if axis == "delay" else 100 * r[3] for r in sel]
    pred = [max(r[4], r[5]) < 1.0 for r in sel]
    sim = [r[6]["status"] == "ok" and r[6]["omega_max"] < 5.0 for r in sel]

    def last_ok(ok):
        best = None
        for xi, o in zip(x, ok, strict=True):
            if not o:
                break
            best = xi
        return best

    return last_ok(pred), last_ok(sim)


def main(figure: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    beta = best_beta(40.0)
    designs = [*DESIGNS, (f"μ = 40, β = {beta:g}", 40.0, beta)]
    print(f"β* = {beta:g}")
    rows = []
    for label, mu, b in designs:
        for dms in DELAYS_MS:
            d = dms / 1000
            rf, ro = predicted(mu, b, int(np.ceil(d / T - 1e-9)), 0.0)
            rows.append((label, mu, dms, 0.0, rf, ro, run(mu, d, 0.0, b)))
        for p in LOSSES[1:]:
            rf, ro = predicted(mu, b, 0, p)
            rows.append((label, mu, 0, p, rf, ro, run(mu, 0.0, p, b)))
    print("| design | delay (ms) | loss | predicted | force-loop radius | orientation radius | "
          "simulated | max \\|φ̇\\| (rad/s) | contour rms, last 20 s (m) | "
          "orientation error rms, last 20 s (rad) | energy drift (J) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, _, dms, p, rf, ro, r in rows:
        ok = r["status"] == "ok"
        sim = "bounded" if ok else f"diverged at {r['diverged_at']:.2f} s"
        if ok and r["omega_max"] >= 5.0:
            sim = "bounded, the object spins"

        def num(v, ok=ok):
            return f"{v:.2e}" if ok else "—"

        print(f"| {label} | {dms} | {100 * p:.0f} % | "
              f"{'stable' if max(rf, ro) < 1 else 'unstable'} | {rf:.4f} | {ro:.6f} | {sim} | "
              f"{r['omega_max']:.2f} | {num(r['contour_rms'])} | {num(r['phi_rms'])} | "
              f"{num(r['energy_drift'])} |")  # fmt: skip
    print()
    for label, _, _ in designs:
        (pd, sd), (pl, sl) = _limit(rows, label, "delay"), _limit(rows, label, "loss")
        print(f"{label}: largest delay tolerated {pd} ms predicted, {sd} ms simulated; "
              f"largest loss {pl} % predicted, {sl} % simulated")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for j, ((label, _, _), c) in enumerate(zip(designs, ("C0", "C3", "C2"), strict=True)):
        for ax, axis in zip(axes, ("delay", "loss"), strict=True):
            sel = [r for r in rows if r[0] == label and
                   (r[3] == 0.0 if axis == "delay" else r[2] == 0)]  # fmt: skip
            x = [r[2] if axis == "delay" else 100 * r[3] for r in sel]
            alive = [DURATION if r[6]["status"] == "ok" else r[6]["diverged_at"] for r in sel]
            ax.semilogy(x, alive, "o-", color=c, label=label)
            spin = [(xi, a) for xi, a, r in zip(x, alive, sel, strict=True)
                    if r[6]["status"] == "ok" and r[6]["omega_max"] >= 5.0]  # fmt: skip
            if spin:
                ax.plot([q[0] for q in spin], [q[1] for q in spin], "x", color=c, ms=10,
                        mew=2)  # fmt: skip
            unstable = [xi for xi, r in zip(x, sel, strict=True) if max(r[4], r[5]) >= 1]
            if unstable:
                ax.plot(unstable, [0.12 * 1.35**j] * len(unstable), "v", color=c, alpha=0.7)
    axes[0].set(xlabel="one-way command delay (ms)", ylabel="time to divergence (s; 60: none)",
                title="delay, no loss", ylim=(0.1, 100))  # fmt: skip
    axes[1].set(xlabel="Bernoulli command loss (%)", ylabel="time to divergence (s; 60: none)",
                title="loss, no delay", ylim=(0.1, 100))  # fmt: skip
    axes[0].legend(fontsize=8, loc="center right", title="▼ predicted unstable, × spins",
                   title_fontsize=7)  # fmt: skip
    fig.tight_layout()
    fig.savefig(figure, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "network_study.png")
