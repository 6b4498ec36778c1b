"""Sensors: observer, force filter, encoders and dead reckoning (MODEL.md §6)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from pvfc.models import nomad_scout, stack_robots
from pvfc.models import robot as rb
from pvfc.parts import Truth
from pvfc.sensors import PhiObserver, dead_reckoning, quantize, to_robot_frame, to_world_frame
from pvfc.sensors.suite import SensorSuite


def _truth(phi):
    """A robot at rest at the origin, heading 0, whose joint encoder reads ``phi``."""
    z1, z2 = jnp.zeros((1, 1)), jnp.zeros((1, 2))
    return Truth(
        wheel_angles=z2, wheel_rates=z2, robot_pose=jnp.zeros((1, 3)), robot_twist=z2,
        castor=z1[0], joint_angle=jnp.reshape(phi, (1,)), object_pose=jnp.stack([0.0, 0.0, phi]),
        object_twist=jnp.zeros(3), joint_force=z2, object_accel=jnp.zeros(3),
    )  # fmt: skip


def run_observer(obs, phi_fn, T, n):
    """The observer through the sensor suite's step, the code the loop runs (the first
    sample keeps z(0) = −L φ(0), i.e. φ̇(0) = φ̈(0) = 0): ``ŵ`` after ``n`` samples."""
    suite = SensorSuite(n=1, period=T, force_bandwidth=None, observer=obs, dead_reckoning=False)
    params = stack_robots([nomad_scout()])
    phis = jnp.asarray([phi_fn(k * T) for k in range(n)])
    state, _ = suite.init(params, _truth(phis[0]))

    def body(st, phi):
        st, meas, _ = suite.step(params, st, _truth(phi), None, None)
        return st, jnp.stack([meas.phi_dot[0], meas.phi_ddot[0]])

    _, w = jax.lax.scan(body, state, phis)
    return np.asarray(w[-1])


def test_observer_gains_and_poles():
    o = PhiObserver()
    np.testing.assert_allclose(o.gains, [100.0, 2500.0])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(o.F).real), [-50, -50], atol=1e-4)
    o2 = PhiObserver(poles=(-20.0, -80.0))
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(o2.F).real), [-80, -20], atol=1e-9)
    with pytest.raises(ValueError, match=r"observer\.poles"):
        PhiObserver(poles=(-50.0, 5.0))


def test_observer_exact_on_ramps():
    o = PhiObserver(period=0.002)
    w = run_observer(o, lambda t: 0.3 + 0.7 * t, 0.002, 2000)  # z(0) assumed φ̇ = 0
    np.testing.assert_allclose(w, [0.7, 0.0], atol=1e-10)


def test_observer_quadratic_and_frequency_response():
    o = PhiObserver(period=0.002)
    w = run_observer(o, lambda t: 0.5 * 0.4 * t**2, 0.002, 3000)
    t = 2999 * 0.002
    np.testing.assert_allclose(w[0], 0.4 * t, atol=3e-5)  # bias l1 φ̈ T²/12 = 1.3e-5
    # first-order hold of a parabola: φ̈ is biased by the mean hold error φ̈T²/12 times l2
    np.testing.assert_allclose(0.4 - w[1], 0.4 * 2500 * 0.002**2 / 12, rtol=0.02)
    # the φ̈ estimate is φ̈ through l2/(s + 50)²: phase lag 2 atan(ω/50) at ω = 1 rad/s
    w = run_observer(o, np.sin, 0.002, 5000)
    t = 4999 * 0.002
    lag = 2 * np.arctan(1 / 50)
    gain = 2500 / (2500 + 1)
    np.testing.assert_allclose(w[1], -gain * np.sin(t - lag), atol=2e-3)


def test_force_frames_and_filter():
    th, f = 0.7, jnp.array([1.0, -2.0])
    np.testing.assert_allclose(to_world_frame(th, to_robot_frame(th, f)), f, atol=1e-15)
    # ω_f/(s+ω_f): the engine's filter state integrates ẏ = ω_f (λ − y)
    w = 10.0
    sys = scipy.signal.lti([w], [1, w])
    t = np.linspace(0, 1, 101)
    _, y, _ = scipy.signal.lsim(sys, np.ones_like(t), t)
    np.testing.assert_allclose(y, 1 - np.exp(-w * t), atol=1e-6)


def test_dead_reckoning_exact_on_arcs():
    p = nomad_scout()
    pose = jnp.array([0.2, -0.1, 0.4])
    eta = jnp.array([0.3, 0.8])  # constant: a circular arc
    T, n = 0.002, 1000
    dphi = rb.wheel_rates(p, eta) * T
    for _ in range(n):
        pose = dead_reckoning(p, pose, dphi)
    # closed form of the arc: θ(t) = θ0 + ζ2 t; Q(t) = Q0 + (ζ1/ζ2)(cos θ − cos θ0, sin θ − sin θ0)
    t = n * T
    th = 0.4 + 0.8 * t
    Q = np.array([0.2, -0.1]) + (0.3 / 0.8) * np.array(
        [np.cos(th) - np.cos(0.4), np.sin(th) - np.sin(0.4)]
    )
    np.testing.assert_allclose(pose, [*Q, th], atol=1e-12)


def test_quantize():
    a = jnp.array([0.0, 0.01, -0.01, 1.0])
    np.testing.assert_array_equal(quantize(a, 0), a)
    q = quantize(a, 360)
    step = 2 * np.pi / 360
    assert np.all(np.abs(q - a) < step) and np.all(q <= a)
    np.testing.assert_allclose(q / step, np.round(q / step), atol=1e-9)


def test_observer_matrix_exponential_is_scipys_once_and_a_copy():
    import scipy.linalg

    from pvfc.sensors import observer as ob

    o = ob.PhiObserver((-40.0, -55.0), 0.002)
    Phi, G0, G1 = o.discretisation
    M = np.zeros((4, 4))
    M[:2, :2] = o.F
    M[:2, 2] = o.F @ o.gains
    M[2, 3] = 1.0 / o.period
    X = scipy.linalg.expm(M * o.period)
    assert Phi.tobytes() == X[:2, :2].tobytes() and G1.tobytes() == X[:2, 3].tobytes()
    assert G0.tobytes() == X[:2, 2].tobytes()
    assert o.Phi.tobytes() == scipy.linalg.expm(o.F * o.period).tobytes()
    Phi[0, 0] = 7.0  # the caller's copy: the next call is unchanged
    assert o.discretisation[0].tobytes() == X[:2, :2].tobytes()
