"""Contour-following fields for paths and lines, and a point attractor (MODEL.md §2).

The construction is the circle's (``CircleField``): along the contour the field is the
unit tangent times ``v0``; off it, the direction turns toward the contour by the angle
``χ`` with ``tan χ = e/ℓ``, where ``e`` is the signed normal distance (positive to the
left of the direction of travel) and ``ℓ`` the convergence length::

    V(x) = v0 (t − (e/ℓ) n) / sqrt(1 + (e/ℓ)²),     n = E t,  e = (x − P(u*))·n

so ``|V| ≡ v0`` and, for a straight line, ``ė = −v0 e / sqrt(ℓ² + e²)`` (exact). The
circle's own field has ``tan χ = (r² − R²)/(2 R r) ≈ e/R`` near the circle: ``ℓ``
plays the role of ``R``.

For a curved path ``P(u)`` (a cubic spline through waypoints or samples of a
parametric curve, periodic when closed, natural and extended by its end tangents when
open) ``u*`` is the closest point: the nearest of a dense set of samples, refined by
Newton's method on ``(P(u) − x)·P'(u) = 0``. The result is smooth (C² spline, C²
closest-point map) inside the tube of points whose closest point is unique — beyond the
path's centres of curvature (the cut locus) the closest point jumps from one branch
to another, and so does ``V``; ``check_field`` finds such jumps.

The point attractor ``V = −v0 (x − g)/sqrt(|x − g|² + r²)`` has the speed profile
``v0 d/sqrt(d² + r²)``: ``v0`` far away, vanishing linearly (rate ``v0/r``) at the goal,
with ``F(d) = sqrt(d² + r²) + r ln(d/(r + sqrt(d² + r²)))`` decreasing at exactly ``v0``
along a streamline.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import FieldBase
from pvfc.linalg import perp, vdot

Array = jax.Array


def _follow(tangent: Array, e: Array, speed: float, length: float) -> Array:
    """``v0 (t − (e/ℓ) n)/sqrt(1 + (e/ℓ)²)`` for a unit tangent ``t`` (``n = E t``)."""
    z = e / length
    return speed * (tangent - z * perp(tangent)) / jnp.sqrt(1.0 + z * z)


class LineField(FieldBase):
    """Converge to the straight line through ``point`` at ``angle`` and run along it.

    Parameters
    ----------
    point : (2,) sequence
        A point of the line (m).
    angle : float
        Direction of travel (rad, CCW from the x axis).
    speed : float
        ``v0 > 0`` (m/s), the speed everywhere.
    length : float
        Convergence length ``ℓ > 0`` (m): the approach angle is ``atan(e/ℓ)``.
    """

    def __init__(
        self,
        point: Sequence[float] = (0.0, 0.0),
        angle: float = 0.0,
        speed: float = 0.2,
        length: float = 0.5,
    ):
        point = tuple(float(c) for c in point)
        if len(point) != 2:
            raise ValueError(f"point must have 2 components, got {point!r}")
        if not speed > 0:
            raise ValueError(f"speed must be > 0 m/s, got {speed!r}")
        if not length > 0:
            raise ValueError(f"length must be > 0 m, got {length!r}")
        self.point = point
        self.center = point
        self.angle = float(angle)
        self.speed = float(speed)
        self.length = float(length)
        self._t = jnp.array([np.cos(self.angle), np.sin(self.angle)])

    def __call__(self, x: Array) -> Array:
        return _follow(self._t, self.contour_distance(x), self.speed, self.length)

    def contour_distance(self, x: Array) -> Array:
        """Signed distance from the line, positive to the left of travel (m).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``e = (x − point)·E t`` (m).
        """
        return vdot(jnp.asarray(x) - jnp.asarray(self.point), perp(self._t))

    def tangent(self, x: Array) -> Array:
        """The unit direction of travel (constant).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        (2,) array
            ``t = (cos α, sin α)``, independent of ``x``.
        """
        return self._t

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """A box of ±1 m about the point (the line is unbounded)."""
        p = np.asarray(self.point)
        return p - 1.0, p + 1.0


class PointField(FieldBase):
    """Attractor to the goal ``g`` with the speed profile ``v0 d/sqrt(d² + r²)``.

    ``V(g) = 0`` and ``∂V/∂x(g) = −(v0/r) I``: the object arrives at rest.

    Parameters
    ----------
    goal : (2,) sequence
        ``g`` (m).
    speed : float
        ``v0 > 0`` (m/s), the speed far from the goal.
    radius : float
        ``r > 0`` (m): where the speed profile bends; the final approach rate is ``v0/r``.
    """

    def __init__(self, goal: Sequence[float] = (0.0, 0.0), speed: float = 0.2,
                 radius: float = 0.2):  # fmt: skip
        goal = tuple(float(c) for c in goal)
        if len(goal) != 2:
            raise ValueError(f"goal must have 2 components, got {goal!r}")
        if not speed > 0:
            raise ValueError(f"speed must be > 0 m/s, got {speed!r}")
        if not radius > 0:
            raise ValueError(f"radius must be > 0 m, got {radius!r}")
        self.goal = goal
        self.center = goal
        self.speed = float(speed)
        self.radius = float(radius)

    def __call__(self, x: Array) -> Array:
        d = jnp.asarray(x) - jnp.asarray(self.goal)
        return -self.speed * d / jnp.sqrt(vdot(d, d) + self.radius**2)

    def contour_distance(self, x: Array) -> Array:
        """Distance from the goal (m).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``|x − goal|`` (m).
        """
        d = jnp.asarray(x) - jnp.asarray(self.goal)
        return jnp.sqrt(vdot(d, d))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The goal itself (the start is added by the scenario's region)."""
        g = np.asarray(self.goal)
        return g, g


class PathField(FieldBase):
    """Converge to a path (cubic spline through points) and run along it at ``v0``.

    Parameters
    ----------
    points : (m, 2) sequence
        Waypoints, or dense samples of a parametric curve (m). For a closed path do not
        repeat the first point at the end (it is dropped if repeated).
    closed : bool
        Periodic spline (a loop) or natural spline (open, extended by its end tangents
        beyond the ends, where the field follows the straight extension).
    speed : float
        ``v0 > 0`` (m/s).
    length : float
        Convergence length ``ℓ > 0`` (m); keep it below the smallest radius of curvature.
    samples : int
        Samples per spline segment for the closest-point search (refined by Newton).
    """

    def __init__(
        self,
        points,
        closed: bool = False,
        speed: float = 0.2,
        length: float = 0.3,
        samples: int = 16,
    ):
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2:
            raise ValueError(f"points must have shape (m, 2), got {P.shape}")
        if closed and len(P) > 1 and np.allclose(P[0], P[-1]):
            P = P[:-1]
        need = 3 if closed else 2
        if len(P) < need:
            raise ValueError(f"a {'closed' if closed else 'open'} path needs >= {need} points")
        steps = np.linalg.norm(np.diff(np.vstack([P, P[:1]]) if closed else P, axis=0), axis=1)
        if np.any(steps < 1e-9):
            raise ValueError("points must not repeat consecutively")
        if not speed > 0:
            raise ValueError(f"speed must be > 0 m/s, got {speed!r}")
        if not length > 0:
            raise ValueError(f"length must be > 0 m, got {length!r}")
        self.points = P
        self.closed = bool(closed)
        self.speed = float(speed)
        self.length = float(length)
        self.center = tuple(float(v) for v in P.mean(axis=0))
        # chord-length knots: the spline parameter is close to arc length
        knots = np.concatenate([[0.0], np.cumsum(steps)])
        data = np.vstack([P, P[:1]]) if closed else P
        from scipy.interpolate import CubicSpline  # start-up time: ~0.4 s, spline paths only

        spline = CubicSpline(knots, data, bc_type="periodic" if closed else "natural")
        self._spline = spline
        self._knots = jnp.asarray(knots)
        self._coef = jnp.asarray(spline.c)  # (4, segments, 2), highest power first
        self.period = float(knots[-1])
        # dense samples for the initial guess; open paths get samples on the extensions
        u = np.linspace(0.0, self.period, max(2, samples * (len(knots) - 1)) + 1)
        if closed:
            u = u[:-1]
        else:
            ext = np.linspace(0.0, 2.0 * length + 1.0, 2 * samples + 1)[1:]
            u = np.concatenate([-ext[::-1], u, self.period + ext])
        self._u = jnp.asarray(u)
        self._samples = jax.vmap(self.curve)(self._u)

    # -- the curve -------------------------------------------------------------------
    def curve(self, u: Array) -> Array:
        """``P(u)``; periodic when closed, linearly extended beyond the ends when open.

        Parameters
        ----------
        u : scalar array
            Curve parameter (m, the spline's chord-length parameter; period ``L`` when closed).

        Returns
        -------
        (2,) array
            ``P(u)`` (m).
        """
        return self._eval(u)[0]

    def _eval(self, u: Array) -> tuple[Array, Array, Array]:
        """``(P, P', P'')`` at ``u``."""
        L = self.period
        if self.closed:
            v = jnp.mod(u, L)
        else:
            v = jnp.clip(u, 0.0, L)
        seg = jnp.clip(jnp.searchsorted(self._knots, v, side="right") - 1, 0,
                       self._coef.shape[1] - 1)  # fmt: skip
        s = v - self._knots[seg]
        a, b, c, d = (self._coef[k, seg] for k in range(4))
        P = ((a * s + b) * s + c) * s + d
        dP = (3.0 * a * s + 2.0 * b) * s + c
        ddP = 6.0 * a * s + 2.0 * b
        if not self.closed:
            # beyond the ends: P(end) + (u − end) P'(end); the natural spline has P'' = 0
            # there, so the join is C²
            over = u - v
            P = P + over * dP
            ddP = jnp.where(over == 0.0, ddP, 0.0)
        return P, dP, ddP

    def closest(self, x: Array) -> Array:
        """The parameter ``u*`` of the closest point: nearest sample, then Newton.

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``u*`` (m of parameter), differentiable in ``x`` through Newton's iterations.
        """
        x = jnp.asarray(x)
        d2 = jnp.sum((self._samples - x) ** 2, axis=1)
        # the initial guess is piecewise constant: it carries no derivative, Newton's
        # iterations carry the implicit one
        u = jax.lax.stop_gradient(self._u[jnp.argmin(d2)])
        for _ in range(4):
            P, dP, ddP = self._eval(u)
            r = P - x
            f = vdot(r, dP)
            fp = vdot(dP, dP) + vdot(r, ddP)
            # damped where the curve bends away faster than it is approached (cut locus)
            u = u - f / jnp.maximum(fp, 0.1 * vdot(dP, dP))
        return u

    def frame(self, x: Array) -> tuple[Array, Array]:
        """``(t, e)``: the unit tangent at the closest point and the signed distance.

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        t : (2,) array
            Unit tangent ``P'(u*)/|P'(u*)|``.
        e : scalar array
            Signed distance ``(x − P(u*))·E t`` (m), positive to the left of travel.
        """
        x = jnp.asarray(x)
        P, dP, _ = self._eval(self.closest(x))
        t = dP / jnp.sqrt(vdot(dP, dP))
        return t, vdot(x - P, perp(t))

    def __call__(self, x: Array) -> Array:
        t, e = self.frame(x)
        return _follow(t, e, self.speed, self.length)

    def contour_distance(self, x: Array) -> Array:
        """Signed distance from the path, positive to the left of travel (m).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``e`` of :meth:`frame` (m).
        """
        return self.frame(x)[1]

    def tangent(self, x: Array) -> Array:
        """Unit tangent of the path at the closest point.

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        (2,) array
            ``t`` of :meth:`frame`.
        """
        return self.frame(x)[0]

    def polyline(self, n: int = 400) -> np.ndarray:
        """``n`` points of the path (closed: one lap; open: end to end), for plots.

        Parameters
        ----------
        n : int
            Number of points, evenly spaced in the parameter over ``[0, L]``.

        Returns
        -------
        (n, 2) ndarray
            Points of the spline (m).
        """
        u = np.linspace(0.0, self.period, n)
        return np.asarray(self._spline(u))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box of the path's samples (m)."""
        pts = self.polyline(400)
        return pts.min(axis=0), pts.max(axis=0)
