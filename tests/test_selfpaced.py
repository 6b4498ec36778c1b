"""Self-paced cooperative paths (issue 19 item 2): the field on ``(x_o, s)``, PVFC on the
augmented system with the pseudo-time (a single rigid body and the two robots), and the
``figure_eight`` preset — against closed forms and invariants (docs/fields.md)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import pvfc
from conftest import IDEAL, rk4_step
from pvfc.control.objectlevel import point_mass_pvfc
from pvfc.fields.selfpaced import figure_eight_field
from pvfc.scenarios.build import build

A, B = 2.0, 1.0  # the preset's semi-axes (m)
FIELD = figure_eight_field(semi_axes=(A, B), speed=0.2, gain=1.0, length=0.3)
VALUE, JAC = jax.jit(FIELD.__call__), jax.jit(FIELD.jacobian)  # compiled once


def _qd(s):
    """The lemniscate of Gerono, written here again: ``(a sin s, b sin 2s)``."""
    return np.array([A * np.sin(s), B * np.sin(2 * s)])


def _dqd(s):
    return np.array([A * np.cos(s), 2 * B * np.cos(2 * s)])


def _path_distance(x):
    """Distance of each row of ``x`` from the curve: 2¹⁷ samples of the formula above,
    the 4 nearest by a k-d tree, projection on their adjacent chords (chord error
    ≤ δ²κ/8 ≈ 1e-9 m): independent of the field's own distance and of the controller."""
    u = np.linspace(0.0, 2.0 * np.pi, 1 << 17, endpoint=False)
    P = np.stack([A * np.sin(u), B * np.sin(2 * u)], 1)
    _, idx = cKDTree(P).query(x, k=4)
    best = np.full(len(x), np.inf)
    for i in idx.T:
        for j0, j1 in (((i - 1) % len(P), i), (i, (i + 1) % len(P))):
            d = P[j1] - P[j0]
            w = x - P[j0]
            t = np.clip(np.sum(w * d, 1) / np.sum(d * d, 1), 0.0, 1.0)
            best = np.minimum(best, np.sum((w - t[:, None] * d) ** 2, 1))
    return np.sqrt(best)


# -- the field on (x, s) -------------------------------------------------------------------
@given(
    s=st.floats(-10.0, 10.0),
    ex=st.floats(-1.0, 1.0),
    ey=st.floats(-1.0, 1.0),
)
def test_augmented_field_closed_form_and_time_invariant(s, ex, ey):
    w, K, ell = FIELD.rate, FIELD.gain, FIELD.length
    e = np.array([ex, ey])
    z = jnp.asarray([*(_qd(s) + e), s])
    V = np.asarray(VALUE(z))
    # V̄(q_d(s) + e, s) = (ω q_d'(s) − K e/sqrt(1 + |e|²/ℓ²), ω): on the path ω q_d'(s)
    expect = w * _dqd(s) - K * e / np.sqrt(1.0 + (e @ e) / ell**2)
    np.testing.assert_allclose(V[:2], expect, rtol=0, atol=1e-14)
    assert V[2] == w  # the pseudo-time's desired rate: exactly ω, everywhere
    # a field of the coordinates (x, s) only, 2π-periodic in s: time-invariant on the
    # augmented configuration space (no t anywhere)
    z2 = z.at[2].add(2.0 * np.pi)
    np.testing.assert_allclose(np.asarray(VALUE(z2)), V, rtol=0, atol=1e-13)
    # the Jacobian by AD against the closed form: e = q_d − x, so
    # ∂V/∂x = −K ∂(e/√(1+|e|²/ℓ²))/∂e = −K (I/√r − e eᵀ/(ℓ² r^{3/2})), r = 1 + |e|²/ℓ²
    J = np.asarray(JAC(z))
    r = 1.0 + (e @ e) / ell**2
    dx = -K * (np.eye(2) / np.sqrt(r) - np.outer(e, e) / (ell**2 * r**1.5))
    np.testing.assert_allclose(J[:2, :2], dx, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(J[2], 0.0)
    assert FIELD.speed_bound() >= np.linalg.norm(V[:2])


def test_field_streamline_closed_form():
    """Along ż = V̄(z): ṡ = ω exactly, and e = x − q_d(s) keeps its direction with
    ė = −K e/sqrt(1 + |e|²/ℓ²), i.e. G(|e|) = G(|e0|) − K t with
    G(r) = u + ½ ln((u − 1)/(u + 1)), u = sqrt(1 + r²/ℓ²)."""
    f, dt, n = FIELD, 0.01, 600

    step = rk4_step(f, dt)
    z0 = jnp.asarray([0.5, -0.4, 0.3])
    _, zs = jax.jit(lambda z: jax.lax.scan(step, z, None, length=n))(z0)
    zs = np.vstack([np.asarray(z0)[None], np.asarray(zs)])
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(zs[:, 2], 0.3 + f.rate * t, rtol=0, atol=1e-12)
    e = zs[:, :2] - np.stack([_qd(s) for s in zs[:, 2]])
    r = np.linalg.norm(e, axis=1)
    u = np.sqrt(1.0 + (r / f.length) ** 2)
    G = u + 0.5 * np.log((u - 1.0) / (u + 1.0))
    np.testing.assert_allclose(G, G[0] - f.gain * t, atol=1e-9)  # RK4: measured ~1e-12
    cross = e[:, 0] * e[0, 1] - e[:, 1] * e[0, 0]
    np.testing.assert_allclose(cross / (r * r[0]), 0.0, atol=1e-9)  # direction kept
    assert np.all(np.diff(r) < 0) and r[-1] < 0.02  # monotone; measured 0.0119 m after 6 s


# -- PVFC on a single rigid body with the pseudo-time ------------------------------------------
def _rigid_body_run(gamma=2.5, T=6.0, dt=1e-3):
    """A point mass c I₂ with the pseudo-time (m_s) and its flywheel, driven only by the
    augmented PVFC (no robots): ``c ẍ = τ``, ``m_s s̈ = τ_s``, ``M_F q̈_F = τ_F``, RK4."""
    c, MF, Ebar = 2.0, 2.0, 1.0
    ms = c * (FIELD.perimeter / (2.0 * np.pi)) ** 2

    def rate(y):
        x, s, v, sd, qF = y[:2], y[2], y[3:5], y[5], y[6]
        V, dV = FIELD.value_and_jacobian(jnp.concatenate([x, s[None]]))
        m = jnp.array([c, c, ms])
        tz, tau_F, _ = point_mass_pvfc(m, jnp.concatenate([v, sd[None]]), qF, V, dV, Ebar, MF, gamma)
        tau, tau_s = tz[:2], tz[2]
        return jnp.concatenate([v, sd[None], tau / c, (tau_s / ms)[None], (tau_F / MF)[None]])

    step = rk4_step(rate, dt)

    v0 = np.array([0.05, -0.1])  # moving, not along the field
    qF0 = np.sqrt(2.0 * (Ebar - 0.5 * c * v0 @ v0) / MF)  # total energy Ē: β = 1
    y0 = jnp.asarray([0.0, 0.3, 0.0, *v0, 0.0, qF0])
    n = round(T / dt)
    _, ys = jax.jit(lambda y: jax.lax.scan(step, y, None, length=n))(y0)
    ys = np.vstack([np.asarray(y0)[None], np.asarray(ys)])
    return ys, np.arange(n + 1) * dt, (c, ms, MF, Ebar)


def test_rigid_body_energy_convergence_law_and_pace():
    gamma = 2.5
    ys, t, (c, ms, MF, Ebar) = _rigid_body_run(gamma)
    x, s, v, sd, qF = ys[:, :2], ys[:, 2], ys[:, 3:5], ys[:, 5], ys[:, 6]
    m = np.array([c, c, ms, MF])
    # P2 with F_e = 0: H = ½ q̄̇ᵀ M̄ q̄̇, including the pseudo-time's ½ m_s ṡ², is constant
    H = 0.5 * (c * np.sum(v**2, 1) + ms * sd**2 + MF * qF**2)
    np.testing.assert_allclose(H, Ebar, rtol=0, atol=1e-11)  # measured 8.3e-13
    # P4: tan(α/2) = tan(α0/2) exp(−2γ sqrt(k Ē) t), k = Ē, on the augmented system
    Vb = np.asarray(jax.jit(jax.vmap(FIELD))(jnp.asarray(ys[:, :3])))
    VF = np.sqrt((2.0 / MF) * (Ebar - 0.5 * (c * np.sum(Vb[:, :2] ** 2, 1) + ms * Vb[:, 2] ** 2)))
    Vbar = np.column_stack([Vb, VF])
    qbar = np.column_stack([v, sd, qF])
    cos = np.sum(m * qbar * Vbar, 1) / np.sqrt(np.sum(m * qbar**2, 1) * np.sum(m * Vbar**2, 1))
    alpha = np.arccos(np.clip(cos, -1.0, 1.0))
    early = t <= 1.5  # down to ~e^-7.5 of the start, above the integrator's floor
    law = np.log(np.tan(alpha[early] / 2)) + 2 * gamma * Ebar * t[early]
    np.testing.assert_allclose(law, law[0], atol=1e-7)  # measured 1.1e-8 (α: 0.27 → 1.5e-4)
    # after convergence q̄̇ = β V̄ with β = 1: the pseudo-time runs at ω, on the path
    late = t >= 5.0
    np.testing.assert_allclose(sd[late], FIELD.rate, rtol=1e-9)  # measured 1.3e-11
    e = x - np.stack([A * np.sin(s), B * np.sin(2 * s)], 1)
    assert np.max(np.linalg.norm(e[late], axis=1)) < 5e-3  # measured 2.8e-3 m (ė ≈ −K e)


def test_rigid_body_grad_and_vmap():
    """``jax.grad`` through the augmented law and a vmapped batch of states."""
    c, MF, Ebar, ms = 2.0, 2.0, 1.0, 3.0

    def tau_s(gamma, y):
        x, s, v, sd, qF = y[:2], y[2], y[3:5], y[5], y[6]
        V, dV = FIELD.value_and_jacobian(jnp.concatenate([x, s[None]]))
        m = jnp.array([c, c, ms])
        return point_mass_pvfc(m, jnp.concatenate([v, sd[None]]), qF, V, dV, Ebar, MF, gamma)[0][2]

    y = jnp.asarray([0.1, 0.2, 0.4, 0.1, -0.05, 0.02, 0.8])
    f = jax.jit(tau_s)
    g = jax.jit(jax.grad(tau_s))(2.5, y)
    fd = (f(2.5 + 1e-6, y) - f(2.5 - 1e-6, y)) / 2e-6
    assert float(g) == pytest.approx(float(fd), rel=1e-7)
    ys = jnp.stack([y, y.at[2].add(1.0), y.at[0].add(-0.3)])
    batch = jax.jit(jax.vmap(lambda yy: tau_s(2.5, yy)))(ys)
    np.testing.assert_allclose(batch, [f(2.5, yy) for yy in ys], rtol=1e-13)


# -- the cooperative system ----------------------------------------------------------------------
def test_energy_identity_continuous_each_robot():
    """MODEL.md §5: with exact signals each robot's E_i = ½ c_i |ẋ_o|² + ½ m_s,i ṡ_i² +
    ½ M_F,i q̇_F,i² is constant (no external force: its work is 0). Unequal shares, so
    the robots' augmented systems differ in scale."""
    rho = (0.3, 0.7)
    s = pvfc.load_scenario(
        "figure_eight", *IDEAL, "duration=3", "metrics.window=[2,3]", f"controller.rho={list(rho)}"
    )
    r = pvfc.simulate(s)
    assert r.status == "ok"
    d = r.data
    E = d["energy"]
    np.testing.assert_allclose(E / E[0], 1.0, rtol=0, atol=1e-8)  # measured 1.6e-11
    # the logged energy is the identity's, recomputed here from the logged states
    c = 1.0 + np.asarray(rho) * 2.0
    ms = c * (FIELD.perimeter / (2.0 * np.pi)) ** 2
    kin = 0.5 * c * (d["object_vx"] ** 2 + d["object_vy"] ** 2)[:, None]
    Ei = kin + 0.5 * ms * d["pseudo_time_rate"] ** 2 + 0.5 * c * d["flywheel_velocity"] ** 2
    np.testing.assert_allclose(Ei, E, rtol=1e-13)
    np.testing.assert_allclose(E[0], c * 0.5, rtol=1e-13)  # Ē_i = c_i Ē_ref
    # the copies of the pseudo-time agree to rounding (the same law, scaled by c_i)
    assert np.max(np.abs(np.diff(d["pseudo_time"], axis=1))) < 1e-12  # measured 5.6e-17
    assert d["pseudo_time_rate"][-1, 0] > 0.5 * FIELD.rate  # it is pacing
    assert 0.5 * ms[0] * d["pseudo_time_rate"][-1, 0] ** 2 > 0.01  # a real energy share


def test_paced_controller_grad_through_the_closed_loop():
    """``jax.grad`` of the wheel torques (the loop closed exactly, continuous timing)
    with respect to the pseudo-time's inertia, against central differences."""
    loop = build(pvfc.load_scenario("figure_eight", *IDEAL)).loop
    p = loop.params()
    ps = loop.plant.init(p.plant, loop.initial.plant)
    cs = loop.controller.init(p.controller, loop.initial.twist)
    cs = cs._replace(reference=cs.reference._replace(s_dot=cs.reference.s_dot + 0.05))
    pc = p.controller

    def total(ms):
        ref = dataclasses.replace(pc.reference, inertia=ms)
        q = p._replace(controller=dataclasses.replace(pc, reference=ref))
        return jnp.sum(loop.continuous_control(q, 0.0, ps, cs).u ** 2)

    ms0 = pc.reference.inertia
    g = jax.jit(jax.grad(total))(ms0)
    h = 1e-5
    ft = jax.jit(total)
    fd = [(ft(ms0.at[i].add(h)) - ft(ms0.at[i].add(-h))) / (2 * h) for i in range(2)]
    np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-5)
    assert np.all(np.abs(np.asarray(g)) > 0)


def test_figure_eight_two_laps_on_the_path():
    """The preset (the paper's sampled loop and sensing, dead reckoning): over the
    window [10, 135] s, two laps after convergence, the object's centre stays on the
    figure eight (the issue asks for 0.02 m; bound at ~3.5× the measured maximum)."""
    r = pvfc.simulate("figure_eight")
    assert r.status == "ok"
    d, t, m = r.data, r.time, r.metrics
    win = (t >= 10.0) & (t <= 135.0)
    x = np.stack([d["object_x"], d["object_y"]], 1)
    dist = _path_distance(x[win])
    assert dist.max() < 1.5e-4  # measured 4.09e-5 m (independent distance)
    assert m["contour_error_max"] == pytest.approx(dist.max(), abs=1e-7)
    # two whole laps in the window, by the pseudo-time and by the geometry: the object
    # reaches each lobe's tip (|x| → a) twice
    assert m["laps"] > 2.0  # measured 2.04
    xs = x[win, 0]
    tips = [np.sum((xs[1:] > 0.99 * A) & (xs[:-1] <= 0.99 * A)),
            np.sum((xs[1:] < -0.99 * A) & (xs[:-1] >= -0.99 * A))]  # fmt: skip
    assert tips == [2, 2]
    # it crosses itself: through the origin twice a lap, on the path
    near = np.linalg.norm(x[win], axis=1) < 0.05
    assert np.sum(near[1:] & ~near[:-1]) == 4
    assert np.min(np.linalg.norm(x[win], axis=1)) < 1e-4  # measured 2.6e-5 m
    assert 0.98 < m["pace_ratio"] < 1.0  # measured 0.9946: β < 1, the sampled loop's loss
    assert m["pseudo_time_spread"] < 1e-5  # measured 7.0e-7 rad: the robots' own copies
    assert m["orientation_error_rms"] < 6e-3  # measured 2.2e-3 rad, tangent reference
    assert not r.warnings


def test_figure_eight_validation_messages():
    with pytest.raises(ValueError, match=r"figure_eight.*radial.*tangent, constant"):
        pvfc.load_scenario("figure_eight", "controller.orientation=radial")
    with pytest.raises(ValueError, match=r"needs controller\.type = decentralized"):
        pvfc.load_scenario("figure_eight", "controller.type=centralized")
    with pytest.raises(ValueError, match="semi_axes"):
        pvfc.load_scenario("figure_eight", "field.semi_axes=[2.0, -1.0]")
    with pytest.raises(ValueError, match=r"gain = 0 with .*force = 0 .*clock = 0 corrects nothing"):
        _corrected(gain=0.0)
    with pytest.raises(ValueError, match=r"force.*greater than or equal to 0"):
        _consensus(force=-1.0)
    with pytest.raises(ValueError, match=r"clock.*greater than or equal to 0"):
        _consensus(clock=-0.5)
    with pytest.raises(ValueError, match=r"localize = 0.5 needs field\.correction\.gain > 0"):
        _consensus(localize=0.5)
    eight = pvfc.load_scenario("figure_eight").model_dump()["field"]
    with pytest.raises(ValueError, match="steps"):
        pvfc.load_scenario("figure_eight", field={**eight, "correction": {"steps": 0}})
    assert build(pvfc.load_scenario("figure_eight")).reference.correction == 0.0  # off


def _copies_started_apart(s, apart=0.05):
    """Run ``s`` with robot 1's copy of the pseudo-time started ``apart`` rad ahead of
    robot 0's: the log, its times and the copies' gap ``|s_1 − s_0|``."""
    loop = build(s).loop
    pc = loop.params().controller
    loop._params = loop.params()._replace(
        controller=dataclasses.replace(
            pc, reference=dataclasses.replace(pc.reference, s0=jnp.array([0.0, apart]))
        )
    )
    out = loop.run()
    assert out.status["status"] == "ok"
    d = out.data
    return d, out.time, np.abs(d["pseudo_time"][:, 1] - d["pseudo_time"][:, 0])


def test_pseudo_time_copies_synchronize_through_the_object():
    """Robots started with different pseudo-times (0.05 rad apart) are pulled together
    by the object alone (no communication): a robot whose s_i runs ahead sees the object
    lag its path point and slows. Energy moves between the robots; the sum is constant
    (MODEL.md §5) with a common orientation torque — here ``constant``: with ``tangent``
    each robot's T_φ,i follows its own s_i, Σ ν'_I,i ≠ 0 while they disagree and its
    work on the object changes the sum (measured −2e-4 relative; docs/fields.md)."""
    s = pvfc.load_scenario(
        "figure_eight", *IDEAL, "duration=12", "initial.object.y=0.0",
        "controller.orientation=constant",
    )  # fmt: skip
    d, t, gap = _copies_started_apart(s)
    assert gap[0] == pytest.approx(0.05)
    assert gap[t >= 10.0].max() < 0.01  # measured 5.8e-3 rad after 10 s
    E = d["energy"]
    assert np.max(np.abs(E[:, 0] - 1.0)) > 0.1  # it moved between the robots (0.23 J)
    np.testing.assert_allclose(E.sum(1), E[0].sum(), rtol=1e-9)  # measured 3.0e-11


def _figure_eight_round_an_obstacle(*extra):
    eight = {"type": "figure_eight", "semi_axes": [A, B], "speed": 0.2, "gain": 1.0,
             "length": 0.3}  # fmt: skip
    post = {"type": "circle", "center": [2.0**0.5, 1.25], "radius": 0.1}
    return pvfc.load_scenario(
        "figure_eight", *IDEAL, *extra,
        field={"type": "obstacles", "field": eight, "obstacles": [post], "margin": 0.3},
    )  # fmt: skip


def test_obstacles_modulate_a_self_paced_path():
    """Obstacles round the figure eight (a reference with its own state): the modulated
    field on ``(x_o, s)`` equals the path's beyond the margin (``n nᵀ + t tᵀ = I`` to
    rounding), passes the
    pseudo-time's rate ``ω`` through unchanged everywhere, and bends the object's
    velocity near the post. Run with exact signals, each robot's augmented energy is
    constant (PVFC conserves it for any time-invariant field on ``(x_o, s)``), the
    object stays clear of the post and leaves the path to pass it."""
    from pvfc.fields.obstacles import ObstacleField
    from pvfc.fields.reference import PacedReference

    built = build(_figure_eight_round_an_obstacle(
        "duration=14", "metrics.window=[0,14]", "controller.energy_ref=1.5"
    ))
    ref = built.reference
    assert isinstance(ref, PacedReference) and isinstance(ref.field, ObstacleField)
    f, path = jax.jit(ref.field.__call__), jax.jit(ref.path.__call__)
    far = jnp.array([-1.0, -0.5, 2.0])  # 2.8 m from the post
    np.testing.assert_allclose(np.asarray(f(far)), np.asarray(path(far)), rtol=1e-15, atol=0)
    near = jnp.array([2.0**0.5, 1.0, np.pi / 4])  # the path point below the post
    v, v0 = np.asarray(f(near)), np.asarray(path(near))
    assert v[2] == v0[2] == ref.path.rate
    assert not np.allclose(v[:2], v0[:2], atol=1e-3)  # inside the margin: bent
    r = pvfc.simulate(built.scenario)
    assert r.status == "ok"
    E = r.data["energy"]
    np.testing.assert_allclose(E / E[0], 1.0, rtol=0, atol=5e-9)  # measured 4.6e-10
    m = r.metrics
    assert m["obstacle_clearance"] > 0.08  # measured 0.166 m from the post's boundary
    assert m["contour_error_max"] > 0.1  # measured 0.212 m: it left the path to pass
    assert np.ptp(r.data["pseudo_time"][-1]) < 1e-12  # the robots' copies agree (2e-16)
    assert not r.warnings


# -- self-paced copies kept together (issue 33, deliver 3) -------------------------------------
def _corrected(*extra, gain=0.5, **kw):
    eight = pvfc.load_scenario("figure_eight").model_dump()["field"]
    eight["correction"] = {"gain": gain}
    return pvfc.load_scenario("figure_eight", *extra, field=eight, **kw)


@given(s=st.floats(-3.0, 3.0), d=st.floats(-0.2, 0.2), start=st.floats(-0.1, 0.1))
def test_projection_is_the_closed_form_foot_point(s, d, start):
    """A point ``q_d(s) + d n(s)`` on the normal (|d| below the radius of curvature,
    ≥ 0.5 m): Gauss–Newton from ``s + start`` finds ``s`` (the normal is the foot's)."""
    t = _dqd(s)
    n = np.array([-t[1], t[0]]) / np.linalg.norm(t)
    x = jnp.asarray(_qd(s) + d * n)
    got = float(jax.jit(FIELD.project, static_argnums=2)(x, s + start, 6))
    assert got == pytest.approx(s, abs=1e-9)


def test_correction_keeps_the_energy_identity_exactly():
    """ds_i/dt = ṡ_i + k_s (s*_i − s_i) moves the configuration s_i only:
    E_i (velocities alone) is still constant with exact signals, no supply (PacedReference
    Notes), while ds/dt differs from the virtual ṡ (the correction acts)."""
    r = pvfc.simulate(_corrected(*IDEAL, "duration=4", "metrics.window=[2,4]"))
    assert r.status == "ok"
    d = r.data
    E = d["energy"]
    assert np.max(np.abs(E - E[0])) < 1e-9  # J
    ds = np.gradient(d["pseudo_time"][:, 0], r.time)
    assert np.max(np.abs(ds - d["pseudo_time_rate"][:, 0])) > 1e-2  # rad/s: it pulls


def test_correction_is_decentralized():
    """Robot 0's whole output, its pseudo-time's pull included, has a zero Jacobian with
    respect to robot 1's measurement and controller state (and not to its own)."""
    from pvfc.control.decentralized import FlywheelState, control_all
    from pvfc.fields.reference import Pace
    from pvfc.sensors.suite import Measurement

    loop = build(_corrected(*IDEAL)).loop
    ref, K = loop.controller.reference, loop.params().controller
    assert ref.correction > 0
    P = loop.plant.model
    s = P.initial_state(xo=(1.2, 0.1), phi=0.2, theta=jnp.array([3.0, 3.3]), nu=(0.05, 0.1, 0.05))
    meas = Measurement(
        pose=P.robot_poses(s), eta=P.velocities(s), force=jnp.array([[0.3, -0.2], [0.5, 0.1]]),
        phi=jnp.full(2, s.phi), phi_dot=jnp.full(2, s.nu[2]), phi_ddot=jnp.full(2, 0.1),
    )  # fmt: skip
    state = FlywheelState(jnp.array([0.8, 0.7]), Pace(jnp.array([0.1, 0.2]), jnp.array([0.05, 0.06])))

    def robot0(m, st):
        out, accel = control_all(ref, K, m, st, jnp.zeros(2))
        return jnp.concatenate([out.u[0].ravel(), accel[0]])

    assert jax.jit(robot0)(meas, state).shape[0] == 2 + 2  # the wheel torques, s̈ and the pull
    J = jax.jit(jax.jacfwd(robot0, argnums=(0, 1)))(meas, state)
    leaves = [np.asarray(leaf) for leaf in jax.tree.leaves(J)]
    own = [np.max(np.abs(leaf[-1, 0])) for leaf in leaves]  # the pull's row, robot 0's inputs
    assert max(own) > 0
    for leaf in leaves:
        np.testing.assert_array_equal(leaf[:, 1], 0.0)  # robot 1's inputs: bit for bit


# -- the force consensus: copies kept together through the object (issue 33, line 2) ---------
def _consensus(*extra, force=1.0, gain=0.0, **more):
    eight = pvfc.load_scenario("figure_eight").model_dump()["field"]
    eight["correction"] = {"gain": gain, "force": force, **more}
    return pvfc.load_scenario("figure_eight", *extra, field=eight)


def test_force_consensus_slows_the_copy_ahead_and_speeds_the_other():
    """The closed form (PacedReference Notes): on the path at the nominal pace, copies
    ``s ± δ/2``, each robot feeling ``λ_i = ν'_i − μ Σν'/Σc`` (MODEL.md §5, exact
    signals): the copy ahead is slowed and the other sped up by the same rate (to 2.5 %),
    at least ``5 k_f`` (1/s, per N/rad) times ``δ``; with ``δ = 0`` neither moves. Robot 0's
    consensus reads its own force only (zero Jacobian in robot 1's inputs)."""
    from pvfc.control.decentralized import FlywheelState, control_all
    from pvfc.fields.reference import Pace
    from pvfc.sensors.suite import Measurement

    loop = build(_consensus(*IDEAL)).loop
    ref, K = loop.controller.reference, loop.params().controller
    assert ref.force_consensus == 1.0 and ref.correction == 0.0
    P, w = loop.plant.model, ref.nominal_rate
    c, mu = np.asarray(K.c), np.asarray(K.mu)
    # one compiled law for every state below, not each operation compiled eagerly
    law = jax.jit(lambda m, st: control_all(ref, K, m, st, jnp.zeros(2)))

    def pulls(s, delta):
        phi = float(np.arctan2(*_dqd(s)[::-1]))
        v = w * _dqd(s)
        x = P.initial_state(xo=tuple(_qd(s)), phi=phi, theta=jnp.array([phi, phi + 0.1]),
                            nu=(v[0], v[1], 0.0))  # fmt: skip
        meas = Measurement(
            pose=P.robot_poses(x), eta=P.velocities(x), force=jnp.zeros((2, 2)),
            phi=jnp.full(2, x.phi), phi_dot=jnp.zeros(2), phi_ddot=jnp.zeros(2),
        )  # fmt: skip
        state = FlywheelState(
            jnp.array([0.8, 0.8]), Pace(jnp.array([s + delta / 2, s - delta / 2]), jnp.full(2, w))
        )  # fmt: skip
        nu = np.asarray(law(meas, state)[0].nu_prime)
        lam = jnp.asarray(nu - mu[:, None] * nu.sum(0) / c.sum())
        return meas._replace(force=lam), state

    for s in (0.3, 1.2, 2.5, -0.8):
        for delta in (0.02, -0.02):
            meas, state = pulls(s, delta)
            rate = np.asarray(law(meas, state)[1])[:, 1]
            assert np.sign(rate[0]) == -np.sign(delta) == -np.sign(rate[1])
            assert rate[0] == pytest.approx(-rate[1], rel=0.025)  # measured within 1.9 %
            assert abs(rate[0]) > 5.0 * abs(delta)  # 1/s: measured 5.3–8.4 |δ|
        meas, state = pulls(s, 0.0)
        np.testing.assert_allclose(
            np.asarray(law(meas, state)[1])[:, 1], 0.0, atol=1e-14
        )

    def robot0(m, x):
        out, accel = control_all(ref, K, m, x, jnp.zeros(2))
        return jnp.concatenate([out.u[0], accel[0]])

    meas, state = pulls(0.3, 0.02)
    J = jax.jit(jax.jacfwd(robot0, argnums=(0, 1)))(meas, state)
    assert float(np.max(np.abs(np.asarray(J[0].force)[-1, 0]))) > 0  # its own force: read
    for leaf in jax.tree.leaves(J):
        np.testing.assert_array_equal(np.asarray(leaf)[:, 1], 0.0)


@pytest.mark.parametrize(
    ("corr", "bound"),  # the gap after 1 s, rad: measured 5.9e-4 and 3.7e-3
    [({"gain": 0.0, "force": 1.0}, 1e-3), ({"gain": 0.0, "clock": 2.0}, 5e-3)],
)
def test_consensus_or_clock_closes_a_gap_and_keeps_the_energy_identity(corr, bound):
    """Copies started 0.05 rad apart (exact signals, continuous timing, the orientation
    ``constant`` so that Σ E_i is conserved, as in the open test above): with
    ``k_f = 1 rad/(N s)`` the gap is 5.9e-4 rad after 1 s, with the clock pull
    ``k_c = 2 1/s`` alone 3.7e-3 rad (open: 0.039 rad), and Σ E_i is constant to 1e-9 J
    (measured 5.6e-11 and 6.3e-11 J): either moves the configuration only."""
    eight = pvfc.load_scenario("figure_eight").model_dump()["field"]
    eight["correction"] = corr
    s = pvfc.load_scenario("figure_eight", *IDEAL, "duration=2", "metrics.window=[1,2]",
                           "initial.object.y=0.0", "controller.orientation=constant",
                           field=eight)  # fmt: skip
    d, t, gap = _copies_started_apart(s)
    assert gap[t >= 1.0].max() < bound
    E = d["energy"].sum(1)
    assert np.max(np.abs(E - E[0])) < 1e-9  # J
    ds = np.gradient(d["pseudo_time"][:, 0], t)
    assert np.max(np.abs(ds - d["pseudo_time_rate"][:, 0])) > 1e-2  # rad/s: it pulls
