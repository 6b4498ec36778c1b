"""Every preset's arrays, saved or compared bit for bit (refactors: "the commit before").

    python tools/baseline.py save  BASE.npz     # on the commit before the change
    python tools/baseline.py check BASE.npz     # after it: identical, or each difference

Runs every packaged preset at its own settings (durations capped at ``--cap`` seconds so
a full sitting stays a few minutes) plus variants that reach the other code paths:
continuous timing, the DAE-free tracking and centralized controllers, a batch, a
self-paced field under obstacles. Each array is compared with ``np.array_equal`` (NaN
equal to NaN); ``check`` prints the largest difference relative to each variable's scale
(``max |x|``), and both numbers, where one is not identical: a variable that is zero up to
rounding (a heading held at 0) then shows as O(1) relative and ~1e-12 absolute.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np


def _variants() -> dict[str, tuple[str, dict]]:
    from pvfc.scenarios.load import preset_names

    ideal = {"sensors__force__filter": "ideal", "sensors__observer__type": "exact",
             "sensors__dead_reckoning": False}
    v = {name: (name, {}) for name in preset_names()}
    v["paper/continuous"] = ("paper", {"timing__mode": "continuous", **ideal})
    v["paper/centralized"] = ("paper", {"controller__type": "centralized"})
    v["paper/tracking"] = ("paper", {"controller__type": "tracking"})
    v["paper/unfiltered"] = ("paper", {"sensors__force__filter": "ideal"})
    v["experiment/noguard"] = ("experiment", {"controller__energy_guard": False})
    v["figure_eight/continuous"] = ("figure_eight", {"timing__mode": "continuous", **ideal})
    return v


def collect(cap: float) -> dict[str, np.ndarray]:
    import pvfc

    pvfc.configure()
    out: dict[str, np.ndarray] = {}
    for label, (preset, over) in _variants().items():
        s = pvfc.load_scenario(preset, **over)
        dur = min(float(s.duration), cap)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = pvfc.simulate(s, duration=dur, check=False)
        out[f"{label}:time"] = np.asarray(r.time)
        for k, a in r.data.items():
            out[f"{label}:{k}"] = np.asarray(a)
        print(f"{label}: {len(r.data)} arrays, {len(r.time)} samples, {r.status}", flush=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = pvfc.simulate_batch(pvfc.load_scenario("paper", duration=min(60.0, cap)),
                                {"controller.mu": [0.5, 1.0, 2.0]}, chunk_size=4, check=False)
    for j in range(3):
        r = b[j]
        for k, a in r.data.items():
            out[f"batch{j}:{k}"] = np.asarray(a)
    print(f"batch: 3 variants, {len(b[0].data)} arrays each", flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["save", "check"])
    ap.add_argument("path")
    ap.add_argument("--cap", type=float, default=60.0)
    a = ap.parse_args()
    got = collect(a.cap)
    if a.mode == "save":
        np.savez_compressed(a.path, **got)
        print(f"saved {len(got)} arrays to {a.path}")
        return 0
    ref = dict(np.load(a.path))
    bad = 0
    for k in sorted(set(ref) | set(got)):
        if k not in got or k not in ref:
            print(f"{k}: only in {'baseline' if k in ref else 'this build'}")
            bad += 1
            continue
        x, y = ref[k], got[k]
        if x.shape != y.shape:
            print(f"{k}: shape {x.shape} -> {y.shape}")
            bad += 1
        elif not np.array_equal(x, y, equal_nan=True):
            scale = max(float(np.nanmax(np.abs(x))), 1e-300)
            diff = float(np.nanmax(np.abs(x - y)))
            # a variable that is zero up to rounding reads O(1) relative to its own scale
            print(f"{k}: max |diff| / scale = {diff / scale:.3e} (|diff| {diff:.2e}, "
                  f"scale {scale:.2e})")
            bad += 1
    print(f"{len(ref)} arrays compared, {len(ref) - bad} identical, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
