"""The README's tuning example: the paper preset under joint-encoder noise.

Run: ``python benchmarks/tune_example.py [--steps 30]``. Tunes the observer's (double)
pole, ``K_p``, ``K_d`` and ``γ_ref`` by gradients through the 60 s sampled run (forward
mode), then checks the result: the multipliers before and after (``pvfc.analysis``,
noise-free linearisation), and 60 s runs with the tuning's noise seed and a held-out
one. Writes ``benchmarks/tune_example.json`` (the tuning history included).

The issue asks for the ``experiment`` preset; it does not exist yet, so this tunes
``paper`` with ``sensors.joint_encoder.noise_std = 0.0005`` rad instead.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import pvfc
from pvfc.analysis import analyze, tune

HERE = Path(__file__).resolve().parent
NOISE = "sensors.joint_encoder.noise_std=0.0005"
VARY = ["sensors.observer.poles", "controller.Kp", "controller.Kd", "controller.gamma_ref"]


def metrics(sets, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(pvfc.load_scenario("paper", NOISE, *sets, seed=seed))
    m = r.metrics
    return {
        "status": r.status,
        "contour_error_rms": m["contour_error_rms"],
        "orientation_error_rms": m["orientation_error_rms"],
        "energy_drift": m["energy_drift"],
    }


def summary(a):
    return {
        "stable": a.stable,
        "spectral_radius": a.spectral_radius,
        "modes": [
            {
                "multiplier": [m.multiplier.real, m.multiplier.imag],
                "modulus": m.modulus,
                "time_constant_s": m.time_constant_s,
                "lives_in": m.lives_in(),
            }
            for m in a.multipliers.modes[:6]
        ],
        "margins_stable": a.margins["stable"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--holdout-seed", type=int, default=7)
    args = ap.parse_args()
    pvfc.configure()
    t0 = time.perf_counter()
    res = tune(
        "paper",
        VARY,
        NOISE,
        steps=args.steps,
        learning_rate=args.lr,
        holdout_seed=args.holdout_seed,
        progress=lambda i, n, J: print(f"step {i}/{n}: J = {J:.6g}", flush=True),
    )
    t1 = time.perf_counter()
    tuned = res.overrides()
    before = analyze("paper")
    after = analyze("paper", *tuned)
    record = {
        "tuning": res.to_dict(),
        "tuning_wall_s": t1 - t0,
        "multipliers": {"before": summary(before), "after": summary(after)},
        "runs_60s": {
            "before": {
                "seed_0": metrics([], 0),
                f"seed_{args.holdout_seed}": metrics([], args.holdout_seed),
            },
            "after": {
                "seed_0": metrics(tuned, 0),
                f"seed_{args.holdout_seed}": metrics(tuned, args.holdout_seed),
            },
        },
        "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
    }
    (HERE / "tune_example.json").write_text(json.dumps(record, indent=1, default=float) + "\n")
    print(json.dumps({k: v for k, v in record.items() if k != "tuning"}, indent=1, default=float))
    print(
        "objective",
        res.initial["objective"],
        "->",
        res.best["objective"],
        f"({res.improvement:.1%}); overrides: {tuned}; wall {t1 - t0:.1f} s",
    )


if __name__ == "__main__":
    main()
