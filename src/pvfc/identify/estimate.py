"""The robots' dynamic parameters from their own logs (docs/identification.md).

Inverse dynamics in the wheels' coordinates (MODEL.md §3 and §6), linear in the lumped
parameters ``π = (m_b, m_b a, I_b + m_b a², I_w, v, c)`` once the odometry's ``r_w`` and
``b`` are calibrated (:mod:`pvfc.identify.odometry`):

    floor:   u = G⁻¹ (M_r(π) W ϕ̈ + f_r(π, W ϕ̇)) + v ϕ̇ + c tanh(ϕ̇/ω_s),   η = W ϕ̇
    blocks:  u = I_w ϕ̈ + v ϕ̇ + c tanh(ϕ̇/ω_s)

(``W`` the map of :func:`pvfc.models.robot.eta_from_wheel_rates``). The regressor
``Φ = ∂u/∂π`` is taken by JAX (exact: ``u`` is linear in ``π``). On the floor alone
``I_w``'s column is ``(2/r_w²)`` ``m_b``'s plus ``(2b²/r_w²)`` ``I_b``'s: rank 5 of 6,
only ``m_b + 2I_w/r_w²`` and ``I_b + m_b a² + 2I_w b²/r_w²`` are identifiable; the run on
blocks completes the rank (:func:`base_parameters`).

Steps (:func:`identify_robot`): wheel angles from the counts (mid-count); a zero-phase
low-pass (:func:`zero_phase`: 4th-order Butterworth run forward and backward,
``|H|² `` of order 8, no phase; cut-off 5 Hz above the 2 Hz band) applied to the angles
and to the torques alike, derivatives by central differences; the held torque sampled at
the period boundaries as the mean of its two neighbours (a hold delays by ``T/2``,
which biases the viscous coefficient by ``T I_w ω²/2``, several times its size);
weighted least squares with weights per channel from the residuals of an ordinary fit;
then output-error refinement: the wheel angles simulated from rest through
:func:`pvfc.identify.runs.simulate_alone` against the measured ones, Gauss–Newton
(``scipy.optimize.least_squares``) with JAX's Jacobian, standard errors from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from scipy.optimize import least_squares
from scipy.signal import butter, sosfiltfilt

from pvfc.identify.runs import simulate_alone
from pvfc.models import robot as rb
from pvfc.models.robot import RobotParams
from pvfc.runtime import ensure_x64

__all__ = [
    "LUMPED",
    "PHYSICAL",
    "Estimate",
    "base_parameters",
    "identify_robot",
    "regressor",
    "zero_phase",
]

#: the lumped parameters of the linear regression, in order
LUMPED = ("m_b", "m_b*a", "I_b+m_b*a^2", "I_w", "viscous", "coulomb")
#: the physical parameters refined by output error, in order
PHYSICAL = ("m_b", "a", "I_b", "I_w", "viscous", "coulomb")
#: zero-phase filter: Butterworth order (run twice) and cut-off (Hz)
FILTER_ORDER, FILTER_CUTOFF = 4, 5.0


def zero_phase(x: np.ndarray, period: float, cutoff: float = FILTER_CUTOFF) -> np.ndarray:
    """Zero-phase low-pass along axis 0: Butterworth forward and backward (``sosfiltfilt``).

    Parameters
    ----------
    x : (n, ...) ndarray
        Samples at the period ``period``.
    period : float
        Sampling period (s).
    cutoff : float
        Cut-off of the one-way filter (Hz).

    Returns
    -------
    ndarray
        Filtered, same shape, no phase lag at any frequency.
    """
    sos = butter(FILTER_ORDER, cutoff, fs=1.0 / period, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _inverse_dynamics(pi, r_w, b, omega_s, rates, accel, lifted):
    """Wheel torques of one sample from the lumped ``π`` (linear in ``π``)."""
    m_b, mba, Ib, Iw, v, c = (pi[i] for i in range(6))
    fric = v * rates + c * jnp.tanh(rates / omega_s)
    if lifted:
        return Iw * accel + fric
    p = RobotParams(r_w=r_w, b=b)
    eta, deta = rb.eta_from_wheel_rates(p, rates), rb.eta_from_wheel_rates(p, accel)
    M = jnp.diag(jnp.stack([m_b + 2 * Iw / r_w**2, Ib + 2 * Iw * b**2 / r_w**2]))
    f_r = jnp.stack([-mba * eta[1] ** 2, mba * eta[0] * eta[1]])
    return rb.input_matrix_inv(p) @ (M @ deta + f_r) + fric


def _signals(record: dict, cpr: int, period: float):
    """Filtered wheel rates and accelerations and the torques at the samples."""
    phi = 2.0 * np.pi * (np.asarray(record["counts"], float) + 0.5) / cpr
    u = np.asarray(record["torque"], float)
    u_at = np.vstack([u[:1], 0.5 * (u[:-1] + u[1:])])
    phi_f = zero_phase(phi, period)
    rates = np.gradient(phi_f, period, axis=0)
    accel = np.gradient(rates, period, axis=0)
    cut = round(1.0 / period)  # the filter's start-up and end transients: 1 s each
    return rates[cut:-cut], accel[cut:-cut], zero_phase(u_at, period)[cut:-cut]


def regressor(record: dict, r_w: float, b: float, omega_s: float, cpr: int, period: float,
              lifted: bool) -> tuple[np.ndarray, np.ndarray]:
    """The regressor ``Φ`` (rows: samples × wheels, columns: :data:`LUMPED`) and ``u``.

    Parameters
    ----------
    record : dict
        ``counts`` (n, 2) and ``torque`` (n, 2) of one excitation run.
    r_w, b : float
        Calibrated wheel radius and half track (m).
    omega_s : float
        Coulomb smoothing (rad/s).
    cpr : int
        Encoder counts per revolution.
    period : float
        Logging period (s).
    lifted : bool
        The run on blocks.

    Returns
    -------
    Phi : (2m, 6) ndarray
        ``∂u/∂π``, right wheel's rows then left wheel's.
    u : (2m,) ndarray
        The filtered torques in the same order.
    """
    ensure_x64()
    rates, accel, u = _signals(record, cpr, period)
    jac = jax.vmap(jax.jacfwd(_inverse_dynamics), in_axes=(None, None, None, None, 0, 0, None))
    Phi = np.asarray(jac(jnp.zeros(6), r_w, b, omega_s, rates, accel, lifted))  # (m, 2, 6)
    return np.concatenate([Phi[:, 0], Phi[:, 1]]), np.concatenate([u[:, 0], u[:, 1]])


def base_parameters(Phi: np.ndarray, tol: float = 1e-8) -> dict:
    """Which parameters the regressor identifies: rank, pivoted QR, null space.

    Parameters
    ----------
    Phi : (n, p) ndarray
        Regressor.
    tol : float
        Rank tolerance on the singular values of the column-normalised regressor,
        relative to the largest.

    Returns
    -------
    dict
        ``rank``; ``base`` (the columns of QR with pivoting, first ``rank``: a base
        parameter set); ``dependent`` (the rest); ``null`` (rows: the combinations of
        :data:`LUMPED` the data cannot see, unit norm in the normalised columns);
        ``singular_values`` (normalised); ``condition`` (of the normalised regressor's
        base columns).
    """
    scale = np.linalg.norm(Phi, axis=0)
    scale[scale == 0] = 1.0
    A = Phi / scale
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    rank = int(np.sum(s > tol * s[0]))
    _, _R, piv = scipy.linalg.qr(A, mode="economic", pivoting=True)
    return {
        "rank": rank,
        "base": [LUMPED[i] for i in piv[:rank]],
        "dependent": [LUMPED[i] for i in piv[rank:]],
        "null": Vt[rank:] / scale,
        "singular_values": s / s[0],
        "condition": float(s[0] / s[rank - 1]),
    }


@dataclass
class Estimate:
    """One robot's identified parameters.

    Attributes
    ----------
    values, stderr : dict
        Output-error estimates of :data:`PHYSICAL` and their standard errors.
    wls, wls_stderr : dict
        The weighted least-squares estimates of :data:`LUMPED` and standard errors.
    condition : float
        Condition number of the weighted, column-normalised stacked regressor.
    floor_rank, stacked_rank : int
        Rank of the floor run's regressor alone and with the run on blocks.
    floor_null : list of dict
        The combinations of :data:`LUMPED` the floor run alone cannot see.
    r_w, b : float
        The calibrated odometry used.
    rms_angle : float
        RMS of the output-error residuals (rad).
    """

    values: dict
    stderr: dict
    wls: dict
    wls_stderr: dict
    condition: float
    floor_rank: int
    stacked_rank: int
    floor_null: list = field(default_factory=list)
    r_w: float = 0.0
    b: float = 0.0
    rms_angle: float = 0.0


def _wls(Phi, u, blocks):
    """Two-step weighted least squares, weights per block from an ordinary fit."""
    x0 = np.linalg.lstsq(Phi, u, rcond=None)[0]
    res = u - Phi @ x0
    w = np.empty_like(u)
    for sl in blocks:
        w[sl] = 1.0 / np.var(res[sl])
    Aw = Phi * np.sqrt(w)[:, None]
    x = np.linalg.lstsq(Aw, u * np.sqrt(w), rcond=None)[0]
    cov = np.linalg.inv(Aw.T @ Aw)
    scale = np.linalg.norm(Aw, axis=0)
    return x, np.sqrt(np.diag(cov)), float(np.linalg.cond(Aw / scale))


def identify_robot(
    floor: dict, lifted: dict, r_w: float, b: float, omega_s: float, cpr: int, period: float,
    nominal: RobotParams, substeps: int = 2, odometry_se: tuple[float, float] = (0.0, 0.0),
) -> Estimate:
    """Identify one robot from its floor and on-blocks excitation runs.

    Parameters
    ----------
    floor, lifted : dict
        The two runs' records (``counts``, ``torque``; :func:`pvfc.identify.runs.excitation_record`).
    r_w, b : float
        The calibrated odometry (m).
    omega_s : float
        Coulomb smoothing ``ω_s`` (rad/s), a structural constant.
    cpr : int
        Encoder counts per revolution.
    period : float
        Logging period (s).
    nominal : RobotParams
        What is not identified here (castor ``d``, ``L``, joint ``h``): taken from it.
    substeps : int
        RK4 substeps per period of the output-error simulation.
    odometry_se : (float, float)
        Standard errors of ``r_w`` and ``b``, added to the parameters' through the
        output error's sensitivity to them.

    Returns
    -------
    Estimate
    """
    ensure_x64()
    Pf, uf = regressor(floor, r_w, b, omega_s, cpr, period, lifted=False)
    Pl, ul = regressor(lifted, r_w, b, omega_s, cpr, period, lifted=True)
    floor_base = base_parameters(Pf)
    Phi, u = np.vstack([Pf, Pl]), np.concatenate([uf, ul])
    stacked = base_parameters(Phi)
    nf, nl = len(uf) // 2, len(ul) // 2
    blocks = [slice(0, nf), slice(nf, 2 * nf), slice(2 * nf, 2 * nf + nl),
              slice(2 * nf + nl, None)]
    x, se, cond = _wls(Phi, u, blocks)
    m_b, a = x[0], x[1] / x[0]
    start = np.array([m_b, a, x[2] - m_b * a**2, x[3], x[4], x[5]])
    values, stderr, rms = _output_error(floor, lifted, start, r_w, b, omega_s, cpr, period,
                                        nominal, substeps, odometry_se)
    null = [dict(zip(LUMPED, (v / np.abs(v).max()).round(6).tolist(), strict=True))
            for v in floor_base["null"]]
    return Estimate(
        values=dict(zip(PHYSICAL, values.tolist(), strict=True)),
        stderr=dict(zip(PHYSICAL, stderr.tolist(), strict=True)),
        wls=dict(zip(LUMPED, x.tolist(), strict=True)),
        wls_stderr=dict(zip(LUMPED, se.tolist(), strict=True)),
        condition=cond, floor_rank=floor_base["rank"], stacked_rank=stacked["rank"],
        floor_null=null, r_w=r_w, b=b, rms_angle=rms,
    )


def _output_error(floor, lifted, start, r_w, b, omega_s, cpr, period, nominal, substeps,
                  odometry_se=(0.0, 0.0)):
    """Gauss–Newton on the simulated wheel angles of both runs (JAX Jacobian).

    The standard errors add the calibration's: ``dθ/d(r_w, b) = −J⁺ ∂res/∂(r_w, b)``
    at the optimum, times the odometry's standard errors.
    """
    q = 2.0 * np.pi / cpr
    meas = [q * (np.asarray(r["counts"], float) + 0.5) for r in (floor, lifted)]
    torques = [jnp.asarray(np.asarray(r["torque"], float)[:-1]) for r in (floor, lifted)]
    scale = np.where(np.abs(start) > 0, np.abs(start), 1e-3)
    scale[1] = 1e-3  # a: metres, near 0

    def residual(z, rb_w=(r_w, b)):
        th = z * scale + start
        p = nominal.replace(m_b=th[0], a=th[1], I_b=th[2], I_w=th[3], r_w=rb_w[0], b=rb_w[1])
        fr = jnp.stack([th[4], th[5], omega_s])
        out = []
        for lifted_run, u, y in zip((False, True), torques, meas, strict=True):
            phi = simulate_alone(p, fr, u, period, substeps, lifted_run)
            out.append((phi - y).ravel())
        return jnp.concatenate(out)

    f = jax.jit(residual)
    J = jax.jit(jax.jacfwd(residual))
    fit = least_squares(lambda z: np.asarray(f(jnp.asarray(z))),
                        np.zeros(6), jac=lambda z: np.asarray(J(jnp.asarray(z))),
                        method="lm", xtol=1e-12, ftol=1e-12)
    r = fit.fun
    dof = r.size - 6
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(fit.jac.T @ fit.jac)
    J_odo = np.asarray(jax.jit(jax.jacfwd(residual, argnums=1))(
        jnp.asarray(fit.x), (jnp.asarray(r_w), jnp.asarray(b))))
    dz = -np.linalg.lstsq(fit.jac, np.stack(J_odo, axis=1), rcond=None)[0]
    cov = cov + (dz * np.asarray(odometry_se)) @ (dz * np.asarray(odometry_se)).T
    return fit.x * scale + start, np.sqrt(np.diag(cov)) * scale, float(np.sqrt(s2))
