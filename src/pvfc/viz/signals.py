"""Per-sample signals a display derives from a result: the errors whose root mean
squares are the run's metrics (:func:`pvfc.sim.metrics.compute_metrics`), drawn by the
HTML report (:mod:`pvfc.viz.report`) and written by the MCAP export
(:mod:`pvfc.io.ros2_mcap`)."""

from __future__ import annotations

import numpy as np

__all__ = ["contour_error", "orientation_error"]


def orientation_error(result) -> np.ndarray:
    """``φ_d − φ`` wrapped to ``(−π, π]`` per sample, as the metrics define it
    (:func:`pvfc.sim.metrics.compute_metrics`, ``orientation_error_rms``).

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    (K,) ndarray
        Orientation error (rad).
    """
    d = result.data
    return np.angle(np.exp(1j * (d["phi_desired"] - d["object_phi"])))


def contour_error(result) -> np.ndarray:
    """The object centre's signed distance from the field's contour per sample (the
    metrics' ``contour_error_rms`` before the root mean square).

    Parameters
    ----------
    result : Result
        The run (its scenario's field is rebuilt).

    Returns
    -------
    (K,) ndarray
        Contour error (m).
    """
    # start-up time: the fields are JAX programs (~2 s to import), which a report or
    # an export needs only here
    import jax
    import jax.numpy as jnp

    from pvfc.scenarios.build import build_field  # start-up time: JAX, as above

    field = build_field(result.scenario)
    xo = np.stack([result.data["object_x"], result.data["object_y"]], axis=1)
    if hasattr(field, "contour_distances"):
        return np.asarray(field.contour_distances(xo), dtype=float)
    return np.asarray(jax.vmap(field.contour_distance)(jnp.asarray(xo)), dtype=float)
