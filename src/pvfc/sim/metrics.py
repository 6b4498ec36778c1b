"""Metrics of a run (ARCHITECTURE.md: summary.json)."""

from __future__ import annotations

import numpy as np


def window_mask(time: np.ndarray, duration: float, window=None, last=None) -> np.ndarray:
    """Samples of the metrics window: ``window = (t0, t1)``, the ``last`` seconds, or
    by default the last third of the run.

    Parameters
    ----------
    time : (K,) ndarray
        Sample times (s).
    duration : float
        The run's duration (s), for the default window.
    window : (2,) sequence of float, optional
        ``(t0, t1)`` (s), inclusive; takes precedence over ``last``.
    last : float, optional
        Length of the window ending at the last sample (s); default ``duration / 3``.

    Returns
    -------
    (K,) bool ndarray
    """
    if window is not None:
        return (time >= window[0]) & (time <= window[1])
    if last is None:
        last = duration / 3.0
    return time >= time[-1] - last + 1e-12 if len(time) else np.zeros(0, bool)


def recovery_time(time, dist, t_end, tol) -> float | None:
    """Seconds after ``t_end`` until the contour error stays below ``tol`` (None: never).

    Parameters
    ----------
    time : (K,) ndarray
        Sample times (s).
    dist : (K,) ndarray
        Signed contour distance (m).
    t_end : float
        When the last disturbance ended (s).
    tol : float
        Contour error (m) below which the run counts as recovered.

    Returns
    -------
    float or None
        0 when it never leaves the band after ``t_end``; ``None`` when it is outside
        the band at the last sample, or no sample follows ``t_end``.
    """
    after = time >= t_end
    if not after.any():
        return None
    bad = after & (np.abs(dist) >= tol)
    if not bad.any():
        return 0.0
    last_bad = np.nonzero(bad)[0][-1]
    if last_bad + 1 >= len(time):
        return None
    return float(time[last_bad + 1] - t_end)


#: thresholds of :func:`run_warnings` (documented in the README's Results section)
WARN_ENERGY_EXCESS = 0.05  # virtual energy above E_i(0) + the environment's work, relative
WARN_SPEED_RATIO = 0.2  # |speed ratio − 1|
WARN_DEAD_RECKONING = 0.1  # m, dead-reckoned position error at the end
WARN_OBJECT_ESTIMATE = 0.05  # m, rms of a robot's object-centre estimate error
WARN_SATURATION = 0.01  # fraction of samples with a wheel torque at its limit
WARN_ORIENTATION = np.pi / 4  # rad, |φ − φ_d| in the metrics window: the task is lost
# "task lost" (issue 28): the task's tolerance is a fraction of the payload's reach
# ρ = max_i |a_i| (the rod's half-length, 0.4 m: 0.1 m), the scale on which the robots
# grasp and carry it; every preset's nominal run stays below a tenth of it (experiment:
# contour max 1.7e-2 m), the figure eight with the experiment's sensing passes it in 30 s
WARN_TASK_FRACTION = 0.25  # the tolerance ℓ = WARN_TASK_FRACTION ρ (m)
WARN_ORIENTATION_RMS = np.pi / 8  # rad, rms of φ − φ_d in the metrics window


def compute_metrics(
    result, reference, attachments, window=None, last=None, *, disturbance_end=None,
    recovery_tolerance: float = 0.01, torque_limit: float | None = None,
) -> dict:
    """Contour, orientation, speed, energy, internal-force, torque and contact metrics.

    Parameters
    ----------
    result
        Anything with ``time`` and ``data`` (a :class:`~pvfc.sim.result.Result`).
    reference
        The task (:class:`pvfc.parts.Reference`): its contour distances, obstacle
        clearances and nominal pace.
    attachments
        (N, 2) the payload's attachment points (the internal-force basis).
    window, last
        The metrics window (see :func:`window_mask`).
    disturbance_end
        When the last push or hold ends (recovery time), or ``None``.
    recovery_tolerance
        Contour error (m) below which the run counts as recovered.
    torque_limit
        The wheels' torque limit (N m) for the saturation time, or ``None``.
    """
    d = result.data
    t = result.time
    if len(t) == 0:
        return {}
    m = window_mask(t, float(t[-1] + (t[1] - t[0] if len(t) > 1 else 0)), window, last)
    xo = np.stack([d["object_x"], d["object_y"]], axis=1)
    dist = np.asarray(reference.contour_distances(xo))
    E = d["energy"]
    if "energy_supply" in d:  # a schedule's supply is energy given, not passivity lost
        E = E - d["energy_supply"]
    torque = np.maximum(np.abs(d["torque_right"]), np.abs(d["torque_left"]))
    return {
        **_window_metrics(d, m, t, dist, attachments),
        # None where the energy starts at zero (the tracking baseline from rest)
        "energy_drift": [
            float((b - a) / a) if a > 0 else None for a, b in zip(E[0], E[-1], strict=True)
        ],
        "max_torque": float(np.max(torque)),
        "energy_excess": _energy_excess(d, E),
        "saturation_time": _saturation_time(d, torque_limit),
        **_estimate_metrics(d, m),
        **_contact_metrics(result, t, dist, disturbance_end, recovery_tolerance),
        **_obstacle_metrics(d, reference),
        **_paced_metrics(d, m, reference.nominal_rate),
        **_task_metrics(d, m, attachments, dist),
    }


def _window_metrics(d, m, t, dist, attachments) -> dict:
    """What only the metrics window reads, computed on the window's samples only:
    contour and orientation errors, the speed ratio, the internal force, the window."""
    e_phi = np.angle(np.exp(1j * (d["phi_desired"][m] - d["object_phi"][m])))
    ratio = np.hypot(d["object_vx"][m], d["object_vy"][m]) / np.maximum(
        np.hypot(d["field_vx"][m], d["field_vy"][m]), 1e-12
    )
    nan = float("nan")

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if m.any() else nan

    def top(x):
        return float(np.max(np.abs(x))) if m.any() else nan

    return {
        "contour_error_rms": rms(dist[m]),
        "contour_error_max": top(dist[m]),
        "orientation_error_rms": rms(e_phi),
        "orientation_error_max": top(e_phi),
        "speed_ratio": float(np.mean(ratio)) if m.any() else nan,
        "internal_force_rms": rms(_internal_force(d, m, attachments)),
        "window": [float(t[m][0]), float(t[m][-1])] if m.any() else None,
    }


def _internal_force(d, m, attachments) -> np.ndarray:
    """The internal force ``λ_I`` at the window's samples: the object-frame joint forces
    ``R(φ)ᵀ f_i`` on the squeeze basis ``q_i``, ``Σ_i (R(φ)ᵀ f_i) · q_i / |q|²``
    ``= (cos φ (f_x q_x + f_y q_y) + sin φ (f_y q_x − f_x q_y))`` summed over the robots,
    over ``|q|²`` (N)."""
    # start-up time: reading a result (`pvfc validate RESULT.nc`) needs no JAX (~2 s)
    from pvfc.control.objectlevel import grasp_pinv_and_squeeze  # start-up time: JAX

    _, squeeze = grasp_pinv_and_squeeze(attachments)
    squeeze = np.asarray(squeeze)
    phi = d["object_phi"][m]
    fx, fy = d["force_x"][m], d["force_y"][m]
    qx, qy = squeeze[:, 0], squeeze[:, 1]
    return (np.cos(phi) * (fx @ qx + fy @ qy) + np.sin(phi) * (fy @ qx - fx @ qy)) / np.sum(
        squeeze**2
    )


def _paced_metrics(d, m, rate) -> dict:
    """On a self-paced path (the ``pseudo_time`` variables): the laps in the window (by
    robot 0's pseudo-time), the mean pace ``ṡ/ω`` there (``β``, MODEL.md P4) and the
    largest difference between the robots' pseudo-time copies over the run (rad)."""
    if "pseudo_time" not in d or not len(d["pseudo_time"]):
        return {}
    s, sd = d["pseudo_time"], d["pseudo_time_rate"]
    spread = float(np.max(s.max(axis=1) - s.min(axis=1)))
    # the spread as path length: the path's speed per rad of pseudo-time, |V|/ω averaged
    # over the run (a lap's length over 2π on a path of constant speed)
    per_rad = float(np.mean(np.hypot(d["field_vx"], d["field_vy"])) / rate) if rate else None
    out = {
        "pseudo_time_spread": spread,
        "pseudo_time_spread_length": None if per_rad is None else spread * per_rad,
    }
    if not m.any():
        return out
    sw = s[m, 0]
    return {
        "laps": float((sw[-1] - sw[0]) / (2.0 * np.pi)),
        "pace_ratio": float(np.mean(sd[m]) / rate) if rate else None,
        **out,
    }


def _task_metrics(d, m, attachments, dist) -> dict:
    """What :func:`run_warnings` compares: the task's tolerance
    ``ℓ = WARN_TASK_FRACTION · max_i |a_i|`` (m); the contour error's maximum over the
    window's samples after the object first came within ``ℓ`` of the path
    (``contour_error_after_reach``, m; ``None`` before it has: a run still converging
    from its start has not lost the path); with the robots' own object estimates, their
    largest disagreement in the window ``max_t max_{i,j} |x̂_o,i − x̂_o,j|`` (m)."""
    if attachments is None or not len(d["object_x"]):
        return {}
    tol = WARN_TASK_FRACTION * float(np.max(np.hypot(*np.asarray(attachments, dtype=float).T)))
    out = {"task_tolerance": tol}
    near = np.abs(dist) <= tol
    after = m & (np.cumsum(near) > 0)
    out["contour_error_after_reach"] = float(np.max(np.abs(dist[after]))) if after.any() else None
    if "wrench_x" in d and m.any():
        # a wall or a hold may keep the object off the path: then the contour is not lost
        w = np.abs(d["wrench_x"][m]) + np.abs(d["wrench_y"][m]) + np.abs(d["wrench_torque"][m])
        out["environment_in_window"] = bool(np.any(w > 0))
    if "object_x_est" in d and m.any():
        x, y = d["object_x_est"][m], d["object_y_est"][m]
        gap = np.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :])
        out["object_estimate_spread"] = float(np.max(gap))
    return out


def _obstacle_metrics(d, reference) -> dict:
    """With obstacles (the reference's clearances): the smallest distance over the whole
    run from any real (uninflated) obstacle boundary to the object's centre and to each
    robot's axle midpoint ``Q_i`` (m; negative: penetration)."""
    if not len(d["object_x"]):
        return {}
    xo = np.stack([d["object_x"], d["object_y"]], axis=1)
    object_clear = reference.obstacle_clearances(xo)
    if object_clear is None:
        return {}
    robots = [
        float(np.min(reference.obstacle_clearances(
            np.stack([d["robot_x"][:, i], d["robot_y"][:, i]], 1)
        )))
        for i in range(d["robot_x"].shape[1])
    ]  # fmt: skip
    return {"obstacle_clearance": float(np.min(object_clear)), "robot_obstacle_clearance": robots}


def _energy_excess(d, E) -> list:
    """Per robot ``max_t (E_i(t) − E_i(0) − W⁺(t)) / E_i(0)``: how far the virtual energy
    rose above its start plus the environment's positive work so far (passivity,
    MODEL.md P2, allows no more); ``None`` where ``E_i(0) = 0``."""
    W = np.maximum(np.nan_to_num(d.get("env_work", np.zeros(len(E)))), 0.0)
    out = []
    for i in range(E.shape[1]):
        e0 = E[0, i]
        if not e0 > 0:
            out.append(None)
            continue
        out.append(float(np.nanmax(E[:, i] - e0 - W) / e0))
    return out


def _saturation_time(d, limit) -> float:
    """Fraction of samples in which some wheel torque is at its limit (0 without one)."""
    if limit is None or not np.isfinite(limit) or not len(d["torque_right"]):
        return 0.0
    u = np.maximum(np.abs(d["torque_right"]), np.abs(d["torque_left"]))
    return float(np.mean(np.any(u >= limit * (1 - 1e-9), axis=1)))


def _estimate_metrics(d, m) -> dict:
    """Dead-reckoning drift at the end (m, rad) and the robots' object-estimate error."""
    if "robot_x_est" not in d or not len(d["robot_x"]):
        return {}
    dx = d["robot_x_est"][-1] - d["robot_x"][-1]
    dy = d["robot_y_est"][-1] - d["robot_y"][-1]
    dth = np.angle(np.exp(1j * (d["robot_theta_est"][-1] - d["robot_theta"][-1])))
    out = {
        "dead_reckoning_drift": [float(v) for v in np.hypot(dx, dy)],
        "heading_drift": [float(v) for v in dth],
    }
    if "object_x_est" in d:  # a controller that estimates the object (optional signal)
        ex = d["object_x_est"][m] - d["object_x"][m, None]
        ey = d["object_y_est"][m] - d["object_y"][m, None]
        rms = float(np.sqrt(np.mean(ex**2 + ey**2))) if m.any() else None
        out["object_estimate_error_rms"] = rms
    return out


def run_warnings(metrics: dict, *, passive: bool = True) -> list[str]:
    """What a run that "works" but breaks the method's promises should say.

    Parameters
    ----------
    metrics
        The run's metrics (:func:`compute_metrics`).
    passive
        Whether the controller claims passivity (not the tracking baseline).
    """
    out = []
    for i, x in enumerate(metrics.get("energy_excess") or []):
        if passive and x is not None and x > WARN_ENERGY_EXCESS:
            out.append(
                f"passivity lost: robot {i}'s virtual energy rose {x:+.1%} above its initial "
                f"value plus the environment's work (threshold {WARN_ENERGY_EXCESS:.0%})"
            )
    sr = metrics.get("speed_ratio")
    if sr is not None and np.isfinite(sr) and abs(sr - 1.0) > WARN_SPEED_RATIO:
        out.append(f"speed ratio {sr:.3f}: the object does not move at the field's speed")
    for i, x in enumerate(metrics.get("dead_reckoning_drift") or []):
        if x > WARN_DEAD_RECKONING:
            out.append(f"robot {i}'s dead-reckoned position is off by {x:.3f} m at the end")
    e = metrics.get("object_estimate_error_rms")
    if e is not None and e > WARN_OBJECT_ESTIMATE:
        out.append(f"the robots' object-centre estimates are off by {e:.3f} m rms")
    eo = metrics.get("orientation_error_max")
    if eo is not None and np.isfinite(eo) and eo > WARN_ORIENTATION:
        # the orientation loop can go unstable with bounded states (MODEL.md §7's φ loop;
        # pvfc.control.margins): the object spins while the run stays finite
        out.append(
            f"orientation lost: |φ − φ_d| reaches {eo:.2f} rad in the metrics window "
            f"(threshold π/4): the object turns away from its reference"
        )
    out += _task_warnings(metrics)
    st = metrics.get("saturation_time") or 0.0
    if st > WARN_SATURATION:
        out.append(f"wheel torques at their limit {st:.1%} of the time")
    return out


def _task_warnings(metrics: dict) -> list[str]:
    """"Task lost" (issue 28): the contour error once on the path (the object came
    within ``ℓ`` and left it by more than ``ℓ`` in the window), the orientation error's rms, the
    robots' pseudo-time copies (as path length) and their object estimates against the
    task's tolerance ``ℓ`` (``task_tolerance``; README "Results", thresholds above).

    The contour bound is skipped round obstacles (the object leaves the path on purpose:
    the contour distance is to the unmodulated path) and while the environment acts on
    the object in the metrics window (a wall or a hold keeps it off the path)."""
    out = []
    tol = metrics.get("task_tolerance")
    ec = metrics.get("contour_error_after_reach")
    held = "obstacle_clearance" in metrics or metrics.get("environment_in_window")
    if tol and ec is not None and np.isfinite(ec) and ec > tol and not held:
        out.append(
            f"path lost: the object came onto the path and left it by {ec:.3f} m in the "
            f"metrics window (tolerance {tol:.3f} m, {WARN_TASK_FRACTION:.0%} of the "
            f"payload's reach)"
        )
    eo = metrics.get("orientation_error_rms")
    if eo is not None and np.isfinite(eo) and eo > WARN_ORIENTATION_RMS:
        out.append(
            f"orientation error {eo:.2f} rad rms in the metrics window (threshold π/8): "
            f"the object is not held at its reference"
        )
    sp = metrics.get("pseudo_time_spread_length")
    if tol and sp is not None and sp > tol:
        out.append(
            f"pseudo-time copies apart: the robots' references drift "
            f"{metrics['pseudo_time_spread']:.3f} rad ({sp:.3f} m of path) apart "
            f"(tolerance {tol:.3f} m)"
        )
    eg = metrics.get("object_estimate_spread")
    if tol and eg is not None and eg > tol:
        out.append(
            f"object estimates disagree: the robots' object-centre estimates are up to "
            f"{eg:.3f} m apart in the metrics window (tolerance {tol:.3f} m)"
        )
    return out


def _contact_metrics(result, t, dist, t_end, tol) -> dict:
    d = result.data
    if "wrench_x" not in d:
        return {}
    F = np.hypot(d["wrench_x"], d["wrench_y"])
    return {
        "peak_contact_force": float(np.max(F)) if len(F) else 0.0,
        "environment_energy": float(d["env_work"][-1]),
        "controller_energy": float(d["actuator_work"][-1]),
        "recovery_time": None if t_end is None else recovery_time(t, dist, t_end, tol),
    }
