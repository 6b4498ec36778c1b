"""Metrics of a run (ARCHITECTURE.md: summary.json)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.objectlevel import grasp_pinv_and_squeeze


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


def compute_metrics(
    result, field, attachments, window=None, last=None, *, disturbance_end=None,
    recovery_tolerance: float = 0.01,
) -> dict:
    """Contour, orientation, speed, energy, internal-force, torque and contact metrics.

    Parameters
    ----------
    result
        Anything with ``time`` and ``data`` (a :class:`~pvfc.sim.result.Result`).
    field
        The velocity field (its ``contour_distance``).
    attachments
        (N, 2) the payload's attachment points (the internal-force basis).
    window, last
        The metrics window (see :func:`window_mask`).
    disturbance_end
        When the last push or hold ends (recovery time), or ``None``.
    recovery_tolerance
        Contour error (m) below which the run counts as recovered.
    """
    d = result.data
    t = result.time
    if len(t) == 0:
        return {}
    m = window_mask(t, float(t[-1] + (t[1] - t[0] if len(t) > 1 else 0)), window, last)
    xo = np.stack([d["object_x"], d["object_y"]], axis=1)
    dist = np.asarray(jax.vmap(field.contour_distance)(jnp.asarray(xo)))
    e_phi = np.angle(np.exp(1j * (d["phi_desired"] - d["object_phi"])))
    speed = np.hypot(d["object_vx"], d["object_vy"])
    vfield = np.hypot(d["field_vx"], d["field_vy"])
    E = d["energy"]
    # internal force: projection of the object-frame joint forces on the squeeze basis
    _, squeeze = grasp_pinv_and_squeeze(attachments)
    c, s = np.cos(d["object_phi"]), np.sin(d["object_phi"])
    fx, fy = d["force_x"], d["force_y"]
    fbx = c[:, None] * fx + s[:, None] * fy
    fby = -s[:, None] * fx + c[:, None] * fy
    lam_I = (fbx * squeeze[:, 0] + fby * squeeze[:, 1]).sum(1) / np.sum(squeeze**2)
    torque = np.maximum(np.abs(d["torque_right"]), np.abs(d["torque_left"]))

    def rms(x):
        return float(np.sqrt(np.mean(x[m] ** 2))) if m.any() else float("nan")

    return {
        "contour_error_rms": rms(dist),
        "contour_error_max": float(np.max(np.abs(dist[m]))) if m.any() else float("nan"),
        "orientation_error_rms": rms(e_phi),
        "speed_ratio": float(np.mean(speed[m] / np.maximum(vfield[m], 1e-12)))
        if m.any()
        else float("nan"),
        # None where the energy starts at zero (the tracking baseline from rest)
        "energy_drift": [
            float((b - a) / a) if a > 0 else None for a, b in zip(E[0], E[-1], strict=True)
        ],
        "internal_force_rms": rms(lam_I),
        "max_torque": float(np.max(torque)),
        "window": [float(t[m][0]), float(t[m][-1])] if m.any() else None,
        **_contact_metrics(result, t, dist, disturbance_end, recovery_tolerance),
    }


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
