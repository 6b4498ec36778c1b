"""Object-level quantities shared by the cooperative controllers (MODEL.md §5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.core.pvfc import pvfc_law
from pvfc.linalg import mtv, mv, vdot, wrap

Array = jax.Array


def grasp_pinv_and_squeeze(attachments) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame ``W_b⁺ [0, 0, 1]`` rows and the squeeze basis of ``ker W_b``.

    Parameters
    ----------
    attachments : (N, 2) ``a_i`` in the object frame.

    Returns
    -------
    torque_rows : (N, 2)
        Robot ``i``'s rows of ``W_b⁺ [0, 0, 1]ᵀ``: a unit object torque distributed by
        the pseudo-inverse (for the rod: ``E a_i / Σ|a_j|²``, eq. 74).
    squeeze : (N, 2)
        ``n_i``: the projection onto ``ker W_b`` of ``ā − a_i`` (pointing inward),
        divided by the rms of ``|a_i − ā|``; for the rod ``n_1 = e_φ``, ``n_2 = −e_φ``
        (eq. 75), and ``v_I > 0`` compresses.

    Notes
    -----
    In the world frame at angle ``φ`` both are rotated by ``R(φ)``, since
    ``W(φ) = diag(R(φ), 1) W_b diag(R(φ)ᵀ, …)``.
    """
    a = np.asarray(attachments, dtype=float)
    N = a.shape[0]
    W = _grasp_matrix_body(a)
    Wp = grasp_pinv(a).reshape(2 * N, 3)
    torque_rows = Wp[:, 2].reshape(N, 2)
    center = a.mean(axis=0)
    v = (center - a).reshape(-1)
    v = v - Wp @ (W @ v)
    scale = np.sqrt(np.mean(np.sum((a - center) ** 2, axis=1)))
    squeeze = (v / scale).reshape(N, 2)
    return torque_rows, squeeze


def grasp_pinv(attachments) -> np.ndarray:
    """Object-frame ``W_b⁺`` split per robot: ``(N, 2, 3)``, robot ``i``'s force for a
    unit wrench ``(F_x, F_y, T)`` in the object frame (MODEL.md §5: distribute with W⁺).

    Parameters
    ----------
    attachments : (N, 2) array_like
        ``a_i`` in the object frame (m).

    Returns
    -------
    (N, 2, 3) ndarray
        Robot ``i``'s block of the pseudo-inverse ``W_b⁺`` of the grasp matrix at
        ``φ = 0``.
    """
    a = np.asarray(attachments, dtype=float)
    return np.linalg.pinv(_grasp_matrix_body(a)).reshape(a.shape[0], 2, 3)


def _grasp_matrix_body(a: np.ndarray) -> np.ndarray:
    """``W_b = [S_1ᵀ … S_Nᵀ]`` at ``φ = 0`` (3 × 2N), ``S_i = [I₂ | E a_i]``."""
    N = a.shape[0]
    Ea = np.stack([-a[:, 1], a[:, 0]], axis=1)
    return np.concatenate([np.tile(np.eye(2), (1, N)), Ea.reshape(1, 2 * N)], axis=0)


def point_mass_pvfc(c, xdot, qF, V, dV, energy, MF, gamma):
    """PVFC on the virtual point mass ``c I₂`` with its flywheel (MODEL.md §1, §5 step 2).

    ``C = 0`` for a constant mass matrix, so ``w = (c V̇, M_F V̇_F)`` with
    ``V̇ = (∂V/∂x) ẋ`` and ``∂V_F/∂x = −c (∂V/∂x)ᵀV / (M_F V_F)``.

    Returns ``(τ (2,), τ_F, V_F)``.

    Parameters
    ----------
    c : scalar array
        Mass of the virtual system ``c_i = μ + ρ_i m`` (kg).
    xdot : (2,) array
        Velocity ``ẋ_o`` (m/s).
    qF : scalar array
        Flywheel velocity ``q̇_F``.
    V : (2,) array
        Field ``V(x_o)`` (m/s).
    dV : (2, 2) array
        Its Jacobian ``∂V/∂x`` (1/s).
    energy : scalar array
        ``Ē`` (J).
    MF : scalar array
        Flywheel inertia ``M_F``.
    gamma : scalar array
        Convergence gain ``γ``.

    Returns
    -------
    tau : (2,) array
        ``ν'_pvfc`` (N): the PVFC force on the virtual point mass.
    tau_F : scalar array
        Torque on the flywheel.
    V_F : scalar array
        The flywheel's field component ``sqrt((2/M_F)(Ē − ½ c |V|²))``.
    """
    VF = jnp.sqrt((2.0 / MF) * (energy - 0.5 * c * vdot(V, V)))
    dVF = -c * mtv(dV, V) / (MF * VF)
    qbar = jnp.concatenate([xdot, qF[None]])
    w = jnp.concatenate([c * mv(dV, xdot), (MF * vdot(dVF, xdot))[None]])
    P = jnp.concatenate([c * V, (MF * VF)[None]])
    p = jnp.concatenate([c * xdot, (MF * qF)[None]])
    tau = pvfc_law(w, P, p, qbar, energy, gamma)
    return tau[:2], tau[2], VF


def paced_point_mass_pvfc(c, ms, xdot, sdot, qF, V, dV, energy, MF, gamma):
    """PVFC on the virtual point mass ``c I₂`` with the pseudo-time ``s`` of inertia
    ``m_s`` and its flywheel: the augmented system of self-pacing (paper §2.1 and its
    refs. (4)(5); MODEL.md §1 "Self-pacing", §5 step 2).

    The augmented coordinates are ``q̄ = (x, s, q_F)``, ``M̄ = diag(c, c, m_s, M_F)``
    (constant, so ``C̄ = 0``), the field ``V̄ = (V(x, s), V_s, V_F)`` with
    ``V_F = sqrt((2/M_F)(Ē − ½ c |V|² − ½ m_s V_s²))`` and
    ``∂V_F/∂z = −(∂Ṽ/∂z)ᵀ M Ṽ / (M_F V_F)`` on ``z = (x, s)``. Then ``w = M̄ (∂V̄/∂q̄) q̄̇``
    and the law of MODEL.md §1 (eq. 3) gives ``τ̄``, with ``q̄̇ᵀ τ̄ = 0`` (P1): the energy
    ``½ c |ẋ|² + ½ m_s ṡ² + ½ M_F q̇_F²`` is conserved by the law itself.

    Parameters
    ----------
    c : scalar array
        Mass of the virtual system ``c_i = μ + ρ_i m`` (kg).
    ms : scalar array
        Inertia of the pseudo-time ``m_s,i`` (kg m²/rad²).
    xdot : (2,) array
        Velocity ``ẋ_o`` (m/s).
    sdot : scalar array
        Pseudo-time rate ``ṡ`` (rad/s).
    qF : scalar array
        Flywheel velocity ``q̇_F``.
    V : (3,) array
        The augmented field ``(V(x, s), V_s)`` at ``(x, s)``.
    dV : (3, 3) array
        Its Jacobian on ``(x, s)``.
    energy : scalar array
        ``Ē`` (J).
    MF : scalar array
        Flywheel inertia ``M_F``.
    gamma : scalar array
        Convergence gain ``γ``.

    Returns
    -------
    tau : (2,) array
        ``ν'_pvfc`` (N): the PVFC force on the virtual point mass.
    tau_s : scalar array
        Torque on the pseudo-time (``m_s s̈ = τ_s``).
    tau_F : scalar array
        Torque on the flywheel.
    V_F : scalar array
        The flywheel's field component.
    """
    m = jnp.stack([c, c, ms])
    zdot = jnp.concatenate([xdot, sdot[None]])
    VF = jnp.sqrt((2.0 / MF) * (energy - 0.5 * vdot(V, m * V)))
    dVF = -mtv(dV, m * V) / (MF * VF)
    qbar = jnp.concatenate([zdot, qF[None]])
    w = jnp.concatenate([m * mv(dV, zdot), (MF * vdot(dVF, zdot))[None]])
    P = jnp.concatenate([m * V, (MF * VF)[None]])
    p = jnp.concatenate([m * zdot, (MF * qF)[None]])
    tau = pvfc_law(w, P, p, qbar, energy, gamma)
    return tau[:2], tau[2], tau[3], VF


def desired_orientation(xo, xo_dot, phi, center, phi_off):
    """``φ_d`` and ``φ̇_d`` (eqs. 78–79 as corrected in MODEL.md §8).

    ``φ_d = atan2(y_c, x_c) + φ_off`` about the field's centre, made continuous by
    taking it within π of the measured ``φ``; ``φ̇_d`` along the actual velocity.

    Parameters
    ----------
    xo : (2,) array
        Object centre ``x_o`` (m).
    xo_dot : (2,) array
        Its actual velocity (m/s).
    phi : scalar array
        Measured ``φ`` (rad), the branch ``φ_d`` is taken near.
    center : (2,) array
        Centre about which the radial angle is measured (m).
    phi_off : scalar array
        ``φ_off`` (rad), added to the radial angle.

    Returns
    -------
    phi_d : scalar array
        ``φ_d`` (rad), within π of ``phi``.
    phi_d_dot : scalar array
        ``φ̇_d = (x_c ẏ_c − y_c ẋ_c)/(x_c² + y_c²)`` (rad/s) relative to ``center``.
    """
    r = xo - center
    raw = jnp.arctan2(r[1], r[0]) + phi_off
    phi_d = phi + wrap(raw - phi)
    phi_d_dot = (r[0] * xo_dot[1] - r[1] * xo_dot[0]) / vdot(r, r)
    return phi_d, phi_d_dot


#: the orientation references a scenario may select (``controller.orientation``)
ORIENTATIONS = ("radial", "tangent", "constant")


def orientation_reference(kind: str, field, xo, xo_dot, phi, center, phi_off):
    """``φ_d`` and ``φ̇_d`` of the orientation reference ``kind``, in closed form.

    Parameters
    ----------
    kind : str
        ``radial``: :func:`desired_orientation` (the paper's, eqs. 78–79);
        ``tangent``: ``φ_d = atan2(V_y, V_x) + φ_off`` along the field's direction, with
        ``φ̇_d = ∇φ_d·ẋ = (V × (∂V/∂x) ẋ)/|V|²``; ``constant``: ``φ_d = φ_off``, ``φ̇_d = 0``.
    field
        The velocity field (used by ``tangent``).
    xo, xo_dot : (2,)
        The object's position and velocity.
    phi : scalar
        The measured ``φ``: ``φ_d`` is taken within π of it (continuous).
    center : (2,)
        The centre of the radial reference.
    phi_off : scalar
        ``φ_off`` (rad).

    Notes
    -----
    ``tangent`` needs ``V ≠ 0`` (a point attractor's goal is not); ``|V|²`` is floored
    at 1e-12 (m/s)² so that it stays finite there.
    """
    if kind == "radial":
        return desired_orientation(xo, xo_dot, phi, center, phi_off)
    if kind == "constant":
        return phi + wrap(phi_off - phi), jnp.zeros_like(phi)
    if kind == "tangent":
        V, dV = field.value_and_jacobian(xo)
        raw = jnp.arctan2(V[1], V[0]) + phi_off
        a = mv(dV, xo_dot)
        rate = (V[0] * a[1] - V[1] * a[0]) / jnp.maximum(vdot(V, V), 1e-12)
        return phi + wrap(raw - phi), rate
    raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {kind!r}")


def orientation_rate_and_accel(kind: str, field, xo, xo_dot, xo_ddot, phi, center, phi_off):
    """``(φ_d, φ̇_d, φ̈_d)``: :func:`orientation_reference` and its time derivative along
    ``(ẋ, ẍ)`` by forward-mode differentiation (the feed-forward of non-radial
    references).

    Parameters
    ----------
    kind, field, xo, xo_dot, phi, center, phi_off
        As for :func:`orientation_reference`.
    xo_ddot : (2,)
        The object's acceleration (or its prediction).
    """

    def rate(x, v):
        return orientation_reference(kind, field, x, v, phi, center, phi_off)[1]

    phi_d, _ = orientation_reference(kind, field, xo, xo_dot, phi, center, phi_off)
    phi_d_dot, phi_d_ddot = jax.jvp(rate, (xo, xo_dot), (xo_dot, xo_ddot))
    return phi_d, phi_d_dot, phi_d_ddot
