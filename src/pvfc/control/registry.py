"""Which control law a setup uses: the engine asks here for anything but the default."""

from __future__ import annotations

import jax.numpy as jnp

from pvfc.control.baselines import tracking_control
from pvfc.control.centralized import central_control, initial_central_flywheel


def control_fn(setup):
    """``(meas, qF, t, state) -> ControlOutput`` for ``setup.controller_type``."""
    law = {"centralized": central_control, "tracking": tracking_control}.get(setup.controller_type)
    if law is None:
        raise ValueError(
            f"controller.type must be decentralized, centralized or tracking, got {setup.controller_type!r}"
        )
    center = jnp.asarray(setup.center)
    return lambda meas, qF, t, state: law(setup.field, center, setup.controller, meas, qF, t)


def initial_flywheel(setup, s0):
    if setup.controller_type == "tracking":
        return jnp.zeros(setup.plant.n)
    return initial_central_flywheel(setup.controller, s0.nu)
