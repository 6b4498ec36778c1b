"""Numerical checks of a velocity field over a region (MODEL.md §2)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import VelocityField, as_field


@dataclass(frozen=True)
class FieldReport:
    """What ``check_field`` measured over the sample points.

    Attributes
    ----------
    n_points : int
        Number of grid points sampled.
    finite : bool
        Whether ``V`` and ``∂V/∂x`` are finite at every point.
    max_speed : float
        Largest ``|V|`` over the points (m/s for a position field).
    max_jacobian_error : float
        Largest error of ``field.jacobian`` against central differences, relative to
        ``max(1, |J|)`` (max-norm).
    worst_point : tuple of float
        The point where that error is largest.
    """

    n_points: int
    finite: bool
    max_speed: float
    max_jacobian_error: float
    worst_point: tuple[float, ...]


def check_field(
    field: VelocityField,
    region: Sequence[tuple[float, float]],
    n: int = 15,
    step: float = 1e-6,
    rtol: float = 1e-5,
    max_speed: float | None = None,
) -> FieldReport:
    """Check finiteness, speed and the Jacobian against central differences.

    Parameters
    ----------
    field
        The field (or a plain function ``x -> V(x)``).
    region
        One ``(low, high)`` pair per coordinate; a grid of ``n`` points per axis is
        sampled (at most 4096 points in all).
    n
        Grid points per axis (default 15); clamped to at least 2 and to at most
        ``4096 ** (1/dim)`` for ``dim`` coordinates.
    step
        Central-difference step.
    rtol
        Allowed error of ``field.jacobian`` against central differences, relative to
        ``max(1, |J|)``.
    max_speed
        If given, ``|V|`` above it fails the check.

    Returns
    -------
    FieldReport
        What was measured (every check passed).

    Raises
    ------
    ValueError
        Naming the failed check, the offending point and the values.
    """
    field = as_field(field)
    region = [(float(lo), float(hi)) for lo, hi in region]
    for k, (lo, hi) in enumerate(region):
        if not hi > lo:
            raise ValueError(f"region[{k}] must have low < high, got ({lo}, {hi})")
    dim = len(region)
    n = max(2, min(n, round(4096 ** (1.0 / dim))))
    axes = [np.linspace(lo, hi, n) for lo, hi in region]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    pts_j = jnp.asarray(pts)

    V = np.asarray(jax.vmap(field)(pts_j))
    J = np.asarray(jax.vmap(field.jacobian)(pts_j))

    def fd(x):
        cols = [(field(x + step * e) - field(x - step * e)) / (2.0 * step) for e in jnp.eye(dim)]
        return jnp.stack(cols, axis=-1)

    J_fd = np.asarray(jax.vmap(fd)(pts_j))
    finite = bool(np.all(np.isfinite(V)) and np.all(np.isfinite(J)))
    if not finite:
        bad = int(np.argmax(~np.isfinite(V).all(-1) | ~np.isfinite(J).all((-1, -2))))
        raise ValueError(f"field is not finite at x = {tuple(pts[bad])}: V = {tuple(V[bad])}")
    speed = np.linalg.norm(V, axis=-1)
    err = np.abs(J - J_fd).max(axis=(-1, -2)) / np.maximum(1.0, np.abs(J).max(axis=(-1, -2)))
    worst = int(np.argmax(err))
    report = FieldReport(
        n_points=len(pts),
        finite=finite,
        max_speed=float(speed.max()),
        max_jacobian_error=float(err[worst]),
        worst_point=tuple(float(v) for v in pts[worst]),
    )
    if report.max_jacobian_error > rtol:
        raise ValueError(
            f"field Jacobian disagrees with central differences at x = {report.worst_point}: "
            f"relative error {report.max_jacobian_error:.3g} > rtol = {rtol:g}"
        )
    if max_speed is not None and report.max_speed > max_speed:
        at = tuple(float(v) for v in pts[int(np.argmax(speed))])
        raise ValueError(
            f"field speed {report.max_speed:.6g} m/s at x = {at} exceeds max_speed = {max_speed:g}"
        )
    return report
