"""The robots attached to the payload: an excitation run of the cooperative plant and the
payload's mass and inertia from the robots' own sensors (docs/identification.md).

The run: :class:`pvfc.models.plant.Plant` (MODEL.md §4) with the true robots and
friction, each wheel driven open loop by its own seeded multisine, the force sensors'
filter ``ω_f/(s + ω_f)`` integrated with the plant (MODEL.md §6), white noise added at
each sample. Logged per robot: wheel encoder counts, joint encoder counts of
``ψ_i = φ − θ_i``, the force ``λ_i`` the robot applies at its joint in the robot's frame
``R(θ_i)ᵀ λ_i`` (``x`` along the axle towards the right wheel, ``y`` forward; since
``J_x(θ) = R(θ) J_x(0)``), commanded torques, timestamps.

The payload, from those signals and the calibrated odometry only (no dead reckoning:
everything in the object's frame). With ``η_i`` from the wheel rates,
``p̈_i`` in the robot frame is ``(h ζ̇2, ζ̇1) + ζ2 (−ζ1, h ζ2)`` (MODEL.md §3, ``J_x(0)``
and ``J̇_x η``); ``φ̇ = ζ2 + ψ̇``, ``φ̈ = ζ̇2 + ψ̈``; then (MODEL.md §4, ``x_o = p_i − R(φ) a_i``)

    R(φ)ᵀ ẍ_o = R(−ψ_i) p̈_i + φ̇² a_i − φ̈ E a_i            (each robot; averaged)
    m R(φ)ᵀ ẍ_o = Σ R(−ψ_i) λ_i,    I_o φ̈ = Σ (E a_i)·R(−ψ_i) λ_i

linear in ``(m, I_o)``. The force filter is inverted after the zero-phase low-pass
(``λ = λ_f + λ̇_f/ω_f``: the two commute), ordinary least squares per equation weighted
by its residual variance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.identify.estimate import FILTER_CUTOFF, zero_phase
from pvfc.identify.excitation import Multisine
from pvfc.identify.runs import Friction, Protocol, counts_of
from pvfc.integrators import RK4
from pvfc.models import robot as rb
from pvfc.models.payload import Payload
from pvfc.models.plant import Plant, PlantOptions
from pvfc.runtime import ensure_x64

__all__ = ["attached_record", "identify_payload"]

_E = np.array([[0.0, -1.0], [1.0, 0.0]])


def _rot(a):
    """``R(a)`` for an array of angles: shape ``(..., 2, 2)``."""
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def attached_record(robots, friction: Friction, payload: Payload, protocol: Protocol,
                    bandwidth: float = 10.0, noise_std: float = 0.2, seed: int = 0) -> dict:
    """The excitation run of the robots attached to the payload, logged.

    Parameters
    ----------
    robots : list of RobotParams
        The true robots.
    friction : Friction
        Their wheel friction.
    payload : Payload
        The true payload.
    protocol : Protocol
        Duration, period, substeps, encoder resolution; the floor run's multisine
        (each robot's seed offset by ``10 (i + 1)``).
    bandwidth : float
        Force sensor filter ``ω_f`` (rad/s).
    noise_std : float
        Force sensor noise (N), white at the samples.
    seed : int
        Seeds the force noise.

    Returns
    -------
    dict
        ``time`` (n+1,), ``counts`` (N, n+1, 2), ``joint_counts`` (N, n+1),
        ``force`` (N, n+1, 2) robot frame (N), ``torque`` (N, n+1, 2) (N m).
    """
    ensure_x64()
    T = protocol.period
    n = round(protocol.duration / T)
    t = np.arange(n + 1) * T
    ms = protocol.excitation
    u = np.stack([Multisine(ms.amplitude, ms.band, ms.period, ms.seed + 10 * (i + 1)).torques(t)
                  for i in range(len(robots))])
    plant = Plant(robots, payload, PlantOptions(viscous=friction.viscous, coulomb=friction.coulomb,
                                                coulomb_smoothing=friction.coulomb_smoothing))
    h = T / protocol.substeps

    def f(y, uk):
        s, lf = y
        d, lam = plant.dynamics(s, uk)
        lam_r = jnp.einsum("nji,nj->ni", jnp.asarray(jax.vmap(rb_rot)(s.theta)), lam)
        return d, bandwidth * (lam_r - lf)

    def period(y, uk):
        y1 = jax.lax.fori_loop(
            0, protocol.substeps, lambda _, z: RK4.step(lambda _t, w: f(w, uk), 0.0, z, h), y)
        s, lf = y1
        return y1, (s.wheels, s.phi - s.theta, lf)

    y0 = (plant.initial_state(), jnp.zeros((len(robots), 2)))
    _, (wh, psi, lf) = jax.jit(lambda y, uu: jax.lax.scan(period, y, uu))(y0, jnp.asarray(
        np.moveaxis(u[:, :-1], 0, 1)))
    wh = np.concatenate([np.zeros((1, len(robots), 2)), np.asarray(wh)])
    psi = np.concatenate([np.asarray(y0[0].phi - y0[0].theta)[None], np.asarray(psi)])
    lf = np.concatenate([np.zeros((1, len(robots), 2)), np.asarray(lf)])
    rng = np.random.default_rng(seed)
    force = lf + rng.normal(0.0, noise_std, lf.shape)
    cpr = protocol.counts_per_rev
    return {"time": t, "counts": np.moveaxis(counts_of(wh, cpr), 1, 0),
            "joint_counts": counts_of(psi, cpr).T, "force": np.moveaxis(force, 1, 0),
            "torque": u, "bandwidth": bandwidth}


def rb_rot(theta):
    """``R(θ)`` (2×2) in JAX: the robot frame's axes ``(g(θ), f(θ))`` as columns.

    Parameters
    ----------
    theta : scalar array
        Heading (rad).

    Returns
    -------
    (2, 2) array
    """
    return jnp.stack([rb.axle(theta), rb.forward(theta)], axis=1)


def identify_payload(record: dict, odometry: list, attachments, h: list, cpr: int,
                     period: float) -> dict:
    """The payload's mass and yaw inertia from the attached run's log.

    Parameters
    ----------
    record : dict
        :func:`attached_record`'s form (``bandwidth``: the force filter's ``ω_f``).
    odometry : list of (float, float)
        Each robot's calibrated ``(r_w, b)`` (m).
    attachments : (N, 2) array
        The joints ``a_i`` in the object frame (m), measured.
    h : list of float
        Each robot's joint offset (m), measured.
    cpr : int
        Encoder counts per revolution (wheels and joint).
    period : float
        Logging period (s).

    Returns
    -------
    dict
        ``mass``, ``inertia`` and their standard errors ``mass_stderr``,
        ``inertia_stderr`` (from every ``k``-th sample, ``k = f_s/(2 f_c)``: the
        low-pass correlates the residuals over about ``k`` samples).
    """
    q = 2.0 * np.pi / cpr
    a = np.asarray(attachments, float)
    cut = round(1.0 / period)
    acc, phidd, forces = [], [], []
    for i, (r_w, b) in enumerate(odometry):
        phi_w = zero_phase(q * (np.asarray(record["counts"][i], float) + 0.5), period)
        rates = np.gradient(phi_w, period, axis=0)
        accel = np.gradient(rates, period, axis=0)
        z = 0.5 * r_w * np.stack([rates[:, 0] + rates[:, 1], (rates[:, 0] - rates[:, 1]) / b], 1)
        dz = 0.5 * r_w * np.stack([accel[:, 0] + accel[:, 1], (accel[:, 0] - accel[:, 1]) / b], 1)
        psi = zero_phase(q * (np.asarray(record["joint_counts"][i], float) + 0.5), period)
        dpsi = np.gradient(psi, period)
        ddpsi = np.gradient(dpsi, period)
        phid, phidd_i = z[:, 1] + dpsi, dz[:, 1] + ddpsi
        p_r = (np.stack([h[i] * dz[:, 1], dz[:, 0]], 1)
               + z[:, 1:2] * np.stack([-z[:, 0], h[i] * z[:, 1]], 1))
        Rm = _rot(-psi)
        acc.append(np.einsum("nij,nj->ni", Rm, p_r) + phid[:, None] ** 2 * a[i]
                   - phidd_i[:, None] * (_E @ a[i]))
        phidd.append(phidd_i)
        lf = zero_phase(np.asarray(record["force"][i], float), period)
        lam = lf + np.gradient(lf, period, axis=0) / float(record["bandwidth"])
        forces.append(np.einsum("nij,nj->ni", Rm, lam))
    xdd = np.mean(acc, axis=0)[cut:-cut]
    phdd = np.mean(phidd, axis=0)[cut:-cut]
    F = np.sum(forces, axis=0)[cut:-cut]
    T = np.sum([f @ (_E @ a[i]) for i, f in enumerate(forces)], axis=0)[cut:-cut]
    k = max(1, round(1.0 / (2.0 * FILTER_CUTOFF * period)))
    out = {}
    for name, x, y in (("mass", xdd, F), ("inertia", phdd, T)):
        x, y = x.reshape(len(x), -1), y.reshape(len(y), -1)
        est = float(np.sum(x * y) / np.sum(x * x))
        res, xs = (y - est * x)[::k], x[::k]
        out[name] = est
        out[name + "_stderr"] = float(np.sqrt(np.sum(res**2) / (res.size - 1) / np.sum(xs**2)))
    return out
