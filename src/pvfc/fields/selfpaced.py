"""Self-paced paths for the carried object: a field on ``(x_o, s)`` with a pseudo-time.

A time-invariant field ``V(x)`` cannot describe a path that crosses itself (two
velocities at the crossing). Self-pacing (paper §2.1, Li & Horowitz; MODEL.md §1 "Self-
pacing") adds the pseudo-time ``s`` as a coordinate of the virtual system, with its own
inertia, and asks for the velocity::

    V(x, s) = ω q_d'(s) + K (q_d(s) − x) / sqrt(1 + |q_d(s) − x|²/ℓ²)      (2 components)
    V_s     = ω                                                              (1 component)

on the augmented coordinates ``z = (x, s)``. The lifted path ``(q_d(s), s)`` never
crosses itself and the augmented field ``V̄(z) = (V(x, s), ω)`` is time-invariant, so
PVFC applies to the augmented system unchanged (paper eqs. (4)–(6): ``H_a`` obeys the
passivity identity and ``(ẋ, ṡ) → β (V, ω)``). On the path (``x = q_d(s)``) and at the
nominal pace (``β = 1``), ``ṡ = ω`` and ``ẋ = ω q_d'(s)``; the error ``e = x − q_d(s)``
then obeys ``ė = −β K e/sqrt(1 + |e|²/ℓ²)`` exactly. The attraction is the core's
``K (q_d − x)`` (:class:`pvfc.core.SelfPacedField`) saturated at the speed ``K ℓ``, so
that ``sup |V| ≤ ω sup|q_d'| + K ℓ`` over any region and ``Ē`` can exceed it (MODEL.md
§1: ``V_F`` must stay real).

The task's part, :class:`pvfc.fields.reference.PacedReference`, gives each robot its own
copy of ``(s, ṡ)`` in its controller's state; docs/fields.md, "Self-paced paths".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import FieldBase
from pvfc.linalg import sin

Array = jax.Array

#: polyline points of the traceable contour distance (chord error ≤ (L/K)² κ/8)
DISTANCE_SAMPLES = 4096
#: samples of the curve for the metrics' batch distance, and nearest samples tried
DENSE_SAMPLES = 1 << 16
NEIGHBOURS = 4


class SelfPacedPathField(FieldBase):
    """The augmented field ``V̄(x, s) = (V(x, s), ω)`` of a closed path ``q_d(s)``.

    Called on ``z = (x, s)`` of shape ``(3,)`` (m, m, rad) it returns ``(3,)``: the
    object's desired velocity (m/s) and the pseudo-time's desired rate ``ω`` (rad/s);
    its Jacobian (3 × 3) is by forward-mode AD (:class:`~pvfc.fields.base.FieldBase`).

    Parameters
    ----------
    curve : callable
        JAX-traceable ``s -> q_d(s)`` of shape ``(2,)`` (m), ``2π``-periodic, regular
        (``q_d' ≠ 0``); it may cross itself.
    rate : float
        ``ω > 0`` (rad/s): the pseudo-time's nominal rate (a lap takes ``2π/ω``).
    gain : float
        ``K > 0`` (1/s): attraction of ``x`` to the path point ``q_d(s)``.
    length : float
        ``ℓ > 0`` (m): the attraction saturates at the speed ``K ℓ``.
    s0 : float
        The pseudo-time at ``t = 0`` (rad), the same for every robot (static knowledge).
    center : (2,) sequence
        A reference point (m): the orientation reference's centre (e.g. the crossing).
    """

    def __init__(
        self,
        curve: Callable[[Array], Array],
        rate: float,
        gain: float = 1.0,
        length: float = 0.3,
        s0: float = 0.0,
        center: Sequence[float] = (0.0, 0.0),
    ):
        if not callable(curve):
            raise TypeError("curve must be a callable s -> q_d(s)")
        for name, v, unit in (("rate", rate, "rad/s"), ("gain", gain, "1/s"),
                              ("length", length, "m")):  # fmt: skip
            if not v > 0:
                raise ValueError(f"{name} must be > 0 {unit}, got {v!r}")
        self.curve = curve
        self.rate = float(rate)
        self.gain = float(gain)
        self.length = float(length)
        self.s0 = float(s0)
        self.center = tuple(float(c) for c in center)
        u = np.linspace(0.0, 2.0 * np.pi, DISTANCE_SAMPLES + 1)
        # dense samples of the curve, evaluated once (NumPy): the metrics' distance and
        # the plots use these, not the controller's q_d(s)
        self._poly = np.asarray(jax.jit(jax.vmap(curve))(jnp.asarray(u)))
        d = np.asarray(jax.jit(jax.vmap(jax.jacfwd(curve)))(jnp.asarray(u)))
        speed = np.linalg.norm(d, axis=1)
        if not speed.min() > 0:
            raise ValueError("curve must be regular (q_d'(s) ≠ 0 everywhere)")
        self.max_path_speed = float(speed.max())  # sup |q_d'| (m/rad)
        self.perimeter = float(np.sum(np.linalg.norm(np.diff(self._poly, axis=0), axis=1)))
        self._dense = self._tree = None  # built on the first batch distance

    def __call__(self, z: Array) -> Array:
        z = jnp.asarray(z)
        v = self.velocity(z[:2], z[2])
        return jnp.concatenate([v, jnp.full((1,), self.rate, dtype=v.dtype)])

    def velocity(self, x: Array, s: Array) -> Array:
        """The object's desired velocity ``V(x, s)`` (the first two components).

        Parameters
        ----------
        x : (2,) array
            Object centre ``x_o`` (m).
        s : scalar array
            Pseudo-time (rad).

        Returns
        -------
        (2,) array
            ``ω q_d'(s) + K e/sqrt(1 + |e|²/ℓ²)``, ``e = q_d(s) − x`` (m/s).
        """
        s = jnp.asarray(s, dtype=jnp.float64)
        qd, dqd = jax.jvp(self.curve, (s,), (jnp.ones_like(s),))
        e = qd - jnp.asarray(x)
        att = self.gain * e / jnp.sqrt(1.0 + (e @ e) / self.length**2)
        return self.rate * dqd + att

    def tracking_error(self, x: Array, s: Array) -> Array:
        """``|x − q_d(s)|`` (m): the distance from the pseudo-time's path point.

        Parameters
        ----------
        x : (2,) array
            Object centre (m).
        s : scalar array
            Pseudo-time (rad).

        Returns
        -------
        scalar array
            Euclidean distance (m).
        """
        return jnp.linalg.norm(jnp.asarray(x) - self.curve(jnp.asarray(s, dtype=jnp.float64)))

    def project(self, x: Array, s: Array, steps: int = 3) -> Array:
        """The path parameter of ``x``'s projection near ``s``: ``s* = argmin |x − q_d(σ)|``
        for ``σ`` near ``s``, by ``steps`` Newton steps from ``s``.

        Each step is Newton's on ``f(σ) = ½|x − q_d(σ)|²``,
        ``σ ← σ + eᵀ q_d' / max(|q_d'|² − eᵀ q_d'', ½|q_d'|²)`` with ``e = x − q_d(σ)``:
        quadratic near the path (``|e|`` below the radius of curvature, where ``f'' > 0``),
        and a step of the Gauss–Newton kind, bounded by ``2|e|/|q_d'|``, where ``f''`` is
        small or negative. It stays on ``s``'s branch at the crossing (where two ``σ``
        are equally near): the pseudo-time selects the branch, as it does for ``V``.

        Parameters
        ----------
        x : (2,) array
            A position (m), e.g. one robot's estimate of the object's centre.
        s : scalar array
            The starting parameter (rad), e.g. that robot's pseudo-time.
        steps : int
            Newton steps (static).

        Returns
        -------
        scalar array
            ``s*`` (rad), on the same lap as ``s`` (not wrapped).
        """
        sigma = jnp.asarray(s, dtype=jnp.float64)
        x = jnp.asarray(x)

        def tangent(u):
            return jax.jvp(self.curve, (u,), (jnp.ones_like(u),))

        for _ in range(steps):
            (q, dq), (_, ddq) = jax.jvp(tangent, (sigma,), (jnp.ones_like(sigma),))
            e = x - q
            g = dq @ dq
            sigma = sigma + (e @ dq) / jnp.maximum(g - e @ ddq, 0.5 * g)
        return sigma

    def tangent_angle(self, s: Array) -> Array:
        """The path's direction ``atan2(q_d'(s))`` (rad), a function of the pseudo-time.

        Parameters
        ----------
        s : scalar array
            Pseudo-time (rad).

        Returns
        -------
        scalar array
            The tangent's angle (rad, in ``(−π, π]``; its derivatives in ``s`` are smooth).
        """
        s = jnp.asarray(s, dtype=jnp.float64)
        d = jax.jvp(self.curve, (s,), (jnp.ones_like(s),))[1]
        return jnp.arctan2(d[1], d[0])

    def speed_bound(self) -> float:
        """``ω sup|q_d'| + K ℓ`` (m/s): a bound of ``|V(x, s)|`` everywhere."""
        return self.rate * self.max_path_speed + self.gain * self.length

    def contour_distance(self, x: Array) -> Array:
        """Distance from the path curve (m, unsigned: a crossing curve has no sides).

        Computed by projection on the polyline of :data:`DISTANCE_SAMPLES` segments
        (chord error ``≤ (L/K)² κ_max/8``, 3e-6 m for the preset), not from the
        pseudo-time: a measure of where the object is, independent of what the
        controllers believe. :meth:`contour_distances` is the metrics' finer batch form.

        Parameters
        ----------
        x : (2,) array
            Object centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``min_k dist(x, segment k)`` (m).
        """
        a = jnp.asarray(self._poly[:-1])
        d = jnp.asarray(np.diff(self._poly, axis=0))
        w = jnp.asarray(x)[None] - a
        t = jnp.clip(jnp.sum(w * d, axis=1) / jnp.sum(d * d, axis=1), 0.0, 1.0)
        r = w - t[:, None] * d
        return jnp.sqrt(jnp.min(jnp.sum(r * r, axis=1)))

    def contour_distances(self, points) -> np.ndarray:
        """:meth:`contour_distance` of many points at once (NumPy, for the metrics).

        The curve is sampled densely (:data:`DENSE_SAMPLES` points, spacing ``δ = L/K``,
        chord error ``≤ δ² κ_max/8``, below 1e-7 m for the preset); for each point its
        :data:`NEIGHBOURS` nearest samples (a k-d tree) are found and the point is
        projected on both segments adjacent to each: the distance to the polyline.

        Parameters
        ----------
        points : (K, 2) array_like
            Positions of the object's centre (m).

        Returns
        -------
        (K,) ndarray
            Distances from the curve (m).
        """
        from scipy.spatial import cKDTree

        if self._dense is None:
            u = np.linspace(0.0, 2.0 * np.pi, DENSE_SAMPLES, endpoint=False)
            self._dense = np.asarray(jax.jit(jax.vmap(self.curve))(jnp.asarray(u)))
            self._tree = cKDTree(self._dense)
        P = self._dense
        K = len(P)
        x = np.asarray(points, dtype=float).reshape(-1, 2)
        _, idx = self._tree.query(x, k=NEIGHBOURS)
        best = np.full(len(x), np.inf)
        for i in (idx % K).T:
            for j0, j1 in ((i - 1) % K, i), (i, (i + 1) % K):
                a, d = P[j0], P[j1] - P[j0]
                w = x - a
                t = np.clip(np.sum(w * d, 1) / np.sum(d * d, 1), 0.0, 1.0)
                r = w - t[:, None] * d
                best = np.minimum(best, np.sum(r * r, 1))
        return np.sqrt(best)

    def polyline(self, n: int = 400) -> np.ndarray:
        """``n`` points of the closed curve (m), for plots.

        Parameters
        ----------
        n : int
            Number of points (the first is repeated at the end).

        Returns
        -------
        (n, 2) ndarray
        """
        u = np.linspace(0.0, 2.0 * np.pi, n)
        return np.asarray(jax.jit(jax.vmap(self.curve))(jnp.asarray(u)))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The curve's bounding box ``(low, high)`` (m)."""
        return self._poly.min(axis=0), self._poly.max(axis=0)


def gerono(center=(0.0, 0.0), semi_axes=(1.2, 0.6), angle: float = 0.0):
    """The figure eight (lemniscate of Gerono) ``q_d(s) = c + R(α) (a sin s, b sin 2s)``.

    It crosses itself at ``c`` (``s = 0`` and ``π``), with half-width ``a`` and
    half-height ``b``; at the lobes' tips (``s = ±π/2``) the radius of curvature is
    ``4b²/a``, along the diagonals through the crossing the curve is straight.

    Parameters
    ----------
    center : (2,) sequence
        The crossing point ``c`` (m).
    semi_axes : (2,) sequence
        ``(a, b)`` (m), > 0.
    angle : float
        Rotation ``α`` (rad).

    Returns
    -------
    callable
        ``s -> q_d(s)`` of shape ``(2,)``, ``2π``-periodic.
    """
    c = np.asarray(center, dtype=float)
    a, b = (float(v) for v in semi_axes)
    if not (a > 0 and b > 0):
        raise ValueError(f"semi_axes must be > 0 m, got {tuple(semi_axes)!r}")
    ca, sa = float(np.cos(angle)), float(np.sin(angle))

    def curve(s):
        u, v = a * sin(s), b * sin(2.0 * s)
        return jnp.stack([c[0] + ca * u - sa * v, c[1] + sa * u + ca * v])

    return curve


def figure_eight_field(
    center=(0.0, 0.0), semi_axes=(1.2, 0.6), angle: float = 0.0, speed: float = 0.2,
    gain: float = 1.0, length: float = 0.3, s0: float = 0.0,
) -> SelfPacedPathField:  # fmt: skip
    """The self-paced figure eight: :func:`gerono` at the mean speed ``speed``.

    Parameters
    ----------
    center, semi_axes, angle
        As for :func:`gerono` (m, m, rad).
    speed : float
        ``v̄ > 0`` (m/s): the mean speed along the path at the nominal pace; the rate is
        ``ω = 2π v̄ / L`` with ``L`` the perimeter, so a lap takes ``L / v̄``.
    gain, length, s0
        As for :class:`SelfPacedPathField` (1/s, m, rad).

    Returns
    -------
    SelfPacedPathField
    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0 m/s, got {speed!r}")
    curve = gerono(center, semi_axes, angle)
    probe = SelfPacedPathField(curve, 1.0, gain, length, s0, center)
    rate = 2.0 * np.pi * float(speed) / probe.perimeter
    return SelfPacedPathField(curve, rate, gain, length, s0, center)
