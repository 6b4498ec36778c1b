"""The stability map of the paper preset over I_b × μ: analysis, simulation and §7.

Run: ``python benchmarks/stability_map.py [--fine 16] [--duration 30]``. Writes
``benchmarks/stability_map.json`` (every cell's three verdicts and the agreement) and
``docs/figures/stability_map.png`` with the three boundaries:

* the analysis (``pvfc.analysis``): the contour ``ρ = 1`` of the largest non-symmetry
  multiplier, on a finer grid of analyses (continuation from cell to cell);
* MODEL.md §7 (``pvfc check``): where its margins change verdict, on a fine grid;
* the simulation: each cell of the coarse grid run from its steady motion (filled
  markers) and from the preset's initial condition (rings): ok, unstable (the object
  spins: no runaway, so not counted as diverged by the loop), diverged.

It also locates both boundaries along ``I_b = 1 kg m²`` by bisection in ``μ``, for the
analysis and for §7: the force loop's (small μ) and the orientation loop's (large μ).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import pvfc
from pvfc.analysis import analyze, stability_map
from pvfc.analysis.grid import DEFAULT_AXES
from pvfc.control.margins import compute_margins
from pvfc.models import nomad_scout, rod

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def margins_grid(ib: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """§7's verdict (1 stable) of the paper preset on a fine grid (no loop is built)."""
    s = pvfc.load_scenario("paper")
    c = s.controller
    payload = rod(s.payload.half_length, s.payload.mass)
    out = np.zeros((len(ib), len(mu)))
    for i, b in enumerate(ib):
        robot = nomad_scout(I_b=float(b))
        for j, m in enumerate(mu):
            mg = compute_margins(
                robot,
                payload,
                float(m),
                s.sensors.force.bandwidth,
                s.timing.period,
                Kp=c.Kp,
                Kd=c.Kd,
                observer_poles=s.sensors.observer.poles,
            )
            out[i, j] = float(mg.stable)
    return out


def bisect(stable, lo: float, hi: float, rounds: int = 14) -> float:
    """The boundary in ``μ`` between ``lo`` and ``hi`` (geometric bisection)."""
    s_lo = stable(lo)
    for _ in range(rounds):
        mid = float(np.sqrt(lo * hi))
        if stable(mid) == s_lo:
            lo = mid
        else:
            hi = mid
    return float(np.sqrt(lo * hi))


def boundaries(ib: float = 1.0) -> dict:
    """Both boundaries in μ at ``I_b = ib``: analysis and §7."""
    s = pvfc.load_scenario("paper")
    c = s.controller
    payload = rod(s.payload.half_length, s.payload.mass)
    robot = nomad_scout(I_b=ib)

    def by_margins(mu):
        return compute_margins(
            robot,
            payload,
            mu,
            s.sensors.force.bandwidth,
            s.timing.period,
            Kp=c.Kp,
            Kd=c.Kd,
            observer_poles=s.sensors.observer.poles,
        ).stable

    def by_analysis(mu):
        return analyze("paper", f"robots.overrides.I_b={ib}", f"controller.mu={mu}").stable

    out = {}
    for name, f in (("analysis", by_analysis), ("margins", by_margins)):
        out[name] = {
            "force_loop_mu": bisect(f, 0.5, 3.0),
            "orientation_loop_mu": bisect(f, 3.0, 16.0),
        }
    return out


def compute(fine_n: int, duration: float, coarse_file: Path | None) -> dict:
    """Every number of the figure and the README, as one JSON-able record."""
    t0 = time.perf_counter()
    if coarse_file is not None:
        from pvfc.analysis.grid import StabilityMap

        d = json.loads(coarse_file.read_text())["coarse"]
        coarse = StabilityMap(d["axes"], d["cells"], d["duration_s"], d["timings_s"])
    else:
        coarse = stability_map("paper", DEFAULT_AXES, duration=duration)
    t1 = time.perf_counter()
    bounds = boundaries(1.0)
    tb = time.perf_counter()
    ib_c = np.asarray(DEFAULT_AXES["robots.overrides.I_b"])
    mu_c = np.asarray(DEFAULT_AXES["controller.mu"])
    ib_f = np.geomspace(ib_c[0], ib_c[-1], fine_n)
    mu_f = np.geomspace(mu_c[0], mu_c[-1], fine_n)
    fine = stability_map(
        "paper",
        {"robots.overrides.I_b": ib_f.tolist(), "controller.mu": mu_f.tolist()},
        simulate=False,
    )
    t2 = time.perf_counter()
    rho = np.full((len(ib_f), len(mu_f)), np.nan)
    for c in fine.cells:
        i, j = c["index"]
        rho[i, j] = c["analysis"].get("spectral_radius", np.nan)
    return {
        "coarse": coarse.to_dict(),
        "fine_analysis": {
            "I_b": ib_f.tolist(),
            "mu": mu_f.tolist(),
            "spectral_radius": rho.tolist(),
        },
        "boundaries_at_I_b_1": bounds,
        "timings_s": {
            "coarse": coarse.timings.get("total", t1 - t0),
            "bisection": tb - t1,
            "fine_analysis": t2 - tb,
        },
        "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
    }


def plot(record: dict, out: Path) -> None:
    """The figure of :func:`compute`'s record."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D

    fa = record["fine_analysis"]
    ib_f, mu_f, rho = np.asarray(fa["I_b"]), np.asarray(fa["mu"]), np.asarray(fa["spectral_radius"])
    axes = record["coarse"]["axes"]
    ib_c, mu_c = np.asarray(axes["robots.overrides.I_b"]), np.asarray(axes["controller.mu"])
    ib_m = np.geomspace(ib_c[0], ib_c[-1], 120)
    mu_m = np.geomspace(mu_c[0], mu_c[-1], 120)
    marg = margins_grid(ib_m, mu_m)
    bounds = record["boundaries_at_I_b_1"]
    fig, ax = plt.subplots(figsize=(9.6, 5.2))
    X, Y = np.meshgrid(mu_f, ib_f)
    unstable = (rho >= 1.0).astype(float)
    shade = ListedColormap([(1, 1, 1, 0), (0.85, 0.2, 0.2, 0.18)])
    ax.pcolormesh(X, Y, unstable, cmap=shade, vmin=0, vmax=1, shading="nearest")
    ax.contour(X, Y, unstable, levels=[0.5], colors="k", linewidths=2.0)
    Xm, Ym = np.meshgrid(mu_m, ib_m)
    ax.contour(Xm, Ym, marg, levels=[0.5], colors="tab:blue", linewidths=1.6, linestyles="--")
    style = {
        "ok": ("o", "tab:green"),
        "unstable": ("^", "tab:orange"),
        "diverged": ("X", "tab:red"),
    }
    for c in record["coarse"]["cells"]:
        mu = c["values"]["controller.mu"]
        ib = c["values"]["robots.overrides.I_b"]
        m, col = style[c["simulation"]["from_steady"]["verdict"]]
        ax.plot(mu, ib, m, color=col, ms=8, mec="k", mew=0.6, zorder=3)
        _, col = style[c["simulation"]["from_rest"]["verdict"]]
        ax.plot(mu, ib, "o", mfc="none", mec=col, ms=17, mew=1.8, zorder=3)
    for name in ("analysis", "margins"):
        for k in ("force_loop_mu", "orientation_loop_mu"):
            ax.plot(bounds[name][k], 1.0, "|", color="k" if name == "analysis" else "tab:blue",
                    ms=14, mew=2)  # fmt: skip
    ax.set_xlim(mu_c[0] / 1.25, mu_c[-1] * 1.25)
    ax.set_ylim(ib_c[0] / 1.15, ib_c[-1] * 1.15)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("virtual joint mass μ (kg)")
    ax.set_ylabel("robot body inertia $I_b$ (kg m²)")
    ax.set_title("paper preset: exact multipliers vs MODEL.md §7 vs simulation")
    n = len(ib_f)
    handles = [
        Line2D([], [], color="k", lw=2, label=f"analysis ({n}×{n}): ρ = 1\n(shaded: ρ > 1)"),
        Line2D([], [], color="tab:blue", lw=1.6, ls="--", label="MODEL.md §7 margins"),
        *(
            Line2D([], [], ls="", marker=m, color=c, mec="k", label=f"run from the steady\nmotion: {k}")
            for k, (m, c) in style.items()
        ),
        Line2D([], [], ls="", marker="o", mfc="none", mec="0.3", ms=12,
               label="ring: run from the\npreset's start (colour:\nverdict)"),
        Line2D([], [], ls="", marker="|", color="k", ms=12, mew=2,
               label="boundary at $I_b$ = 1 by\nbisection (blue: §7)"),
    ]  # fmt: skip
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fine", type=int, default=20, help="analysis grid size per axis")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated time per cell (s)")
    ap.add_argument("--coarse", type=Path, default=None,
                    help="reuse the coarse grid of an earlier stability_map.json")  # fmt: skip
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw the figure from benchmarks/stability_map.json")  # fmt: skip
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "stability_map.png")
    args = ap.parse_args()
    pvfc.configure()
    path = HERE / "stability_map.json"
    if args.plot_only:
        record = json.loads(path.read_text())
    else:
        record = compute(args.fine, args.duration, args.coarse)
        path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    plot(record, args.out)
    print(f"written: {args.out}, {path}")
    for k, v in record["coarse"]["agreement"].items():
        print(f"{k}: {v['agree']:.1%} of {v['cells']} cells; differ: {v['differ']}")
    print(f"boundaries at I_b = 1: {record['boundaries_at_I_b_1']}")
    print(f"timings: {record['timings_s']}")


if __name__ == "__main__":
    main()
