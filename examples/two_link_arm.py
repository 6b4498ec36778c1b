"""A planar two-link arm whose end point follows a circle under PVFC.

Run: ``python examples/two_link_arm.py [OUT.png]`` (headless).
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

import pvfc  # noqa: F401  (float64)
from pvfc.core import PVFC, TaskSpaceField, simulate, two_link_arm
from pvfc.fields import CircleField
from pvfc.viz.style import new_figure, save


def main(out: str = "two_link_arm.png") -> dict:
    system, fk = two_link_arm(m1=1.0, m2=1.0, l1=1.0, l2=1.0, I1=0.1, I2=0.1)
    circle = CircleField(center=(1.0, 0.6), radius=0.5, speed=0.3)
    controller = PVFC(system, TaskSpaceField(fk, circle), energy=2.0, gamma=2.0)
    r = simulate(controller, jnp.array([0.3, 1.2]), jnp.zeros(2), duration=20.0, dt=1e-3)
    tip = np.asarray(jax.vmap(fk)(jnp.asarray(r.q)))
    drift = float(np.max(np.abs(r.energy / r.energy[0] - 1)))
    fig, (ax, ax2) = new_figure(1, 2)
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(1.0 + 0.5 * np.cos(th), 0.6 + 0.5 * np.sin(th), "k--", label="desired circle")
    ax.plot(tip[:, 0], tip[:, 1], label="end point")
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title("two-link arm under PVFC")
    ax2.plot(r.t, r.energy / r.energy[0] - 1)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("H/H(0) − 1")
    ax2.set_title(f"energy drift {drift:.1e}")
    save(fig, out)
    return {
        "energy_drift": drift,
        "final_radius_error": float(np.abs(np.linalg.norm(tip[-1] - np.array([1.0, 0.6])) - 0.5)),
    }


if __name__ == "__main__":
    print(main(*sys.argv[1:]))
