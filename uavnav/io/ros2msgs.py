"""ROS 2 message definitions (``ros2msg`` schema text), written once for every MCAP writer.

:data:`MESSAGES` holds the body of each message the project writes or reads, keyed
``pkg/Name``: the ROS 2 (Humble/Jazzy) ``.msg`` files without their comments.
:func:`msgdef` concatenates a message with its dependencies in the format rosbag2 writes
(sections separated by a line of 80 ``=`` and headed ``MSG: pkg/Name``), which Foxglove
and ``mcap_ros2`` decode. The flight log (:mod:`uavnav.sim.logwriter`) writes the bodies
as they are, dependencies depth first; ``depth.mcap`` (:mod:`uavnav.io.depth_mcap`)
writes the main body with package-qualified types (``qualified=True``) and, for
``tf2_msgs/msg/TFMessage``, its own section order. The two styles are kept so that both
files stay byte-identical to those written before; decoders read either.

(``rosbags``' typestore was considered as the source of this text: its
``generate_msgdef`` package-qualifies the types of every section and orders the sections
its own way, so it would change the bytes of both files, and it lacks
``geographic_msgs``.)
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

SEP = "=" * 80

_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
})

MESSAGES = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/Twist": "Vector3  linear\nVector3  angular\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"),
    # the Humble definition (Jazzy adds STATUS_UNKNOWN and defaults; same wire format)
    "sensor_msgs/NavSatStatus": (
        "int8 STATUS_NO_FIX =  -1\nint8 STATUS_FIX =      0\nint8 STATUS_SBAS_FIX = 1\n"
        "int8 STATUS_GBAS_FIX = 2\nint8 status\n"
        "uint16 SERVICE_GPS =     1\nuint16 SERVICE_GLONASS = 2\n"
        "uint16 SERVICE_COMPASS = 4\nuint16 SERVICE_GALILEO = 8\nuint16 service\n"),
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n"),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nRegionOfInterest roi\n"),
    "sensor_msgs/NavSatFix": (
        "uint8 COVARIANCE_TYPE_UNKNOWN = 0\nuint8 COVARIANCE_TYPE_APPROXIMATED = 1\n"
        "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN = 2\nuint8 COVARIANCE_TYPE_KNOWN = 3\n"
        "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
        "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n"),
    "sensor_msgs/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n"),
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"),
    "geographic_msgs/GeoPoint": "float64 latitude\nfloat64 longitude\nfloat64 altitude\n",
    "geographic_msgs/GeoPointStamped": "std_msgs/Header header\ngeographic_msgs/GeoPoint position\n",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}


def _name(datatype: str) -> str:
    """``pkg/msg/Name`` (or ``pkg/Name``) -> the key ``pkg/Name`` of :data:`MESSAGES`."""
    parts = datatype.split("/")
    return f"{parts[0]}/{parts[-1]}"


def _field_type(line: str, pkg: str) -> str | None:
    """The message type (``pkg/Name``) of a definition line's field, None for primitives."""
    toks = line.split()
    if not toks:
        return None
    base = re.sub(r"\[[^\]]*\]$", "", toks[0])
    if base in _PRIMITIVES:
        return None
    return base if "/" in base else f"{pkg}/{base}"


def dependencies(datatype: str) -> list[str]:
    """The messages ``datatype`` uses, depth first in the order of its fields, each once."""
    out: list[str] = []

    def visit(name: str) -> None:
        pkg = name.split("/")[0]
        for line in MESSAGES[name].splitlines():
            dep = _field_type(line, pkg)
            if dep is not None and dep not in out:
                out.append(dep)
                visit(dep)

    visit(_name(datatype))
    return out


def _qualified(body: str, pkg: str) -> str:
    """Field lines with package-qualified types and single spaces; constants unchanged."""
    lines = []
    for line in body.splitlines():
        toks = line.split()
        if len(toks) == 2:
            if _field_type(line, pkg) is not None and "/" not in toks[0]:
                toks[0] = f"{pkg}/{toks[0]}"
            line = " ".join(toks)
        lines.append(line)
    return "\n".join(lines) + "\n"


def msgdef(datatype: str, *, qualified: bool = False, order: Sequence[str] | None = None) -> str:
    """Concatenated ``ros2msg`` definition of ``datatype`` with its dependencies.

    Parameters
    ----------
    datatype : str
        ``pkg/msg/Name``, e.g. ``sensor_msgs/msg/Image``.
    qualified : bool
        Write the main body's field types package-qualified, with single spaces.
    order : sequence of str, optional
        Order of the dependency sections (``pkg/Name``; the same set as
        :func:`dependencies`); default depth first.
    """
    name = _name(datatype)
    main = MESSAGES[name]
    if qualified:
        main = _qualified(main, name.split("/")[0])
    deps = dependencies(name)
    if order is not None:
        if sorted(order) != sorted(deps):
            raise ValueError(f"order {list(order)} is not the dependency set {deps} of {datatype}")
        deps = list(order)
    parts = [main.rstrip("\n")]
    parts += [f"{SEP}\nMSG: {d}\n{MESSAGES[d].rstrip(chr(10))}" for d in deps]
    return "\n".join(parts) + "\n"


def camera_info(header: dict, width: int, height: int, K, dist=(0.0,) * 5) -> dict:
    """A ``sensor_msgs/msg/CameraInfo`` message: pinhole ``K`` (3, 3) pixels, plumb_bob ``dist``.

    ``P = [K | 0]``, ``R = I``, plumb-bob distortion k1, k2, p1, p2, k3 (default zeros),
    full-image ROI.
    """
    K = np.asarray(K, float)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "header": header, "height": int(height), "width": int(width), "distortion_model": "plumb_bob",
        "d": [float(x) for x in dist], "k": K.ravel().tolist(), "r": np.eye(3).ravel().tolist(),
        "p": P.ravel().tolist(),
        "binning_x": 0, "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }
