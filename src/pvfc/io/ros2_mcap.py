"""A result as an MCAP file of ROS 2 messages, for Foxglove, ``ros2 bag`` and rosbags.

:func:`export_mcap` writes every result variable (:data:`pvfc.sim.variables.REGISTRY`)
as CDR-encoded ROS 2 messages (``mcap`` + ``mcap-ros2-support``) with their ros2msg
definitions embedded (:mod:`pvfc.io.ros2_msgs`), so no ROS and no pvfc is needed to
read them. Topics, frames and conventions are listed in ``docs/export.md``; the short
form:

* one message per logged sample on each time-series topic, stamped with the sample's
  simulated time ``t_k`` (nanoseconds from 0, ROS sim time): ``/tf``, ``/object/odom``,
  ``/robot_<i>/odom`` (true), ``/robot_<i>/odom_est`` (dead reckoning),
  ``/robot_<i>/object_est``, ``/robot_<i>/joint_force/true`` and ``…/measured``
  (the filtered sensor reading), ``/robot_<i>/wheels`` and ``/robot_<i>/joints``,
  ``/object/wrench_external``, ``/object/field_velocity`` and the scalar topics
  (energies, work, errors, estimates: ``std_msgs/Float64``);
* once, at ``t = 0``: ``/markers`` (the field's path, the obstacles, the payload and
  the robots' outlines, frame-locked to their TF frames), ``/margins/<name>``
  (MODEL.md §7); once at the last sample: ``/warnings`` (one ``std_msgs/String`` each).

Frames follow REP 103/105: ``world`` is fixed; ``object`` sits at the object centre
rotated by ``φ``; ``robot_<i>/base_link`` at the axle midpoint ``Q`` with x forward:
its yaw is ``θ + π/2``, since the paper's forward direction is
``f(θ) = (−sin θ, cos θ)`` (MODEL.md §3). Odometry twists are in the child frame.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer

from pvfc.io.ros2_msgs import schema_text
from pvfc.safeio.atomic import atomic_path
from pvfc.viz.figures import contour_xy, obstacle_outlines
from pvfc.viz.signals import contour_error, orientation_error

__all__ = ["STATIC_TOPICS", "export_mcap", "summary_beside", "topics"]

#: topics written once per file (not per sample): name prefix → when
STATIC_TOPICS = {"/markers": "t = 0", "/margins/": "t = 0", "/warnings": "last sample"}

_ZERO36 = [0.0] * 36
_WORLD = "world"


def _quat(yaw):
    """``(x, y, z, w)`` lists of the rotations by ``yaw`` about z."""
    yaw = np.asarray(yaw, dtype=float)
    return np.sin(yaw / 2).tolist(), np.cos(yaw / 2).tolist()


def _body(vx, vy, yaw):
    """The world vector ``(vx, vy)`` in a frame rotated by ``yaw`` (``R(yaw)ᵀ v``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return (c * vx + s * vy).tolist(), (-s * vx + c * vy).tolist()


def _robot_frame(i: int) -> str:
    return f"robot_{i}/base_link"


#: ``std_msgs/Float64`` topics of the object: topic → result variable or error function
_OBJECT_SCALARS = {
    "/object/phi_desired": "phi_desired",
    "/energy/environment_work": "env_work",
    "/energy/actuator_work": "actuator_work",
    "/errors/orientation": orientation_error,
    "/errors/contour": contour_error,
}
#: ``std_msgs/Float64`` topics of each robot: ``/robot_<i>/<variable>``
_ROBOT_SCALARS = ("energy", "flywheel_velocity", "phi_ddot_est", "pseudo_time",
                  "pseudo_time_rate")  # fmt: skip


def _scalar_topics(result) -> list[tuple[str, object, int | None]]:
    """``(topic, variable name or error function, robot or None)`` of every
    ``std_msgs/Float64`` time series of ``result``."""
    out = [(name, src, None) for name, src in _OBJECT_SCALARS.items()]
    for i in range(result.n_robots):
        out += [(f"/robot_{i}/{v}", v, i) for v in _ROBOT_SCALARS if v in result.data]
    return out


def topics(result) -> dict[str, str]:
    """Every topic :func:`export_mcap` writes for ``result`` → its message type.

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    dict of str to str
        Topic name → ``pkg/Type`` (the time series; the static topics of
        :data:`STATIC_TOPICS` are not included).
    """
    d = result.data
    out = {
        "/tf": "tf2_msgs/TFMessage",
        "/object/odom": "nav_msgs/Odometry",
        "/object/wrench_external": "geometry_msgs/WrenchStamped",
        "/object/field_velocity": "geometry_msgs/Vector3Stamped",
    }
    for i in range(result.n_robots):
        r = f"/robot_{i}"
        out[f"{r}/odom"] = "nav_msgs/Odometry"
        if "robot_x_est" in d:
            out[f"{r}/odom_est"] = "nav_msgs/Odometry"
        if "object_x_est" in d:
            out[f"{r}/object_est"] = "nav_msgs/Odometry"
        out[f"{r}/joint_force/true"] = "geometry_msgs/WrenchStamped"
        out[f"{r}/joint_force/measured"] = "geometry_msgs/WrenchStamped"
        out[f"{r}/wheels"] = "sensor_msgs/JointState"
        out[f"{r}/joints"] = "sensor_msgs/JointState"
    for name, _, _ in _scalar_topics(result):
        out[name] = "std_msgs/Float64"
    return out


def _odometry(stamp, frame, child, x, y, yaw, vx, vy, omega):
    """Per-sample ``nav_msgs/Odometry`` dicts (lists of equal length)."""
    qz, qw = _quat(yaw)
    return [
        {
            "header": {"stamp": s, "frame_id": frame},
            "child_frame_id": child,
            "pose": {
                "pose": {
                    "position": {"x": x[k], "y": y[k], "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": qz[k], "w": qw[k]},
                },
                "covariance": _ZERO36,
            },
            "twist": {
                "twist": {
                    "linear": {"x": vx[k], "y": vy[k], "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": omega[k]},
                },
                "covariance": _ZERO36,
            },
        }
        for k, s in enumerate(stamp)
    ]


def _wrench(stamp, frame, fx, fy, tz):
    return [
        {
            "header": {"stamp": s, "frame_id": frame},
            "wrench": {
                "force": {"x": fx[k], "y": fy[k], "z": 0.0},
                "torque": {"x": 0.0, "y": 0.0, "z": tz[k]},
            },
        }
        for k, s in enumerate(stamp)
    ]


def _transforms(stamp, frame, child, x, y, yaw):
    qz, qw = _quat(yaw)
    return [
        {
            "header": {"stamp": s, "frame_id": frame},
            "child_frame_id": child,
            "transform": {
                "translation": {"x": x[k], "y": y[k], "z": 0.0},
                "rotation": {"x": 0.0, "y": 0.0, "z": qz[k], "w": qw[k]},
            },
        }
        for k, s in enumerate(stamp)
    ]


def _series(result) -> dict[str, list]:
    """Topic → its per-sample messages (dicts), in the order of :func:`topics`."""
    d, n = result.data, result.n_robots
    K = len(result.time)
    ns = np.rint(np.asarray(result.time, dtype=float) * 1e9).astype(np.int64)
    stamp = [{"sec": int(v // 1_000_000_000), "nanosec": int(v % 1_000_000_000)} for v in ns]
    L = {k: np.asarray(v, dtype=float) for k, v in d.items()}
    zeros = [0.0] * K
    out: dict[str, list] = {}
    tf = [_transforms(stamp, _WORLD, "object", L["object_x"].tolist(), L["object_y"].tolist(),
                      L["object_phi"])]  # fmt: skip
    phi = L["object_phi"]
    bx, by = _body(L["object_vx"], L["object_vy"], phi)
    out["/object/odom"] = _odometry(stamp, _WORLD, "object", L["object_x"].tolist(),
                                    L["object_y"].tolist(), phi, bx, by,
                                    L["object_omega"].tolist())  # fmt: skip
    out["/object/wrench_external"] = _wrench(stamp, _WORLD, L["wrench_x"].tolist(),
                                             L["wrench_y"].tolist(), L["wrench_torque"].tolist())  # fmt: skip
    fvx, fvy = L["field_vx"].tolist(), L["field_vy"].tolist()
    out["/object/field_velocity"] = [
        {"header": {"stamp": s, "frame_id": _WORLD}, "vector": {"x": fvx[k], "y": fvy[k], "z": 0.0}}
        for k, s in enumerate(stamp)
    ]
    robots = result.robots or []
    for i in range(n):
        r, base = f"/robot_{i}", _robot_frame(i)
        col = {k: v[:, i] for k, v in L.items() if v.ndim == 2}
        yaw = col["robot_theta"] + math.pi / 2
        tf.append(_transforms(stamp, _WORLD, base, col["robot_x"].tolist(),
                              col["robot_y"].tolist(), yaw))  # fmt: skip
        out[f"{r}/odom"] = _odometry(stamp, _WORLD, base, col["robot_x"].tolist(),
                                     col["robot_y"].tolist(), yaw, col["robot_zeta1"].tolist(),
                                     zeros, col["robot_zeta2"].tolist())  # fmt: skip
        if "robot_x_est" in col:
            yaw_est = col["robot_theta_est"] + math.pi / 2
            tf.append(_transforms(stamp, _WORLD, base + "_est", col["robot_x_est"].tolist(),
                                  col["robot_y_est"].tolist(), yaw_est))  # fmt: skip
            # the robot logs no estimate of its own twist: zero, documented
            out[f"{r}/odom_est"] = _odometry(stamp, _WORLD, base + "_est",
                                             col["robot_x_est"].tolist(),
                                             col["robot_y_est"].tolist(), yaw_est, zeros, zeros,
                                             zeros)  # fmt: skip
        if "object_x_est" in col:
            pe = col.get("phi_meas", np.zeros(K))
            ex, ey = _body(col["object_vx_est"], col["object_vy_est"], pe)
            out[f"{r}/object_est"] = _odometry(
                stamp, _WORLD, f"robot_{i}/object_est", col["object_x_est"].tolist(),
                col["object_y_est"].tolist(), pe, ex, ey,
                col.get("phi_dot_est", np.zeros(K)).tolist())  # fmt: skip
        out[f"{r}/joint_force/true"] = _wrench(stamp, _WORLD, col["force_x"].tolist(),
                                               col["force_y"].tolist(), zeros)  # fmt: skip
        out[f"{r}/joint_force/measured"] = _wrench(stamp, _WORLD, col["force_meas_x"].tolist(),
                                                   col["force_meas_y"].tolist(), zeros)  # fmt: skip
        tr, tl = col["torque_right"].tolist(), col["torque_left"].tolist()
        if i < len(robots):
            # MODEL.md §3: φ̇_R = (ζ1 + b ζ2)/r_w, φ̇_L = (ζ1 − b ζ2)/r_w
            b, rw = robots[i]["b"], robots[i]["r_w"]
            wr = ((col["robot_zeta1"] + b * col["robot_zeta2"]) / rw).tolist()
            wl = ((col["robot_zeta1"] - b * col["robot_zeta2"]) / rw).tolist()
            vel = [[wr[k], wl[k]] for k in range(K)]
        else:  # no geometry: ROS leaves an array empty when it is not known
            vel = [[] for _ in range(K)]
        out[f"{r}/wheels"] = [
            {"header": {"stamp": s, "frame_id": base}, "name": ["right_wheel", "left_wheel"],
             "position": [], "velocity": vel[k], "effort": [tr[k], tl[k]]}
            for k, s in enumerate(stamp)
        ]  # fmt: skip
        beta = col["robot_beta"].tolist()
        rel = (L["object_phi"] - col["robot_theta"]).tolist()
        out[f"{r}/joints"] = [
            {"header": {"stamp": s, "frame_id": base}, "name": ["castor", "object_joint"],
             "position": [beta[k], rel[k]], "velocity": [], "effort": []}
            for k, s in enumerate(stamp)
        ]  # fmt: skip
    out["/tf"] = [{"transforms": [t[k] for t in tf]} for k in range(K)]
    for name, src, i in _scalar_topics(result):
        arr = src(result) if callable(src) else (L[src] if i is None else L[src][:, i])
        out[name] = [{"data": v} for v in np.asarray(arr, dtype=float).tolist()]
    return out


def _color(r, g, b, a=1.0):
    return {"r": r, "g": g, "b": b, "a": a}


def _line(ns, mid, frame, pts, color, width=0.02, kind=4):
    """A ``visualization_msgs/Marker`` LINE_STRIP (``kind`` 4) or LINE_LIST (5)."""
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": frame},
        "ns": ns, "id": mid, "type": kind, "action": 0,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "scale": {"x": width, "y": 0.0, "z": 0.0},
        "color": color, "frame_locked": frame != _WORLD,
        "points": [{"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in pts],
    }  # fmt: skip


def _markers(result) -> dict:
    """The scene of ``/markers``: the field's contour (or goal), the obstacles, the
    payload in ``object`` and each robot's body and wheels in its ``base_link``."""
    grey = _color(0.6, 0.6, 0.6)  # visible on a dark and on a light background
    markers = []
    cxy = contour_xy(result.scenario)
    if len(cxy) == 1:
        m = _line("field", 0, _WORLD, cxy, grey, width=0.08, kind=2)
        m["pose"]["position"].update(x=float(cxy[0, 0]), y=float(cxy[0, 1]))
        m["scale"] = {"x": 0.08, "y": 0.08, "z": 0.08}
        m["points"] = []
        markers.append(m)
    else:
        markers.append(_line("field", 0, _WORLD, cxy, grey, width=0.01))
    for k, b in enumerate(obstacle_outlines(result.scenario)):
        markers.append(_line("obstacles", k, _WORLD, b, _color(0.5, 0.5, 0.5), width=0.03))
    if result.attachments is not None:
        a = np.asarray(result.attachments, dtype=float)
        if len(a) > 2:  # a polygon: its corners around the centroid, closed
            ang = np.arctan2(a[:, 1] - a[:, 1].mean(), a[:, 0] - a[:, 0].mean())
            a = a[np.argsort(ang)]
            a = np.vstack([a, a[:1]])
        markers.append(_line("payload", 0, "object", a, _color(0.55, 0.27, 0.07), width=0.05))
    for i, p in enumerate(result.robots or []):
        # base_link: x forward (f), y left (−g); the body square the animation draws
        h = 0.2
        body = [(h, h), (h, -h), (-h, -h), (-h, h), (h, h)]
        markers.append(_line(f"robot_{i}", 0, _robot_frame(i), body, _color(0.2, 0.4, 0.8)))
        wheels = [(-p["r_w"], -p["b"]), (p["r_w"], -p["b"]), (-p["r_w"], p["b"]),
                  (p["r_w"], p["b"])]  # fmt: skip
        markers.append(_line(f"robot_{i}", 1, _robot_frame(i), wheels, _color(0.8, 0.8, 0.8),
                             width=0.04, kind=5))  # fmt: skip
        joint = [(-p["h"] - 0.02, 0.0), (-p["h"] + 0.02, 0.0)]
        markers.append(_line(f"robot_{i}", 2, _robot_frame(i), joint, _color(0.9, 0.1, 0.1),
                             width=0.04))  # fmt: skip
    return {"markers": markers}


def _margin_scalars(margins: dict) -> dict[str, float]:
    """The numeric entries of the margins (MODEL.md §7), flattened to topic names."""
    out = {}
    for k, v in margins.items():
        if isinstance(v, bool | int | float) and not isinstance(v, str):
            out[f"/margins/{k}"] = float(v)
        elif k == "robots" and isinstance(v, list):
            for r in v:
                for kk, vv in r.items():
                    if kk != "robot" and isinstance(vv, bool | int | float):
                        out[f"/margins/robot_{r.get('robot')}/{kk}"] = float(vv)
    return out


def export_mcap(result, path, *, summary: dict | None = None) -> Path:
    """Write ``result`` as an MCAP file of ROS 2 messages (CDR, ``ros2`` profile).

    Parameters
    ----------
    result : Result
        The run (a result read back with :func:`pvfc.load_result` has its robots'
        geometry for the wheel speeds and the outlines).
    path : str or path-like
        Target ``.mcap`` file, written atomically.
    summary : dict, optional
        The run's ``summary.json`` content (margins, metrics, warnings) for a result
        read from a file, which carries none of them; default :meth:`Result.summary`.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    summary = summary if summary is not None else result.summary()
    margins = summary.get("margins") or {}
    warns = [str(w) for w in summary.get("warnings") or []]
    series = _series(result)
    types = topics(result)
    K = len(result.time)
    ns = np.rint(np.asarray(result.time, dtype=float) * 1e9).astype(np.int64).tolist()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        w = Writer(f)
        schemas = {t: w.register_msgdef(t, schema_text(t)) for t in sorted(set(types.values())
                   | {"visualization_msgs/MarkerArray", "std_msgs/String"})}  # fmt: skip
        w.write_message("/markers", schemas["visualization_msgs/MarkerArray"], _markers(result),
                        log_time=ns[0], publish_time=ns[0])  # fmt: skip
        for name, v in _margin_scalars(margins).items():
            w.write_message(name, schemas["std_msgs/Float64"], {"data": v}, log_time=ns[0])
        order = [(name, schemas[types[name]], series[name]) for name in types]
        for k in range(K):
            t = ns[k]
            for name, schema, msgs in order:
                w.write_message(name, schema, msgs[k], log_time=t, publish_time=t, sequence=k)
        for msg in warns:
            w.write_message("/warnings", schemas["std_msgs/String"], {"data": msg},
                            log_time=ns[-1])  # fmt: skip
        w.add_metadata("pvfc", {
            "scenario": result.extra.get("scenario_text") or _scenario_yaml(result.scenario),
            "status": str(result.status),
            "metrics": json.dumps(summary.get("metrics") or {}, default=str),
            "margins": json.dumps(margins, default=str),
            "warnings": json.dumps(warns),
        })  # fmt: skip
        w.finish()
    return path


def _scenario_yaml(scenario) -> str:
    """The scenario as YAML text (a result run in this process has no stored text)."""
    try:
        import yaml

        return yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False)
    except AttributeError:
        return str(scenario)


def summary_beside(result_path) -> dict | None:
    """The ``summary.json`` written beside a ``RESULT.nc`` (margins, metrics, warnings,
    which the NetCDF file does not carry), or ``None`` when there is none to read.

    Parameters
    ----------
    result_path : str or path-like
        The result file.

    Returns
    -------
    dict or None
    """
    p = Path(result_path).with_name("summary.json")
    try:
        s = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return s if isinstance(s, dict) else None
