"""External wrenches on the object: pushes, walls, posts, holds (contact models).

Each disturbance is a plain frozen dataclass (built from the scenario by
:mod:`pvfc.scenarios.build`) with a pure ``wrench(t, xo, nu, env)``: the object's
position ``xo`` (2,) and twist ``nu`` (3,) at any instant, and the environment state
``env = (anchor_x, anchor_y, latched, t_k)`` updated at every control period by
:meth:`Environment.step`: ``t_k`` is the period's start, and switches (a hold, a
rectangular push) change only at period boundaries, so the integrator never steps over
a discontinuity; ``latched`` becomes 1 at the first period at or after a hold's start
with ``point=None``, when the anchor is set to the object's position. Wrenches are
``(F_x, F_y, T)`` at the centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.parts import Wrench

Array = jax.Array


def _spring_contact(depth, vel_n, k, c):
    """Pushes along the normal when ``depth > 0``; a damper that never pulls."""
    f = jnp.maximum(k * depth - c * vel_n, 0.0)
    return jnp.where(depth > 0.0, f, 0.0)


@dataclass(frozen=True)
class Push:
    """A force pulse on the object's centre (N), half-sine or rectangular in time."""

    start: float = 20.0
    duration: float = 0.5
    force: tuple[float, float] = (0.0, -5.0)
    torque: float = 0.0
    shape: str = "half_sine"

    @property
    def end(self) -> float:
        return self.start + self.duration

    def wrench(self, t, xo, nu, env):
        F = jnp.asarray([self.force[0], self.force[1], self.torque])
        if self.shape == "half_sine":  # continuous: may switch inside a period
            x = (t - self.start) / self.duration
            return jnp.where((x >= 0.0) & (x < 1.0), jnp.sin(jnp.pi * x), 0.0) * F
        tk = env[3]
        on = (tk >= self.start - 1e-12) & (tk < self.start + self.duration - 1e-12)
        return jnp.where(on, 1.0, 0.0) * F


@dataclass(frozen=True)
class Wall:
    """A spring–damper half-plane: ``normal`` points out of the wall into free space
    through ``point``; it pushes the object's centre back (never pulls)."""

    point: tuple[float, float] = (0.0, 0.9)
    normal: tuple[float, float] = (0.0, -1.0)
    stiffness: float = 2.0e4
    damping: float = 200.0
    end = None

    def wrench(self, t, xo, nu, env):
        n = np.asarray(self.normal, float)
        n = jnp.asarray(n / np.linalg.norm(n))
        depth = -(xo - jnp.asarray(self.point)) @ n
        f = _spring_contact(depth, nu[:2] @ n, self.stiffness, self.damping)
        return jnp.concatenate([f * n, jnp.zeros(1)])


@dataclass(frozen=True)
class Post:
    """A round post of ``radius`` about ``center`` that blocks the object's centre."""

    center: tuple[float, float] = (0.0, 1.0)
    radius: float = 0.1
    stiffness: float = 2.0e4
    damping: float = 200.0
    end = None

    def wrench(self, t, xo, nu, env):
        r = xo - jnp.asarray(self.center)
        dist = jnp.sqrt(r @ r + 1e-18)
        n = r / dist
        f = _spring_contact(self.radius - dist, nu[:2] @ n, self.stiffness, self.damping)
        return jnp.concatenate([f * n, jnp.zeros(1)])


@dataclass(frozen=True)
class Hold:
    """The object pinned by a spring–damper for ``duration`` seconds, as when a person
    stops it: to ``point``, or (``point=None``) where it is at ``start``."""

    start: float = 20.0
    duration: float = 3.0
    point: tuple[float, float] | None = None
    stiffness: float = 2.0e4
    damping: float = 200.0

    @property
    def end(self) -> float:
        return self.start + self.duration

    def wrench(self, t, xo, nu, env):
        anchor = env[:2] if self.point is None else jnp.asarray(self.point)
        tk = env[3]
        on = (tk >= self.start - 1e-12) & (tk < self.start + self.duration - 1e-12)
        f = -self.stiffness * (xo - anchor) - self.damping * nu[:2]
        return jnp.where(on, 1.0, 0.0) * jnp.concatenate([f, jnp.zeros(1)])


class Environment:
    """The disturbances acting on the object, as one part of the loop.

    Parameters
    ----------
    parts
        :class:`Push`, :class:`Wall`, :class:`Post`, :class:`Hold` (any number; at most
        one hold with ``point=None``).
    """

    def __init__(self, parts: Sequence = ()):
        self.parts = tuple(parts)
        latch = [d for d in self.parts if isinstance(d, Hold) and d.point is None]
        if len(latch) > 1:
            raise ValueError(
                "disturbances: at most one hold may anchor where the object is (point: null)"
            )
        self._latch_start = latch[0].start if latch else None

    def __bool__(self) -> bool:
        return bool(self.parts)

    def init(self) -> Array:
        return jnp.zeros(4)

    def step(self, env: Array, t, xo) -> Array:
        """The state at the start of the period beginning at ``t`` (object at ``xo``)."""
        env = env.at[3].set(t)
        if self._latch_start is None:
            return env
        now = (t >= self._latch_start - 1e-12) & (env[2] == 0.0)
        return jnp.where(now, jnp.concatenate([xo, jnp.ones(1), env[3:]]), env)

    def wrench_fn(self, t, xo, nu, env) -> Array:
        """The sum of every part's wrench."""
        out = self.parts[0].wrench(t, xo, nu, env)
        for p in self.parts[1:]:
            out = out + p.wrench(t, xo, nu, env)
        return out

    def wrench(self, env: Array) -> Wrench | None:
        """The :class:`~pvfc.parts.Wrench` handed to the plant (``None``: no parts)."""
        return Wrench(self.wrench_fn, env) if self.parts else None

    def end(self) -> float | None:
        """When the last push or hold ends (walls and posts never end)."""
        ends = [d.end for d in self.parts if d.end is not None]
        return max(ends) if ends else None
