"""Minimal-order observer of ``φ̇`` and ``φ̈`` (paper §5.1; MODEL.md §6).

Triple-integrator model ``φ⃛ = 0`` with ``φ`` measured. With ``w = (φ̇, φ̈)``::

    ŵ = z + L φ,   ż = (A22 − L A12) ŵ,   A22 = [[0, 1], [0, 0]],  A12 = [1, 0]

The error obeys ``ė = (A22 − L A12) e``, characteristic polynomial ``s² + l1 s + l2``;
both poles at ``−50`` give ``L = (100, 2500)``.

The digital controller runs it at the control period. Holding the sampled ``φ``
(zero-order hold) would bias the estimate: ``ŵ = z + Lφ`` adds the newest sample to a
``z`` driven by older ones, an error ``≈ L φ̇ T_c/2`` (for the default gains
``2.5 φ̇`` in ``φ̈``). Instead ``z`` is propagated exactly for a measurement that is
linear between samples (first-order hold), ``z_k = Φ z_{k−1} + Γ0 φ_{k−1} +
Γ1 (φ_k − φ_{k−1})`` with ``ż = F z + F L φ``, ``F = A22 − L A12``, so the estimate is
exact for ramps and the loop sees the continuous observer's ``l2/(s + 50)²``.

The poles are parameters (traced leaves of the sensors' parameters), so the
discretisation is a JAX function of them (:func:`discretisation`): in closed form, since
``F`` is 2 × 2 with the known eigenvalues ``p1``, ``p2``. Where the poles are known when
the parameters are made, the sensors' parameters also carry the matrices SciPy's
``expm`` gives for them (:func:`expm_matrices`), which the loop reads as they are; a
tuning that sets the poles to traced values sets the matrices with them
(:func:`observer_matrices`). The closed form agrees with ``expm`` to 2e-15 but not bit
for bit, and a run's numbers stay those of the loop that compiled ``expm``'s matrices
in (issue 27's check against f345e7a).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import mv
from pvfc.runtime import Cache

Array = jax.Array

#: SciPy's matrices by ``(poles, period)`` (:func:`expm_matrices`): ``expm`` wakes its
#: OpenBLAS threads even for a 4 × 4 matrix, and every ``params()`` of a loop asks
_EXPM = Cache(256)

#: below this ``|x|``, ``(eˣ − 1)/x`` by its series (the quotient loses digits there)
_SERIES = 1e-5


def _expm1_over(x: Array) -> Array:
    """``(eˣ − 1)/x``, 1 at ``x = 0``; smooth (and differentiable) through 0."""
    small = jnp.abs(x) < _SERIES
    xs = jnp.where(small, 1.0, x)  # the quotient's branch never sees 0 (nor its gradient)
    return jnp.where(small, 1.0 + x / 2.0 + x * x / 6.0, jnp.expm1(xs) / xs)


def gains(poles: Array) -> Array:
    """``L = (l1, l2)`` with ``s² + l1 s + l2 = (s − p1)(s − p2)``.

    Parameters
    ----------
    poles : (2,) array
        The observer's poles ``(p1, p2)`` (1/s), both < 0; may be traced.

    Returns
    -------
    (2,) array
        ``(−(p1 + p2), p1 p2)``.
    """
    p = jnp.asarray(poles, dtype=float)
    return jnp.stack([-(p[0] + p[1]), p[0] * p[1]])


def error_matrix(poles: Array) -> Array:
    """``F = A22 − L A12 = [[−l1, 1], [−l2, 0]]``, the error dynamics' matrix.

    Parameters
    ----------
    poles : (2,) array
        The observer's poles (1/s).

    Returns
    -------
    (2, 2) array
        ``F``, whose eigenvalues are the poles.
    """
    l1, l2 = gains(poles)
    return jnp.stack([jnp.stack([-l1, jnp.ones_like(l1)]), jnp.stack([-l2, jnp.zeros_like(l2)])])


def discretisation(poles: Array, period: float) -> tuple[Array, Array, Array]:
    """``(Φ, Γ0, Γ1)`` of the first-order-hold discretisation (module docstring).

    With ``F``'s eigenvalues ``a = p1``, ``b = p2`` (Sylvester's formula for a 2 × 2
    matrix, written with the divided difference so that it holds for a double pole)::

        Φ  = exp(F T) = e^{bT} I + T e^{bT} E((a − b) T) (F − b I),  E(x) = (eˣ − 1)/x
        Γ0 = ∫₀ᵀ e^{Fs} ds F L = (Φ − I) L
        Γ1 = (1/T) ∫₀ᵀ e^{F(T−s)} s ds F L = F⁻¹ (Φ − I) L / T − L

    These are the blocks ``X[:2, :2]``, ``X[:2, 2]``, ``X[:2, 3]`` of ``X = exp(M T)``
    for ``M = [[F, F L, 0], [0, 0, 1/T], [0, 0, 0]]`` (the system augmented with the
    input and its slope), to rounding (tests/test_sensors.py).

    Parameters
    ----------
    poles : (2,) array
        The observer's poles (1/s), both < 0; may be traced.
    period : float
        The sampling period ``T`` (s).

    Returns
    -------
    Phi : (2, 2) array
    Gamma0 : (2,) array
    Gamma1 : (2,) array
    """
    p = jnp.asarray(poles, dtype=float)
    T = period
    L = gains(p)
    F = error_matrix(p)
    a, b = p[0], p[1]
    eye = jnp.eye(2)
    eb = jnp.exp(b * T)
    Phi = eb * eye + (T * eb * _expm1_over((a - b) * T)) * (F - b * eye)
    G0 = mv(Phi - eye, L)
    # F⁻¹ = [[0, −1/l2], [1, −l1/l2]] (det F = l2 = p1 p2 > 0)
    l1, l2 = L[0], L[1]
    Finv = jnp.stack(
        [jnp.stack([jnp.zeros_like(l2), -1.0 / l2]), jnp.stack([jnp.ones_like(l2), -l1 / l2])]
    )
    G1 = mv(Finv, G0) / T - L
    return Phi, G0, G1


@dataclass(frozen=True)
class PhiObserver:
    """The minimal-order observer's default poles and its period (the sensors' branch
    "observer on"; the poles a run uses are the sensors' parameters).

    Parameters
    ----------
    poles
        Two real observer poles, both < 0 (1/s); default ``(−50, −50)``.
    period
        Control period ``T_c`` (s).
    """

    poles: Sequence[float] = (-50.0, -50.0)
    period: float = 0.002

    def __post_init__(self):
        poles = tuple(float(p) for p in self.poles)
        check_poles(poles)
        if not self.period > 0:
            raise ValueError(f"observer period must be > 0 s, got {self.period!r}")
        object.__setattr__(self, "poles", poles)

    @property
    def gains(self) -> np.ndarray:
        """``L = (l1, l2)`` of the default poles (:func:`gains`)."""
        return np.asarray(gains(jnp.asarray(self.poles)))

    @property
    def F(self) -> np.ndarray:
        """``F`` of the default poles (:func:`error_matrix`)."""
        return np.asarray(error_matrix(jnp.asarray(self.poles)))

    @property
    def discretisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Φ, Γ0, Γ1)`` of the default poles (:func:`discretisation`)."""
        return tuple(np.asarray(m) for m in discretisation(jnp.asarray(self.poles), self.period))


def check_poles(poles) -> None:
    """Raise ``ValueError`` unless ``poles`` are two negative numbers (when concrete).

    Parameters
    ----------
    poles : sequence of float or array
        The observer's poles (1/s); a traced array is not checked.
    """
    if isinstance(poles, jax.core.Tracer):
        return
    arr = np.asarray(poles, dtype=float)
    if arr.shape != (2,) or not np.all(arr < 0):
        raise ValueError(f"sensors.observer.poles must be two negative numbers, got {tuple(arr)}")


class ObserverState(NamedTuple):
    """Every robot's observer state (a pytree).

    Attributes
    ----------
    z : (N, 2) array
        Observer state ``z`` per robot (``ŵ = z + L φ``).
    phi_prev : (N,) array
        The previous measurement ``φ_{k−1}`` (rad).
    started : () bool array
        Whether a sample has been taken (the first sample keeps ``z(0)``, which
        already matches φ(0)).
    """

    z: jax.Array
    phi_prev: jax.Array
    started: jax.Array


def observer_arrays(poles: Array, period: float) -> tuple:
    """``(L, Φ, Γ0, Γ1)``, the argument ``arrays`` of :func:`observer_update`.

    Parameters
    ----------
    poles : (2,) array
        The observer's poles (1/s); may be traced.
    period : float
        The sampling period (s).

    Returns
    -------
    tuple of arrays
        ``L`` (2,), ``Φ`` (2, 2), ``Γ0`` (2,), ``Γ1`` (2,).
    """
    return (gains(poles), *discretisation(poles, period))


class ObserverMatrices(NamedTuple):
    """The observer's ``(L, Φ, Γ0, Γ1)`` for the poles ``poles``, made once where the
    parameters are made (a leaf of the sensors' parameters; the loop reads them as
    they are, every period).

    Attributes
    ----------
    poles : (2,) array
        The poles the matrices belong to (1/s).
    arrays : tuple of arrays
        ``L`` (2,), ``Φ`` (2, 2), ``Γ0`` (2,), ``Γ1`` (2,).
    """

    poles: Array
    arrays: tuple


def expm_matrices(poles, period: float) -> ObserverMatrices:
    """``(L, Φ, Γ0, Γ1)`` of concrete ``poles`` by ``scipy.linalg.expm``: the blocks
    ``X[:2, :2]``, ``X[:2, 2]``, ``X[:2, 3]`` of ``X = exp(M T)``, ``M = [[F, F L, 0],
    [0, 0, 1/T], [0, 0, 0]]`` (:func:`discretisation`'s augmented system), computed as
    f345e7a computed the constants of its compiled loop.

    Parameters
    ----------
    poles : (2,) sequence of float
        The observer's poles (1/s), both < 0; concrete.
    period : float
        The sampling period ``T`` (s).

    Returns
    -------
    ObserverMatrices
    """
    p1, p2 = (float(p) for p in np.asarray(poles, dtype=float))
    return ObserverMatrices(
        jnp.asarray([p1, p2], dtype=float),
        tuple(jnp.asarray(a) for a in expm_blocks((p1, p2), period)),
    )


def expm_blocks(poles, period: float) -> tuple:
    """:func:`expm_matrices`' ``(L, Φ, Γ0, Γ1)`` as NumPy float64 arrays (cached by
    ``(poles, period)``; for analyses outside the loop, e.g.
    :func:`pvfc.sim.channel.orientation_loop_matrices`).

    Parameters
    ----------
    poles : (2,) sequence of float
        The observer's poles (1/s), both < 0; concrete.
    period : float
        The sampling period ``T`` (s).

    Returns
    -------
    tuple of ndarray
        ``L`` (2,), ``Φ`` (2, 2), ``Γ0`` (2,), ``Γ1`` (2,); the cache's own, read-only.
    """
    import scipy.linalg  # only where concrete parameters are made (SciPy loads in ~0.1 s)

    p1, p2 = (float(p) for p in np.asarray(poles, dtype=float))
    T = float(period)
    key = (p1, p2, T)
    if key not in _EXPM:
        L = np.array([-(p1 + p2), p1 * p2])
        F = np.array([[-L[0], 1.0], [-L[1], 0.0]])
        M = np.zeros((4, 4))
        M[:2, :2] = F
        M[:2, 2] = F @ L
        M[2, 3] = 1.0 / T
        X = scipy.linalg.expm(M * T)
        blocks = (L, X[:2, :2].copy(), X[:2, 2].copy(), X[:2, 3].copy())
        for a in blocks:
            a.setflags(write=False)
        _EXPM[key] = blocks
    return _EXPM[key]


def observer_matrices(poles: Array, period: float, known: ObserverMatrices) -> ObserverMatrices:
    """The matrices of (possibly traced) ``poles``: ``known``'s while ``poles`` equal
    the poles they belong to, else the closed form (:func:`observer_arrays`); the
    derivative in the poles is the closed form's either way.

    For a tuning that sets the poles to traced values (:mod:`pvfc.analysis.tunable`):
    at the scenario's poles its run is the untuned run bit for bit, elsewhere the
    matrices are those of the poles it set, never ones left over. Computed once per
    parameter set, outside the loop's period: the closed form inside the period made
    XLA fuse the period differently (the corridor preset then moved by 1 ulp at its
    6th sample and by 1.8e-10 of a variable's scale over 50 s; reading the matrices
    as parameters gives f345e7a's arrays bit for bit).

    Parameters
    ----------
    poles : (2,) array
        The observer's poles (1/s); may be traced.
    period : float
        The sampling period (s).
    known : ObserverMatrices
        Matrices of known poles (:func:`expm_matrices`).

    Returns
    -------
    ObserverMatrices
    """
    poles = jnp.asarray(poles, dtype=float)
    closed = observer_arrays(poles, period)
    same = jnp.all(poles == known.poles)
    # ``known``'s value, the closed form's derivative: c − stop_gradient(c) is 0 exactly
    arrays = tuple(
        jnp.where(same, e + (c - jax.lax.stop_gradient(c)), c)
        for e, c in zip(known.arrays, closed, strict=True)
    )
    return ObserverMatrices(poles, arrays)


def observer_init(poles: Array, n: int, phi0, phi_dot0) -> ObserverState:
    """Every robot's observer starting exact at the true ``φ(0)``, ``φ̇(0)``:
    ``z(0) = w(0) − L φ(0)`` with ``φ̈(0) = 0``.

    Parameters
    ----------
    poles : (2,) array
        The observer's poles (1/s); may be traced.
    n : int
        Number of robots ``N``.
    phi0 : float or scalar array
        ``φ(0)`` (rad).
    phi_dot0 : float or scalar array
        ``φ̇(0)`` (rad/s).

    Returns
    -------
    ObserverState
    """
    w0 = jnp.stack([jnp.asarray(phi_dot0, dtype=float), jnp.zeros(())])
    z0 = jnp.tile(w0 - gains(poles) * phi0, (n, 1))
    return ObserverState(z0, jnp.full(n, phi0), jnp.array(False))


def observer_update(arrays: tuple, st: ObserverState, phi_m) -> tuple[ObserverState, jax.Array]:
    """One sample of every robot's observer: ``(state, ŵ (N, 2) = (φ̂̇, φ̂̈))``.

    ``z_k = Φ z_{k−1} + Γ0 φ_{k−1} + Γ1 (φ_k − φ_{k−1})`` (first-order hold, module
    docstring), ``ŵ_k = z_k + L φ_k``.

    Parameters
    ----------
    arrays : tuple
        ``(L, Φ, Γ0, Γ1)`` from :func:`observer_arrays`.
    st : ObserverState
        State after the previous sample.
    phi_m : (N,) array
        Each robot's measured ``φ_k`` (rad).

    Returns
    -------
    state : ObserverState
        State after this sample.
    w_hat : (N, 2) array
        Estimates ``(φ̂̇, φ̂̈)`` (rad/s, rad/s²).
    """
    Lg, Phi, G0, G1 = arrays
    z = mv(Phi, st.z) + G0 * st.phi_prev[:, None] + G1 * (phi_m - st.phi_prev)[:, None]
    z = jnp.where(st.started, z, st.z)
    return ObserverState(z, phi_m, jnp.array(True)), z + Lg * phi_m[:, None]
