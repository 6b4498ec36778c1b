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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from pvfc.linalg import mv

#: matrix exponentials already computed, by their argument's bytes (see :func:`_expm`)
_EXPM: dict[bytes, np.ndarray] = {}


def _expm(M: np.ndarray) -> np.ndarray:
    """``scipy.linalg.expm(M)``, computed once per process and argument (a copy each call).

    SciPy's ``expm`` wakes its OpenBLAS worker threads even for a 4 × 4 matrix, and
    they then spin for ~0.1 s of a core's time: on a 2-core machine that is the core of
    a second pvfc process's loop (two processes each running the paper preset over and
    over: each loop 1.7× slower than alone). A batch or a study builds the same
    observer again for every variant; the same argument gives the same bits."""
    M = np.ascontiguousarray(M, dtype=float)
    key = M.shape.__repr__().encode() + M.tobytes()
    if key not in _EXPM:
        if len(_EXPM) >= 256:
            _EXPM.clear()
        _EXPM[key] = scipy.linalg.expm(M)
    return _EXPM[key].copy()


@dataclass(frozen=True)
class PhiObserver:
    """Gains and discretisation of the minimal-order observer.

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
        if len(poles) != 2 or not all(p < 0 for p in poles):
            raise ValueError(f"sensors.observer.poles must be two negative numbers, got {poles}")
        if not self.period > 0:
            raise ValueError(f"observer period must be > 0 s, got {self.period!r}")
        object.__setattr__(self, "poles", poles)

    @property
    def gains(self) -> np.ndarray:
        """``L = (l1, l2)`` with ``s² + l1 s + l2 = (s − p1)(s − p2)``."""
        p1, p2 = self.poles
        return np.array([-(p1 + p2), p1 * p2])

    @property
    def F(self) -> np.ndarray:
        """``F = A22 − L A12 = [[−l1, 1], [−l2, 0]]``, the error dynamics' matrix."""
        l1, l2 = self.gains
        return np.array([[-l1, 1.0], [-l2, 0.0]])

    @property
    def Phi(self) -> np.ndarray:
        """``Φ = exp(F T_c)``, the transition matrix over one period."""
        return _expm(self.F * self.period)

    @property
    def discretisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Φ, Γ0, Γ1)`` of the first-order-hold discretisation, by one matrix
        exponential of the system augmented with the input and its slope."""
        T = self.period
        M = np.zeros((4, 4))
        M[:2, :2] = self.F
        M[:2, 2] = self.F @ self.gains
        M[2, 3] = 1.0 / T
        X = _expm(M * T)
        return X[:2, :2], X[:2, 2], X[:2, 3]

    def initial_state(self, phi0: float, phi_dot0: float = 0.0, phi_ddot0: float = 0.0):
        """``z(0) = w(0) − L φ(0)`` so that the estimate starts exact (arrays may be traced).

        Parameters
        ----------
        phi0 : float or scalar array
            ``φ(0)`` (rad).
        phi_dot0 : float or scalar array
            ``φ̇(0)`` (rad/s).
        phi_ddot0 : float or scalar array
            ``φ̈(0)`` (rad/s²).

        Returns
        -------
        (2,) array
            The observer state ``z(0)``.
        """
        w0 = jnp.stack([jnp.asarray(phi_dot0, dtype=float), jnp.asarray(phi_ddot0, dtype=float)])
        return w0 - jnp.asarray(self.gains) * phi0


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


def observer_arrays(obs: PhiObserver) -> tuple:
    """``(L, Φ, Γ0, Γ1)`` as JAX arrays (computed once, in numpy, per observer).

    Parameters
    ----------
    obs : PhiObserver
        The observer's poles and period.

    Returns
    -------
    tuple of arrays
        ``L`` (2,), ``Φ`` (2, 2), ``Γ0`` (2,), ``Γ1`` (2,): the argument ``arrays`` of
        :func:`observer_update`.
    """
    return (jnp.asarray(obs.gains), *(jnp.asarray(m) for m in obs.discretisation))


def observer_init(obs: PhiObserver, n: int, phi0, phi_dot0) -> ObserverState:
    """Every robot's observer starting exact at the true ``φ(0)``, ``φ̇(0)``.

    Parameters
    ----------
    obs : PhiObserver
        The observer.
    n : int
        Number of robots ``N``.
    phi0 : float or scalar array
        ``φ(0)`` (rad).
    phi_dot0 : float or scalar array
        ``φ̇(0)`` (rad/s); ``φ̈(0)`` is taken as 0.

    Returns
    -------
    ObserverState
    """
    z0 = jnp.tile(obs.initial_state(phi0, phi_dot0), (n, 1))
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
