"""The scalar kernels of :mod:`floor` (benchmarks/floor.py): pvfc's sampled control period
written out as plain float arithmetic for ``numba.njit``.

Every expression follows the order of operations of the pvfc code it mirrors (named in
the comments), so that the floor computes the same numbers up to the rounding of the
transcendental functions (``sin``, ``cos``, ``atan2``): ``mv``/``mtv``/``mm`` of
:mod:`pvfc.linalg` as two-term sums, three-term reductions left to right, Python-level
constants as Python computes them. Products with structural zeros and ones (the
diagonal ``M_r``, ``S_i = [I₂ | E R a_i]``, ``eye(2)``) are left out: they change no
value. Nothing here allocates inside the time loop; the scratch arrays are made once
per call of :func:`run`.

Layouts (``N`` robots):

* plant state ``y`` (``8 + 6N``): ``x_o`` (2), ``φ``, ``θ`` (N), ``β`` (N), wheel angles
  (N×2, robot-major), ``ν`` (3), force filters (N×2), work (2);
* robot parameters ``R[i, :]``: :data:`M_B` … :data:`H` as in :class:`pvfc.models.RobotParams`;
* controller knowledge ``K[i, :]``: :data:`K_ATT` … :data:`K_INER` as in
  :class:`pvfc.control.decentralized.RobotController`;
* log row: pvfc's flat log row (``ClosedLoop._layout``: xo, phi, nu, theta, beta, lam,
  wrench, work, force_meas, pose_hat, phi_meas, phi_dot_hat, phi_ddot_hat, energy,
  flywheel_velocity, xo_hat, xo_dot_hat, u), then the true robot poses ``(x, y, θ)``
  (N×3) of ``Plant.robot_poses``, which pvfc derives after the run.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

JIT = {"cache": False, "fastmath": False, "error_model": "numpy"}

# robot parameters (columns of R)
M_B, I_B, A_COM, R_W, B_HALF, I_W, D_C, L_C, H = range(9)
ROBOT_FIELDS = ("m_b", "I_b", "a", "r_w", "b", "I_w", "d", "L", "h")
# controller knowledge (columns of K)
K_ATT, K_TR, K_SQ = 0, 2, 4  # (2,) each: attachment, torque_row, squeeze
K_C, K_EN, K_MF, K_GAM, K_MU, K_KP, K_KD, K_POFF, K_FF, K_INER = range(6, 16)
# field constants (F): field centre, R², ε², −v0, ±2 v0 R, controller's centre
F_CX, F_CY, F_R2, F_E2, F_MV0, F_HNUM, F_OX, F_OY = range(8)
# observer (O): L (2), Φ (2×2 row-major), Γ0 (2), Γ1 (2)
O_L, O_PHI, O_G0, O_G1 = 0, 2, 6, 8
# scalars (S): period, substeps, force bandwidth, runaway speed, runaway force, mass, I_o
S_T, S_SUB, S_BW, S_VMAX, S_FMAX, S_M, S_IO = range(7)
# per-robot kinematics scratch (columns of kin)
(KS, KC, KRA0, KRA1, KJ10, KJ11, KA02, KA12, KE0, KE1, KC0, KC1, KRT0, KRT1,
 KM11, KM22, KFR0, KFR1, KG0, KG1, KG2, KG3) = range(22)  # fmt: skip
NKIN = 22

TWO_PI = 2.0 * np.pi  # 2.0 * jnp.pi of pvfc.linalg.wrap and dead_reckoning


@njit(**JIT)
def wrap(a):
    """pvfc.linalg.wrap: ``π − mod(π − a, 2π)`` with jnp.mod's sign rule."""
    x = np.pi - a
    r = np.fmod(x, TWO_PI)
    if r != 0.0 and (r < 0.0) != (TWO_PI < 0.0):
        r = r + TWO_PI
    return np.pi - r


@njit(**JIT)
def base_constants(R, i):
    """``(m11, m22, fr0 coefficient −m_b a, fr1 coefficient m_b a)`` of robot.base_mass_matrix
    and robot.base_bias."""
    rw = R[i, R_W]
    m11 = R[i, M_B] + 2.0 * R[i, I_W] / (rw * rw)
    m22 = (
        R[i, I_B]
        + R[i, M_B] * (R[i, A_COM] * R[i, A_COM])
        + 2.0 * R[i, I_W] * (R[i, B_HALF] * R[i, B_HALF]) / (rw * rw)
    )
    return m11, m22, (-R[i, M_B]) * R[i, A_COM], R[i, M_B] * R[i, A_COM]


@njit(**JIT)
def kinematics(y, R, PA, kin, N):
    """The input-free part of Plant.dynamics (``_robot_terms``, wheel rates) at state ``y``:
    ``R(φ) a_i``, ``J_x⁻¹``, ``A_i``, ``η_i``, ``c_i``, ``M_r``, ``f_r``, ``G``."""
    phi = y[2]
    cp, sp = math.cos(phi), math.sin(phi)
    nu0, nu1, nu2 = y[3 + 4 * N], y[4 + 4 * N], y[5 + 4 * N]
    for i in range(N):
        th = y[3 + i]
        s, c = math.sin(th), math.cos(th)
        h = R[i, H]
        a0, a1 = PA[i, 0], PA[i, 1]
        ra0 = cp * a0 + (-sp) * a1  # mv(rot(φ), a_i)
        ra1 = sp * a0 + cp * a1
        j10, j11 = c / h, s / h  # J_x⁻¹ = [[−s, c], [c/h, s/h]]
        a02 = (-s) * (-ra1) + c * ra0  # A = J_x⁻¹ [I₂ | E R a_i]
        a12 = j10 * (-ra1) + j11 * ra0
        e0 = ((-s) * nu0 + c * nu1) + a02 * nu2  # η = A ν
        e1 = (j10 * nu0 + j11 * nu1) + a12 * nu2
        # J̇_x η (robot.joint_jacobian_dot_eta), then c = J_x⁻¹ (−φ̇² R a − J̇_x η)
        jd0 = e1 * ((-e0) * c - (h * e1) * s)
        jd1 = e1 * ((-e0) * s + (h * e1) * c)
        w0 = (-(nu2 * nu2)) * ra0 - jd0
        w1 = (-(nu2 * nu2)) * ra1 - jd1
        m11, m22, f0, f1 = base_constants(R, i)
        rw, b = R[i, R_W], R[i, B_HALF]
        k = kin[i]
        k[KS], k[KC], k[KRA0], k[KRA1], k[KJ10], k[KJ11] = s, c, ra0, ra1, j10, j11
        k[KA02], k[KA12], k[KE0], k[KE1] = a02, a12, e0, e1
        k[KC0] = (-s) * w0 + c * w1
        k[KC1] = j10 * w0 + j11 * w1
        k[KRT0] = (e0 + b * e1) / rw  # robot.wheel_rates
        k[KRT1] = (e0 - b * e1) / rw
        k[KM11], k[KM22] = m11, m22
        k[KFR0] = f0 * (e1 * e1)  # robot.base_bias
        k[KFR1] = (f1 * e0) * e1
        k[KG0], k[KG1] = 1.0 / rw, 1.0 / rw  # robot.input_matrix
        k[KG2], k[KG3] = b / rw, (-b) / rw


@njit(**JIT)
def finish(y, kin, u, R, S, N, dy, lam, rhs_i):
    """The rest of Plant.dynamics under the torques ``u`` (N×2), the force filters' rate
    and the wheel power (MinimalPlant.step's stage ``f``): writes ``dy`` and ``λ``."""
    m, Io = S[S_M], S[S_IO]
    M00 = M01 = M02 = M10 = M11 = M12 = M20 = M21 = M22 = 0.0
    r0 = r1 = r2 = 0.0
    for i in range(N):
        k = kin[i]
        s, c = k[KS], k[KC]
        g0 = k[KG0] * u[i, 0] + k[KG1] * u[i, 1]  # G u_i
        g1 = k[KG2] * u[i, 0] + k[KG3] * u[i, 1]
        gf0, gf1 = g0 - k[KFR0], g1 - k[KFR1]
        rhs_i[i, 0], rhs_i[i, 1] = gf0, gf1
        q0 = gf0 - k[KM11] * k[KC0]  # gen − f_r − M_r c
        q1 = gf1 - k[KM22] * k[KC1]
        # A = [[−s, c, a02], [c/h, s/h, a12]]; mtm(A, mm(M_r, A)) and mtv(A, rhs_i)
        A00, A01, A02, A10, A11, A12 = -s, c, k[KA02], k[KJ10], k[KJ11], k[KA12]
        m11, m22 = k[KM11], k[KM22]
        B00, B01, B02 = m11 * A00, m11 * A01, m11 * A02
        B10, B11, B12 = m22 * A10, m22 * A11, m22 * A12
        X00 = A00 * B00 + A10 * B10
        X01 = A00 * B01 + A10 * B11
        X02 = A00 * B02 + A10 * B12
        X10 = A01 * B00 + A11 * B10
        X11 = A01 * B01 + A11 * B11
        X12 = A01 * B02 + A11 * B12
        X20 = A02 * B00 + A12 * B10
        X21 = A02 * B01 + A12 * B11
        X22 = A02 * B02 + A12 * B12
        t0 = A00 * q0 + A10 * q1
        t1 = A01 * q0 + A11 * q1
        t2 = A02 * q0 + A12 * q1
        if i == 0:
            M00, M01, M02 = X00, X01, X02
            M10, M11, M12 = X10, X11, X12
            M20, M21, M22 = X20, X21, X22
            r0, r1, r2 = t0, t1, t2
        else:
            M00, M01, M02 = M00 + X00, M01 + X01, M02 + X02
            M10, M11, M12 = M10 + X10, M11 + X11, M12 + X12
            M20, M21, M22 = M20 + X20, M21 + X21, M22 + X22
            r0, r1, r2 = r0 + t0, r1 + t1, r2 + t2
    M00, M11, M22 = m + M00, m + M11, Io + M22  # diag(m, m, I_o) + Σ
    # linalg.solve3: Cramer's rule on the columns c_j = Mtot[:, j], jnp.cross's order
    a0, a1, a2 = M00, M10, M20
    b0, b1, b2 = M01, M11, M21
    d0, d1, d2 = M02, M12, M22
    x00 = b1 * d2 - b2 * d1  # cross(c1, c2)
    x01 = b2 * d0 - b0 * d2
    x02 = b0 * d1 - b1 * d0
    x10 = d1 * a2 - d2 * a1  # cross(c2, c0)
    x11 = d2 * a0 - d0 * a2
    x12 = d0 * a1 - d1 * a0
    x20 = a1 * b2 - a2 * b1  # cross(c0, c1)
    x21 = a2 * b0 - a0 * b2
    x22 = a0 * b1 - a1 * b0
    det = (a0 * x00 + a1 * x01) + a2 * x02
    nd0 = ((x00 * r0 + x01 * r1) + x02 * r2) / det
    nd1 = ((x10 * r0 + x11 * r1) + x12 * r2) / det
    nd2 = ((x20 * r0 + x21 * r1) + x22 * r2) / det
    bw = S[S_BW]
    an, wh, th0, be0 = 6 + 4 * N, 3 + 2 * N, 3, 3 + N
    power = 0.0
    for i in range(N):
        k = kin[i]
        s, c = k[KS], k[KC]
        ed0 = (((-s) * nd0 + c * nd1) + k[KA02] * nd2) + k[KC0]  # η̇ = A ν̇ + c
        ed1 = ((k[KJ10] * nd0 + k[KJ11] * nd1) + k[KA12] * nd2) + k[KC1]
        v0 = rhs_i[i, 0] - k[KM11] * ed0
        v1 = rhs_i[i, 1] - k[KM22] * ed1
        l0 = (-s) * v0 + k[KJ10] * v1  # λ = J_x⁻ᵀ (gen − f_r − M_r η̇)
        l1 = c * v0 + k[KJ11] * v1
        lam[i, 0], lam[i, 1] = l0, l1
        e0, e1 = k[KE0], k[KE1]
        be = y[be0 + i]
        d = R[i, D_C]
        dy[th0 + i] = e1
        dy[be0 + i] = -(e0 * math.sin(be) + e1 * (d + R[i, L_C] * math.cos(be))) / d
        dy[wh + 2 * i], dy[wh + 2 * i + 1] = k[KRT0], k[KRT1]
        # force filter ω_f (R(θ)ᵀ λ − y) at the stage's θ (SensorSuite.analog)
        dy[an + 2 * i] = bw * ((c * l0 + s * l1) - y[an + 2 * i])
        dy[an + 2 * i + 1] = bw * (((-s) * l0 + c * l1) - y[an + 2 * i + 1])
        if i == 0:
            power = u[i, 0] * k[KRT0]
        else:
            power = power + u[i, 0] * k[KRT0]
        power = power + u[i, 1] * k[KRT1]
    nu = 3 + 4 * N
    dy[0], dy[1], dy[2] = y[nu], y[nu + 1], y[nu + 2]
    dy[nu], dy[nu + 1], dy[nu + 2] = nd0, nd1, nd2
    dy[6 + 6 * N] = 0.0  # no environment: its power is zeros(())
    dy[7 + 6 * N] = power


@njit(**JIT)
def stage(y, u, R, PA, S, N, kin, dy, lam, rhs_i):
    """One plant evaluation (MinimalPlant.step's ``f``)."""
    kinematics(y, R, PA, kin, N)
    finish(y, kin, u, R, S, N, dy, lam, rhs_i)


@njit(**JIT)
def control(i, C, K, F, px, py, th, e0, e1, f0, f1, phi, dphi, ddphi, qF, vI, u, row, N):
    """decentralized.robot_control and FlywheelSteps.step for robot ``i``: writes
    ``u[i]`` and the controller's log entries into ``row``; returns ``q̇_F`` next."""
    s, c = math.sin(th), math.cos(th)
    cp, sp = math.cos(phi), math.sin(phi)
    a0, a1 = K[i, K_ATT], K[i, K_ATT + 1]
    ra0 = cp * a0 + (-sp) * a1
    ra1 = sp * a0 + cp * a1
    h = C[i, H]
    # 1. object_from_robot
    xo0 = (px - h * (-s)) - ra0
    xo1 = (py - h * c) - ra1
    xd0 = ((-s) * e0 + (h * c) * e1) - dphi * (-ra1)
    xd1 = (c * e0 + (h * s) * e1) - dphi * ra0
    # 2. CircleField.value_and_jacobian
    p0, p1 = xo0 - F[F_CX], xo1 - F[F_CY]
    ss = p0 * p0 + p1 * p1
    R2, mv0 = F[F_R2], F[F_MV0]
    sq = math.sqrt(ss + F[F_E2])
    g = mv0 * (ss - R2) / ((ss + R2) * sq)
    hh = F[F_HNUM] / (ss + R2)
    V0 = g * p0 + hh * (-p1)
    V1 = g * p1 + hh * p0
    den = (ss + R2) * sq
    dden = sq + (ss + R2) / (2.0 * sq)
    dg = mv0 * (den - (ss - R2) * dden) / (den * den)
    dh = -hh / (ss + R2)
    q0 = dg * p0 + dh * (-p1)
    q1 = dg * p1 + dh * p0
    J00 = g + 2.0 * (q0 * p0)
    J01 = -hh + 2.0 * (q0 * p1)
    J10 = hh + 2.0 * (q1 * p0)
    J11 = g + 2.0 * (q1 * p1)
    # objectlevel.point_mass_pvfc and core.pvfc.pvfc_law
    cc, En, MF, gam = K[i, K_C], K[i, K_EN], K[i, K_MF], K[i, K_GAM]
    VV = V0 * V0 + V1 * V1
    VF = math.sqrt((2.0 / MF) * (En - 0.5 * cc * VV))
    dVF0 = -cc * (J00 * V0 + J10 * V1) / (MF * VF)
    dVF1 = -cc * (J01 * V0 + J11 * V1) / (MF * VF)
    Jx0 = J00 * xd0 + J01 * xd1  # (∂V/∂x) ẋ
    Jx1 = J10 * xd0 + J11 * xd1
    w0, w1, w2 = cc * Jx0, cc * Jx1, MF * (dVF0 * xd0 + dVF1 * xd1)
    P0, P1, P2 = cc * V0, cc * V1, MF * VF
    m0, m1, m2 = cc * xd0, cc * xd1, MF * qF
    Pq = (P0 * xd0 + P1 * xd1) + P2 * qF
    wq = (w0 * xd0 + w1 * xd1) + w2 * qF
    pq = (m0 * xd0 + m1 * xd1) + m2 * qF
    E2 = 2.0 * En
    tau0 = (w0 * Pq - P0 * wq) / E2 + gam * (P0 * pq - m0 * Pq)
    tau1 = (w1 * Pq - P1 * wq) / E2 + gam * (P1 * pq - m1 * Pq)
    tauF = (w2 * Pq - P2 * wq) / E2 + gam * (P2 * pq - m2 * Pq)
    # 3. orientation: the feed-forward's φ̈_d, desired_orientation, the PD
    b2 = (xd0 * xd0 + xd1 * xd1) / max(VV, 1e-12)
    beta = math.sqrt(b2) if b2 > 0 else 0.0
    xdd0, xdd1 = beta * Jx0, beta * Jx1
    r0, r1 = xo0 - F[F_OX], xo1 - F[F_OY]
    raw = math.atan2(r1, r0) + K[i, K_POFF]
    phi_d = phi + wrap(raw - phi)
    rr = r0 * r0 + r1 * r1
    cross = r0 * xd1 - r1 * xd0
    phi_d_dot = cross / rr
    phi_d_ddot = (r0 * xdd1 - r1 * xdd0) / rr - 2.0 * cross * (r0 * xd0 + r1 * xd1) / (rr * rr)
    T_phi = (
        K[i, K_FF] * K[i, K_INER] * phi_d_ddot
        + K[i, K_KP] * wrap(phi_d - phi)
        + K[i, K_KD] * (phi_d_dot - dphi)
    )
    # 4. W⁺ torque and squeeze, rotated by R(φ); 5. eqs. 65–66
    z0 = K[i, K_TR] * T_phi + K[i, K_SQ] * vI
    z1 = K[i, K_TR + 1] * T_phi + K[i, K_SQ + 1] * vI
    mu = K[i, K_MU]
    n0 = (tau0 + (cp * z0 + (-sp) * z1)) + mu * (ddphi * (-ra1) - (dphi * dphi) * ra0)
    n1 = (tau1 + (sp * z0 + cp * z1)) + mu * (ddphi * ra0 - (dphi * dphi) * ra1)
    # 6. minor_loop
    jd0 = e1 * ((-e0) * c - (h * e1) * s)
    jd1 = e1 * ((-e0) * s + (h * e1) * c)
    v0 = (n0 - f0) / mu - jd0
    v1 = (n1 - f1) / mu - jd1
    dd0 = (-s) * v0 + c * v1
    dd1 = (c / h) * v0 + (s / h) * v1
    m11, m22, fr0, fr1 = base_constants(C, i)
    gen0 = (m11 * dd0 + fr0 * (e1 * e1)) + ((-s) * f0 + c * f1)
    gen1 = (m22 * dd1 + (fr1 * e0) * e1) + ((h * c) * f0 + (h * s) * f1)
    gi = 0.5 * C[i, R_W]
    u0 = (gi * 1.0) * gen0 + (gi * (1.0 / C[i, B_HALF])) * gen1
    u1 = (gi * 1.0) * gen0 + (gi * (-1.0 / C[i, B_HALF])) * gen1
    u[i, 0], u[i, 1] = u0, u1
    energy = 0.5 * cc * (xd0 * xd0 + xd1 * xd1) + 0.5 * MF * (qF * qF)
    # log: energy, flywheel_velocity, xo_hat, xo_dot_hat, u (offsets of the flat row)
    o = 11 + 12 * N
    row[o + i] = energy
    row[o + N + i] = qF
    row[o + 2 * N + 2 * i], row[o + 2 * N + 2 * i + 1] = xo0, xo1
    row[o + 4 * N + 2 * i], row[o + 4 * N + 2 * i + 1] = xd0, xd1
    row[o + 6 * N + 2 * i], row[o + 6 * N + 2 * i + 1] = u0, u1
    return tauF


@njit(**JIT)
def run(y, pose, enc, z, phip, started, qF, R, RS, C, K, PA, F, O, S, vI, rows, reuse_k1):
    """The whole run: ``len(rows)`` sampled control periods (ClosedLoop._sampled_period)
    from the initial carry; the state arguments (``y`` with the force filters, the pose
    estimates, the encoders' last readings, the observers, the flywheels) are updated in
    place, ``rows`` receives the log. Returns the first diverged period's index, or −1.

    ``reuse_k1``: take the first RK4 stage of the period from the evaluation at the
    period's start (which pvfc computes for the log and the next truth, and then again
    as RK4's first stage); False evaluates it twice, as pvfc does.
    """
    N = PA.shape[0]
    NY = 8 + 6 * N
    T = S[S_T]
    sub = int(S[S_SUB])
    h = T / sub
    ha, hb1, hb2, hc = h * 0.5, h * (1 / 6), h * (1 / 3), h * 1.0  # RK4's a and b
    TH, BE, WH, NU, AN, WK = 3, 3 + N, 3 + 2 * N, 3 + 4 * N, 6 + 4 * N, 6 + 6 * N
    kin = np.zeros((N, NKIN))
    rhs_i = np.zeros((N, 2))
    lam0 = np.zeros((N, 2))
    lam = np.zeros((N, 2))
    u = np.zeros((N, 2))
    k1, k2, k3, k4 = np.zeros(NY), np.zeros(NY), np.zeros(NY), np.zeros(NY)
    yi = np.zeros(NY)
    d0 = np.zeros(NY)
    k_dead = -1
    for k in range(rows.shape[0]):
        row = rows[k]
        # the truth at the period's start: η and the wheel rates (MinimalPlant._truth)
        kinematics(y, R, PA, kin, N)
        phi = y[2]
        for i in range(N):
            # 1. encoders and dead reckoning (encoders.dead_reckoning, the believed robot)
            dl0 = y[WH + 2 * i] - enc[i, 0]
            dl1 = y[WH + 2 * i + 1] - enc[i, 1]
            enc[i, 0], enc[i, 1] = y[WH + 2 * i], y[WH + 2 * i + 1]
            rw, b = RS[i, R_W], RS[i, B_HALF]
            ds = 0.5 * rw * (dl0 + dl1)
            dth = 0.5 * rw * (dl0 - dl1) / b
            x = dth / TWO_PI
            if x == 0.0:
                sinc = 1.0
            else:
                pix = np.pi * x
                sinc = math.sin(pix) / pix
            chord = ds * sinc
            th_mid = pose[i, 2] + 0.5 * dth
            pose[i, 0] = pose[i, 0] + chord * (-math.sin(th_mid))
            pose[i, 1] = pose[i, 1] + chord * math.cos(th_mid)
            pose[i, 2] = pose[i, 2] + dth
            th = pose[i, 2]
            # 2. η from the tachometers (robot.eta_from_wheel_rates)
            rt0, rt1 = kin[i, KRT0], kin[i, KRT1]
            e0 = 0.5 * rw * (rt0 + rt1)
            e1 = 0.5 * rw * (rt0 - rt1) / b
            # 3. the filtered force, reported by the own heading (force.to_world_frame)
            fb0 = y[AN + 2 * i] + 0.0
            fb1 = y[AN + 2 * i + 1] + 0.0
            ct, st = math.cos(th), math.sin(th)
            f0 = ct * fb0 - st * fb1
            f1 = st * fb0 + ct * fb1
            # 4. joint encoder + heading, the φ observer (observer.observer_update)
            phim = (phi - y[TH + i]) + th
            if started:
                dphm = phim - phip[i]
                za = ((O[O_PHI] * z[i, 0] + O[O_PHI + 1] * z[i, 1]) + O[O_G0] * phip[i]) + O[
                    O_G1
                ] * dphm
                zb = (
                    (O[O_PHI + 2] * z[i, 0] + O[O_PHI + 3] * z[i, 1]) + O[O_G0 + 1] * phip[i]
                ) + O[O_G1 + 1] * dphm
                z[i, 0], z[i, 1] = za, zb
            phip[i] = phim
            wd = z[i, 0] + O[O_L] * phim
            wdd = z[i, 1] + O[O_L + 1] * phim
            o = 11 + 4 * N
            row[o + 2 * i], row[o + 2 * i + 1] = f0, f1
            row[o + 2 * N + 3 * i] = pose[i, 0]
            row[o + 2 * N + 3 * i + 1] = pose[i, 1]
            row[o + 2 * N + 3 * i + 2] = th
            row[o + 5 * N + i] = phim
            row[o + 6 * N + i] = wd
            row[o + 7 * N + i] = wdd
            # the controller (FlywheelSteps.step, no energy guard)
            tauF = control(
                i, C, K, F, pose[i, 0], pose[i, 1], th, e0, e1, f0, f1, phim, wd, wdd, qF[i],
                vI[k], u, row, N,
            )  # fmt: skip
            qF[i] = qF[i] + T * tauF / K[i, K_MF]
        started = True
        # the plant: the evaluation at the period's start (λ₀, ν̇₀ for the log and the
        # next truth), then `sub` RK4 steps with u held (MinimalPlant.step)
        finish(y, kin, u, R, S, N, d0, lam0, rhs_i)
        row[0], row[1], row[2] = y[0], y[1], y[2]
        row[3], row[4], row[5] = y[NU], y[NU + 1], y[NU + 2]
        for i in range(N):
            row[6 + i] = y[TH + i]
            row[6 + N + i] = y[BE + i]
            row[6 + 2 * N + 2 * i], row[6 + 2 * N + 2 * i + 1] = lam0[i, 0], lam0[i, 1]
            # the true robot pose Q = x_o + R(φ) a_i + h f(θ) (Plant.robot_poses)
            q = 11 + 20 * N + 3 * i
            hi = R[i, H]
            row[q] = (y[0] + kin[i, KRA0]) + hi * (-kin[i, KS])
            row[q + 1] = (y[1] + kin[i, KRA1]) + hi * kin[i, KC]
            row[q + 2] = y[TH + i]
        o = 6 + 4 * N
        row[o], row[o + 1], row[o + 2] = 0.0, 0.0, 0.0
        row[o + 3], row[o + 4] = y[WK], y[WK + 1]
        for s_ in range(sub):
            if s_ == 0 and reuse_k1:
                k1[:] = d0
            else:
                stage(y, u, R, PA, S, N, kin, k1, lam, rhs_i)
            for j in range(NY):
                yi[j] = y[j] + ha * k1[j]
            stage(yi, u, R, PA, S, N, kin, k2, lam, rhs_i)
            for j in range(NY):
                yi[j] = y[j] + ha * k2[j]
            stage(yi, u, R, PA, S, N, kin, k3, lam, rhs_i)
            for j in range(NY):
                yi[j] = y[j] + hc * k3[j]
            stage(yi, u, R, PA, S, N, kin, k4, lam, rhs_i)
            for j in range(NY):
                y[j] = (((y[j] + hb1 * k1[j]) + hb2 * k2[j]) + hb2 * k3[j]) + hb1 * k4[j]
        # the divergence check (Divergence.step) on the new states and truth
        tot = 0.0
        vmax = 0.0
        fmax = 0.0
        for j in range(WK):
            tot += y[j]
        for i in range(N):
            tot += qF[i] + z[i, 0] + z[i, 1]
            fmax = max(fmax, abs(lam0[i, 0]), abs(lam0[i, 1]))
        for j in range(3):
            vmax = max(vmax, abs(y[NU + j]))
        if k_dead < 0 and (not math.isfinite(tot) or vmax > S[S_VMAX] or fmax > S[S_FMAX]):
            k_dead = k
    return k_dead


@njit(parallel=True, cache=False, fastmath=False, error_model="numpy")
def run_lanes(Y, POSE, ENC, Z, PHIP, STARTED, QF, R, RS, C, K, PA, F, O, S, VI, ROWS, reuse_k1):
    """:func:`run` for every lane of a batch, the lanes spread over numba's threads
    (``prange``): each argument of :func:`run` with a leading lane axis (``STARTED`` a
    boolean per lane). Returns each lane's first diverged period, or −1.

    The lanes are not SIMD vectors: every sine and cosine here is a call of libm's (numba
    without SVML), which LLVM cannot vectorise, so this is the floor of a batch spread
    over the cores, the scalar period per lane."""
    L = Y.shape[0]
    dead = np.empty(L, np.int64)
    for j in prange(L):
        dead[j] = run(
            Y[j], POSE[j], ENC[j], Z[j], PHIP[j], STARTED[j], QF[j], R[j], RS[j], C[j], K[j],
            PA[j], F[j], O[j], S[j], VI[j], ROWS[j], reuse_k1,
        )  # fmt: skip
    return dead
