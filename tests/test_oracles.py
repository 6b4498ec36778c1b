"""Independent oracles for the desired orientation (paper eqs. 78–79; MODEL.md §5 step 3,
§8): closed forms on a circle, the time derivative by finite differences along straight
lines, and the continuity (unwrapping) of ``φ_d`` around the centre."""

import jax
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pvfc.fields.reference import desired_orientation

PI = np.pi
_phi_d = jax.jit(desired_orientation)


@given(
    c=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    R=st.floats(0.2, 3.0),
    psi=st.floats(-PI, PI),
    v=st.floats(0.01, 1.0),
    vr=st.floats(-0.5, 0.5),
    cw=st.booleans(),
    off=st.floats(-PI, PI),
    turns=st.integers(-2, 2),
    delta=st.floats(-3.1, 3.1),
)
def test_phi_d_on_a_circle_closed_form(c, R, psi, v, vr, cw, off, turns, delta):
    """Object at angle ψ on the circle of radius R about c, moving tangentially at speed v
    (CCW or CW) plus any radial speed: ``φ_d = ψ + φ_off`` on the branch within π of
    the measured ``φ`` (here ``φ = ψ + φ_off + 2πk + δ``, ``|δ| < π``, so the branch is
    ``ψ + φ_off + 2πk``), and ``φ̇_d = ±v/R`` exactly, whatever the radial speed
    (eq. 79 along the actual velocity). Measured over 3000 random draws: ≤ 3.6e-15 and
    ≤ 1.4e-15 (tolerance 1e-13)."""
    c = np.array(c)
    radial = np.array([np.cos(psi), np.sin(psi)])
    tangent = np.array([-np.sin(psi), np.cos(psi)]) * (-1.0 if cw else 1.0)
    xo = c + R * radial
    xdot = v * tangent + vr * radial
    branch = psi + off + 2 * PI * turns
    phi_d, phi_d_dot = _phi_d(xo, xdot, branch + delta, c, off)
    assert abs(float(phi_d) - branch) < 1e-13
    assert abs(float(phi_d_dot) - (-v if cw else v) / R) < 1e-13


def _fd5(g, h):
    """Five-point central difference of ``g`` at 0: error ``h⁴ g⁽⁵⁾/30``."""
    return (g(-2 * h) - 8 * g(-h) + 8 * g(h) - g(2 * h)) / (12 * h)


@given(
    c=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    r0=st.floats(0.3, 3.0),
    psi=st.floats(-PI, PI),
    v=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    off=st.floats(-PI, PI),
    phi_meas=st.floats(-10, 10),
)
def test_phi_d_dot_is_the_time_derivative_of_phi_d(c, r0, psi, v, off, phi_meas):
    """Along a straight line ``x(t) = x₀ + v t`` (|x₀ − c| ≥ 0.3 m, |v| ≤ 1.4 m/s) the
    returned ``φ̇_d`` is ``dφ_d/dt`` (eq. 79): five-point central difference with
    h = 1e-3 s, truncation ≈ h⁴ 4!(|v|/r)⁵/30 ≲ 1e-9. Measured over 3000 random draws:
    ≤ 4.9e-10 (tolerance 1e-8).
    The measured ``φ`` for the branch is held fixed at the central time."""
    c = np.array(c)
    x0 = c + r0 * np.array([np.cos(psi), np.sin(psi)])
    v = np.array(v)

    def phi_d(t):
        return float(_phi_d(x0 + v * t, v, phi_meas, c, off)[0])

    rate = float(_phi_d(x0, v, phi_meas, c, off)[1])
    assert abs(_fd5(phi_d, 1e-3) - rate) < 1e-8


def test_phi_d_is_continuous_around_the_centre():
    """Twice around the circle (CCW) with the previous ``φ_d`` as the measured ``φ``:
    ``φ_d`` is the unwrapped angle ``ψ + φ_off`` (MODEL.md §8, eq. 78: the printed
    ``−tan⁻¹(y/x)`` jumps by π at ``x = 0``, atan2 by 2π at ``ψ = π``), ending at
    ``ψ₀ + φ_off + 4π``; ``φ̇_d ≡ v/R`` integrates to the same 4π. Measured: 1.4e-15,
    1.7e-16 and 3.6e-15 (tolerances 1e-13, 1e-13, 1e-13)."""
    c, R, v, off = np.array([0.2, -0.3]), 0.8, 0.35, 0.4
    psi = np.linspace(0.1, 0.1 + 4 * PI, 801)
    phi = 0.1 + off
    phis, rates = [], []
    for p in psi:
        xo = c + R * np.array([np.cos(p), np.sin(p)])
        xdot = v * np.array([-np.sin(p), np.cos(p)])
        phi, rate = (float(z) for z in _phi_d(xo, xdot, phi, c, off))
        phis.append(phi)
        rates.append(rate)
    np.testing.assert_allclose(phis, psi + off, atol=1e-13)
    dt = (psi[1] - psi[0]) * R / v
    rates = np.array(rates)
    np.testing.assert_allclose(rates, v / R, atol=1e-13)
    np.testing.assert_allclose(np.sum(rates[1:] + rates[:-1]) * dt / 2, 4 * PI, atol=1e-13)
