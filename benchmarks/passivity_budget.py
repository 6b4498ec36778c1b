"""Where the noise-driven virtual energy comes from (docs/passivity.md, MODEL.md §9).

From a run's log (every period logged) the change of robot i's virtual energy over one
period, ``E = ½ c |v̂|² + ½ M_F q̇_F²``, splits exactly into

    ΔE = T v̂ᵀ(c a − τ)                  (i)  minor-loop mismatch, a = Δv/T the true
                                             acceleration of x_o over the period
       + c v̂ᵀ(Δv̂ − Δv)                  (ii) the estimate's increments that are not
                                             motion (noise through the observer's φ̂̇)
       + ½ c |Δv̂|² + ½ M_F Δq̇_F²        (iii) second order

with ``T v̂ᵀτ = −M_F q̇_F Δq̇_F`` (PVFC is lossless on (v̂, q̇_F), MODEL.md P1). Prints the
60 s sums of each term for robot 0 (J), with and without the energy guard.

    python3 benchmarks/passivity_budget.py
"""

from __future__ import annotations

import warnings

import numpy as np

import pvfc


def budget(*sets):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = pvfc.load_scenario("paper", *sets)
        r = pvfc.simulate(s)
    d = r.data
    c = s.controller.mu + 0.5 * s.payload.mass
    MF = c * s.controller.flywheel_ref
    i = 0
    vh = np.stack([d["object_vx_est"][:, i], d["object_vy_est"][:, i]], axis=1)
    v = np.stack([d["object_vx"], d["object_vy"]], axis=1)
    q = d["flywheel_velocity"][:, i]
    E = d["energy"][:, i]
    dvh, dv, dq = np.diff(vh, axis=0), np.diff(v, axis=0), np.diff(q)
    vk, qk = vh[:-1], q[:-1]
    t_vtau = -MF * qk * dq  # T v̂ᵀτ
    term1 = c * np.sum(vk * dv, axis=1) - t_vtau
    term2 = c * np.sum(vk * (dvh - dv), axis=1)
    term3 = 0.5 * c * np.sum(dvh**2, axis=1) + 0.5 * MF * dq**2
    dE = np.diff(E)
    # without the guard this is rounding; with it, the energy the guard took out
    rest = dE - (term1 + term2 + term3)
    return E[-1] - E[0], term1.sum(), term2.sum(), term3.sum(), rest.sum(), np.max(np.abs(rest))


def main():
    pvfc.configure()
    print("| joint noise | guard | ΔE (J) | (i) mismatch | (ii) estimate noise | (iii) 2nd order "
          "| (iv) guard | max per-period rest |")
    print("|---|---|---|---|---|---|---|---|")
    for sig in (0.0, 0.0003, 0.001):
        for g in ("false", "true"):
            dE, a, b, c3, rest, mx = budget(f"sensors.joint_encoder.noise_std={sig}",
                                            f"controller.energy_guard={g}")
            print(f"| {sig * 1e3:g} mrad | {g} | {dE:+.4f} | {a:+.4f} | {b:+.4f} | {c3:+.4f} "
                  f"| {rest:+.4f} | {mx:.1e} |", flush=True)


if __name__ == "__main__":
    main()
