"""Odometry calibration: the wheel radius from a measured straight run, the track from
UMBmark (Borenstein & Feng 1996, "Measurement and correction of systematic odometry
errors in mobile robots", IEEE T-RA 12(6), eqs. 5–8 and 12–17).

The dead reckoning of MODEL.md §6 (:func:`pvfc.sensors.dead_reckoning`) has two
systematic errors: the scale of the wheel radius ``r_w`` and the half track ``b``
(type A, the turns' error) and unequal wheel radii ``E_d = r_R/r_L`` (type B, the
straight legs' curvature). UMBmark's squares, driven clockwise and counter-clockwise by
the robot's own odometry, separate them: the centres of gravity ``x_cw``, ``x_ccw`` of
the return positions (``x`` ahead of the start heading) give

    α = (x_cw + x_ccw)/(−4L),   β = (x_cw − x_ccw)/(−4L)            (type A, type B)
    R = (L/2)/sin(β/2),   E_d = (R + b)/(R − b),   E_b = (π/2)/(π/2 − α)

with the square's side ``L`` and the half track ``b`` (the paper's ``b`` is the whole
track). A turn of the odometry's ``π/2`` is a true turn of ``π/2 (r_w/r̂_w)(b̂/b)``, so
UMBmark measures ``b/r_w`` and the straight run its scale ``r_w``: ``r_w = r̂_w D/D̂``,
``b = E_b b̂ r_w/r̂_w``. :class:`~pvfc.models.robot.RobotParams` has one wheel radius:
``E_d`` is reported (its deviation from 1 is the unequal wheels' error) and the mean
radius is what the model takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

__all__ = ["Calibration", "drive", "umbmark"]


@dataclass(frozen=True)
class Calibration:
    """Calibrated odometry of one robot.

    Attributes
    ----------
    r_w, b : float
        Wheel radius and half track (m).
    E_d : float
        Wheel-diameter ratio ``r_R/r_L`` (type B); 1 for equal wheels.
    E_b : float
        Track correction of the UMBmark runs' odometry, ``b/b̂`` at ``r̂_w``'s scale.
    alpha, beta : float
        UMBmark's type A and type B angles (rad).
    return_error : float
        The larger centre-of-gravity distance of the return positions before the
        correction (m), UMBmark's ``E_max,syst``.
    r_w_stderr, b_stderr : float
        Standard errors from the tape's (``tape_std``): ``σ_r = r_w σ/(D sqrt(runs))``; ``b``'s from
        the fit's Jacobian (the centres of gravity of ``runs`` runs) and ``b σ_r/r_w``
        (UMBmark measures ``b/r_w``).
    """

    r_w: float
    b: float
    E_d: float
    E_b: float
    alpha: float
    beta: float
    return_error: float
    r_w_stderr: float = 0.0
    b_stderr: float = 0.0


def _arc(pose, ds, dth):
    """The pose after an arc of length ``ds`` turning by ``dth`` (exact, x ahead)."""
    x, y, th = pose
    if abs(dth) < 1e-15:
        return np.array([x + ds * np.cos(th), y + ds * np.sin(th), th])
    k = ds / dth
    return np.array(
        [x + k * (np.sin(th + dth) - np.sin(th)), y - k * (np.cos(th + dth) - np.cos(th)), th + dth]
    )


def drive(wheels, odometry, path: str, length: float, counts_per_rev: int) -> np.ndarray:
    """Where a robot ends when its odometry drives a straight line or a UMBmark square.

    The odometry ``(r̂_w, b̂)`` turns the wheels by whole encoder counts for each leg
    (``L/r̂_w``) and each on-the-spot turn (``±(π/2) b̂/r̂_w``); the true wheels
    ``(r_R, r_L, b)`` move the robot along exact arcs: ``Δs = (r_R Δϕ_R + r_L Δϕ_L)/2``,
    ``Δθ = (r_R Δϕ_R − r_L Δϕ_L)/(2b)`` (MODEL.md §3).

    Parameters
    ----------
    wheels : (float, float, float)
        True right and left wheel radii and half track (m).
    odometry : (float, float)
        The odometry's wheel radius and half track (m).
    path : str
        ``"straight"``, ``"cw"`` or ``"ccw"``.
    length : float
        The line's length or the square's side by odometry (m).
    counts_per_rev : int
        Encoder resolution (the commanded angles are whole counts).

    Returns
    -------
    (2,) ndarray
        End position in the start frame: ``x`` ahead of the start heading, ``y`` to its
        left (m).
    """
    rR, rL, b = wheels
    r0, b0 = odometry
    q = 2.0 * np.pi / counts_per_rev
    leg = np.round(length / r0 / q) * q
    pose = _arc(np.zeros(3), 0.5 * leg * (rR + rL), 0.5 * leg * (rR - rL) / b)
    if path == "straight":
        return pose[:2]
    turn = np.round(0.5 * np.pi * b0 / r0 / q) * q * (1.0 if path == "ccw" else -1.0)
    for corner in range(4):
        if corner:
            pose = _arc(pose, 0.5 * leg * (rR + rL), 0.5 * leg * (rR - rL) / b)
        pose = _arc(pose, 0.5 * turn * (rR - rL), 0.5 * turn * (rR + rL) / b)
    return pose[:2]


def umbmark(record: dict, side: float, straight: float) -> Calibration:
    """Calibrate ``r_w`` and ``b`` from a straight run and UMBmark's squares.

    Parameters
    ----------
    record : dict
        :func:`pvfc.identify.runs.odometry_records`' form: ``straight`` (m, measured),
        ``cw`` and ``ccw`` ``(runs, 2)`` return positions in the start frame (m),
        ``r_w`` and ``b`` of the odometry that drove them, ``tape_std`` (m) and
        ``counts_per_rev``.
    side : float
        The square's side ``L`` (m).
    straight : float
        The straight run's length by odometry ``D̂`` (m).

    Returns
    -------
    Calibration
        UMBmark's closed form (first order in ``α``, ``β``), refined by least squares
        of the measured return positions against :func:`drive`'s exact arcs (the closed
        form leaves a bias of order ``α²``: 0.1 % of ``b`` for 1 % errors).
    """
    r0, b0 = float(record["r_w"]), float(record["b"])
    cw = np.asarray(record["cw"]).mean(axis=0)
    ccw = np.asarray(record["ccw"]).mean(axis=0)
    alpha = (cw[0] + ccw[0]) / (-4.0 * side)
    beta = (cw[0] - ccw[0]) / (-4.0 * side)
    if abs(beta) > 1e-12:
        R = (side / 2.0) / np.sin(beta / 2.0)
        E_d = (R + b0) / (R - b0)
    else:
        E_d = 1.0
    E_b = (np.pi / 2.0) / (np.pi / 2.0 - alpha)
    r_w = r0 * float(record["straight"]) / straight
    cpr = int(record.get("counts_per_rev", 4096))

    def residual(x):
        b, ed = x
        w = (2.0 * r_w * ed / (1.0 + ed), 2.0 * r_w / (1.0 + ed), b)
        ends = [drive(w, (r0, b0), k, side, cpr) for k in ("cw", "ccw")]
        return np.concatenate([ends[0] - cw, ends[1] - ccw]) / side

    fit = least_squares(residual, [E_b * b0 * r_w / r0, E_d], x_scale=[b0, 1.0], xtol=1e-14)
    sigma = float(record.get("tape_std", 0.0))
    runs = np.asarray(record["cw"]).shape[0]
    cov = (sigma / (np.sqrt(runs) * side)) ** 2 * np.linalg.inv(fit.jac.T @ fit.jac)
    r_se = r_w * sigma / (np.sqrt(runs) * float(record["straight"]))
    return Calibration(
        r_w_stderr=float(r_se),
        b_stderr=float(np.hypot(np.sqrt(cov[0, 0]), fit.x[0] * r_se / r_w)),
        r_w=r_w,
        b=float(fit.x[0]),
        E_d=float(fit.x[1]),
        E_b=float(E_b),
        alpha=float(alpha),
        beta=float(beta),
        return_error=float(max(np.hypot(*cw), np.hypot(*ccw))),
    )
