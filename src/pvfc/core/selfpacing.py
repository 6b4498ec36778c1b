"""Self-pacing: a suspended field with a periodic pseudo-time (paper §2.1; MODEL.md §1)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from pvfc.core.system import MechanicalSystem
from pvfc.fields.base import FieldBase, as_float64
from pvfc.runtime import ensure_x64

Array = jax.Array


class SelfPacedField(FieldBase):
    """Field on ``(q, s)``: ``V(q, s) = (q_d'(s) + K (q_d(s) − q), 1)``.

    A time-invariant field cannot encode a path that crosses itself (two velocities at
    one point). Adding the pseudo-time ``s`` as a coordinate with its own inertia lifts
    the path to ``(q_d(s), s)``, which never crosses itself; under PVFC ``ṡ → β``.

    Parameters
    ----------
    path
        JAX-traceable ``s -> q_d(s)``, typically ``2π``-periodic.
    gain
        ``K > 0`` (1/s): attraction of ``q`` to the path point ``q_d(s)``.
    """

    def __init__(self, path: Callable[[Array], Array], gain: float = 2.0):
        if not callable(path):
            raise TypeError("path must be a callable s -> q_d(s)")
        if not gain > 0:
            raise ValueError(f"gain must be > 0 1/s, got {gain!r}")
        self.path = path
        self.gain = float(gain)

    def __call__(self, x: Array) -> Array:
        q, s = x[:-1], x[-1]
        qd, dqd = jax.jvp(self.path, (s,), (jnp.ones_like(s),))
        return jnp.concatenate([dqd + self.gain * (qd - q), jnp.ones((1,))])

    def path_error(self, x: Array) -> Array:
        """``|q − q_d(s)|``.

        Parameters
        ----------
        x : (n + 1,) array
            ``(q, s)``: configuration and pseudo-time (rad).

        Returns
        -------
        scalar array
            Euclidean distance from ``q`` to the path point ``q_d(s)``.
        """
        x = as_float64(x)
        return jnp.linalg.norm(x[:-1] - self.path(x[-1]))


def self_paced(
    system: MechanicalSystem,
    path: Callable[[Array], Array],
    gain: float = 2.0,
    pacing_inertia: float = 1.0,
) -> tuple[MechanicalSystem, SelfPacedField]:
    """Augment ``system`` with the pseudo-time coordinate ``s`` of inertia ``m_s``.

    Returns the system on ``(q, s)`` with ``M_s(q, s) = diag(M(q), m_s)`` and the
    self-paced field; hand both to :class:`pvfc.core.PVFC`.

    Parameters
    ----------
    system : MechanicalSystem
        The plant on ``q`` (n coordinates).
    path : callable
        JAX-traceable ``s -> q_d(s)`` of shape ``(n,)``, typically ``2π``-periodic.
    gain : float
        ``K > 0`` (1/s): attraction of ``q`` to the path point.
    pacing_inertia : float
        ``m_s > 0``, the inertia of the pseudo-time coordinate.

    Returns
    -------
    system : MechanicalSystem
        The augmented system on ``(q, s)``.
    field : SelfPacedField
        ``V(q, s) = (q_d'(s) + K (q_d(s) − q), 1)``.
    """
    if not pacing_inertia > 0:
        raise ValueError(f"pacing_inertia must be > 0, got {pacing_inertia!r}")

    def mass(x):
        M = system.mass_matrix(x[:-1])
        n = M.shape[0]
        out = jnp.zeros((n + 1, n + 1)).at[:n, :n].set(M)
        return out.at[n, n].set(pacing_inertia)

    return MechanicalSystem(mass), SelfPacedField(path, gain)


def figure_eight(scale: float = 1.0) -> Callable[[Array], Array]:
    """Lemniscate of Gerono ``q_d(s) = scale (sin s, sin s cos s)``: crosses itself at 0.

    Parameters
    ----------
    scale : float
        Half-width of the figure eight (units of ``q``).

    Returns
    -------
    callable
        ``s -> q_d(s)`` of shape ``(2,)``, ``2π``-periodic, in float64 (a float32 ``s``
        is promoted).
    """
    ensure_x64()

    def path(s):
        s = as_float64(s)
        return scale * jnp.stack([jnp.sin(s), jnp.sin(s) * jnp.cos(s)])

    return path
