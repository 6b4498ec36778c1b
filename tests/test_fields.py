"""Velocity fields: closed forms and Jacobians (MODEL.md §2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pvfc.core import simulate
from pvfc.fields import CircleField, FunctionField, LevelSetField, check_field, ellipse_field

pts = st.tuples(st.floats(-3, 3), st.floats(-3, 3)).filter(lambda p: p[0] ** 2 + p[1] ** 2 > 1e-4)


@given(p=pts, eps=st.floats(0.0, 0.2), cw=st.booleans())
def test_circle_jacobian_analytic_equals_ad(p, eps, cw):
    f = CircleField(center=(0.2, -0.1), radius=1.1, speed=0.3, epsilon=eps, clockwise=cw)
    x = jnp.array(p) + jnp.array([0.2, -0.1])
    J_ad = jax.jacfwd(f.__call__)(x)
    np.testing.assert_allclose(f.jacobian(x), J_ad, atol=1e-10)


def test_check_field_passes_and_reports_speed():
    f = CircleField(radius=1.0, speed=0.2, epsilon=0.05)
    rep = check_field(f, [(-2, 2), (-2, 2)], n=21)
    assert rep.finite and rep.max_jacobian_error < 1e-6
    assert rep.max_speed <= 0.2 + 1e-12


def test_check_field_catches_wrong_jacobian():
    f = FunctionField(lambda x: jnp.array([x[1] ** 2, x[0]]), jacobian=lambda x: jnp.eye(2))
    with pytest.raises(ValueError, match="central differences"):
        check_field(f, [(-1, 1), (-1, 1)])
    with pytest.raises(ValueError, match="exceeds max_speed"):
        check_field(CircleField(speed=0.5), [(-2, 2), (-2, 2)], max_speed=0.1)
    with pytest.raises(ValueError, match="not finite"):
        check_field(FunctionField(lambda x: x / x[0]), [(-1, 1), (-1, 1)], n=3)


@given(theta=st.floats(0, 2 * np.pi), cw=st.booleans())
def test_circle_on_contour(theta, cw):
    R, v0 = 1.3, 0.25
    f = CircleField(center=(0.0, 0.0), radius=R, speed=v0, epsilon=0.0, clockwise=cw)
    p = R * jnp.array([np.cos(theta), np.sin(theta)])
    V = f(p)
    sign = -1 if cw else 1
    np.testing.assert_allclose(V, sign * v0 * jnp.array([-p[1], p[0]]) / R, atol=1e-12)
    np.testing.assert_allclose(f.jacobian(p) @ V, -(v0**2 / R**2) * p, atol=1e-12)


@given(p=pts)
def test_circle_unit_speed_without_regularisation(p):
    f = CircleField(radius=1.0, speed=0.4, epsilon=0.0)
    assert abs(float(jnp.linalg.norm(f(jnp.array(p)))) - 0.4) < 1e-12


def test_circle_radial_closed_form():
    # ṙ = −v0 (r² − R²)/(r² + R²)  ⇒  with u = r/R: closed form of t(r)
    R, v0 = 1.0, 0.2
    f = CircleField(radius=R, speed=v0, epsilon=0.0)
    from pvfc.core import PVFC, point_mass

    # a kinematic integration of ẋ = V(x) (PVFC with β = 1 reproduces it)
    from pvfc.integrators import RK4

    dt, T = 1e-3, 10.0
    step = jax.jit(lambda x: RK4.step(lambda t, y: f(y), 0.0, x, dt))
    x = jnp.array([2.5, 0.0])
    xs = [x]
    for _ in range(int(T / dt)):
        x = step(x)
        xs.append(x)
    r = np.linalg.norm(np.array(xs), axis=1)
    t = np.arange(len(r)) * dt

    # ∫ (r²+R²)/(r²−R²) dr = r + R ln|(r−R)/(r+R)|  ⇒  F(r) − F(r0) = −v0 t
    def F(r):
        return r + R * np.log(np.abs((r - R) / (r + R)))

    np.testing.assert_allclose(F(r) - F(r[0]), -v0 * t, atol=1e-8)
    # PVFC started on the field (q̇(0) = V(x₀), the flywheel holding Ē − ½|V|²: β = 1) stays
    # on it (MODEL.md §1 P3: q̄̇ = βV̄ is invariant), so the closed form holds for the closed
    # loop's r(t) too, with α ≡ 0 and H ≡ Ē. Measured: 3.9e-14, 8.7e-16, 1.0e-13.
    x0 = jnp.array([2.5, 0.0])
    res = simulate(PVFC(point_mass(1.0), f, energy=1.0), x0, f(x0), T, dt)
    r_cl = np.linalg.norm(res.q, axis=1)
    np.testing.assert_allclose(F(r_cl) - F(r_cl[0]), -v0 * res.t, atol=1e-12)
    np.testing.assert_allclose(res.alpha, 0.0, atol=1e-13)
    np.testing.assert_allclose(res.energy, 1.0, atol=1e-12)
    assert r_cl[0] - r_cl[-1] > 1.0  # it travelled most of the way in to the circle


def test_ellipse_level_set():
    f = ellipse_field(center=(0.5, 0.0), semi_axes=(1.5, 1.0), angle=0.3, speed=0.2, gain=2.0)
    rep = check_field(f, [(-1.5, 2.5), (-1.5, 1.5)], n=15)
    assert rep.max_speed <= 0.2 + 1e-12
    # on the contour: speed v0, tangent to it, CCW
    s = 0.7
    u, v = 1.5 * np.cos(s), 1.0 * np.sin(s)
    c, sn = np.cos(0.3), np.sin(0.3)
    x = jnp.array([0.5 + c * u - sn * v, sn * u + c * v])
    V = f(x)
    grad = jax.grad(f.phi)(x)
    assert abs(float(jnp.linalg.norm(V)) - 0.2) < 1e-5
    assert abs(float(V @ grad)) < 1e-12
    assert float(grad[0] * V[1] - grad[1] * V[0]) > 0  # CCW


def test_level_set_converges_with_pvfc():
    from pvfc.core import PVFC, point_mass

    f = LevelSetField(lambda x: 0.5 * (x @ x - 1.0), speed=0.3, gain=3.0)
    c = PVFC(point_mass(1.0), f, energy=0.2, gamma=5.0)
    r = simulate(c, jnp.array([1.8, 0.2]), jnp.zeros(2), duration=20.0, dt=2e-3)
    radius = np.linalg.norm(r.q[-500:], axis=1)
    assert np.max(np.abs(radius - 1.0)) < 1e-3


def test_bad_field_parameters():
    with pytest.raises(ValueError, match="radius must be > 0"):
        CircleField(radius=0.0)
    with pytest.raises(ValueError, match="speed must be > 0"):
        CircleField(speed=-1.0)
    with pytest.raises(ValueError, match="semi_axes"):
        ellipse_field(semi_axes=(1.0, -1.0))
