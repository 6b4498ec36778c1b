"""Object-level quantities shared by the cooperative controllers (MODEL.md §5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.core.pvfc import pvfc_law
from pvfc.linalg import mtv, mv, vdot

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


def point_mass_pvfc(mass, zdot, qF, V, dV, energy, MF, gamma):
    """PVFC on a virtual point mass with its flywheel (MODEL.md §1, §5 step 2), the mass
    ``c I₂`` on ``x_o`` or the augmented ``diag(c, c, m_s, …)`` of a task with its own
    coordinates (self-pacing's pseudo-time ``s``: paper §2.1 and its refs. (4)(5);
    MODEL.md §1 "Self-pacing").

    The mass matrix is constant, so ``C = 0`` and ``w = (M V̇, M_F V̇_F)`` with
    ``V̇ = (∂V/∂z) ż``, ``V_F = sqrt((2/M_F)(Ē − ½ Vᵀ M V))`` and
    ``∂V_F/∂z = −(∂V/∂z)ᵀ M V / (M_F V_F)``; the law of MODEL.md §1 (eq. 3) gives ``τ̄``
    with ``q̄̇ᵀ τ̄ = 0`` (P1): ``½ żᵀ M ż + ½ M_F q̇_F²`` is conserved by the law itself.

    Parameters
    ----------
    mass : scalar or (n,) array
        ``c_i = μ + ρ_i m`` (kg), the mass ``c I₂`` of the object's virtual system; or
        the diagonal of the augmented mass (:meth:`pvfc.parts.Reference.virtual_mass`).
    zdot : (n,) array
        Velocity ``ż`` (``ẋ_o`` in m/s, then the task's rates).
    qF : scalar array
        Flywheel velocity ``q̇_F``.
    V : (n,) array
        Field ``V(z)``.
    dV : (n, n) array
        Its Jacobian ``∂V/∂z``.
    energy : scalar array
        ``Ē`` (J).
    MF : scalar array
        Flywheel inertia ``M_F``.
    gamma : scalar array
        Convergence gain ``γ``.

    Returns
    -------
    tau : (n,) array
        The PVFC force on the virtual system: ``ν'_pvfc`` (N) first, then the torques
        on the task's coordinates (``m_s s̈ = τ_s``).
    tau_F : scalar array
        Torque on the flywheel.
    V_F : scalar array
        The flywheel's field component.
    """
    # c I₂ keeps its scalar form, the augmented mass its diagonal: each rounds as the
    # law always did (bit-identical runs)
    scalar = jnp.ndim(mass) == 0
    kin = 0.5 * mass * vdot(V, V) if scalar else 0.5 * vdot(V, mass * V)
    VF = jnp.sqrt((2.0 / MF) * (energy - kin))
    dVF = (-mass * mtv(dV, V) if scalar else -mtv(dV, mass * V)) / (MF * VF)
    qbar = jnp.concatenate([zdot, qF[None]])
    w = jnp.concatenate([mass * mv(dV, zdot), (MF * vdot(dVF, zdot))[None]])
    P = jnp.concatenate([mass * V, (MF * VF)[None]])
    p = jnp.concatenate([mass * zdot, (MF * qF)[None]])
    tau = pvfc_law(w, P, p, qbar, energy, gamma)
    return tau[:-1], tau[-1], VF
