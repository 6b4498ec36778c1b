"""The ROS 2 message definitions a pvfc MCAP file embeds (ros2msg schema text).

An MCAP file of the ``ros2`` profile carries, for each schema, the ``.msg`` text of its
type followed by every type it uses, each after a line of 80 ``=`` and ``MSG: pkg/Type``
(the form rosbag2 writes). With the text in the file, Foxglove, ``ros2 bag`` and the
``mcap-ros2-support`` / ``rosbags`` decoders read the messages with no ROS installed and
no pvfc. The definitions below are those of ROS 2 Jazzy (field order and types decide
the CDR layout, so they must be the distribution's own: a test compares the composed
text with ``rosbags``' Jazzy type store).
"""

from __future__ import annotations

#: visualization_msgs/Marker's constants: the marker types, then the actions
_MARKER_CONSTANTS = (
    ("ARROW", 0), ("CUBE", 1), ("SPHERE", 2), ("CYLINDER", 3), ("LINE_STRIP", 4),
    ("LINE_LIST", 5), ("CUBE_LIST", 6), ("SPHERE_LIST", 7), ("POINTS", 8),
    ("TEXT_VIEW_FACING", 9), ("MESH_RESOURCE", 10), ("TRIANGLE_LIST", 11),
    ("ARROW_STRIP", 12), ("ADD", 0), ("MODIFY", 0), ("DELETE", 2), ("DELETEALL", 3),
)  # fmt: skip

#: ``pkg/Type`` → its ``.msg`` text (constants first, then fields; no comments)
DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/Float64": "float64 data",
    "std_msgs/String": "string data",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Vector3Stamped": "std_msgs/Header header\ngeometry_msgs/Vector3 vector",
    "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque",
    "geometry_msgs/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench",
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist"
    ),
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/Marker": "\n".join(
        [
            *(f"int32 {name}={value}" for name, value in _MARKER_CONSTANTS),
            "std_msgs/Header header",
            "string ns",
            "int32 id",
            "int32 type",
            "int32 action",
            "geometry_msgs/Pose pose",
            "geometry_msgs/Vector3 scale",
            "std_msgs/ColorRGBA color",
            "builtin_interfaces/Duration lifetime",
            "bool frame_locked",
            "geometry_msgs/Point[] points",
            "std_msgs/ColorRGBA[] colors",
            "string texture_resource",
            "sensor_msgs/CompressedImage texture",
            "visualization_msgs/UVCoordinate[] uv_coordinates",
            "string text",
            "string mesh_resource",
            "visualization_msgs/MeshFile mesh_file",
            "bool mesh_use_embedded_materials",
        ]
    ),
    "visualization_msgs/MarkerArray": "visualization_msgs/Marker[] markers",
}

_RULE = "=" * 80
_PRIMITIVE = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip


def _field_types(text: str) -> list[str]:
    """The complex types the fields of ``.msg`` ``text`` name, in order of appearance."""
    out = []
    for line in text.splitlines():
        typ, rest = line.split(" ", 1)
        if "=" in rest:  # a constant
            continue
        base = typ.split("[", 1)[0]
        if base not in _PRIMITIVE:
            out.append(base)
    return out


def schema_text(datatype: str) -> str:
    """The ros2msg schema of ``datatype``: its definition, then each type it uses
    (depth first, each once), as rosbag2 writes it into an MCAP file.

    Parameters
    ----------
    datatype : str
        ``pkg/Type`` (e.g. ``"nav_msgs/Odometry"``), a key of :data:`DEFINITIONS`.

    Returns
    -------
    str
        The schema text (``MCAP`` schema encoding ``ros2msg``).
    """
    seen: list[str] = []

    def visit(t: str) -> None:
        for dep in _field_types(DEFINITIONS[t]):
            if dep not in seen:
                seen.append(dep)
                visit(dep)

    visit(datatype)
    parts = [DEFINITIONS[datatype]]
    parts += [f"{_RULE}\nMSG: {t}\n{DEFINITIONS[t]}" for t in seen]
    return "\n".join(parts) + "\n"
