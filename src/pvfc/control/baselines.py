"""A timed-trajectory baseline: computed-torque PD on a timed circle.

The same minor loops and object-level force distribution as the centralized PVFC
(:mod:`pvfc.control.centralized`), but the object tracks ``x_d(t)`` moving round the
field's circle at the field's speed::

    x_d(t) = c + R (cos(θ0 + ω t), sin(θ0 + ω t)),   ω = ±v0/R
    F = (Nμ + m)(ẍ_d + 2ζω_n (ẋ_d − ẋ) + ω_n² (x_d − x)),   ζ = 1

The bandwidth ``ω_n`` defaults to the PVFC's convergence rate ``2 γ_ref Ē_ref`` (the
decay rate of its angle to the field, MODEL.md P4), so both respond on the same time
scale. The orientation uses the decentralized PD scaled to the reduced rotational
inertia (same natural frequency): ``T = (I_c/I_o)(K_p e + K_d ė)``. Its "energy" is the
reduced system's kinetic energy; nothing makes it passive.
"""

from __future__ import annotations

import jax.numpy as jnp

from pvfc.control.centralized import (
    CentralController,
    ObjectLevelController,
    distribute,
    object_estimate,
)
from pvfc.control.decentralized import ControlOutput
from pvfc.fields.reference import FieldReference, desired_orientation
from pvfc.linalg import cos, sin, vdot, wrap


def timed_circle(K: CentralController, center, t):
    """``(x_d, ẋ_d, ẍ_d)`` at time ``t``.

    Parameters
    ----------
    K : CentralController
        Holds the circle's ``radius`` (m), signed ``rate`` ``ω`` (rad/s) and initial
        angle ``theta0`` (rad).
    center : (2,) array
        The circle's centre (m).
    t : scalar array
        Time (s).

    Returns
    -------
    xd : (2,) array
        Desired position (m).
    vd : (2,) array
        Desired velocity (m/s).
    ad : (2,) array
        Desired acceleration (m/s²).
    """
    a = K.theta0 + K.rate * t
    ca, sa = cos(a), sin(a)
    R, w = K.radius, K.rate
    xd = jnp.asarray(center) + R * jnp.stack([ca, sa])
    vd = R * w * jnp.stack([-sa, ca])
    ad = -R * w**2 * jnp.stack([ca, sa])
    return xd, vd, ad


def tracking_control(
    reference: FieldReference, K: CentralController, meas, t, v_I
) -> ControlOutput:
    """Computed-torque PD on the timed circle (module docstring) at time ``t``.

    Parameters
    ----------
    reference : FieldReference
        The task: its field's circle is tracked in time (the field itself is unused),
        its centre is the circle's and the radial orientation reference's (m).
    K : CentralController
        The controller's static knowledge.
    meas : Measurement
        Every robot's measurement row, stacked.
    t : scalar array
        Time (s).
    v_I : (N,) array
        Internal-force command per robot (N).

    Returns
    -------
    ControlOutput
        Leaves per robot; ``tau_flywheel`` zero, ``energy`` each robot's share of the
        reduced system's kinetic energy.
    """
    N = meas.phi.shape[0]
    xo, xod, phi, dphi = object_estimate(K, meas)
    center = jnp.asarray(reference.center)
    xd, vd, ad = timed_circle(K, center, t)
    wn = K.omega_n
    F = K.mass * (ad + 2.0 * wn * (vd - xod) + wn**2 * (xd - xo))
    phi_d, phi_d_dot = desired_orientation(xo, xod, phi, center, K.phi_off)
    scale = K.rot_inertia / K.robots.inertia[0]
    T = scale * (K.Kp * wrap(phi_d - phi) + K.Kd * (phi_d_dot - dphi))
    u, nu_prime = distribute(K, meas, phi, dphi, jnp.concatenate([F, T[None]]), v_I)
    energy = 0.5 * K.mass * vdot(xod, xod) + 0.5 * K.rot_inertia * dphi**2
    return ControlOutput(
        u=u,
        tau_flywheel=jnp.zeros(N),
        energy=jnp.full(N, energy / N),
        phi_desired=jnp.full(N, phi_d),
        nu_prime=nu_prime,
        xo=jnp.tile(xo, (N, 1)),
        xo_dot=jnp.tile(xod, (N, 1)),
    )


class TrackingController(ObjectLevelController):
    """:class:`pvfc.parts.Controller`: the timed-trajectory baseline (no state, no
    flywheel: its logged flywheel velocity is zero; ``guard`` does not apply). Its
    orientation reference is the radial one about the circle's centre, whatever the
    reference's ``kind`` (the reference it is built with should be ``radial``, so that
    the logged ``φ_d`` is the one it follows)."""

    def init(self, params, twist0):
        """No state.

        Implements :meth:`pvfc.parts.Controller.init`.
        """
        return None

    def _out(self, params, meas, t):
        out = tracking_control(self.reference, params, meas, t, self._v_I(t))
        return self._compensated(params, out, meas)

    def step(self, params, state, meas, t):
        """One period: the computed torques, held.

        Implements :meth:`pvfc.parts.Controller.step`.
        """
        out = self._out(params, meas, t)
        return state, out.u, self._log(out, None)

    def law(self, params, state, meas, t):
        """The continuous-time law (no state rate).

        Implements :meth:`pvfc.parts.Controller.law`.
        """
        out = self._out(params, meas, t)
        return out.u, None, self._log(out, None)

    def energy_levels(self, params):
        """``None``: the reduced kinetic energy it reports is no virtual energy budget.

        Implements :meth:`pvfc.parts.Controller.energy_levels`.
        """
        return None
