"""The delay/loss study of docs/network.md (issue 30 deliver 5): ``paper`` for 60 s behind
a command channel (``network:``), one-way delay 0–20 ms without loss and Bernoulli loss
0–50 % without delay, for the paper's design (μ = 1) and μ = 40 (MODEL.md §7's choice
between the apparent masses), against the force loop's prediction
(:func:`pvfc.sim.channel.force_loop_poles`, :func:`~pvfc.sim.channel.force_loop_ms_radius`).

    python tools/network_study.py docs/figures/network_study.png

Every run of one design is one compiled program (the channel's values are traced).
Prints the markdown table the page holds.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import build_checked, simulate_scenario
from pvfc.scenarios.schema import Scenario
from pvfc.sim.channel import force_loop_ms_radius, force_loop_poles

DURATION = 60.0
DELAYS_MS = (0, 2, 4, 6, 10, 20)
LOSSES = (0.0, 0.05, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5)
MUS = (1.0, 40.0)


def scenario(mu: float, delay: float, p: float) -> Scenario:
    d = load_scenario("paper", duration=DURATION).model_dump(mode="json")
    d["controller"]["mu"] = mu
    d["network"] = {"delay": delay, "loss": {"model": "bernoulli", "p": p}, "max_delay": 0.05}
    return Scenario.model_validate(d)


def predicted(mu: float, delay_periods: int, p: float) -> tuple[bool, float]:
    m = run_checks(build_checked(scenario(mu, 0.0, 0.0)))[1].to_dict()
    a = m["alpha"]
    worst = 0.0
    for r in m["robots"]:
        for k in (r["k_forward"], r["k_sideways"]):
            if p == 0:
                worst = max(worst, float(np.max(np.abs(force_loop_poles(a, k, delay_periods)))))
            else:
                worst = max(worst, force_loop_ms_radius(a, k, delay_periods, p) ** 0.5)
    return worst < 1.0, worst


def run(mu: float, delay: float, p: float) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = simulate_scenario(scenario(mu, delay, p))
    m = r.metrics
    drift = m.get("energy_drift") or [np.nan]
    return {
        "status": r.status, "diverged_at": r.diverged_at,
        "contour_rms": m.get("contour_error_rms"),
        "energy_drift": float(np.nanmax(np.abs(drift))),
    }  # fmt: skip


def main(figure: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = 0.002
    rows = []
    for mu in MUS:
        for dms in DELAYS_MS:
            d = dms / 1000
            ok, rad = predicted(mu, int(np.ceil(d / T - 1e-9)), 0.0)
            rows.append((mu, dms, 0.0, ok, rad, run(mu, d, 0.0)))
        for p in LOSSES[1:]:
            ok, rad = predicted(mu, 0, p)
            rows.append((mu, 0, p, ok, rad, run(mu, 0.0, p)))
    print("| μ | delay (ms) | loss | predicted (force loop) | radius | simulated | "
          "contour rms, last 20 s (m) | energy drift (J) |")
    print("|---|---|---|---|---|---|---|---|")
    for mu, dms, p, ok, rad, r in rows:
        sim = "stable" if r["status"] == "ok" else f"diverged at {r['diverged_at']:.2f} s"
        cr = "—" if r["status"] != "ok" else f"{r['contour_rms']:.2e}"
        ed = "—" if r["status"] != "ok" else f"{r['energy_drift']:.2e}"
        print(f"| {mu:g} | {dms} | {100 * p:.0f} % | {'stable' if ok else 'unstable'} | "
              f"{rad:.3f} | {sim} | {cr} | {ed} |")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax1, ax2 = axes[0].twinx(), axes[1].twinx()
    for mu, c in zip(MUS, ("C0", "C3"), strict=True):
        sel = [r for r in rows if r[0] == mu and r[2] == 0.0]
        x = [r[1] for r in sel]
        alive = [DURATION if r[5]["status"] == "ok" else r[5]["diverged_at"] for r in sel]
        axes[0].semilogy(x, alive, "o-", color=c, label=f"μ = {mu:g}")
        ax1.plot(x, [r[4] for r in sel], "--", color=c, alpha=0.6)
        sel = [r for r in rows if r[0] == mu and r[1] == 0]
        x = [100 * r[2] for r in sel]
        alive = [DURATION if r[5]["status"] == "ok" else r[5]["diverged_at"] for r in sel]
        axes[1].semilogy(x, alive, "o-", color=c, label=f"μ = {mu:g}")
        ax2.plot(x, [r[4] for r in sel], "--", color=c, alpha=0.6)
    for ax in (ax1, ax2):
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_ylabel("predicted force-loop radius (dashed)")
    axes[0].set(xlabel="one-way command delay (ms)", ylabel="time to divergence (s; 60: none)",
                title="delay, no loss")  # fmt: skip
    axes[1].set(xlabel="Bernoulli command loss (%)", ylabel="time to divergence (s; 60: none)",
                title="loss, no delay")  # fmt: skip
    axes[0].legend(fontsize=8, loc="center right")
    axes[1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(figure, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "network_study.png")
