"""Passivity under contact, the tracking baseline, and centralized against decentralized
(MODEL.md §1 P2, §5)."""

import itertools

import numpy as np
import pytest

import pvfc
from conftest import IDEAL

PUSH_AND_HOLD = [
    {"type": "push", "start": 2.0, "duration": 0.5, "force": [-4.0, 3.0]},
    {"type": "push", "start": 3.0, "duration": 0.3, "force": [2.0, 0.0], "shape": "rectangular"},
    {"type": "hold", "start": 4.0, "duration": 1.5, "stiffness": 2000.0, "damping": 100.0},
]


def run(ctype, *sets, **kw):
    s = pvfc.load_scenario(
        "hold", *IDEAL, *sets, f"controller.type={ctype}", disturbances=PUSH_AND_HOLD, **kw
    )
    return pvfc.simulate(s)


@pytest.mark.parametrize("ctype", ["decentralized", "centralized"])
def test_passivity_through_push_and_hold(ctype):
    r = run(ctype, duration=7.0)
    E = r["energy"].sum(axis=1)
    W = r["env_work"]
    assert np.max(np.abs(W)) > 0.1  # the environment did real work
    assert np.max(np.hypot(r["wrench_x"], r["wrench_y"])) > 4.0
    np.testing.assert_allclose(E - E[0], W, atol=1e-7)


def test_tracking_baseline_is_not_passive():
    r = run("tracking", duration=7.0)
    E = r["energy"].sum(axis=1)
    W = r["env_work"]
    injected = (E - E[0]) - W
    assert np.max(np.abs(injected)) > 1.0  # joules its controller put in (or took out)
    assert r["actuator_work"][-1] > 1.0


def test_hold_preset_acceptance():
    res = {t: pvfc.simulate(pvfc.load_scenario("hold", f"controller.type={t}")) for t in
           ("decentralized", "centralized", "tracking")}  # fmt: skip
    peak = {t: r.metrics["peak_contact_force"] for t, r in res.items()}
    tr = res["tracking"]
    F = np.hypot(tr["wrench_x"], tr["wrench_y"])
    t = tr.time
    means = [F[(t > a) & (t < a + 0.5)].mean() for a in (10.5, 11.0, 11.5, 12.0, 12.49)]
    assert all(b > a for a, b in itertools.pairwise(means))  # it pulls ever harder
    assert means[-1] > 2.5 * means[0]  # measured 2.94
    # measured 7.8: 213 N against 27.3 N
    assert peak["tracking"] > 5 * max(peak["decentralized"], peak["centralized"])
    for name in ("decentralized", "centralized"):
        r = res[name]
        E = r["energy"].sum(axis=1)
        # sampled timing, filtered force: passive up to the minor loop's small mismatch
        # (MODEL.md §9); measured 0.0886 E₀ (decentralized), 0.0881 E₀ (centralized)
        assert np.max(np.abs(E - r["env_work"] - E[0])) < 0.1 * E[0]
        # measured 7.7e-5 m (decentralized), 6.8e-5 m (centralized)
        assert r.status == "ok" and r.metrics["contour_error_rms"] < 2.3e-4
    assert tr.metrics["environment_energy"] < -8.0  # the hand absorbs what tracking pushes: −11.5 J


def test_centralized_equals_decentralized_on_the_field():
    # start on the invariant manifold: ẋ_o = V(x_o), φ = φ_d, φ̇ = φ̇_d (MODEL.md §5)
    field = pvfc.CircleField((0.0, 0.0), 1.0, 0.2, 0.05)
    import jax
    import jax.numpy as jnp

    x0 = np.array([1.3, 0.0])
    V = np.asarray(field(jnp.asarray(x0)))
    dphi = (x0[0] * V[1] - x0[1] * V[0]) / (x0 @ x0)
    common = [*IDEAL, "controller.feedforward=true", f"initial.velocity=[{V[0]}, {V[1]}, {dphi}]"]
    out = {}
    for t in ("decentralized", "centralized"):
        s = pvfc.load_scenario("paper", *common, f"controller.type={t}", duration=10.0)
        out[t] = pvfc.simulate(s)
    a, b = out["decentralized"], out["centralized"]
    # two implementations, one motion (measured: 8.7e-15 m)
    np.testing.assert_allclose(a["object_x"], b["object_x"], rtol=0, atol=3e-13)
    np.testing.assert_allclose(a["object_y"], b["object_y"], rtol=0, atol=3e-13)
    # on the invariant manifold in closed form: φ = unwrapped atan2(y_o, x_o) (eq. 78
    # corrected, φ_off = 0) and ẋ_o = V(x_o) (β = 1). Measured: 7.5e-15 rad, 9.8e-15 m/s
    for res in (a, b):
        polar = np.unwrap(np.arctan2(res["object_y"], res["object_x"]))
        np.testing.assert_allclose(res["object_phi"], polar, rtol=0, atol=3e-13)
    xo = np.stack([a["object_x"], a["object_y"]], axis=1)[::100]
    V = np.asarray(jax.vmap(field)(jnp.asarray(xo)))
    v = np.stack([a["object_vx"], a["object_vy"]], axis=1)[::100]
    np.testing.assert_allclose(v, V, rtol=0, atol=3e-13)
    r = np.hypot(a["object_x"], a["object_y"])
    assert r[0] - r[-1] > 0.2  # it really moved toward the circle


def test_contact_models():
    import jax.numpy as jnp

    from pvfc.models.environment import Environment, Post, Wall

    wall = Wall(point=(0.0, 0.9), normal=(0.0, -1.0), stiffness=1000.0, damping=10.0)
    post = Post(center=(0.0, 1.0), radius=0.1, stiffness=1000.0, damping=0.0)
    x_in, x_out, nu = jnp.array([0.0, 0.95]), jnp.array([0.0, 0.5]), jnp.array([0.0, 0.1, 0.0])
    w = Environment([wall]).wrench_fn
    np.testing.assert_allclose(
        w(0.0, x_in, nu, jnp_zeros()), [0.0, -(1000 * 0.05 + 10 * 0.1), 0.0], atol=1e-12
    )
    np.testing.assert_allclose(w(0.0, x_out, nu, jnp_zeros()), 0.0)
    w = Environment([post]).wrench_fn
    f = np.asarray(w(0.0, x_in, nu, jnp_zeros()))
    assert f[1] < 0 and abs(f[0]) < 1e-12 and abs(f[1] + 1000 * 0.05) < 1e-9


def jnp_zeros():
    import jax.numpy as jnp

    return jnp.zeros(4)


def test_mass_mismatch_energy_bookkeeping():
    """The controllers assume m̂ = 2 kg, the rod has m = 4 kg. With exact signals the
    loop still obeys (Nμ + m) ẍ_o = Σ ν'_i with the true m (MODEL.md §5), and each
    flywheel pays what its PVFC force delivers, so the conserved quantity is
    ``ΣE_i + ½ (m − m̂) |ẋ_o|²`` (E_i = ½ c_i |ẋ_o|² + ½ M_F q̇_F², c_i = μ + ρ_i m̂):
    the logged ΣE_i shows the mismatch as exactly −½ (m − m̂) Δ|ẋ_o|². Measured over
    10 s: 4.8e-12 J, while ΣE_i itself moves by 0.039 J (a 10 % error in the coefficient
    would leave 3.9e-3 J)."""
    r = pvfc.simulate(pvfc.load_scenario("mass_mismatch", *IDEAL, duration=10.0))
    assert r.status == "ok"
    v2 = r["object_vx"] ** 2 + r["object_vy"] ** 2
    S = r["energy"].sum(axis=1)
    H = S + 0.5 * (4.0 - 2.0) * v2
    assert np.max(np.abs(S - S[0])) > 0.03
    np.testing.assert_allclose(H, H[0], rtol=0, atol=1e-10)


def test_mass_mismatch_preset_settles_off_the_contour_and_slower():
    """The mass_mismatch preset (sampled loop, 60 s) against the same run with a correct
    assumed mass: with the wrong mass the object settles on a circle ~1 cm outside the
    contour (the centripetal force is planned for 2 kg) and ~1.1 % slower. Measured
    (last 20 s): mean radial offset 9.99e-3 m (std 3.2e-5) vs 3.1e-5 m; speed ratio
    0.9824 vs 0.9936."""
    out = {}
    for label, sets in (("wrong", []), ("right", ["controller.model.payload.mass=4.0"])):
        r = pvfc.simulate(pvfc.load_scenario("mass_mismatch", *sets))
        assert r.status == "ok"
        late = r.time >= 40.0
        d = np.hypot(r["object_x"], r["object_y"])[late] - 1.0
        out[label] = (d.mean(), d.std(), r.metrics["speed_ratio"])
    (off_w, std_w, sp_w), (off_r, std_r, sp_r) = out["wrong"], out["right"]
    assert 0.0067 < off_w < 0.015 and std_w < 1e-4  # it settled, 1 cm out
    assert abs(off_r) < 1e-4 and std_r < 1e-4
    assert 0.004 < sp_r - sp_w < 0.03  # measured 0.0112
    assert abs(sp_r - 1.0) < 0.02  # measured 0.0064 (the sampled loop's small loss)


def test_push_preset():
    """push: a half-sine pulse of peak |(−4, 3)| = 5 N at t = 10 s; the crest falls on a
    sample (t = 10.25 s), so the peak contact force is 5 N exactly (measured 5.0). The
    environment does positive work (measured 0.234 J decentralized, 0.170 J tracking)
    and the decentralized PVFC recovers the contour within ~6 s (measured 5.98 s)."""
    res = {t: pvfc.simulate(pvfc.load_scenario("push", f"controller.type={t}"))
           for t in ("decentralized", "tracking")}  # fmt: skip
    for r in res.values():
        assert r.status == "ok"
        assert r.metrics["peak_contact_force"] == pytest.approx(5.0, abs=1e-12)
    dec = res["decentralized"].metrics
    assert 0.15 < dec["environment_energy"] < 0.7
    assert 0.1 < res["tracking"].metrics["environment_energy"] < 0.5
    assert dec["recovery_time"] is not None and dec["recovery_time"] < 12.0


def test_wall_preset():
    """wall: the spring-damper wall at y = 0.9 m (k = 5000 N/m) stops the object. At the
    deepest point the penetration rate is zero, so the force there is k·pen ≤ the peak
    force (the damper adds the rest while pressing in): measured k·pen / peak = 0.904
    (decentralized), 0.99992 (tracking, quasi-static). The tracking baseline pushes far
    harder than PVFC: 37.3 N against 19.9 N (measured ratio 1.87)."""
    res = {t: pvfc.simulate(pvfc.load_scenario("wall", f"controller.type={t}", duration=12.0))
           for t in ("decentralized", "tracking")}  # fmt: skip
    peak = {t: r.metrics["peak_contact_force"] for t, r in res.items()}
    for r in res.values():
        assert r.status == "ok"
        kpen = 5000.0 * (np.max(r["object_y"]) - 0.9)
        assert (
            0.85 * r.metrics["peak_contact_force"] < kpen < 1.001 * r.metrics["peak_contact_force"]
        )
    assert peak["tracking"] > 1.5 * peak["decentralized"]
    assert 10.0 < peak["decentralized"] < 30.0
