"""Tasks beyond the circle (issue 19): path, line and point fields, obstacles, the
extended ``check_field``, the orientation references and the ``corridor``/``goal``
presets — against closed forms and invariants."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from conftest import preset_run, rk4_step
from pvfc.fields import (
    CircleField,
    FunctionField,
    LineField,
    ObstacleField,
    PathField,
    PointField,
    box_obstacle,
    check_field,
    circle_obstacle,
)
from pvfc.fields.reference import orientation_reference

pvfc.configure()


def _streamline(field, x0, T, dt=0.01):
    """RK4 streamline ``ẋ = V(x)`` (compiled), all samples (K + 1, 2)."""

    n = round(T / dt)
    step = rk4_step(field, dt)
    _, xs = jax.jit(lambda x: jax.lax.scan(step, x, None, length=n))(jnp.asarray(x0, float))
    return np.vstack([np.asarray(x0, float)[None], np.asarray(xs)])


def _jv(fn):
    """``fn`` mapped over rows and compiled (eager vmaps of the path field are slow)."""
    return jax.jit(jax.vmap(fn))


def _F(d, r):
    """``sqrt(d² + r²) + r ln(d/(r + sqrt(d² + r²)))``: decreases at exactly v0."""
    S = np.sqrt(d**2 + r**2)
    return S + r * np.log(d / (r + S))


# -- path field ------------------------------------------------------------------------
WAYPOINTS = [[0.0, 0.0], [2.0, 0.0], [3.5, -0.4], [5.0, 0.0], [6.5, 0.4], [8.0, 0.0]]


@pytest.mark.parametrize("closed", [False, True])
def test_path_field_tangent_on_path_and_unit_speed(closed):
    th = np.linspace(0, 2 * np.pi, 9)[:-1]
    pts = np.c_[1.5 * np.cos(th), np.sin(th)] if closed else np.asarray(WAYPOINTS)
    f = PathField(pts, closed=closed, speed=0.2, length=0.3)
    u = jnp.linspace(0.0, f.period, 41)
    P = _jv(f.curve)(u)
    tangent = _jv(jax.jacfwd(f.curve))(u)
    tangent = tangent / jnp.linalg.norm(tangent, axis=1, keepdims=True)
    V = _jv(f)(P)
    # on the path: V = v0 t exactly (Newton converged to the sample's own parameter)
    np.testing.assert_allclose(np.asarray(V), 0.2 * np.asarray(tangent), atol=1e-12)  # ~1e-16
    np.testing.assert_allclose(np.asarray(_jv(f.contour_distance)(P)), 0.0, atol=1e-12)
    # everywhere: |V| = v0 (the construction is normalised); the waypoints lie on it
    X = jnp.asarray(np.random.default_rng(0).uniform([-0.5, -0.6], [8.5, 0.6], (200, 2)))
    if closed:
        X = jnp.asarray(np.random.default_rng(0).uniform([-1.8, -1.3], [1.8, 1.3], (200, 2)))
        X = X[jnp.linalg.norm(X / jnp.array([1.5, 1.0]), axis=1) > 0.6]
    np.testing.assert_allclose(np.linalg.norm(_jv(f)(X), axis=1), 0.2, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(_jv(f.contour_distance)(jnp.asarray(pts))), 0.0,
                               atol=1e-12)  # fmt: skip


def test_path_field_points_off_the_path_converge():
    f = PathField(WAYPOINTS, speed=0.2, length=0.3)
    for x0 in ([0.2, 0.5], [1.0, -0.5], [4.2, 0.45]):
        xs = _streamline(f, x0, T=15.0)
        e = np.abs(np.asarray(_jv(f.contour_distance)(jnp.asarray(xs))))
        assert e[0] > 0.2
        # ė ≈ −v0 e/sqrt(ℓ² + e²): within ~10 ℓ/v0 = 15 s the error is far below 1e-3
        assert e[-1] < 1e-4  # measured ≤ 2e-7
        assert np.all(np.diff(e[::10]) < 1e-9)  # monotone approach


def test_line_field_closed_form():
    v0, ell = 0.2, 0.5
    f = LineField((1.0, -1.0), angle=0.7, speed=v0, length=ell)
    xs = _streamline(f, [0.0, 1.0], T=8.0, dt=0.01)
    e = np.asarray(_jv(f.contour_distance)(jnp.asarray(xs)))
    t = np.arange(len(e)) * 0.01
    # ė = −v0 e/sqrt(ℓ² + e²): F(e(t), ℓ) = F(e0, ℓ) − v0 t, exactly
    np.testing.assert_allclose(_F(e, ell), _F(e[0], ell) - v0 * t, atol=1e-9)  # RK4: ~1e-12
    np.testing.assert_allclose(np.linalg.norm(_jv(f)(jnp.asarray(xs)), axis=1), v0,
                               rtol=1e-13)  # fmt: skip


def test_point_field_vanishes_at_goal_and_closed_form():
    v0, r = 0.2, 0.2
    f = PointField((2.0, 1.0), speed=v0, radius=r)
    g = jnp.array([2.0, 1.0])
    np.testing.assert_array_equal(np.asarray(f(g)), 0.0)
    np.testing.assert_allclose(np.asarray(f.jacobian(g)), -(v0 / r) * np.eye(2), atol=1e-15)
    xs = _streamline(f, [0.0, 0.0], T=25.0, dt=0.01)
    d = np.linalg.norm(xs - np.asarray(g), axis=1)
    t = np.arange(len(d)) * 0.01
    ok = d > 1e-6
    np.testing.assert_allclose(_F(d[ok], r), _F(d[0], r) - v0 * t[ok], atol=1e-8)
    assert d[-1] < 1e-4  # measured 1.7e-5 after 25 s


# -- obstacles -------------------------------------------------------------------------
def _obstacle_field():
    base = LineField((0.0, 0.0), angle=0.0, speed=0.2, length=0.5)
    obs = [circle_obstacle((2.0, 0.05), 0.3), box_obstacle((4.5, -0.1), (0.3, 0.2), 0.3)]
    return ObstacleField(base, obs, margin=0.3)


def test_obstacles_boundary_is_invariant_and_no_streamline_enters():
    f = _obstacle_field()
    for ob in f.obstacles:
        b = jnp.asarray(ob.boundary(128))
        vn = _jv(lambda x, ob=ob: f(x) @ ob.normal(x))(b)
        np.testing.assert_allclose(np.asarray(vn), 0.0, atol=1e-15)  # V·n = 0 exactly
    # streamlines aimed at the obstacles, some straight at their centres
    clear = jax.jit(jax.vmap(lambda x: f.clearance(x, inflated=True)))
    box = f.obstacles[1]
    for y0 in np.linspace(-0.6, 0.6, 7):
        xs = _streamline(f, [0.0, y0], T=40.0, dt=0.01)
        c = np.asarray(clear(jnp.asarray(xs)))
        assert c.min() > 0.0, (y0, c.min())  # never inside (measured ≥ 0.023 m)
        # all pass the circle; the line's attraction to y = 0 then drives them along
        # the box's face to the boundary point where the base field is anti-normal
        # (V ∥ −n): an equilibrium of the modulated flow on the boundary, approached
        # as d ~ t^(-1/2) — the method's known limitation, documented in docs/fields.md
        x_end = jnp.asarray(xs[-1])
        assert float(x_end[0]) > 2.5
        v, nrm = f.base(x_end), box.normal(x_end)
        assert abs(float(v @ nrm)) / 0.2 > 0.99  # measured 0.9999
        assert float(box.clearance(x_end)) < 0.03  # measured 0.023 m
    # without the box every streamline gets through
    g = ObstacleField(f.base, f.obstacles[:1], margin=0.3)
    for y0 in np.linspace(-0.6, 0.6, 7):
        xs = _streamline(g, [0.0, y0], T=30.0, dt=0.01)
        assert float(np.min(np.asarray(jax.jit(jax.vmap(g.clearance))(jnp.asarray(xs))))) > 0.0
        assert xs[-1, 0] > 3.0  # past the post (measured 4.93 m after 30 s)
    rep = check_field(f, [(-0.5, 6.0), (-1.0, 1.0)], n=25, energy=1.0, mass=2.0)
    assert rep.boundary_inflow <= 1e-15
    assert rep.max_jump < 1e-3  # measured 2e-4: smooth composition
    # the tangential speed-up 1 + k_t w reaches 2 v0 on the boundary
    assert 0.2 < rep.max_speed <= 0.4 + 1e-12
    assert rep.energy_margin == pytest.approx(1.0 / (0.5 * 2.0 * rep.max_speed**2))


def test_check_field_finds_a_broken_composition_and_says_where():
    c = CircleField(radius=1.0)
    line = LineField((0.0, 0.0), angle=0.3)
    broken = FunctionField(lambda x: jnp.where(x[0] < 0.3, c(x), line(x)))
    with pytest.raises(ValueError, match=r"jumps at x ≈ \(0\.3") as e:
        check_field(broken, [(-2.0, 2.0), (-2.0, 2.0)], n=25)
    assert "jump_tol" in str(e.value)
    # the same two fields blended smoothly pass
    w = lambda x: 0.5 * (1.0 + jnp.tanh((x[0] - 0.3) / 0.2))  # noqa: E731
    smooth = FunctionField(lambda x: (1.0 - w(x)) * c(x) + w(x) * line(x))
    rep = check_field(smooth, [(-2.0, 2.0), (-2.0, 2.0)], n=25)
    assert rep.max_jump < 1e-2  # measured 4e-3 (grid 0.17 m against the 0.2 m blend)
    # an energy below ½ c sup|V|² is refused
    with pytest.raises(ValueError, match="energy"):
        check_field(c, [(-2.0, 2.0), (-2.0, 2.0)], n=9, energy=0.01, mass=1.0)


# -- orientation references ---------------------------------------------------------------
def test_orientation_references_closed_form():
    f = PathField(WAYPOINTS, speed=0.2, length=0.3)
    x, v = jnp.array([3.0, -0.1]), jnp.array([0.15, -0.05])
    c = jnp.zeros(2)
    phi_d, rate = orientation_reference("tangent", f, x, v, 0.0, c, 0.0)
    V = f(x)
    assert float(phi_d) == pytest.approx(float(jnp.arctan2(V[1], V[0])), abs=1e-15)
    # φ̇_d = d/dt atan2(V(x + v t)) at t = 0 (central difference)
    h = 1e-6
    a = [float(jnp.arctan2(*f(x + s * h * v)[::-1])) for s in (1, -1)]
    assert float(rate) == pytest.approx((a[0] - a[1]) / (2 * h), rel=1e-7)
    phi_d, rate = orientation_reference("constant", f, x, v, 6.0, c, 0.2)
    assert float(phi_d) == pytest.approx(0.2 + 2 * np.pi) and float(rate) == 0.0
    # radial is the paper's
    phi_d, rate = orientation_reference("radial", f, x, v, 0.0, c, 0.0)
    assert float(phi_d) == pytest.approx(float(jnp.arctan2(x[1], x[0])))
    assert float(rate) == pytest.approx(float((x[0] * v[1] - x[1] * v[0]) / (x @ x)))


def test_tangent_reference_accel_is_the_rates_time_derivative():
    """φ̈_d of the tangent reference (the jvp, along (ẋ, ẍ), of φ̇_d's one forward-mode
    derivative along ẋ) is the time derivative of φ̇_d along x(t) = x + ẋ t + ½ ẍ t²,
    v(t) = ẋ + ẍ t: a central difference of φ̇_d, on a spline path at points where the
    reference turns (φ̇_d itself: test_orientation_references_closed_form)."""
    from pvfc.fields.reference import orientation_rate_and_accel

    field = PathField(WAYPOINTS, speed=0.2, length=0.3)
    ref = jax.jit(lambda x, v, acc: orientation_rate_and_accel(
        "tangent", field, x, v, acc, 0.0, jnp.zeros(2), 0.0))  # fmt: skip
    rng = np.random.default_rng(3)
    h = 1e-4
    for x in ([3.0, 0.1], [3.3, -0.15], [3.6, 0.05], [1.0, 0.2], [5.5, -0.1]):
        x = jnp.asarray(x)
        v, acc = jnp.asarray(rng.normal(0, 0.2, 2)), jnp.asarray(rng.normal(0, 0.5, 2))
        _, _, d2 = ref(x, v, acc)
        up = ref(x + h * v + 0.5 * h * h * acc, v + h * acc, acc)[1]
        down = ref(x - h * v + 0.5 * h * h * acc, v - h * acc, acc)[1]
        fd = (up - down) / (2 * h)
        assert abs(float(d2)) > 1e-3  # the reference turns here
        assert float(d2) == pytest.approx(float(fd), rel=2e-7)  # measured ≤ 8.5e-8


def test_scenario_fields_build_and_validate():
    s = pvfc.load_scenario("corridor")
    assert s.field.type == "obstacles" and s.field.field.type == "path"
    assert s.controller.orientation == "tangent"
    with pytest.raises(ValueError, match="orientation"):
        pvfc.load_scenario("paper", "controller.orientation=sideways")
    with pytest.raises(ValueError, match="at least 1 item"):
        pvfc.load_scenario("corridor", "field.obstacles=[]")


# -- presets -------------------------------------------------------------------------------
@pytest.mark.xdist_group("preset-corridor")
def test_corridor_preset():
    r = preset_run("corridor")
    m = r.metrics
    assert m["contour_error_rms"] < 0.02  # measured 1.7e-4 m
    assert m["obstacle_clearance"] > 0.5  # measured 0.549 m (path 0.55 m from the posts)
    assert min(m["robot_obstacle_clearance"]) > 0.5  # measured 0.574 m
    assert m["orientation_error_rms"] < 0.01  # measured 1.0e-3 rad
    d = r.data
    assert d["object_x"][-1] > 9.5  # through the corridor


def test_goal_preset_sampled():
    # the preset in sampled timing with the paper's sensing (fast; with an ideal force
    # sensor μ = 1 is unstable when sampled, MODEL.md §7); the continuous run is slow
    s = pvfc.load_scenario(
        "goal", "timing.mode=sampled", "duration=25", "sensors.force.filter=first_order",
        "sensors.observer.type=minimal_order",
    )  # fmt: skip
    r = pvfc.simulate(s)
    d = r.data
    err = np.hypot(d["object_x"][-1] - 2.0, d["object_y"][-1] - 1.0)
    speed = np.hypot(d["object_vx"][-1], d["object_vy"][-1])
    assert err < 0.01 and speed < 1e-3  # measured 1.6e-7 m, 1.6e-7 m/s
    E = d["energy"].sum(axis=1)
    # sampled, filtered sensing: the paper's ~1 % energy drift (measured 1.03e-2)
    assert np.max(np.abs(E - E[0])) / E[0] < 0.02


@pytest.mark.xdist_group("preset-goal")
def test_goal_preset_continuous():  # the run test_task_lost's [goal] shares
    r = preset_run("goal")
    d = r.data
    err = np.hypot(d["object_x"][-1] - 2.0, d["object_y"][-1] - 1.0)
    speed = np.hypot(d["object_vx"][-1], d["object_vy"][-1])
    assert err < 0.01  # measured 3.6e-13 m
    assert speed < 1e-3  # measured 3.3e-13 m/s
    E = d["energy"]
    # the kinetic energy went back to the flywheels: the sum is conserved
    assert np.max(np.abs(E.sum(1) - E[0].sum())) / E[0].sum() < 1e-10  # measured 8.1e-12
    kin = 0.5 * 2.0 * (d["object_vx"] ** 2 + d["object_vy"] ** 2)  # c_i = 2 kg per robot
    assert kin.max() > 0.03 and kin[-1] < 1e-20  # it moved, and it stopped
