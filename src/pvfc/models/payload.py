"""The carried rigid object (paper §3.2, eqs. 15–18; MODEL.md §4)."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import E2, rot
from pvfc.params import is_concrete, pytree_dataclass, require

Array = jax.Array


@pytree_dataclass
class Payload:
    """A planar rigid body carried by ``N >= 2`` robots through passive joints.

    Attributes
    ----------
    mass : kg, > 0
    inertia : yaw inertia about the centre of mass (kg m²), > 0
    attachments : (N, 2) joint points ``a_i`` in the object frame (m), distinct
    """

    mass: float
    inertia: float
    attachments: Array

    def __post_init__(self):
        require(self, "mass", 0.0, owner="payload")
        require(self, "inertia", 0.0, owner="payload")
        a = self.attachments
        if is_concrete(a) or isinstance(a, list | tuple):
            arr = np.asarray(a, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise ValueError(f"payload.attachments must have shape (N, 2), got {arr.shape}")
            if arr.shape[0] < 2:
                raise ValueError(
                    f"payload.attachments: at least 2 robots are needed, got {arr.shape[0]}"
                )
            diff = np.linalg.norm(arr[:, None, :] - arr[None, :, :], axis=-1)
            np.fill_diagonal(diff, np.inf)
            if diff.min() < 1e-9:
                i, j = np.unravel_index(np.argmin(diff), diff.shape)
                raise ValueError(
                    f"payload.attachments {i} and {j} coincide at {tuple(arr[i])}: "
                    "attachment points must be distinct"
                )

    @property
    def n_robots(self) -> int:
        """Number of robots ``N`` (attachment points)."""
        return int(np.shape(self.attachments)[0])


def rod(half_length: float = 0.4, mass: float = 2.0, inertia: float | None = None) -> Payload:
    """A rod of length ``2l``: ``a_1 = (−l, 0)``, ``a_2 = (l, 0)``, ``I_o = m (2l)²/12``.

    Parameters
    ----------
    half_length : float
        ``l > 0`` (m): the joints sit at the rod's ends.
    mass : float
        ``m > 0`` (kg).
    inertia : float, optional
        ``I_o`` about the centre (kg m²); default that of a uniform thin rod.

    Returns
    -------
    Payload
        Two attachment points (paper §3.2).
    """
    if not half_length > 0:
        raise ValueError(f"payload.half_length must be > 0 m, got {half_length!r}")
    if not mass > 0:
        raise ValueError(f"payload.mass must be > 0 kg, got {mass!r}")
    if inertia is None:
        inertia = mass * (2.0 * half_length) ** 2 / 12.0
    return Payload(
        mass=float(mass),
        inertia=float(inertia),
        attachments=np.array([[-half_length, 0.0], [half_length, 0.0]]),
    )


def rigid_body(mass: float, inertia: float, attachments: Sequence[Sequence[float]]) -> Payload:
    """A general planar rigid body with ``N`` attachment points in its frame.

    Parameters
    ----------
    mass : float
        ``m > 0`` (kg).
    inertia : float
        Yaw inertia ``I_o`` about the centre of mass (kg m²), > 0.
    attachments : (N, 2) sequence
        Joint points ``a_i`` in the object frame, relative to the centre of mass (m),
        ``N >= 2`` and distinct.

    Returns
    -------
    Payload
    """
    return Payload(
        mass=float(mass), inertia=float(inertia), attachments=np.asarray(attachments, float)
    )


def regular_polygon(n: int, radius: float, mass: float, inertia: float | None = None) -> Payload:
    """A plate with ``n`` attachment points on a circle (a triangle for ``n = 3``).

    Default inertia: a uniform disc of the given radius, ``m r²/2``.

    Parameters
    ----------
    n : int
        Number of attachment points (robots), >= 2; point ``k`` at angle
        ``π + 2πk/n`` in the object frame.
    radius : float
        Radius of the circle through the points (m).
    mass : float
        ``m > 0`` (kg).
    inertia : float, optional
        ``I_o`` (kg m²); default ``m r²/2``.

    Returns
    -------
    Payload
    """
    if n < 2:
        raise ValueError(f"payload.n must be >= 2, got {n}")
    ang = 2 * np.pi * np.arange(n) / n + np.pi
    pts = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    if inertia is None:
        inertia = 0.5 * mass * radius**2
    return rigid_body(mass, inertia, pts)


def grasp_matrix(payload: Payload, phi: Array) -> Array:
    """``W = [S_1ᵀ … S_Nᵀ]`` (3 × 2N), ``S_i = [I₂ | E R(φ) a_i]``: forces → wrench.

    Parameters
    ----------
    payload : Payload
        The object (attachments ``a_i``).
    phi : scalar array
        The object's angle ``φ`` (rad, CCW).

    Returns
    -------
    (3, 2N) array
        ``W λ = (Σ λ_i, Σ (E R(φ) a_i)·λ_i)``: the net force (N) and torque (N m) on the
        object from the stacked joint forces ``λ`` (MODEL.md §4–5).
    """
    a = jnp.asarray(payload.attachments)
    r = (E2 @ rot(phi) @ a.T).T  # (N, 2): E R a_i
    N = a.shape[0]
    top = jnp.tile(jnp.eye(2), (1, N))
    bottom = r.reshape(1, 2 * N)
    return jnp.concatenate([top, bottom], axis=0)
