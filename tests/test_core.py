"""Oracles of MODEL.md §1 for the general PVFC."""

import copy
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pvfc.core import PVFC, MechanicalSystem, TaskSpaceField, simulate, two_link_arm
from pvfc.fields import CircleField

floats = st.floats(-2.0, 2.0, allow_nan=False)


def arm_controller(energy=None, gamma=1.0, flywheel_inertia=1.0, radius=0.5, speed=0.3):
    system, fk = two_link_arm()
    field = TaskSpaceField(fk, CircleField(center=(1.0, 0.6), radius=radius, speed=speed))
    if energy is None:
        energy = 2.0
    return PVFC(system, field, energy=energy, flywheel_inertia=flywheel_inertia, gamma=gamma)


Q0 = jnp.array([0.3, 1.2])


@given(
    q=st.tuples(st.floats(0.0, 0.6), st.floats(0.8, 1.6)),
    qd=st.tuples(floats, floats),
    qF=st.floats(-3.0, 3.0),
    gamma=st.floats(0.01, 10.0),
    energy=st.floats(1.5, 20.0),
)
def test_P1_lossless(q, qd, qF, gamma, energy):
    power, scale = _p1_power()(jnp.array(q), jnp.array(qd), qF, gamma, energy)
    assert abs(float(power)) <= 1e-12 * max(1.0, float(scale) + 1e-30)


@functools.cache
def _p1_power():
    """``(q̄̇ᵀ τ̄, Σ|q̄̇ᵢ τ̄ᵢ|)`` of the arm's PVFC for test_P1_lossless, compiled once with
    ``Ē`` and ``γ`` as traced numbers of a copy of one controller (built eagerly per
    example, the law ran operation by operation: 91 small programs, 11 s of the suite)."""
    c = arm_controller()

    def power(q, qd, qF, gamma, energy):
        law = copy.copy(c)
        law.energy, law.gamma = energy, gamma
        tau, tauF = law.torque(q, qd, qF)
        return qd @ tau + qF * tauF, jnp.abs(qd) @ jnp.abs(tau) + jnp.abs(qF * tauF)

    return jax.jit(power)


@given(
    q=st.tuples(st.floats(0.0, 0.6), st.floats(0.8, 1.6)),
    qd=st.tuples(floats, floats),
    qF=st.floats(-3.0, 3.0),
)
def test_P3_identities(q, qd, qF):
    w, Vbar, GV, tau_beta, w1 = _p3_terms()(jnp.array(q), jnp.array([*qd, qF]))
    assert abs(float(Vbar @ w)) < 1e-10 * (1 + float(jnp.abs(Vbar) @ jnp.abs(w)))
    # G V̄ = w for any q̄̇ (the coupling matrix built at q̄̇ acting on V̄)
    np.testing.assert_allclose(GV, w, atol=1e-10)
    # q̄̇ = β V̄ is invariant: τ̄(βV̄) equals M̄ d(βV̄)/dt + C̄ βV̄ = β² w(V̄)
    np.testing.assert_allclose(tau_beta, 0.7**2 * w1, atol=1e-10)


@functools.cache
def _p3_terms(beta=0.7):
    """The controller's terms for test_P3_identities, compiled once (eager: ~25 s)."""
    c = arm_controller()

    def terms(q, qbar):
        w, P, _ = c.augmented_terms(q, qbar)
        Vbar = c.augmented_field(q)
        w1, _, _ = c.augmented_terms(q, Vbar)
        return w, Vbar, c.coupling(w, P, Vbar), c.augmented_torque(q, beta * Vbar), w1

    return jax.jit(terms)


def test_christoffel_skew():
    system, _ = two_link_arm(m1=1.3, m2=0.7, l1=0.9, l2=0.6, I1=0.05, I2=0.02)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, qd = jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=2))
        N = system.mass_matrix_dot(q, qd) - 2 * system.coriolis(q, qd)
        np.testing.assert_allclose(N, -N.T, atol=1e-12)


def test_christoffel_against_closed_form():
    # two-link arm: C = h [[-q̇2, -(q̇1+q̇2)], [q̇1, 0]], h = -m2 l1 c2 sin q2 ... (Spong)
    m2, l1, l2 = 1.0, 1.0, 1.0
    system, _ = two_link_arm(m2=m2, l1=l1, l2=l2)
    q, qd = jnp.array([0.4, 0.9]), jnp.array([0.7, -1.1])
    hh = -m2 * l1 * 0.5 * l2 * jnp.sin(q[1])
    C_ref = jnp.array([[hh * qd[1], hh * (qd[0] + qd[1])], [-hh * qd[0], 0.0]])
    np.testing.assert_allclose(system.coriolis(q, qd), C_ref, atol=1e-13)


class NonChristoffel(MechanicalSystem):
    """Same C q̇ as the Christoffel form, other C: adds S with S q̇ = 0."""

    def coriolis(self, q, qdot):
        C = super().coriolis(q, qdot)
        y = jnp.array([-qdot[1], qdot[0]])  # y ⟂ q̇
        return C + 3.0 * jnp.outer(jnp.array([1.0, 0.5]), y)


def test_non_christoffel_keeps_P1_breaks_P3():
    system, fk = two_link_arm()
    bad = NonChristoffel(system.mass_matrix)
    field = TaskSpaceField(fk, CircleField(center=(1.0, 0.6), radius=0.5, speed=0.3))
    good_c = PVFC(system, field, energy=2.0)
    bad_c = PVFC(bad, field, energy=2.0)
    q, qd, qF = Q0, jnp.array([0.5, -0.4]), 1.2
    np.testing.assert_allclose(bad.coriolis(q, qd) @ qd, system.coriolis(q, qd) @ qd, atol=1e-13)
    tau, tauF = bad_c.torque(q, qd, qF)
    assert abs(float(qd @ tau + qF * tauF)) < 1e-12  # P1 still holds
    qbar = jnp.concatenate([qd, jnp.array([qF])])
    w_bad, _, _ = bad_c.augmented_terms(q, qbar)
    w_good, _, _ = good_c.augmented_terms(q, qbar)
    Vbar = good_c.augmented_field(q)
    assert abs(float(Vbar @ w_good)) < 1e-12
    assert abs(float(Vbar @ w_bad)) > 1e-3  # P3 broken: V̄ is no longer invariant


def test_P2_energy_conserved_two_link_arm():
    c = arm_controller(gamma=2.0)
    r = simulate(c, Q0, jnp.zeros(2), duration=20.0, dt=1e-3)
    drift = np.max(np.abs(r.energy - r.energy[0])) / r.energy[0]
    assert drift < 1e-8, drift
    # the end point did converge to the circle
    _, fk = two_link_arm()
    x = np.asarray(jax.vmap(fk)(jnp.asarray(r.q[-2000:])))
    radius = np.linalg.norm(x - np.array([1.0, 0.6]), axis=1)
    assert np.max(np.abs(radius - 0.5)) < 0.02


def test_P2_with_external_force():
    c = arm_controller(gamma=2.0)

    def push(t, q, qd):
        return jnp.array([0.8 * jnp.sin(3 * t), -0.5]) * (t < 3.0)

    r = simulate(c, Q0, jnp.zeros(2), duration=5.0, dt=1e-3, external_force=push)
    lhs = r.energy - r.energy[0]
    assert np.max(np.abs(r.external_work)) > 0.05  # the force did real work
    np.testing.assert_allclose(lhs, r.external_work, atol=1e-7)


def test_P4_convergence_law():
    c = arm_controller(gamma=1.5)
    qd0 = jnp.array([-0.8, 0.5])  # far from the field direction
    qF0 = 0.3
    r = simulate(c, Q0, qd0, duration=8.0, dt=1e-3, flywheel_velocity0=qF0)
    k = r.energy[0]
    rate = 2 * c.gamma * np.sqrt(k * c.energy)
    pred = np.tan(r.alpha[0] / 2) * np.exp(-rate * r.t)
    meas = np.tan(r.alpha / 2)
    mask = pred > 1e-6
    rel = np.max(np.abs(meas[mask] / pred[mask] - 1))
    assert r.alpha[0] > 0.5
    assert rel < 0.01, rel
    # β = sqrt(k/Ē): the velocity tends to βV̄
    beta = np.sqrt(k / c.energy)
    Vbar = c.augmented_field(jnp.asarray(r.q[-1]))
    qbar = np.concatenate([r.qdot[-1], [r.flywheel_velocity[-1]]])
    assert pred[-1] < 1e-4
    np.testing.assert_allclose(qbar, beta * np.asarray(Vbar), atol=1e-3)


def test_P5_scale_covariance():
    system, fk = two_link_arm()
    field = TaskSpaceField(fk, CircleField(center=(1.0, 0.6), radius=0.5, speed=0.3))
    cs = 3.7
    scaled = MechanicalSystem(lambda q: cs * system.mass_matrix(q))
    a = PVFC(system, field, energy=2.0, flywheel_inertia=1.5, gamma=0.8)
    b = PVFC(scaled, field, energy=cs * 2.0, flywheel_inertia=cs * 1.5, gamma=0.8 / cs)
    q, qd, qF = Q0, jnp.array([0.2, -0.3]), 0.9
    ta, tFa = a.torque(q, qd, qF)
    tb, tFb = b.torque(q, qd, qF)
    np.testing.assert_allclose(tb, cs * ta, rtol=1e-12)
    np.testing.assert_allclose(tFb, cs * tFa, rtol=1e-12)
    ra = simulate(a, Q0, jnp.zeros(2), 2.0, 1e-3)
    rb = simulate(b, Q0, jnp.zeros(2), 2.0, 1e-3)
    np.testing.assert_allclose(rb.q, ra.q, atol=1e-10)


def test_P6_flywheel_gauge():
    system, fk = two_link_arm()
    field = TaskSpaceField(fk, CircleField(center=(1.0, 0.6), radius=0.5, speed=0.3))
    a = PVFC(system, field, energy=2.0, flywheel_inertia=1.0, gamma=0.8)
    b = PVFC(system, field, energy=2.0, flywheel_inertia=9.0, gamma=0.8)
    qd0 = jnp.array([0.3, 0.1])
    ra = simulate(a, Q0, qd0, 3.0, 1e-3)
    rb = simulate(b, Q0, qd0, 3.0, 1e-3)
    np.testing.assert_allclose(rb.flywheel_velocity, ra.flywheel_velocity / 3.0, rtol=1e-9)
    np.testing.assert_allclose(rb.q, ra.q, atol=1e-10)


def test_too_little_energy_raises():
    c = arm_controller(energy=1e-4)
    with pytest.raises(ValueError, match=r"shortfall"):
        c.augmented_field(Q0)
    with pytest.raises(ValueError, match=r"q = \(0\.3"):
        c.torque(Q0, jnp.zeros(2), 0.0)
    with pytest.raises(ValueError, match="energy must be"):
        PVFC(two_link_arm()[0], CircleField(), energy=-1.0)


def test_self_pacing_figure_eight():
    from pvfc.core import figure_eight, point_mass, self_paced

    path = figure_eight(1.0)
    system, field = self_paced(point_mass(1.0, 2), path, gain=3.0, pacing_inertia=0.5)
    c = PVFC(system, field, energy=4.0, flywheel_inertia=1.0, gamma=2.0)
    x0 = jnp.array([0.3, -0.4, 0.0])
    r = simulate(c, x0, jnp.zeros(3), duration=30.0, dt=2e-3)
    err = np.array([float(field.path_error(jnp.asarray(x))) for x in r.q[-2000:]])
    beta = np.sqrt(r.energy[0] / c.energy)
    assert err.max() < 1e-3
    np.testing.assert_allclose(r.qdot[-1000:, 2], beta, rtol=1e-3)  # ṡ → β
    assert r.q[-1, 2] > 4 * np.pi  # went twice round the crossing figure-eight
    assert abs(r.energy[-1] / r.energy[0] - 1) < 1e-8
