"""An upper bound on the virtual energy that estimate noise creates (issue 31, deliver 5).

MODEL.md §9 splits robot ``i``'s virtual-energy change over a period into three power
terms; docs/passivity.md measured that the second, ``T (v − v̂)ᵀ τ`` ("(C)"), is the one
noise feeds. PVFC's force on the point mass ``c = c_i`` (MODEL.md §1, eq. 3) is a
quadratic form ``τ̄ = Q(q̄̇)`` of ``q̄̇ = (v̂, q̇_F)``, so with the estimate's error
``n = v̂ − v`` of covariance ``Σ`` (symmetric, independent of the true ``ū = (v, q̇_F)``)

``E[ΔE_C] = −T E[nᵀ τ(ū + n)] = −T tr(Σ D_v τ(ū))``

exactly (the mean of ``nᵀQ(ū)`` and the third moment ``nᵀQ(n)`` vanish). With
``P̄ = M̄ V̄``, ``J = ∂V/∂x``, the two parts of eq. 3 give (docs/open-questions.md, "A bound")

``−tr(Σ D_vτ_γ) = γ c [(P̄ᵀū) tr Σ − c VᵀΣv]``,
``−tr(Σ D_vτ_w) = −(c/2Ē) [(P̄ᵀū) tr(ΣJ) + c (VᵀΣJv − vᵀJΣV + (q̇_F/V_F) VᵀJΣV − vᵀJᵀΣV)]``,

and by Cauchy–Schwarz on ``|P̄ᵀū| ≤ 2√(Ē E)``, ``c|V||v| ≤ 2√(Ē E)``, the bound

``E[ΔE_C] ≤ T tr Σ [4 γ c √(Ē E) + (c‖J‖/2Ē)(2√(Ē E) + c|V|(2|v| + |V| |q̇_F|/V_F))]``

(``E = ½ ūᵀM̄ū``). The estimate's error comes from the observer's ``φ̂̇`` through
step 1 of MODEL.md §5, ``v̂ = J_x η − φ̂̇ E R(φ) a_i``, and from ``η``:
``tr Σ ≤ (|a_i| σ_φ̂̇ + √tr Σ_η)²`` (Minkowski).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.objectlevel import point_mass_pvfc


def heating(c, v, qF, V, dV, energy, MF, gamma, cov) -> float:
    """``E[ΔE_C]/T``: the mean power the estimate noise books into the flywheel, in
    closed form (module docstring; exact for PVFC's quadratic law).

    Parameters
    ----------
    c : float
        The virtual mass ``c_i = μ + ρ_i m`` (kg).
    v : (2,) array
        The true velocity of ``x_o`` (m/s).
    qF : float
        The flywheel's velocity ``q̇_F``.
    V, dV : (2,), (2, 2) arrays
        The field and its Jacobian at the estimate.
    energy, MF, gamma : float
        ``Ē_i`` (J), ``M_F,i``, ``γ_i``.
    cov : (2, 2) array
        ``Σ``, the covariance of ``v̂ − v`` (m²/s²).

    Returns
    -------
    float
        W (J per second).
    """
    v, V, J, S = (np.asarray(x, float) for x in (v, V, dV, cov))
    VF = math.sqrt(max(2.0 / MF * (energy - 0.5 * c * V @ V), 0.0))
    Pu = c * V @ v + MF * VF * qF
    g = gamma * c * (Pu * np.trace(S) - c * V @ S @ v)
    w = -(c / (2.0 * energy)) * (
        Pu * np.trace(S @ J)
        + c * (V @ S @ J @ v - v @ J @ S @ V + (qF / VF) * V @ J @ S @ V - v @ J.T @ S @ V)
    )
    return float(g + w)


def rise_bound(T, trace, c, energy, E, gamma, *, J_norm=0.0, V=0.0, v=0.0, q_ratio=0.0) -> float:
    """The upper bound on ``E[ΔE_C]`` over one period (module docstring).

    Parameters
    ----------
    T : float
        The control period (s).
    trace : float
        ``tr Σ`` of the estimate's error ``v̂ − v`` (m²/s²).
    c, energy, E, gamma : float
        ``c_i`` (kg), ``Ē_i`` (J), the true energy ``½ ūᵀM̄ū`` (J), ``γ_i``.
    J_norm, V, v, q_ratio : float
        ``‖∂V/∂x‖`` (1/s), ``|V|``, ``|v|`` (m/s) and ``|q̇_F|/V_F``: the coupling term's
        part (0: only the ``γ`` part, the one that dominates for the paper's gains).

    Returns
    -------
    float
        J per period.
    """
    r = math.sqrt(energy * E)
    coupling = (c * J_norm / (2.0 * energy)) * (2.0 * r + c * V * (2.0 * v + V * q_ratio))
    return T * trace * (4.0 * gamma * c * r + coupling)


def estimate_trace(a_norm: float, sigma_phi_dot: float, eta_trace: float = 0.0) -> float:
    """The bound ``(|a_i| σ_φ̂̇ + √tr Σ_η)²`` on ``tr Σ`` of ``v̂ − v`` (MODEL.md §5 step 1).

    Parameters
    ----------
    a_norm : float
        ``|a_i|``, the joint's distance from the object's centre (m).
    sigma_phi_dot : float
        The standard deviation of the observer's ``φ̂̇`` error (rad/s).
    eta_trace : float
        ``tr Σ`` of ``J_x η``'s error (m²/s²; 0 with exact wheel rates).

    Returns
    -------
    float
        m²/s².
    """
    return (a_norm * sigma_phi_dot + math.sqrt(eta_trace)) ** 2


def law_heating(c, v, qF, V, dV, energy, MF, gamma, cov) -> float:
    """``−tr(Σ D_v τ)`` by automatic differentiation of the controller's own law
    (:func:`pvfc.control.objectlevel.point_mass_pvfc`): :func:`heating`'s cross-check.

    Parameters
    ----------
    c, v, qF, V, dV, energy, MF, gamma, cov
        As in :func:`heating`.

    Returns
    -------
    float
        W.
    """
    def tau(x):
        f = partial(jnp.asarray, dtype=float)
        return point_mass_pvfc(f(c), x, f(qF), f(V), f(dV), f(energy), f(MF), f(gamma))[0]

    D = jax.jacfwd(tau)(jnp.asarray(v, float))
    return float(-jnp.trace(jnp.asarray(cov) @ D))
