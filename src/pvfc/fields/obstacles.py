"""Obstacles that modulate any field so that the object's centre stays clear.

The construction is the modulation-matrix method of Khansari-Zadeh & Billard (2012,
"A dynamical system approach to realtime obstacle avoidance", Auton. Robots 32),
with a compactly supported weight so that the field is unchanged away from the
obstacles. Each obstacle is a superquadric

    Γ(x) = ((u/a)^{2p} + (v/b)^{2p})^{1/(2p)},     (u, v) = R(α)ᵀ (x − c),

(``p = 1`` an ellipse or circle, large ``p`` a box with rounded corners), homogeneous
of degree 1, ``Γ = 1`` on the boundary. Its clearance is the radial distance to the
boundary, ``d(x) = |x − c| (1 − 1/Γ(x))`` (exact for circles), its outward normal
``n = ∇Γ/|∇Γ|`` and tangent ``t = E n``. With the weight ``w(d)`` — 1 on and inside the
boundary, 0 beyond the influence margin ``δ``, the quintic smoothstep between (C²) —
the modulation is

    M(x) = (1 − w) n nᵀ + (1 + k_t w) t tᵀ,       V_mod = M_K ⋯ M_1 V.

On the boundary the normal component vanishes (``V_mod·n = 0``), so the boundary is
invariant: streamlines from outside never enter. Inside the margin an approaching
streamline obeys ``ḋ = (1 − w(d)) V·n``, and ``1 − w ~ 10 (d/δ)³`` near the boundary,
so ``d`` cannot reach 0 in finite time. ``k_t`` (default 1, as in the paper) speeds the
tangential motion up to ``(1 + k_t)`` times near the boundary, so that the flow
slides round the obstacle instead of stalling; the energy check must cover that speed.
The product of the obstacles' matrices is exact where their margins do not overlap
(keep the inflated obstacles ``2δ`` apart); ``check_field`` verifies the clearance and
the smoothness of the composition. ``inflate`` grows the semi-axes so that the object's
centre keeps that distance (e.g. the robots' footprint) from the real obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import FieldBase, VelocityField
from pvfc.linalg import perp, vdot
from pvfc.runtime import ensure_x64

Array = jax.Array


class Superquadric:
    """A superquadric obstacle ``Γ(x) ≤ 1`` (see the module docstring).

    Parameters
    ----------
    center : (2,) sequence
        ``c`` (m).
    semi_axes : (2,) sequence
        ``(a, b) > 0`` (m), before inflation.
    angle : float
        ``α`` (rad), rotation of the obstacle frame.
    exponent : int
        ``p >= 1``: 1 an ellipse, 4–10 a box with rounded corners.
    inflate : float
        Added to both semi-axes (m), ``>= 0``.
    """

    def __init__(
        self,
        center: Sequence[float],
        semi_axes: Sequence[float],
        angle: float = 0.0,
        exponent: int = 1,
        inflate: float = 0.0,
    ):
        center = tuple(float(c) for c in center)
        a, b = (float(s) for s in semi_axes)
        if len(center) != 2:
            raise ValueError(f"obstacle center must have 2 components, got {center!r}")
        if not (a > 0 and b > 0):
            raise ValueError(f"obstacle semi_axes must be > 0 m, got {(a, b)!r}")
        if int(exponent) != exponent or exponent < 1:
            raise ValueError(f"obstacle exponent must be an integer >= 1, got {exponent!r}")
        if not inflate >= 0:
            raise ValueError(f"obstacle inflate must be >= 0 m, got {inflate!r}")
        ensure_x64()  # its arrays below in float64 without a prior pvfc.configure()
        self.center = center
        self.semi_axes = (a, b)
        self.angle = float(angle)
        self.exponent = int(exponent)
        self.inflate = float(inflate)
        self._axes = jnp.array([a + inflate, b + inflate])
        self._R = jnp.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def gamma(self, x: Array, inflated: bool = True) -> Array:
        """``Γ(x)`` (1 on the boundary, degree-1 homogeneous about the centre).

        Parameters
        ----------
        x : (2,) array
            Position (m).
        inflated : bool
            Use the inflated semi-axes ``(a, b) + inflate`` (default) or the real ones.

        Returns
        -------
        scalar array
            ``Γ(x)`` (dimensionless): < 1 inside, 1 on the boundary, > 1 outside.
        """
        axes = self._axes if inflated else jnp.asarray(self.semi_axes)
        q = (self._R.T @ (jnp.asarray(x) - jnp.asarray(self.center))) / axes
        two_p = 2 * self.exponent
        # the floor keeps Γ's derivative finite at the centre (deep inside, unused)
        return (jnp.sum(q**two_p) + 1e-30) ** (1.0 / two_p)

    def clearance(self, x: Array, inflated: bool = True) -> Array:
        """Radial distance ``|x − c| (1 − 1/Γ)`` to the boundary (m; < 0 inside).

        Parameters
        ----------
        x : (2,) array
            Position (m).
        inflated : bool
            Distance to the inflated boundary (default) or to the real one.

        Returns
        -------
        scalar array
            ``d(x)`` (m), negative inside.
        """
        p = jnp.asarray(x) - jnp.asarray(self.center)
        r = jnp.sqrt(vdot(p, p) + 1e-30)
        return r * (1.0 - 1.0 / self.gamma(x, inflated))

    def normal(self, x: Array) -> Array:
        """Outward unit normal ``∇Γ/|∇Γ|``.

        Parameters
        ----------
        x : (2,) array
            Position (m), not the centre.

        Returns
        -------
        (2,) array
            The unit normal ``n`` (dimensionless), of the inflated ``Γ``.
        """
        g = jax.grad(self.gamma)(jnp.asarray(x))
        return g / jnp.sqrt(vdot(g, g) + 1e-30)

    def boundary(self, n: int = 64, inflated: bool = True) -> np.ndarray:
        """``n`` points of the boundary (for checks and plots), (n, 2).

        Parameters
        ----------
        n : int
            Number of points, evenly spaced in angle about the centre.
        inflated : bool
            The inflated boundary (default) or the real one.

        Returns
        -------
        (n, 2) ndarray
            Boundary points (m), world frame, counter-clockwise.
        """
        s = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        d = np.stack([np.cos(s), np.sin(s)], axis=1)
        c = np.asarray(self.center)
        w = c + d @ np.asarray(self._R).T  # rays from the centre, world frame
        # Γ is homogeneous of degree 1: the boundary point on each ray is c + (w − c)/Γ(w)
        g = np.asarray(jax.vmap(lambda x: self.gamma(x, inflated))(jnp.asarray(w)))
        return c + (w - c) / g[:, None]


def circle_obstacle(center: Sequence[float], radius: float, inflate: float = 0.0) -> Superquadric:
    """A round obstacle of ``radius`` (m) about ``center``.

    Parameters
    ----------
    center : (2,) sequence
        Centre ``c`` (m).
    radius : float
        Radius (m), ``> 0``.
    inflate : float
        Added to the radius (m), ``>= 0``.

    Returns
    -------
    Superquadric
        With ``p = 1`` and equal semi-axes.
    """
    return Superquadric(center, (radius, radius), 0.0, 1, inflate)


def box_obstacle(
    center: Sequence[float],
    half_sizes: Sequence[float],
    angle: float = 0.0,
    exponent: int = 6,
    inflate: float = 0.0,
) -> Superquadric:
    """A box of ``half_sizes`` (m) as a superquadric of ``exponent`` (rounded corners).

    Parameters
    ----------
    center : (2,) sequence
        Centre ``c`` (m).
    half_sizes : (2,) sequence
        Half widths ``(a, b) > 0`` (m) along the box's own axes.
    angle : float
        Rotation ``α`` of the box (rad).
    exponent : int
        Superquadric exponent ``p >= 1`` (6 by default: nearly square corners).
    inflate : float
        Added to both half widths (m), ``>= 0``.

    Returns
    -------
    Superquadric
    """
    return Superquadric(center, half_sizes, angle, exponent, inflate)


def _smoothstep(z: Array) -> Array:
    """Quintic smoothstep on [0, 1]: C² at both ends."""
    z = jnp.clip(z, 0.0, 1.0)
    return z**3 * (10.0 - 15.0 * z + 6.0 * z**2)


class ObstacleField(FieldBase):
    """``V_mod = M_K ⋯ M_1 V``: any field modulated round obstacles (module docstring).

    Parameters
    ----------
    base
        The field to modulate (its ``contour_distance``, ``center`` and ``bounds`` are
        passed through).
    obstacles
        The :class:`Superquadric` obstacles.
    margin
        Influence margin ``δ > 0`` (m) beyond each (inflated) boundary.
    tangent_gain
        ``k_t >= 0``: tangential speed-up ``1 + k_t w`` near the boundary.
    """

    def __init__(
        self,
        base: VelocityField,
        obstacles: Sequence[Superquadric],
        margin: float = 0.3,
        tangent_gain: float = 1.0,
    ):
        if not margin > 0:
            raise ValueError(f"obstacle margin must be > 0 m, got {margin!r}")
        if not tangent_gain >= 0:
            raise ValueError(f"tangent_gain must be >= 0, got {tangent_gain!r}")
        self.base = base
        self.obstacles = list(obstacles)
        self.margin = float(margin)
        self.tangent_gain = float(tangent_gain)
        if hasattr(base, "center"):
            self.center = base.center

    def modulation(self, x: Array, ob: Superquadric) -> Array:
        """One obstacle's ``M(x)``.

        Parameters
        ----------
        x : (2,) array
            Position (m).
        ob : Superquadric
            The obstacle.

        Returns
        -------
        (2, 2) array
            ``M(x) = (1 − w) n nᵀ + (1 + k_t w) t tᵀ`` (dimensionless); the identity beyond
            the margin ``δ``.
        """
        w = 1.0 - _smoothstep(ob.clearance(x) / self.margin)
        n = ob.normal(x)
        t = perp(n)
        return (1.0 - w) * jnp.outer(n, n) + (1.0 + self.tangent_gain * w) * jnp.outer(t, t)

    def __call__(self, x: Array) -> Array:
        # on a self-paced path x = (x_o, s) and V = (V(x_o, s), ω): the obstacles bend
        # the object's velocity only, the pseudo-time's rate passes through
        x = jnp.asarray(x)
        V = self.base(x)
        p, v = x[:2], V[:2]
        for ob in self.obstacles:
            v = self.modulation(p, ob) @ v
        return v if V.shape[0] == 2 else jnp.concatenate([v, V[2:]])

    def clearance(self, x: Array, inflated: bool = False) -> Array:
        """Smallest distance to an obstacle's boundary (m; real, uninflated, by default).

        Parameters
        ----------
        x : (2,) array
            Position (m).
        inflated : bool
            Distances to the inflated boundaries instead of the real ones.

        Returns
        -------
        scalar array
            The minimum over the obstacles of :meth:`Superquadric.clearance` (m).
        """
        p = jnp.asarray(x)[:2]  # on (x_o, s) too: the obstacles are in the plane
        return jnp.min(jnp.stack([ob.clearance(p, inflated) for ob in self.obstacles]))

    def inside(self, x: Array) -> Array:
        """Whether ``x`` is inside an inflated obstacle (where the field is not used).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        bool scalar array
            ``True`` where some ``Γ(x) < 1`` (inflated).
        """
        p = jnp.asarray(x)[:2]  # on (x_o, s) too: the obstacles are in the plane
        return jnp.any(jnp.stack([ob.gamma(p) < 1.0 for ob in self.obstacles]))

    def contour_distance(self, x: Array) -> Array:
        """The base field's contour distance (m).

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        scalar array
            ``base.contour_distance(x)`` (m).
        """
        return self.base.contour_distance(x)

    def tangent(self, x: Array) -> Array:
        """The unit direction of the modulated field.

        Parameters
        ----------
        x : (2,) array
            Position of the object's centre ``x_o`` (m).

        Returns
        -------
        (2,) array
            ``V_mod / |V_mod|`` (dimensionless).
        """
        V = self(x)
        return V / jnp.sqrt(vdot(V, V) + 1e-30)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The base field's box (m); a circle or an ellipse (``docs/fields.md``: bases of
        the obstacles too), which have no box of their own, give the square about their
        centre of half-side their radius or largest semi-axis."""
        if hasattr(self.base, "bounds"):
            return self.base.bounds()
        c = np.asarray(self.base.center, dtype=float)
        r = float(getattr(self.base, "radius", 0.0) or max(self.base.semi_axes))
        return c - r, c + r
