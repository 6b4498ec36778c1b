"""External wrenches on the object: pushes, walls, posts, holds (contact models).

Each disturbance is a pure function of time, the plant state and the environment state
``env = (anchor_x, anchor_y, latched, t_k)``, updated at every control period:
``t_k`` is the period's start, and switches (a hold, a rectangular push) change only at
period boundaries, so the integrator never steps over a discontinuity; ``latched``
becomes 1 at the first period at or after a hold's start with ``point: null``, when the
anchor is set to the object's position. Wrenches are ``(F_x, F_y, T)`` at the centre.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pvfc.scenarios import schema as sc


def _push(d: sc.PushSpec):
    F = jnp.asarray([d.force[0], d.force[1], d.torque])

    def w(t, s, env):
        if d.shape == "half_sine":  # continuous: may switch inside a period
            x = (t - d.start) / d.duration
            return jnp.where((x >= 0.0) & (x < 1.0), jnp.sin(jnp.pi * x), 0.0) * F
        tk = env[3]
        return (
            jnp.where((tk >= d.start - 1e-12) & (tk < d.start + d.duration - 1e-12), 1.0, 0.0) * F
        )

    return w


def _spring_contact(normal, depth, vel_n, k, c):
    """Pushes along ``normal`` when ``depth > 0``; a damper that never pulls."""
    f = jnp.maximum(k * depth - c * vel_n, 0.0)
    return jnp.where(depth > 0.0, f, 0.0)


def _wall(d: sc.WallSpec):
    n = np.asarray(d.normal, float)
    n = jnp.asarray(n / np.linalg.norm(n))
    p0 = jnp.asarray(d.point)

    def w(t, s, env):
        depth = -(s.xo - p0) @ n
        f = _spring_contact(n, depth, s.nu[:2] @ n, d.stiffness, d.damping)
        return jnp.concatenate([f * n, jnp.zeros(1)])

    return w


def _post(d: sc.PostSpec):
    c0 = jnp.asarray(d.center)

    def w(t, s, env):
        r = s.xo - c0
        dist = jnp.sqrt(r @ r + 1e-18)
        n = r / dist
        f = _spring_contact(n, d.radius - dist, s.nu[:2] @ n, d.stiffness, d.damping)
        return jnp.concatenate([f * n, jnp.zeros(1)])

    return w


def _hold(d: sc.HoldSpec):
    fixed = None if d.point is None else jnp.asarray(d.point)

    def w(t, s, env):
        anchor = env[:2] if fixed is None else fixed
        tk = env[3]
        on = (tk >= d.start - 1e-12) & (tk < d.start + d.duration - 1e-12)
        f = -d.stiffness * (s.xo - anchor) - d.damping * s.nu[:2]
        return jnp.where(on, 1.0, 0.0) * jnp.concatenate([f, jnp.zeros(1)])

    return w


BUILDERS = {"push": _push, "wall": _wall, "post": _post, "hold": _hold}


def build_wrench(disturbances):
    """``(wrench(t, s, env), env_update(t, s, env))`` or ``(None, None)`` if none."""
    if not disturbances:
        return None, None
    parts = [BUILDERS[d.type](d) for d in disturbances]

    def wrench(t, s, env):
        out = parts[0](t, s, env)
        for p in parts[1:]:
            out = out + p(t, s, env)
        return out

    latch = [d for d in disturbances if d.type == "hold" and d.point is None]
    start = latch[0].start if latch else None

    def env_update(t, s, env):
        env = env.at[3].set(t)
        if start is None:
            return env
        now = (t >= start - 1e-12) & (env[2] == 0.0)
        return jnp.where(now, jnp.concatenate([s.xo, jnp.ones(1), env[3:]]), env)

    return wrench, env_update


def disturbance_end(disturbances) -> float | None:
    """When the last push or hold ends (walls and posts never end)."""
    ends = [d.start + d.duration for d in disturbances if d.type in ("push", "hold")]
    return max(ends) if ends else None
