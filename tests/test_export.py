"""MCAP export (pvfc.io.ros2_mcap): a 5 s paper run written as ROS 2 messages and read
back by decoders that share no code with the writer's encoder: rosbags' CDR
deserializer with its own ROS 2 Jazzy type store, and mcap-ros2-support's decoder
reading the definitions embedded in the file. Every topic is there with one message per
logged sample, and every result variable comes back from its topic: the values that
are copied bit for bit, the angles through quaternions and the twists through the
child-frame rotation to rounding."""

import json
from collections import defaultdict

import numpy as np
import pytest
from typer.testing import CliRunner

import pvfc
from pvfc.cli import app
from pvfc.io.ros2_mcap import export_mcap, topics
from pvfc.io.ros2_msgs import DEFINITIONS, schema_text
from pvfc.viz.signals import contour_error, orientation_error

rosbags_typesys = pytest.importorskip("rosbags.typesys")
mcap_reader = pytest.importorskip("mcap.reader")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mcap")
    run = pvfc.simulate(pvfc.load_scenario("paper", duration=5.0))
    run.save(folder / "result.nc")
    res = pvfc.load_result(folder / "result.nc")
    path = export_mcap(res, folder / "result.mcap", summary=run.summary())
    return run, res, path


def _read_all(path):
    """Topic → [(log_time, decoded message)] by rosbags (its own type definitions)."""
    store = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        for schema, channel, message in reader.iter_messages():
            pkg, name = schema.name.split("/")
            msg = store.deserialize_cdr(message.data, f"{pkg}/msg/{name}")
            out[channel.topic].append((message.log_time, msg))
    return out


@pytest.fixture(scope="module")
def decoded(exported):
    return _read_all(exported[2])


def _yaw(q):
    return 2.0 * np.arctan2(q.z, q.w)


def _wrap(a):
    return np.angle(np.exp(1j * a))


def test_definitions_are_ros2_jazzys_own():
    store = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
    for t in DEFINITIONS:
        pkg, name = t.split("/")
        text, _ = store.generate_msgdef(f"{pkg}/msg/{name}", ros_version=2)
        assert schema_text(t) == text, t


def test_every_topic_has_one_message_per_logged_sample(exported, decoded):
    run, res, _ = exported
    K = len(res.time)
    want = topics(res)
    assert set(want) <= set(decoded)
    for name in want:
        assert len(decoded[name]) == K, name
        stamps = np.array([t for t, _ in decoded[name]])
        assert np.array_equal(stamps, np.rint(res.time * 1e9).astype(np.int64)), name
    # the static topics: the scene once, each numeric margin once, no warnings here
    assert len(decoded["/markers"]) == 1
    margins = [k for k in decoded if k.startswith("/margins/")]
    assert "/margins/alpha" in margins and len(decoded["/margins/alpha"]) == 1
    assert decoded["/margins/alpha"][0][1].data == run.margins["alpha"]
    assert "/warnings" not in decoded and run.warnings == []
    # two robots with estimates: the object, 2 × 7 robot topics, 3 object series, /tf,
    # 5 object scalars, 2 × 3 robot scalars
    assert len(want) == 1 + 14 + 3 + 5 + 6


def test_the_round_trip_equals_the_netcdf_arrays(exported, decoded):
    _, res, _ = exported
    d = res.data

    def col(topic, get):
        return np.array([get(m) for _, m in decoded[topic]])

    exact = {  # copied as float64: bit for bit
        "object_x": ("/object/odom", lambda m: m.pose.pose.position.x),
        "object_y": ("/object/odom", lambda m: m.pose.pose.position.y),
        "object_omega": ("/object/odom", lambda m: m.twist.twist.angular.z),
        "wrench_x": ("/object/wrench_external", lambda m: m.wrench.force.x),
        "wrench_y": ("/object/wrench_external", lambda m: m.wrench.force.y),
        "wrench_torque": ("/object/wrench_external", lambda m: m.wrench.torque.z),
        "field_vx": ("/object/field_velocity", lambda m: m.vector.x),
        "field_vy": ("/object/field_velocity", lambda m: m.vector.y),
        "phi_desired": ("/object/phi_desired", lambda m: m.data),
        "env_work": ("/energy/environment_work", lambda m: m.data),
        "actuator_work": ("/energy/actuator_work", lambda m: m.data),
    }
    for var, (topic, get) in exact.items():
        assert np.array_equal(col(topic, get), d[var]), var
    phi = col("/object/odom", lambda m: _yaw(m.pose.pose.orientation))
    assert np.max(np.abs(_wrap(phi - d["object_phi"]))) < 1e-14
    bx = col("/object/odom", lambda m: m.twist.twist.linear.x)
    by = col("/object/odom", lambda m: m.twist.twist.linear.y)
    c, s = np.cos(d["object_phi"]), np.sin(d["object_phi"])
    scale = np.max(np.hypot(d["object_vx"], d["object_vy"]))
    assert np.max(np.abs(c * bx - s * by - d["object_vx"])) < 1e-14 * scale
    assert np.max(np.abs(s * bx + c * by - d["object_vy"])) < 1e-14 * scale
    tf_objects = col("/tf", lambda m: m.transforms[0].transform.translation.x)
    assert np.array_equal(tf_objects, d["object_x"])
    for i in range(res.n_robots):
        r = f"/robot_{i}"
        per = {
            "robot_x": (f"{r}/odom", lambda m: m.pose.pose.position.x),
            "robot_y": (f"{r}/odom", lambda m: m.pose.pose.position.y),
            "robot_zeta1": (f"{r}/odom", lambda m: m.twist.twist.linear.x),
            "robot_zeta2": (f"{r}/odom", lambda m: m.twist.twist.angular.z),
            "robot_x_est": (f"{r}/odom_est", lambda m: m.pose.pose.position.x),
            "robot_y_est": (f"{r}/odom_est", lambda m: m.pose.pose.position.y),
            "object_x_est": (f"{r}/object_est", lambda m: m.pose.pose.position.x),
            "object_y_est": (f"{r}/object_est", lambda m: m.pose.pose.position.y),
            "phi_dot_est": (f"{r}/object_est", lambda m: m.twist.twist.angular.z),
            "force_x": (f"{r}/joint_force/true", lambda m: m.wrench.force.x),
            "force_y": (f"{r}/joint_force/true", lambda m: m.wrench.force.y),
            "force_meas_x": (f"{r}/joint_force/measured", lambda m: m.wrench.force.x),
            "force_meas_y": (f"{r}/joint_force/measured", lambda m: m.wrench.force.y),
            "torque_right": (f"{r}/wheels", lambda m: m.effort[0]),
            "torque_left": (f"{r}/wheels", lambda m: m.effort[1]),
            "robot_beta": (f"{r}/joints", lambda m: m.position[0]),
            "energy": (f"{r}/energy", lambda m: m.data),
            "flywheel_velocity": (f"{r}/flywheel_velocity", lambda m: m.data),
            "phi_ddot_est": (f"{r}/phi_ddot_est", lambda m: m.data),
        }
        for var, (topic, get) in per.items():
            assert np.array_equal(col(topic, get), d[var][:, i]), (var, i)
        # base_link's x axis is the paper's forward direction f(θ) = (−sin θ, cos θ)
        yaw = col(f"{r}/odom", lambda m: _yaw(m.pose.pose.orientation))
        assert np.max(np.abs(_wrap(yaw - np.pi / 2 - d["robot_theta"][:, i]))) < 1e-14
        yaw = col(f"{r}/odom_est", lambda m: _yaw(m.pose.pose.orientation))
        assert np.max(np.abs(_wrap(yaw - np.pi / 2 - d["robot_theta_est"][:, i]))) < 1e-14
        yaw = col(f"{r}/object_est", lambda m: _yaw(m.pose.pose.orientation))
        assert np.max(np.abs(_wrap(yaw - d["phi_meas"][:, i]))) < 1e-14
        rel = col(f"{r}/joints", lambda m: m.position[1])
        assert np.max(np.abs(rel - (d["object_phi"] - d["robot_theta"][:, i]))) < 1e-15
        pe = d["phi_meas"][:, i]
        ex = col(f"{r}/object_est", lambda m: m.twist.twist.linear.x)
        ey = col(f"{r}/object_est", lambda m: m.twist.twist.linear.y)
        scale = np.max(np.hypot(d["object_vx_est"][:, i], d["object_vy_est"][:, i]))
        vx = np.cos(pe) * ex - np.sin(pe) * ey
        assert np.max(np.abs(vx - d["object_vx_est"][:, i])) < 1e-14 * scale


def test_wheel_speeds_give_back_the_robots_twist(exported, decoded):
    """MODEL.md §3 inverted: ζ1 = r_w (φ̇_R + φ̇_L)/2, ζ2 = r_w (φ̇_R − φ̇_L)/(2b)."""
    _, res, _ = exported
    for i, p in enumerate(res.robots):
        w = np.array([m.velocity for _, m in decoded[f"/robot_{i}/wheels"]])
        z1, z2 = res["robot_zeta1"][:, i], res["robot_zeta2"][:, i]
        assert np.max(np.abs(p["r_w"] * (w[:, 0] + w[:, 1]) / 2 - z1)) < 1e-14 * np.max(abs(z1))
        z2_back = p["r_w"] * (w[:, 0] - w[:, 1]) / (2 * p["b"])
        assert np.max(np.abs(z2_back - z2)) < 1e-13 * np.max(abs(z2))
        names = {tuple(m.name) for _, m in decoded[f"/robot_{i}/wheels"]}
        assert names == {("right_wheel", "left_wheel")}


def test_error_topics_agree_with_the_runs_metrics(exported, decoded):
    """The per-sample errors' RMS over the metrics' window are the run's own metrics."""
    run, res, _ = exported
    e_c = np.array([m.data for _, m in decoded["/errors/contour"]])
    e_o = np.array([m.data for _, m in decoded["/errors/orientation"]])
    assert np.array_equal(e_c, contour_error(res)) and np.array_equal(e_o, orientation_error(res))
    t0, t1 = run.metrics["window"]
    m = (res.time >= t0) & (res.time <= t1)
    assert abs(np.sqrt(np.mean(e_c[m] ** 2)) - run.metrics["contour_error_rms"]) < 1e-12
    assert abs(np.sqrt(np.mean(e_o[m] ** 2)) - run.metrics["orientation_error_rms"]) < 1e-12


def test_the_scene_and_the_frames(exported, decoded):
    _, res, path = exported
    (_, scene), = decoded["/markers"]
    by_ns = defaultdict(list)
    for mk in scene.markers:
        by_ns[mk.ns].append(mk)
    circle = np.array([[p.x, p.y] for p in by_ns["field"][0].points])
    assert np.max(np.abs(np.hypot(*circle.T) - res.scenario.field.radius)) < 1e-12
    (payload,) = by_ns["payload"]
    assert payload.header.frame_id == "object" and payload.frame_locked
    ends = np.array([[p.x, p.y] for p in payload.points])
    assert np.array_equal(ends, res.attachments)
    for i in range(res.n_robots):
        assert {mk.header.frame_id for mk in by_ns[f"robot_{i}"]} == {f"robot_{i}/base_link"}
    frames = {(t.header.frame_id, t.child_frame_id) for t in decoded["/tf"][0][1].transforms}
    assert frames == {("world", "object")} | {
        ("world", f"robot_{i}/base_link{e}") for i in range(2) for e in ("", "_est")
    }
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in mcap_reader.make_reader(f).iter_metadata()}
    assert meta["pvfc"]["scenario"] == res.extra["scenario_text"]
    assert json.loads(meta["pvfc"]["metrics"])["max_torque"] > 0


def _in_world(tf, pts):
    """Points of a frame placed by the transform ``tf`` (x–y) in ``world``."""
    yaw = _yaw(tf.transform.rotation)
    c, s = np.cos(yaw), np.sin(yaw)
    x0, y0 = tf.transform.translation.x, tf.transform.translation.y
    return np.array([[x0 + c * x - s * y, y0 + s * x + c * y] for x, y in pts])


def test_the_file_alone_closes_the_kinematic_chain(exported, decoded):
    """From the MCAP file alone: the payload's end i placed by ``object``'s transform is
    robot i's joint marker placed by its ``base_link`` (MODEL.md §4:
    ``x_o + R(φ) a_i = Q_i − h f(θ_i)``), at every sample."""
    _, res, _ = exported
    (_, scene), = decoded["/markers"]
    payload = next(mk for mk in scene.markers if mk.ns == "payload")
    ends = [(p.x, p.y) for p in payload.points]
    joints = {mk.ns: np.mean([(p.x, p.y) for p in mk.points], axis=0)
              for mk in scene.markers if mk.ns.startswith("robot_") and mk.id == 2}  # fmt: skip
    worst = 0.0
    for _, msg in decoded["/tf"][::50]:
        tf = {t.child_frame_id: t for t in msg.transforms}
        world_ends = _in_world(tf["object"], ends)
        for i in range(res.n_robots):
            j = _in_world(tf[f"robot_{i}/base_link"], [joints[f"robot_{i}"]])[0]
            worst = max(worst, float(np.max(np.abs(j - world_ends[i]))))
    assert worst < 1e-12, worst


def test_the_embedded_definitions_decode_every_schema(exported):
    """mcap-ros2-support's decoder, from the file alone, reads one message of each type
    and agrees with rosbags'."""
    from mcap_ros2.decoder import DecoderFactory

    _, res, path = exported
    seen = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _, msg in reader.iter_decoded_messages():
            seen.setdefault(schema.name, (channel.topic, msg))
    assert set(seen) == {"tf2_msgs/TFMessage", "nav_msgs/Odometry", "geometry_msgs/WrenchStamped",
                         "geometry_msgs/Vector3Stamped", "sensor_msgs/JointState",
                         "std_msgs/Float64", "visualization_msgs/MarkerArray"}  # fmt: skip
    topic, odom = seen["nav_msgs/Odometry"]
    assert topic == "/object/odom" and odom.pose.pose.position.x == res["object_x"][0]


def test_the_bytes_are_mcap_ros2_supports_own(exported):
    """Every topic's messages (a stride of 97 samples, the first and the last), decoded
    and encoded again by mcap-ros2-support's writer, are the file's bytes: the column
    encoder (pvfc.io.cdr) writes what the reference encoder writes."""
    import io

    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer

    _, res, path = exported
    K = len(res.time)
    keep = set(range(0, K, 97)) | {K - 1}
    ours, ref = [], io.BytesIO()
    w = Writer(ref)
    schemas = {}
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            if channel.topic.startswith(("/markers", "/margins")) or message.sequence in keep:
                if schema.name not in schemas:
                    schemas[schema.name] = w.register_msgdef(schema.name, schema.data.decode())
                w.write_message(channel.topic, schemas[schema.name], msg,
                                log_time=message.log_time)  # fmt: skip
                ours.append((channel.topic, message.data))
    w.finish()
    ref.seek(0)
    theirs = [(c.topic, m.data) for _, c, m in mcap_reader.make_reader(ref).iter_messages()]
    assert len(ours) == len(theirs) > len(keep) * 29
    assert sorted(ours) == sorted(theirs)


def test_cli_export(exported, tmp_path):
    _, res, path = exported
    nc = path.parent / "result.nc"
    runner = CliRunner()
    out = tmp_path / "run.mcap"
    r = runner.invoke(app, ["export", str(nc), "--format", "mcap", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.is_file() and len(_read_all(out)["/object/odom"]) == len(res.time)
    r = runner.invoke(app, ["export", str(nc), "--format", "bag"])
    assert r.exit_code == 2 and "--format" in r.output
    r = runner.invoke(app, ["export", str(tmp_path / "missing.nc")])
    assert r.exit_code == 2
