"""The decentralized controller: closed-loop identities of MODEL.md §5, the paper run,
the stability limit of §7, and decentralization in fact."""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import pvfc
from conftest import IDEAL, preset_run
from pvfc.control.decentralized import FlywheelState, control_all
from pvfc.control.objectlevel import grasp_pinv_and_squeeze
from pvfc.fields.reference import desired_orientation
from pvfc.linalg import E2, rot, wrap
from pvfc.parts import Measurement
from pvfc.scenarios.build import build
from pvfc.scenarios.run import PredictedUnstableWarning


def continuous_loop(*extra, **kw):
    s = pvfc.load_scenario("paper", *IDEAL, *extra, **kw)
    return build(s).loop, s


@functools.cache
def _identities_loop():
    """The loop of the identities below, built once, and its continuous-time law at
    ``t = 0`` compiled once: forty examples evaluated op by op took 22 s (issue 37)."""
    loop, s = continuous_loop("controller.v_I=3.0")

    def control(p, state, qF):
        return loop.continuous_control(
            p, 0.0, loop.plant.init(p.plant, state), FlywheelState(qF, ())
        )

    return loop, s, jax.jit(control)


@given(
    dx=st.floats(-0.3, 0.3),
    dy=st.floats(-0.3, 0.3),
    phi=st.floats(-0.5, 0.5),
    th=st.tuples(st.floats(2.5, 3.8), st.floats(2.5, 3.8)),
    nu=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.3, 0.3)),
    qF=st.floats(0.5, 0.9),
)
def test_closed_loop_identities(dx, dy, phi, th, nu, qF):
    loop, s, control = _identities_loop()
    P = loop.plant.model
    state = P.initial_state(
        xo=(1.3 + dx, dy), phi=phi, theta=jnp.array(th), beta=jnp.zeros(2), nu=nu
    )
    qF = jnp.full(2, qF)
    p = loop.params()
    res = control(p, state, qF)
    out, d, lam = res.log, res.derivative.q, res.truth.joint_force
    k = p.controller
    mu, m, Io, N = 1.0, 2.0, P.payload.inertia, 2
    xdd = d.nu[:2]
    # eq. 68 and λ_i = ν'_i − μ ẍ_o
    np.testing.assert_allclose((N * mu + m) * xdd, out["nu_prime"].sum(0), atol=1e-12)  # measured ≤ 8.2e-14
    np.testing.assert_allclose(lam, out["nu_prime"] - mu * xdd, atol=1e-12)  # ≤ 7.2e-14
    # I_o φ̈ = T_φ = K_p (φ_d − φ) + K_d (φ̇_d − φ̇) (eq. 80; MODEL.md §5 step 3), φ_d and φ̇_d in
    # closed form: the polar angle of x_o about the centre and its rate (x > 1, |φ_d − φ| < π)
    x, y, vx, vy = (float(z) for z in (*state.xo, *state.nu[:2]))
    phi_d, phi_d_dot = np.arctan2(y, x), (x * vy - y * vx) / (x**2 + y**2)
    got = desired_orientation(state.xo, state.nu[:2], state.phi, jnp.zeros(2), 0.0)
    np.testing.assert_allclose(got, (phi_d, phi_d_dot), rtol=0, atol=1e-14)
    T_phi = s.controller.Kp * wrap(phi_d - state.phi) + s.controller.Kd * (phi_d_dot - state.nu[2])
    np.testing.assert_allclose(Io * d.nu[2], T_phi, atol=1e-12)  # measured ≤ 4.8e-14
    # λ_I = ½ n·(λ_1 − λ_2) = v_I  (ρ_1 = ρ_2)
    e_phi = jnp.array([jnp.cos(state.phi), jnp.sin(state.phi)])
    np.testing.assert_allclose(0.5 * e_phi @ (lam[0] - lam[1]), 3.0, atol=1e-12)  # ≤ 6.7e-14
    # each robot's own estimate of x_o is the true one
    np.testing.assert_allclose(out["xo_hat"], jnp.tile(state.xo, (2, 1)), atol=1e-12)
    # consistent scaling (MODEL.md §5 step 2): c_i = μ + ρ_i m, Ē_i = c_i Ē_ref, M_F,i = c_i M_F,ref
    np.testing.assert_array_equal(np.asarray(k.c), [mu + 0.5 * m] * 2)
    np.testing.assert_array_equal(np.asarray(k.energy), np.asarray(k.c) * 0.5)


def test_energy_constant_and_force_limit():
    loop, _s = continuous_loop(duration=25.0)
    run = loop.run()
    logs, status = run.data, run.status
    assert status["status"] == "ok"
    E = logs["energy"]
    drift = np.max(np.abs(E / E[0] - 1))
    assert drift < 1e-8, drift
    # after convergence: λ_i → β² ρ_i m (∂V/∂x) V + ν'_I,i  (MODEL.md §5, eq. 73 corrected)
    field = loop.controller.reference.field
    xo = jnp.array([logs["object_x"][-1], logs["object_y"][-1]])
    v = np.array([logs["object_vx"][-1], logs["object_vy"][-1]])
    V = np.asarray(field(xo))
    beta2 = (v @ v) / (V @ V)
    acc = np.asarray(field.jacobian(xo)) @ V
    lam = np.stack([logs["force_x"][-1], logs["force_y"][-1]], axis=1)
    # ν'_I,i: orientation torque share (T_φ → 0 after convergence) and v_I = 0
    expect = beta2 * 0.5 * 2.0 * np.tile(acc, (2, 1))
    np.testing.assert_allclose(lam, expect, atol=2e-5)
    assert np.linalg.norm(expect) > 0.01  # a real centripetal load
    assert abs(beta2 - 1.0) < 1e-3


@pytest.mark.xdist_group("preset-paper")
def test_paper_scenario_acceptance():
    """The paper's run (§5: sampled 2 ms loop, filtered force, observer, dead reckoning),
    metrics over the last 20 s of 60 s, asserted at ~3× the measured values (the issue's
    acceptance bounds 0.01 m, 0.02 rad, 5 % stay in the README), and the shape of the
    virtual energy (MODEL.md §9: in the digital loop passivity leaks through the minor
    loop's mismatch; here it only loses energy). Energy moves between the robots through
    the object (MODEL.md §5), so a robot's own E_i may rise a little while the total
    does not."""
    r = preset_run("paper")
    m = r.metrics
    assert r.status == "ok"
    assert m["window"][0] == pytest.approx(40.0, abs=0.01)
    assert m["contour_error_rms"] < 1.4e-4  # measured 4.46e-5 m
    assert m["orientation_error_rms"] < 2.7e-7  # measured 8.69e-8 rad
    for drift in m["energy_drift"]:
        assert -0.03 < drift < -0.003  # measured −0.946 % for each robot
    t, E = r.time, r["energy"]
    late = t >= 1.0
    total = E[late].sum(axis=1)
    # after the first second the total never rises: measured max rise 0 J (largest step
    # −4.4e-12 J); tolerance 1e-9 J
    assert np.max(total - np.minimum.accumulate(total)) < 1e-9
    # each robot: measured max rise 0 J (robot 1), 1.11e-4 J (robot 2, t ≈ 1–8.3 s), of 1 J
    rise = E[late] - np.minimum.accumulate(E[late], axis=0)
    assert np.max(rise) < 3.5e-4
    assert r.margins["stable"]
    assert np.all(np.isfinite(r["robot_x"]))


def test_stiffer_robot_diverges_as_predicted():
    s = pvfc.load_scenario("paper", "robots.overrides.I_b=1.0", duration=20.0)
    with pytest.warns(PredictedUnstableWarning, match="predicted unstable"):
        r = pvfc.simulate(s)
    assert r.status == "diverged"
    assert 0 < r.diverged_at < 20.0
    assert len(r.time) < 10000 and np.all(np.isfinite(r["object_x"]))
    assert r.time[-1] < r.diverged_at
    assert not r.margins["stable"]


def test_large_mu_unfiltered_is_stable():
    heavy = ["robots.overrides.I_b=1.0", "controller.mu=60", "sensors.force.filter=ideal"]
    # force loops stable with μ = 60 unfiltered (MODEL.md §7); the orientation loop needs
    # the φ̈ estimate's lag to be small against the PD (margins.py): faster observer poles
    s = pvfc.load_scenario(
        "paper", *heavy, "sensors.observer.poles=[-200,-200]", "controller.Kd=4", duration=30.0
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", PredictedUnstableWarning)
        r = pvfc.simulate(s)
    assert r.margins["stable"]
    assert all(rm["stable"] for rm in r.margins["robots"])
    assert r.status == "ok"
    assert r.metrics["contour_error_rms"] < 0.05  # measured 0.0169 m
    assert r.metrics["orientation_error_rms"] < 5e-4  # measured 1.58e-4 rad
    assert np.max(np.abs(r["robot_zeta2"][-3000:])) < 0.5  # no robot spins: measured 0.20
    # with the paper's observer and PD the orientation loop is predicted unstable, and it is
    s2 = pvfc.load_scenario("paper", *heavy, duration=30.0)
    with pytest.warns(PredictedUnstableWarning, match="orientation loop"):
        r2 = pvfc.simulate(s2)
    assert r2.margins["phi_loop_max_real_pole"] > 0
    assert r2.metrics["orientation_error_rms"] > 0.5  # measured 1.88 rad


def test_decentralization_in_fact():
    loop, _ = continuous_loop()
    P = loop.plant.model
    s = P.initial_state(xo=(1.2, 0.1), phi=0.2, theta=jnp.array([3.0, 3.3]), nu=(0.05, 0.1, 0.05))
    base = Measurement(
        pose=P.robot_poses(s),
        eta=P.velocities(s),
        force=jnp.array([[0.3, -0.2], [0.5, 0.1]]),
        phi=jnp.full(2, s.phi),
        phi_dot=jnp.full(2, s.nu[2]),
        phi_ddot=jnp.full(2, 0.1),
    )
    qF = jnp.array([0.8, 0.8])
    K = loop.params().controller
    ref = loop.controller.reference
    a, _ = control_all(ref, K, base, FlywheelState(qF, ()), jnp.zeros(2))
    other = jax.tree.map(lambda x: x.at[1].set(x[1] * 1.7 + 0.3), base)
    b, _ = control_all(ref, K, other, FlywheelState(qF.at[1].set(0.2), ()), jnp.array([0.0, 2.0]))
    assert np.array_equal(np.asarray(a.u[0]), np.asarray(b.u[0]))  # bit for bit
    assert not np.allclose(a.u[1], b.u[1])


def test_grasp_quantities():
    a = np.array([[-0.4, 0.0], [0.4, 0.0]])
    rows, sq = grasp_pinv_and_squeeze(a)
    np.testing.assert_allclose(rows, (E2 @ a.T).T / np.sum(a**2), atol=1e-14)
    np.testing.assert_allclose(sq, [[1, 0], [-1, 0]], atol=1e-14)
    # triangle: the squeeze is internal (no net force, no torque) and rows make a unit torque
    t = np.array([[-0.5, -0.2], [0.5, -0.3], [0.1, 0.6]])
    rows, sq = grasp_pinv_and_squeeze(t)
    Ea = (E2 @ t.T).T
    np.testing.assert_allclose(sq.sum(0), 0, atol=1e-12)
    assert abs(np.sum(Ea * sq)) < 1e-12
    np.testing.assert_allclose(rows.sum(0), 0, atol=1e-12)
    assert abs(np.sum(Ea * rows) - 1) < 1e-12
    # world frame at angle φ: both turn with R(φ) (W(φ) = diag(R, 1) W_b diag(Rᵀ, …)), so
    # W(φ) maps the turned rows to the unit torque and the turned squeeze to no wrench
    from pvfc.models import grasp_matrix, rigid_body

    W = np.asarray(grasp_matrix(rigid_body(1.0, 1.0, t), 0.7))
    R = np.asarray(rot(0.7))
    np.testing.assert_allclose(W @ (rows @ R.T).reshape(-1), [0, 0, 1], atol=1e-14)
    np.testing.assert_allclose(W @ (sq @ R.T).reshape(-1), 0, atol=1e-14)


def test_bad_controller_input():
    from pvfc.control.decentralized import DecentralizedGains, build_controllers
    from pvfc.models import nomad_scout, rod

    with pytest.raises(ValueError, match="rho must sum to 1"):
        build_controllers(nomad_scout(), rod(), [0.5, 0.6], DecentralizedGains())
    with pytest.raises(ValueError, match="rho must have 2 entries"):
        build_controllers(nomad_scout(), rod(), [1.0], DecentralizedGains())
    with pytest.raises(ValueError, match=r"controller\.mu must be > 0"):
        DecentralizedGains(mu=0.0)
