"""Where the noise-driven virtual energy comes from (docs/passivity.md, MODEL.md §9).

Robot i's virtual energy ``E = ½ c |v̂|² + ½ M_F q̇_F²`` changes over period k by

    ΔE = [ΔK̂ − c vᵀΔv]            (A) bookkeeping: the estimate's kinetic energy against
                                       the true motion's (telescopes: bounded, no drift)
       + [c vᵀΔv − T vᵀτ]          (B) minor-loop mismatch: the realised virtual force
                                       c a, a = Δv/T, against the PVFC force τ
       + T (v − v̂)ᵀτ               (C) the flywheel pays T v̂ᵀτ, the plant receives T vᵀτ:
                                       estimate noise correlated with τ makes energy
       + ½ M_F (T τ_F / M_F)²       (D) the flywheel's explicit update, second order
       + guard                      (E) what the energy guard took out

(v the true velocity of x_o, v̂ robot i's estimate, τ, τ_F recomputed from the logged
estimates with the controller's own ``point_mass_pvfc``; PVFC is lossless on
(v̂, q̇_F), MODEL.md P1, so the sum is exact). Prints the 60 s sums for robot 0 (J).

    python3 benchmarks/passivity_budget.py
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

import pvfc
from pvfc.control.objectlevel import point_mass_pvfc
from pvfc.scenarios.build import build


def budget(*sets, robot: int = 0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = pvfc.load_scenario("paper", *sets)
        r = pvfc.simulate(s)
    loop = build(s).loop
    k = jax.tree.map(lambda x: x[robot], loop.params().controller)
    d, T = r.data, s.timing.period
    i = robot
    vh = np.stack([d["object_vx_est"][:, i], d["object_vy_est"][:, i]], axis=1)
    xh = np.stack([d["object_x_est"][:, i], d["object_y_est"][:, i]], axis=1)
    v = np.stack([d["object_vx"], d["object_vy"]], axis=1)
    q = d["flywheel_velocity"][:, i]
    E = d["energy"][:, i]

    def law(x, vv, qq):
        V, dV = loop.controller.reference.field.value_and_jacobian(x)
        tau, tauF, _ = point_mass_pvfc(k.c, vv, qq, V, dV, k.energy, k.flywheel, k.gamma)
        return tau, tauF

    tau, tauF = (np.asarray(a) for a in jax.jit(jax.vmap(law))(jnp.asarray(xh), jnp.asarray(vh),
                                                                 jnp.asarray(q)))  # fmt: skip
    c, MF = float(k.c), float(k.flywheel)
    dv = np.diff(v, axis=0)
    vk, vhk, tk, tFk, qk = v[:-1], vh[:-1], tau[:-1], tauF[:-1], q[:-1]
    dKh = 0.5 * c * (np.sum(vh[1:] ** 2, 1) - np.sum(vhk**2, 1))
    A = dKh - c * np.sum(vk * dv, 1)
    B = c * np.sum(vk * dv, 1) - T * np.sum(vk * tk, 1)
    C = T * np.sum((vk - vhk) * tk, 1)
    dq = T * tFk / MF
    D = 0.5 * MF * dq**2
    G = 0.5 * MF * (q[1:] ** 2 - (qk + dq) ** 2)
    dE = np.diff(E)
    lossless = np.max(np.abs(MF * qk * dq + T * np.sum(vhk * tk, 1)))
    resid = np.max(np.abs(dE - (A + B + C + D + G)))
    return [E[-1] - E[0], A.sum(), B.sum(), C.sum(), D.sum(), G.sum(), max(lossless, resid)]


def main():
    pvfc.configure()
    print("| joint noise | guard | ΔE | (A) bookkeeping | (B) mismatch | (C) noise × τ "
          "| (D) 2nd order | (E) guard | identity residual |")
    print("|---|---|---|---|---|---|---|---|---|")
    for sig in (0.0, 0.0003, 0.001):
        for g in ("false", "true"):
            out = budget(f"sensors.joint_encoder.noise_std={sig}", f"controller.energy_guard={g}")
            cells = " | ".join(f"{x:+.4f}" for x in out[:-1])
            print(f"| {sig * 1e3:g} mrad | {g} | {cells} | {out[-1]:.1e} |", flush=True)


if __name__ == "__main__":
    main()
