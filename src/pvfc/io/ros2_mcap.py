"""A result as an MCAP file of ROS 2 messages, for Foxglove, ``ros2 bag`` and rosbags.

:func:`export_mcap` writes every result variable (:data:`pvfc.sim.variables.REGISTRY`)
as CDR-encoded ROS 2 messages in an MCAP file (the ``mcap`` package's writer), with
their ros2msg definitions embedded (:mod:`pvfc.io.ros2_msgs`), so no ROS and no pvfc
is needed to read them. Each topic's messages are encoded all at once by columns
(:mod:`pvfc.io.cdr`), byte for byte as mcap-ros2-support's encoder writes them (a test
compares), which leaves the container's own writing as the cost: ~0.3 ms of CPU per
sample for two robots (29 messages), against 1.3 ms with mcap-ros2-support's encoder.
Topics, frames and conventions are listed in ``docs/export.md``; the short form:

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
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from pvfc.io.cdr import encode_columns
from pvfc.io.ros2_msgs import schema_text
from pvfc.safeio.atomic import atomic_path
from pvfc.version import __version__
from pvfc.viz.figures import contour_xy, obstacle_outlines
from pvfc.viz.signals import contour_error, orientation_error

__all__ = ["STATIC_TOPICS", "export_mcap", "summary_beside", "topics"]

#: topics written once per file (not per sample): name prefix → when
STATIC_TOPICS = {"/markers": "t = 0", "/margins/": "t = 0", "/warnings": "last sample"}

_WORLD = "world"


def _quat(yaw):
    """``(z, w)`` of the quaternions of the rotations by ``yaw`` about z (x = y = 0)."""
    yaw = np.asarray(yaw, dtype=float)
    return np.sin(yaw / 2), np.cos(yaw / 2)


def _body(vx, vy, yaw):
    """The world vector ``(vx, vy)`` in a frame rotated by ``yaw`` (``R(yaw)ᵀ v``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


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


def _pose(x, y, yaw) -> dict:
    """``geometry_msgs/Pose`` columns in the plane: ``(x, y, 0)``, a rotation about z."""
    qz, qw = _quat(yaw)
    return {"position": {"x": x, "y": y}, "orientation": {"z": qz, "w": qw}}


def _odometry(stamp, frame, child, x, y, yaw, vx, vy, omega) -> dict:
    """``nav_msgs/Odometry`` columns: the pose in ``frame``, the twist in ``child``; the
    covariances zero (not estimated)."""
    return {
        "header": {"stamp": stamp, "frame_id": frame},
        "child_frame_id": child,
        "pose": {"pose": _pose(x, y, yaw)},
        "twist": {"twist": {"linear": {"x": vx, "y": vy}, "angular": {"z": omega}}},
    }


def _wrench(stamp, frame, fx, fy, tz=None) -> dict:
    return {
        "header": {"stamp": stamp, "frame_id": frame},
        "wrench": {"force": {"x": fx, "y": fy}, "torque": {"z": tz}},
    }


def _transform(stamp, frame, child, x, y, yaw) -> dict:
    qz, qw = _quat(yaw)
    return {
        "header": {"stamp": stamp, "frame_id": frame},
        "child_frame_id": child,
        "transform": {"translation": {"x": x, "y": y}, "rotation": {"z": qz, "w": qw}},
    }


def _series(result) -> dict[str, dict]:
    """Topic → its messages as columns (:func:`pvfc.io.cdr.encode_columns`: one array of
    K values per varying field), in the order of :func:`topics`."""
    d, n = result.data, result.n_robots
    ns = np.rint(np.asarray(result.time, dtype=float) * 1e9).astype(np.int64)
    stamp = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
    L = {k: np.asarray(v, dtype=float) for k, v in d.items()}
    out: dict[str, dict] = {}
    tf = [_transform(stamp, _WORLD, "object", L["object_x"], L["object_y"], L["object_phi"])]
    bx, by = _body(L["object_vx"], L["object_vy"], L["object_phi"])
    out["/object/odom"] = _odometry(stamp, _WORLD, "object", L["object_x"], L["object_y"],
                                    L["object_phi"], bx, by, L["object_omega"])  # fmt: skip
    out["/object/wrench_external"] = _wrench(stamp, _WORLD, L["wrench_x"], L["wrench_y"],
                                             L["wrench_torque"])  # fmt: skip
    out["/object/field_velocity"] = {"header": {"stamp": stamp, "frame_id": _WORLD},
                                     "vector": {"x": L["field_vx"], "y": L["field_vy"]}}  # fmt: skip
    robots = result.robots or []
    for i in range(n):
        r, base = f"/robot_{i}", _robot_frame(i)
        col = {k: v[:, i] for k, v in L.items() if v.ndim == 2}
        yaw = col["robot_theta"] + math.pi / 2
        tf.append(_transform(stamp, _WORLD, base, col["robot_x"], col["robot_y"], yaw))
        out[f"{r}/odom"] = _odometry(stamp, _WORLD, base, col["robot_x"], col["robot_y"], yaw,
                                     col["robot_zeta1"], None, col["robot_zeta2"])  # fmt: skip
        if "robot_x_est" in col:
            yaw_est = col["robot_theta_est"] + math.pi / 2
            tf.append(_transform(stamp, _WORLD, base + "_est", col["robot_x_est"],
                                 col["robot_y_est"], yaw_est))  # fmt: skip
            # the robot logs no estimate of its own twist: zero, documented
            out[f"{r}/odom_est"] = _odometry(stamp, _WORLD, base + "_est", col["robot_x_est"],
                                             col["robot_y_est"], yaw_est, None, None, None)  # fmt: skip
        if "object_x_est" in col:
            pe = col.get("phi_meas", 0.0)
            ex, ey = _body(col["object_vx_est"], col["object_vy_est"], pe)
            out[f"{r}/object_est"] = _odometry(stamp, _WORLD, f"robot_{i}/object_est",
                                               col["object_x_est"], col["object_y_est"], pe, ex,
                                               ey, col.get("phi_dot_est"))  # fmt: skip
        out[f"{r}/joint_force/true"] = _wrench(stamp, _WORLD, col["force_x"], col["force_y"])
        out[f"{r}/joint_force/measured"] = _wrench(stamp, _WORLD, col["force_meas_x"],
                                                   col["force_meas_y"])  # fmt: skip
        if i < len(robots):
            # MODEL.md §3: φ̇_R = (ζ1 + b ζ2)/r_w, φ̇_L = (ζ1 − b ζ2)/r_w
            b, rw = robots[i]["b"], robots[i]["r_w"]
            vel = [(col["robot_zeta1"] + b * col["robot_zeta2"]) / rw,
                   (col["robot_zeta1"] - b * col["robot_zeta2"]) / rw]  # fmt: skip
        else:  # no geometry: ROS leaves an array empty when it is not known
            vel = []
        out[f"{r}/wheels"] = {"header": {"stamp": stamp, "frame_id": base},
                              "name": ["right_wheel", "left_wheel"], "velocity": vel,
                              "effort": [col["torque_right"], col["torque_left"]]}  # fmt: skip
        rel = L["object_phi"] - col["robot_theta"]
        out[f"{r}/joints"] = {"header": {"stamp": stamp, "frame_id": base},
                              "name": ["castor", "object_joint"],
                              "position": [col["robot_beta"], rel]}  # fmt: skip
    out["/tf"] = {"transforms": tf}
    for name, src, i in _scalar_topics(result):
        arr = src(result) if callable(src) else (L[src] if i is None else L[src][:, i])
        out[name] = {"data": np.asarray(arr, dtype=float)}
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
    encoded = {name: encode_columns(types[name], series[name], K) for name in types}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library=f"pvfc {__version__}")
        schemas = {t: w.register_schema(t, SchemaEncoding.ROS2, schema_text(t).encode())
                   for t in sorted({*types.values(), "visualization_msgs/MarkerArray",
                                    "std_msgs/String"})}  # fmt: skip
        channels: dict[str, int] = {}

        def write(topic, datatype, data, t, seq=0):
            if topic not in channels:
                channels[topic] = w.register_channel(topic, MessageEncoding.CDR,
                                                     schemas[datatype])  # fmt: skip
            w.add_message(channels[topic], log_time=t, data=data, publish_time=t, sequence=seq)

        def one(datatype, message) -> bytes:
            return encode_columns(datatype, message, 1)[0].tobytes()

        write("/markers", "visualization_msgs/MarkerArray",
              one("visualization_msgs/MarkerArray", _markers(result)), ns[0])  # fmt: skip
        for name, v in _margin_scalars(margins).items():
            write(name, "std_msgs/Float64", one("std_msgs/Float64", {"data": v}), ns[0])
        for name in types:  # register in the documented order, then write by time
            channels[name] = w.register_channel(name, MessageEncoding.CDR, schemas[types[name]])
        order = [(channels[name], encoded[name]) for name in types]
        for k in range(K):
            t = ns[k]
            for cid, rows in order:
                w.add_message(cid, log_time=t, data=rows[k].tobytes(), publish_time=t,
                              sequence=k)  # fmt: skip
        for msg in warns:
            write("/warnings", "std_msgs/String", one("std_msgs/String", {"data": msg}), ns[-1])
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
