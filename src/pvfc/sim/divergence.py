"""Divergence detection as a small part of the loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pvfc.parts import Truth

Array = jax.Array

#: why a run was stopped (``Health.why``)
REASONS = {0: "", 1: "non-finite state", 2: "runaway speed", 3: "runaway joint force"}


class Health(NamedTuple):
    """``alive``; ``k_dead``: the first period found diverged (or −1); ``why`` (REASONS).

    Attributes
    ----------
    alive : () bool array
        No period has diverged yet.
    k_dead : () int array
        Index of the first control period found diverged, or −1.
    why : () int array
        Its reason, a key of :data:`REASONS` (0 while alive).
    """

    alive: Array
    k_dead: Array
    why: Array


@dataclass(frozen=True)
class Divergence:
    """Records the first control period whose state is non-finite or runs away.

    The state is not frozen: NaNs propagate harmlessly and every sample after the first
    bad one is discarded; the run stops at the end of the chunk (the loop's driver).

    Parameters
    ----------
    runaway_speed
        Largest ``|ν|`` component (m/s, rad/s) before the run counts as diverged.
    runaway_force
        Largest ``|λ|`` component (N).
    """

    runaway_speed: float = 20.0
    runaway_force: float = 1e5

    def init(self) -> Health:
        """Alive, no diverged period.

        Returns
        -------
        Health
        """
        return Health(jnp.array(True), jnp.array(-1), jnp.array(0))

    def step(self, h: Health, k, states, truth: Truth) -> Health:
        """The health after period ``k`` given every part's new state and the new truth.

        Parameters
        ----------
        h : Health
            The health before period ``k``.
        k : int array
            The control period's index.
        states : pytree
            Every part's new state (checked for non-finite leaves).
        truth : Truth
            The plant's true signals after the period (``object_twist`` against
            ``runaway_speed``, ``joint_force`` against ``runaway_force``).

        Returns
        -------
        Health
            Records the first bad period and its reason; later ones do not overwrite.
        """
        # NaN and ±inf survive a sum
        finite = jnp.isfinite(sum(jnp.sum(x) for x in jax.tree.leaves(states)))
        fast = jnp.max(jnp.abs(truth.object_twist)) > self.runaway_speed
        strong = jnp.max(jnp.abs(truth.joint_force)) > self.runaway_force
        bad = (~finite) | fast | strong
        why = jnp.where(~finite, 1, jnp.where(fast, 2, 3))
        newly = h.alive & bad
        return Health(
            alive=h.alive & ~bad,
            k_dead=jnp.where(newly, k, h.k_dead),
            why=jnp.where(newly, why, h.why),
        )
