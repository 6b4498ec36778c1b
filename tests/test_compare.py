"""Passivity under contact, the tracking baseline, and centralized against decentralized
(MODEL.md §1 P2, §5)."""

import itertools

import numpy as np
import pytest

import pvfc

IDEAL = [
    "timing.mode=continuous",
    "sensors.force.filter=ideal",
    "sensors.observer.type=exact",
    "sensors.dead_reckoning=false",
]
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
    assert means[-1] > 2.5 * means[0]
    assert peak["tracking"] > 3 * max(peak["decentralized"], peak["centralized"])
    for name in ("decentralized", "centralized"):
        r = res[name]
        E = r["energy"].sum(axis=1)
        # sampled timing, filtered force: passive up to the minor loop's small mismatch
        assert np.max(np.abs(E - r["env_work"] - E[0])) < 0.1 * E[0]
        assert r.status == "ok" and r.metrics["contour_error_rms"] < 0.01
    assert tr.metrics["environment_energy"] < -5.0  # the hand absorbs what tracking pushes


def test_centralized_equals_decentralized_on_the_field():
    # start on the invariant manifold: ẋ_o = V(x_o), φ = φ_d, φ̇ = φ̇_d (MODEL.md §5)
    field = pvfc.CircleField((0.0, 0.0), 1.0, 0.2, 0.05)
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
    np.testing.assert_allclose(a["object_x"], b["object_x"], atol=1e-7)
    np.testing.assert_allclose(a["object_y"], b["object_y"], atol=1e-7)
    np.testing.assert_allclose(a["object_phi"], a["phi_desired"], atol=1e-7)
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


def test_mass_mismatch_and_presets_run():
    r = pvfc.simulate("mass_mismatch", duration=30.0)
    assert r.status == "ok" and r.metrics["contour_error_rms"] < 0.05
    for name in ("push", "wall"):
        for t in ("decentralized", "tracking"):
            r = pvfc.simulate(pvfc.load_scenario(name, f"controller.type={t}", duration=12.0))
            assert r.status == "ok"
            assert r.metrics["peak_contact_force"] > 0
