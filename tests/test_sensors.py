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
    params = suite.params(stack_robots([nomad_scout()]))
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


@pytest.mark.parametrize(
    "poles", [(-50.0, -50.0), (-40.0, -55.0), (-20.0, -80.0), (-50.0, -50.0 - 1e-9), (-5.0, -300.0)]
)
def test_observer_discretisation_is_the_augmented_exponential(poles):
    """The closed form (Sylvester's formula, a double pole included) against SciPy's
    matrix exponential of the system augmented with the input and its slope."""
    import scipy.linalg

    from pvfc.sensors import observer as ob

    T = 0.002
    o = ob.PhiObserver(poles, T)
    M = np.zeros((4, 4))
    M[:2, :2] = o.F
    M[:2, 2] = o.F @ o.gains
    M[2, 3] = 1.0 / T
    X = scipy.linalg.expm(M * T)
    Phi, G0, G1 = o.discretisation
    np.testing.assert_allclose(Phi, X[:2, :2], rtol=0, atol=2e-15 * np.abs(X[:2, :2]).max())
    np.testing.assert_allclose(G0, X[:2, 2], rtol=0, atol=1e-15 * np.abs(X[:2, 2]).max())
    # Γ1 = F⁻¹(Φ − I)L/T − L cancels ~1.5 digits (|p T| = 0.1)
    np.testing.assert_allclose(G1, X[:2, 3], rtol=0, atol=5e-14 * np.abs(X[:2, 3]).max())
    eig = np.sort(np.linalg.eigvals(Phi).real)
    np.testing.assert_allclose(eig, np.sort(np.exp(np.array(poles) * T)), rtol=1e-7)


def test_observer_discretisation_gradient():
    """The discretisation is differentiable in the poles, through the double pole:
    ``d Φ/d p`` (both poles moved together) equals a central finite difference."""
    from pvfc.sensors import observer as ob

    T = 0.002

    def f(p):
        Phi, G0, G1 = ob.discretisation(jnp.stack([p, p]), T)
        return jnp.concatenate([Phi.ravel(), G0, G1])

    # compiled: op by op, the matrix exponential and its derivatives were 84 programs
    g = jax.jit(jax.jacfwd(f))(-50.0)
    h = 1e-4
    fc = jax.jit(f)
    fd = (fc(-50.0 + h) - fc(-50.0 - h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.grad(lambda p: f(p).sum()))(-50.0))))


def test_sensor_values_are_traced_leaves():
    """Every number of the suite is a leaf of its params: one compiled step serves two
    bandwidths, biases, noise levels and poles, and each equals the suite built with
    those values as defaults."""
    base = dict(n=1, period=0.002, force_noise=0.1, phi_noise=1e-3, counts_per_rev=1000.0)
    robots = stack_robots([nomad_scout()])
    y0 = jnp.array([[0.3, -0.2]])
    tr = _truth(jnp.asarray(0.1))._replace(joint_force=jnp.array([[1.0, 2.0]]))
    key = jax.random.PRNGKey(3)
    traces = []

    @jax.jit
    def run(params):
        traces.append(1)
        s = SensorSuite(observer=PhiObserver(), **base)
        st, _ = s.init(params, tr)
        st, meas, _ = s.step(params, st, tr._replace(joint_angle=jnp.array([0.12])), y0, key)
        return s.analog(params)(y0, tr), meas

    for bw, poles, noise in ((10.0, (-50.0, -50.0), 0.1), (3.0, (-20.0, -70.0), 0.4)):
        ref = SensorSuite(**{**base, "force_noise": noise}, force_bandwidth=bw,
                          observer=PhiObserver(poles))  # fmt: skip
        p = ref.params(robots)
        rate, meas = run(p)
        st, _ = ref.init(p, tr)
        st, m2, _ = ref.step(p, st, tr._replace(joint_angle=jnp.array([0.12])), y0, key)
        np.testing.assert_allclose(rate, ref.analog(p)(y0, tr), rtol=1e-15)
        for a, b in zip(meas, m2, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)
    assert len(traces) == 1
