"""Numerical checks of a velocity field over a region (MODEL.md §2).

``check_field`` samples a grid and verifies, in this order:

* finiteness of ``V`` and ``∂V/∂x``;
* smoothness: between neighbouring grid points ``x`` and ``x + Δ`` a smooth field
  obeys ``V(x + Δ) − V(x) = ½ (J(x) + J(x + Δ)) Δ + O(|Δ|³)``; a pair whose residual
  exceeds ``jump_tol · sup|V|`` is refined (three times into 64 sub-steps, where a
  smooth field's residual shrinks ~64³-fold per level and a jump's does not) and, if it
  persists down to 1/64³ of the grid step, the check fails naming where ``V`` jumps;
* the Jacobian against central differences;
* the speed (``max_speed``) and the energy margin ``Ē / (½ c sup|V|²)`` (MODEL.md §1:
  ``Ē`` must exceed ``½ c sup|V|²`` over the region);
* for a field with obstacles (``field.obstacles``, :class:`ObstacleField`): grid points
  inside an obstacle are left out, and on every obstacle's boundary the field must
  not point inward (``V·n >= −inflow_tol``): the condition for no penetration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import VelocityField, as_field, in_blocks
from pvfc.runtime import ensure_x64


@dataclass(frozen=True)
class FieldReport:
    """What ``check_field`` measured over the sample points.

    Attributes
    ----------
    n_points : grid points checked (outside obstacles)
    finite : whether ``V`` and ``∂V/∂x`` are finite there
    max_speed : ``sup |V|`` (m/s)
    max_jacobian_error : the worst relative error against central differences
    worst_point : where it occurs
    max_jump : the largest residual of ``ΔV − J̄ Δx`` after refinement, relative to
        ``sup|V|`` (0 for a smooth field, up to ~1e-3 when under-resolved)
    jump_at : where it occurs (the refined sub-step's midpoint)
    energy_margin : ``Ē / (½ c sup|V|²)`` when ``energy`` is given
    boundary_inflow : the largest inward normal speed on obstacle boundaries (m/s;
        <= 0 means none), when the field has obstacles
    """

    n_points: int
    finite: bool
    max_speed: float
    max_jacobian_error: float
    worst_point: tuple[float, ...]
    max_jump: float = 0.0
    jump_at: tuple[float, ...] | None = None
    energy_margin: float | None = None
    boundary_inflow: float | None = None


def _fmt(x) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in x) + ")"


def check_field(
    field: VelocityField,
    region: Sequence[tuple[float, float]],
    n: int = 15,
    step: float = 1e-6,
    rtol: float = 1e-5,
    max_speed: float | None = None,
    *,
    jump_tol: float = 0.05,
    energy: float | None = None,
    mass: float = 1.0,
    inflow_tol: float = 1e-9,
) -> FieldReport:
    """Check finiteness, smoothness, the Jacobian, speed, energy margin and clearance.

    Parameters
    ----------
    field
        The field (or a plain function ``x -> V(x)``).
    region
        One ``(low, high)`` pair per coordinate; a grid of ``n`` points per axis is
        sampled (at most 4096 points in all).
    n
        Grid points per axis.
    step
        Central-difference step.
    rtol
        Allowed error of ``field.jacobian`` against central differences, relative to
        ``max(1, |J|)``.
    max_speed
        If given, ``|V|`` above it fails the check.
    jump_tol
        Allowed residual of ``ΔV − J̄ Δx`` between neighbours after refinement,
        relative to ``sup|V|`` (module docstring).
    energy
        ``Ē`` (J): if given, ``Ē <= ½ mass sup|V|²`` fails the check.
    mass
        ``c`` (kg) of the energy margin.
    inflow_tol
        Allowed inward normal speed on obstacle boundaries (m/s).

    Returns
    -------
    FieldReport
        What was measured (every check passed).

    Raises
    ------
    ValueError
        Naming the failed check, the offending point and the values.
    """
    ensure_x64()  # float64 without a prior pvfc.configure()
    field = as_field(field)
    region = [(float(lo), float(hi)) for lo, hi in region]
    for k, (lo, hi) in enumerate(region):
        if not hi > lo:
            raise ValueError(f"region[{k}] must have low < high, got ({lo}, {hi})")
    dim = len(region)
    n = max(2, min(n, round(4096 ** (1.0 / dim))))
    axes = [np.linspace(lo, hi, n) for lo, hi in region]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    pts = grid.reshape(-1, dim)
    pts_j = jnp.asarray(pts)

    obstacles = getattr(field, "obstacles", None) or []
    if obstacles and hasattr(field, "inside"):
        keep = ~np.asarray(jax.jit(jax.vmap(field.inside))(pts_j))  # one compilation, not one a step
    else:
        keep = np.ones(len(pts), bool)

    # compiled once per call, for the grid's point count: the refinement of the jump
    # check and the obstacles' boundaries evaluate at that shape too (in_blocks), so the
    # field and its Jacobian compile once each (an obstacle field's Jacobian: ~4.6 s)
    values_grid = jax.jit(jax.vmap(field))
    jacobians_grid = jax.jit(jax.vmap(field.jacobian))
    V = np.asarray(values_grid(pts_j))
    J = np.asarray(jacobians_grid(pts_j))

    def values(x):
        return in_blocks(values_grid, x, len(pts))

    def jacobians(x):
        return in_blocks(jacobians_grid, x, len(pts))

    # central differences through the same compiled function (one compilation); the
    # shifted points in NumPy: each eager JAX operation is a compilation of its own
    # (~5 ms), and IEEE addition and multiplication round alike in both
    J_fd = np.stack(
        [(values(pts + step * e) - values(pts - step * e)) / (2.0 * step) for e in np.eye(dim)],
        axis=-1,
    )
    bad = keep & (~np.isfinite(V).all(-1) | ~np.isfinite(J).all((-1, -2)))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"field is not finite at x = {_fmt(pts[i])}: V = {_fmt(V[i])}")
    speed = np.where(keep, np.linalg.norm(V, axis=-1), 0.0)
    vscale = max(float(speed.max()), 1e-12)

    shape = grid.shape[:-1]
    max_jump, jump_at = _jumps(
        values, jacobians, grid, V.reshape(*shape, dim), J.reshape(*shape, dim, dim), keep.reshape(shape),
        vscale, jump_tol,
    )  # fmt: skip
    if max_jump > jump_tol:
        raise ValueError(
            f"field jumps at x ≈ {_fmt(jump_at)}: |ΔV − J̄ Δx| = {max_jump:.3g} sup|V| between "
            f"neighbouring points (> jump_tol = {jump_tol:g}); a discontinuous field (e.g. a "
            "switched composition) makes ∂V/∂x unbounded"
        )

    err = np.abs(J - J_fd).max(axis=(-1, -2)) / np.maximum(1.0, np.abs(J).max(axis=(-1, -2)))
    err = np.where(keep, err, 0.0)
    worst = int(np.argmax(err))
    inflow = None
    if obstacles and dim == 2:
        inflow = -np.inf
        for k, ob in enumerate(obstacles):
            b = np.asarray(ob.boundary(65))
            normal = np.asarray(jax.jit(jax.vmap(ob.normal))(jnp.asarray(b)))
            vn = np.einsum("ki,ki->k", values(b), normal)
            if -vn.min() > inflow:
                inflow = float(-vn.min())
            if -vn.min() > inflow_tol:
                i = int(np.argmin(vn))
                raise ValueError(
                    f"obstacle {k}: the field enters it at x = {_fmt(b[i])} "
                    f"(inward normal speed {-vn[i]:.3g} m/s > {inflow_tol:g})"
                )
    margin = None
    if energy is not None:
        need = 0.5 * mass * float(speed.max()) ** 2
        margin = float(energy / need) if need > 0 else float("inf")
    report = FieldReport(
        n_points=int(keep.sum()),
        finite=True,
        max_speed=float(speed.max()),
        max_jacobian_error=float(err[worst]),
        worst_point=tuple(float(v) for v in pts[worst]),
        max_jump=float(max_jump),
        jump_at=jump_at,
        energy_margin=margin,
        boundary_inflow=inflow,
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
    if margin is not None and not margin > 1.0:
        raise ValueError(
            f"energy Ē = {energy:.4g} J does not exceed ½ c sup|V|² = {need:.4g} J "
            f"(c = {mass:g} kg, sup|V| = {report.max_speed:.4g} m/s): V_F is not real"
        )
    return report


def _jumps(values, jacobians, grid, V, J, keep, vscale, tol, refine=64, n_refine=8, levels=3):
    """The largest refined residual of ``ΔV − J̄ Δx`` (relative to ``vscale``) and where."""
    dim = grid.shape[-1]
    cand = []  # (coarse residual, a, b)
    for k in range(dim):
        sl_a = [slice(None)] * dim
        sl_b = [slice(None)] * dim
        sl_a[k] = slice(None, -1)
        sl_b[k] = slice(1, None)
        a, b = tuple(sl_a), tuple(sl_b)
        dx = grid[b] - grid[a]
        pred = 0.5 * np.einsum("...ij,...j->...i", J[a] + J[b], dx)
        res = np.linalg.norm(V[b] - V[a] - pred, axis=-1) / vscale
        res = np.where(keep[a] & keep[b], res, 0.0)
        xa, xb = grid[a].reshape(-1, dim), grid[b].reshape(-1, dim)
        flat = res.reshape(-1)
        for i in np.nonzero(flat > tol)[0]:
            cand.append((float(flat[i]), xa[i], xb[i]))
    if not cand:
        return 0.0, None
    cand.sort(key=lambda c: -c[0])
    worst, at = 0.0, None
    # the sub-steps in NumPy, the field through its compiled functions: eager JAX
    # operations would each be compiled (~5 ms apiece, most of this check's time)
    s = np.linspace(0.0, 1.0, refine + 1)
    for _, xa, xb in cand[:n_refine]:
        # zoom into the worst sub-step `levels` times (64⁻¹ each): a steep but smooth
        # feature (a level set's critical point) is resolved on the way and its residual
        # vanishes; a jump keeps its size at every level
        for _level in range(levels):
            xs = np.asarray(xa)[None] + s[:, None] * np.asarray(xb - xa)[None]
            Vs, Js = values(xs), jacobians(xs)
            dx = xs[1:] - xs[:-1]
            pred = 0.5 * np.einsum("kij,kj->ki", Js[1:] + Js[:-1], dx)
            res = np.linalg.norm(Vs[1:] - Vs[:-1] - pred, axis=-1) / vscale
            i = int(np.argmax(res))
            xa, xb = xs[i], xs[i + 1]
            if res[i] < tol:
                break
        if res[i] > worst:
            worst = float(res[i])
            at = tuple(float(v) for v in 0.5 * (xa + xb))
    return worst, at
