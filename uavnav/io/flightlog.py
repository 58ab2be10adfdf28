"""Read camera images, intrinsics, extrinsics and odometry from ROS 2 / Foxglove MCAP logs.

Supported encodings: ROS 2 (CDR messages, ``ros2msg`` schemas, via ``mcap_ros2``) and
Foxglove protobuf (via ``mcap_protobuf``). Topics are found by message type and can be
overridden by name:

======================  ================================================================
role                    message types
======================  ================================================================
image                   ``sensor_msgs/msg/Image`` (mono8, rgb8, bgr8, rgba8, bgra8, mono16,
                        16UC1), ``sensor_msgs/msg/CompressedImage`` (JPEG, PNG),
                        ``foxglove.RawImage``, ``foxglove.CompressedImage``
camera_info             ``sensor_msgs/msg/CameraInfo``, ``foxglove.CameraCalibration``
odom                    ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/PoseWithCovarianceStamped``,
                        ``geometry_msgs/msg/PoseStamped``, ``foxglove.PoseInFrame``
fix                     ``sensor_msgs/msg/NavSatFix``, ``foxglove.LocationFix``
origin                  ``geographic_msgs/msg/GeoPointStamped``, or a fix type on a topic
                        whose name ends in ``origin`` (MAVROS ``gp_origin`` style)
imu                     ``sensor_msgs/msg/Imu`` (its orientation, when given, corrects the
                        odometry's heading drift: :meth:`FlightLog.correct_heading`)
tf                      ``tf2_msgs/msg/TFMessage``, ``foxglove.FrameTransform(s)``
======================  ================================================================

Frames: the odometry pose is ``T_enu_base`` (parent frame = ENU at the geodetic origin,
REP 105 ``odom``; child = ``base_link``, FLU). The camera extrinsic ``T_base_cam`` comes
from the tf tree (``base_link`` -> the image's ``frame_id``, an optical frame: x right,
y down, z forward) or from ``camera_extrinsic``. Each :class:`Frame` carries
``T_enu_cam = T_enu_base(t) @ T_base_cam`` with ``T_enu_base(t)`` interpolated at the
image stamp (positions linearly, orientations by slerp).

Odometry conditioning (optional, used by ``build-riskmap``): :meth:`FlightLog.fuse_twist`
runs a complementary filter of the logged pose with the logged twist (attitude) and dead
reckons the translation with the twist (``Frame.T_motion_cam``), because depth needs the
frame-to-frame motion, whose error is then the twist's (a few mm, a few 0.1 mrad per
frame) instead of the pose's white noise and heading-error crab.
:meth:`FlightLog.odometry_noise` estimates the odometry's white noise from the data.

Robustness: every file is read with a non-seeking stream reader (``mcap.StreamReader``),
so logs without a summary or index, and truncated logs, are read up to the last complete
record (the library's seeking reader returns nothing for a truncated file). The break is
reported in :attr:`FlightLog.damage`. Out-of-order messages are handled by sorting the
odometry and by a small reorder buffer for images. A rosbag2 directory (split bag) is read
as the concatenation of its ``*.mcap`` files.

Memory: :meth:`FlightLog.frames` streams images one at a time. A pre-pass keeps only the
small messages (odometry ~150 bytes per sample, fixes, one CameraInfo, tf_static).
"""

from __future__ import annotations

import heapq
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from uavnav.errors import InputError
from uavnav.geo import LocalFrame

ROLES = ("image", "camera_info", "odom", "fix", "origin", "imu", "tf")

_TYPES = {
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "foxglove.RawImage",
              "foxglove.CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration"),
    "odom": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped",
             "geometry_msgs/msg/PoseStamped", "foxglove.PoseInFrame"),
    "fix": ("sensor_msgs/msg/NavSatFix", "foxglove.LocationFix"),
    "origin": ("geographic_msgs/msg/GeoPointStamped",),
    "imu": ("sensor_msgs/msg/Imu",),
    "tf": ("tf2_msgs/msg/TFMessage", "foxglove.FrameTransform", "foxglove.FrameTransforms"),
}
_ENU_ROOTS = {"odom", "map", "world", "earth", "enu"}
_REORDER = 16  # images held back to undo small out-of-order runs


def normalize_type(name: str) -> str:
    """ROS 2 type names with the ``/msg/`` part (legacy ``pkg/Type`` -> ``pkg/msg/Type``)."""
    parts = name.split("/")
    if len(parts) == 2 and "." not in name:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def _role_of(topic: str, type_name: str) -> str | None:
    if type_name in ("sensor_msgs/msg/NavSatFix", "foxglove.LocationFix") and \
            topic.rstrip("/").endswith("origin"):
        return "origin"
    for role, types in _TYPES.items():
        if type_name in types:
            return role
    return None


# --------------------------------------------------------------------------- data classes


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera of the (undistorted) images.

    K : (3, 3) intrinsics in pixels; dist : distortion coefficients of the raw images
    (OpenCV order k1, k2, p1, p2, k3; frames are already undistorted with them);
    T_base_cam : (4, 4) camera optical frame -> base_link.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_base_cam: np.ndarray
    frame_id: str = "camera_optical"


@dataclass(frozen=True)
class Frame:
    """One camera image with its pose.

    index : running number of the frame (0 first); stamp : s; image : (H, W) uint8 (or
    float32 0..255 for 16-bit sources), undistorted;
    T_enu_cam : (4, 4) camera optical frame -> ENU (m); pose_cov : (6, 6) odometry pose
    covariance [x, y, z, roll, pitch, yaw] (m^2, rad^2) or None when the log has none;
    T_motion_cam : (4, 4) camera pose in a locally consistent dead-reckoning frame (use
    for frame-to-frame motion only; equals T_enu_cam without twist fusion).
    """

    stamp: float
    image: np.ndarray
    T_enu_cam: np.ndarray
    pose_cov: np.ndarray | None
    index: int = 0
    frame_id: str = "camera_optical"
    T_motion_cam: np.ndarray | None = None


@dataclass
class TopicInfo:
    topic: str
    type: str
    encoding: str
    count: int
    role: str | None
    decodable: bool = True


@dataclass
class Damage:
    """Where a log stopped being readable."""

    file: str
    offset: int
    size: int
    messages: int
    reason: str

    def __str__(self) -> str:
        return (f"{self.file}: damaged or truncated after byte {self.offset} of {self.size} "
                f"({self.reason}); recovered {self.messages} complete messages before the break")


@dataclass
class Inventory:
    topics: list[TopicInfo]
    selected: dict[str, str | None]
    damage: list[Damage] = field(default_factory=list)
    has_summary: bool = False
    messages: int = 0

    def format(self) -> str:
        lines = [f"{'topic':<40} {'type':<44} {'enc':<9} {'count':>7}  role"]
        for t in sorted(self.topics, key=lambda t: t.topic):
            role = t.role or "-"
            if t.role and self.selected.get(t.role) == t.topic:
                role += " (selected)"
            if not t.decodable:
                role += " [cannot decode]"
            lines.append(f"{t.topic:<40} {t.type:<44} {t.encoding:<9} {t.count:>7}  {role}")
        lines.append(f"{self.messages} messages; summary section: {'yes' if self.has_summary else 'no'}")
        for d in self.damage:
            lines.append(f"WARNING: {d}")
        return "\n".join(lines)

    def listing(self) -> str:
        """One line naming what is in the log (for error messages)."""
        if not self.topics:
            return "the log holds no channels"
        return "the log holds: " + ", ".join(f"{t.topic} [{t.type}, {t.count}]"
                                             for t in sorted(self.topics, key=lambda t: t.topic))


# --------------------------------------------------------------------------- low-level reading


def _log_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=lambda p: [int(s) if s.isdigit() else s
                                                           for s in re.split(r"(\d+)", p.name)])
        if not files:
            raise InputError(f"{path}: directory holds no .mcap files")
        return files
    if not path.exists():
        raise InputError(f"{path}: no such file")
    return [path]


class _Decoders:
    """Per-channel decoders (ROS 2 CDR and protobuf); None when undecodable."""

    def __init__(self):
        from mcap_protobuf.decoder import DecoderFactory as PbFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        self._factories = [Ros2Factory(), PbFactory()]
        self._cache: dict[tuple[int, int], object] = {}
        self.errors: dict[str, str] = {}

    def get(self, channel, schema):
        key = (id(channel), id(schema))
        if key in self._cache:
            return self._cache[key]
        dec = None
        for fac in self._factories:
            try:
                dec = fac.decoder_for(channel.message_encoding, schema)
            except Exception as exc:  # bad schema text: refuse the channel, keep reading
                self.errors[channel.topic] = f"schema {schema.name if schema else '?'}: {exc}"
                dec = None
            if dec is not None:
                break
        self._cache[key] = dec
        return dec


def _iter_records(files: list[Path], damage: list[Damage], state: dict) -> Iterator[tuple]:
    """Yield (channel, schema, message) over all files, stopping cleanly at damage."""
    from mcap.records import Channel, ChunkIndex, Footer, Message, MessageIndex, Schema, Statistics
    from mcap.stream_reader import StreamReader

    for f in files:
        size = f.stat().st_size
        schemas: dict[int, object] = {}
        channels: dict[int, object] = {}
        n = 0
        with open(f, "rb") as fh:
            reader = StreamReader(fh, record_size_limit=max(size, 1 << 20))
            stream = reader._stream
            good = 0
            it = reader.records
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    break
                except Exception as exc:  # truncation / corruption: keep what was read
                    reason = type(exc).__name__
                    if str(exc):
                        reason += f": {exc}"[:120]
                    if good == 0 and n == 0:
                        if type(exc).__name__ == "InvalidMagic":
                            raise InputError(f"{f}: not an MCAP file (its first bytes are not the "
                                             "MCAP magic)") from None
                        reason = f"not a readable MCAP file ({reason})"
                    damage.append(Damage(str(f), good, size, n, reason))
                    break
                good = stream.count
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    n += 1
                    yield ch, schemas.get(ch.schema_id), rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    state.setdefault("channels", {})[(str(f), rec.id)] = (rec, schemas.get(rec.schema_id))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, (Footer, Statistics)):
                    state["summary"] = True
                elif isinstance(rec, (ChunkIndex, MessageIndex)):
                    state["index"] = True


def _stamp(msg, log_time_ns: int) -> float:
    """Header stamp (ROS) or timestamp (Foxglove) in seconds; log time when zero."""
    st = None
    h = getattr(msg, "header", None)
    if h is not None and hasattr(h, "stamp"):
        st = h.stamp.sec + h.stamp.nanosec * 1e-9
    elif hasattr(msg, "timestamp"):
        st = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9
    if not st:
        st = log_time_ns * 1e-9
    return float(st)


def _frame_id(msg) -> str:
    h = getattr(msg, "header", None)
    if h is not None and hasattr(h, "frame_id"):
        return h.frame_id
    return getattr(msg, "frame_id", "")


def _quat(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _transform(t, q) -> np.ndarray:
    T = np.eye(4)
    qq = _quat(q)
    if np.linalg.norm(qq) < 1e-9:
        qq = np.array([0.0, 0.0, 0.0, 1.0])
    T[:3, :3] = Rotation.from_quat(qq).as_matrix()
    T[:3, 3] = _vec(t)
    return T


def decode_image(msg) -> np.ndarray:
    """Grey image from ``sensor_msgs`` / Foxglove raw or compressed images.

    Returns (H, W) uint8, or float32 in 0..255 for 16-bit sources.
    """
    if hasattr(msg, "format") and not hasattr(msg, "width"):  # compressed
        buf = np.frombuffer(bytes(msg.data), np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"cannot decode compressed image (format {msg.format!r})")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if img.dtype == np.uint16:
            img = img.astype(np.float32) / 257.0
        return img
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    big = bool(getattr(msg, "is_bigendian", 0))
    chans = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4,
             "mono16": 2, "16uc1": 2}
    if enc not in chans:
        raise InputError(f"unsupported image encoding {msg.encoding!r} "
                         "(supported: mono8, rgb8, bgr8, rgba8, bgra8, mono16)")
    bpp = chans[enc]
    step = step or w * bpp
    if data.size < h * step:
        raise InputError(f"image data too short ({data.size} bytes for {h}x{step})")
    rows = data[: h * step].reshape(h, step)[:, : w * bpp]
    if enc in ("mono16", "16uc1"):
        img = rows.copy().view(">u2" if big else "<u2").reshape(h, w)
        return img.astype(np.float32) / 257.0
    if bpp == 1:
        return np.ascontiguousarray(rows)
    img = rows.reshape(h, w, bpp)
    code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY,
            "rgba8": cv2.COLOR_RGBA2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY}[enc]
    return cv2.cvtColor(np.ascontiguousarray(img), code)


def parse_intrinsics(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]`` (pixels) -> K (3,3), dist (5,)."""
    try:
        v = [float(s) for s in text.replace(" ", "").split(",") if s]
    except ValueError:
        raise InputError(f"--intrinsics {text!r}: expected fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]") from None
    if len(v) not in (4, 8, 9):
        raise InputError(f"--intrinsics {text!r}: expected 4, 8 or 9 numbers")
    K = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
    dist = np.zeros(5)
    dist[: len(v) - 4] = v[4:]
    return K, dist


def parse_extrinsic(text: str) -> np.ndarray:
    """``x,y,z,qx,qy,qz,qw`` or ``x,y,z,roll,pitch,yaw`` (m, rad; camera optical frame in
    base_link, like ``static_transform_publisher``) -> T_base_cam (4,4)."""
    try:
        v = [float(s) for s in text.replace(" ", "").split(",") if s]
    except ValueError:
        raise InputError(f"--camera-extrinsic {text!r}: not numbers") from None
    T = np.eye(4)
    if len(v) == 7:
        q = np.array(v[3:])
        if np.linalg.norm(q) < 1e-9:
            raise InputError("--camera-extrinsic: zero quaternion")
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
    elif len(v) == 6:
        T[:3, :3] = Rotation.from_euler("xyz", v[3:]).as_matrix()
    else:
        raise InputError(f"--camera-extrinsic {text!r}: expected 6 or 7 numbers")
    T[:3, 3] = v[:3]
    return T


def _qmul(a, b):
    """Hamilton product of scalar-last quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def _qhalf(q):
    """Half of a rotation (scalar-last, w >= 0 assumed for small rotations)."""
    w = np.sqrt(max(0.5 * (1.0 + q[3]), 0.0))
    if w < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([q[0] / (2 * w), q[1] / (2 * w), q[2] / (2 * w), w])


def _qrot(q, v):
    """Rotate vector v by quaternion q (scalar-last)."""
    u = q[:3]
    w = q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def local_tmerc(lon0: float, lat0: float) -> str:
    """PROJ string of a transverse Mercator CRS centred on (lon0, lat0), metres."""
    return (f"+proj=tmerc +lat_0={lat0:.9f} +lon_0={lon0:.9f} +k=1 +x_0=0 +y_0=0 "
            "+datum=WGS84 +units=m +no_defs")


# --------------------------------------------------------------------------- the log


class FlightLog:
    """A flight log opened for reading (use :func:`open_log`)."""

    def __init__(self, path, *, image_topic=None, camera_info_topic=None, odom_topic=None,
                 fix_topic=None, imu_topic=None, tf_topic=None, origin_topic=None,
                 intrinsics=None, camera_extrinsic=None, require_images: bool = True):
        self.path = Path(path)
        self.files = _log_files(self.path)
        self._overrides = {"image": image_topic, "camera_info": camera_info_topic,
                           "odom": odom_topic, "fix": fix_topic, "imu": imu_topic,
                           "tf": tf_topic, "origin": origin_topic}
        self._intrinsics = parse_intrinsics(intrinsics) if isinstance(intrinsics, str) else intrinsics
        self._extrinsic = (parse_extrinsic(camera_extrinsic) if isinstance(camera_extrinsic, str)
                           else camera_extrinsic)
        self.damage: list[Damage] = []
        self.warnings: list[str] = []
        self._scanned = False
        self._require_images = require_images
        self._undistort_maps = None

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        self._undistort_maps = None

    # ------------------------------------------------------------------ pre-pass

    def _decoders(self) -> _Decoders:
        return _Decoders()

    def _scan(self) -> None:
        """One streaming pass: inventory, odometry, fixes, tf, first camera info, origin."""
        if self._scanned:
            return
        state: dict = {}
        counts: dict[str, int] = {}
        dec = self._decoders()
        small_roles = ("camera_info", "odom", "fix", "origin", "tf", "imu")
        odom: dict[str, list] = {"t": [], "p": [], "q": [], "cov": [], "tw": [], "twcov": []}
        fixes: list[tuple[float, float, float, float]] = []
        imu: list[tuple] = []  # t, quaternion (x, y, z, w), yaw variance, angular velocity (3)
        tfs: dict[tuple[str, str], np.ndarray] = {}
        self._camera_info = None
        self._imu_frame = ""
        self._origin_geo = None
        self._odom_frames = ("", "")
        self._image_stamps: list[float] = []
        self._image_frame_id = ""
        topic_role: dict[str, str | None] = {}
        topic_type: dict[str, tuple[str, str]] = {}
        undecodable: set[str] = set()
        nmsg = 0
        for ch, schema, msg in _iter_records(self.files, self.damage, state):
            nmsg += 1
            topic = ch.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic not in topic_type:
                tname = normalize_type(schema.name) if schema is not None else "(no schema)"
                topic_type[topic] = (tname, ch.message_encoding)
                topic_role[topic] = _role_of(topic, tname)
            role = self._role_for_topic(topic, topic_role, counts)
            if role is None or (role not in small_roles and role != "image"):
                continue
            if role == "image":
                continue  # images are decoded in frames(); stamps come from the header there
            d = dec.get(ch, schema)
            if d is None:
                undecodable.add(topic)
                continue
            try:
                m = d(msg.data)
            except Exception as exc:
                self.warnings.append(f"{topic}: undecodable message skipped ({type(exc).__name__})")
                undecodable.add(topic)
                continue
            t = _stamp(m, msg.log_time)
            if role == "odom":
                self._add_odom(m, t, odom)
            elif role == "fix":
                if not hasattr(m, "status") or m.status.status >= 0:
                    fixes.append((t, m.longitude, m.latitude, m.altitude))
            elif role == "imu":
                # covariance[0] = -1 marks a field the IMU does not provide (REP 145)
                oc = getattr(m, "orientation_covariance", None)
                wc = getattr(m, "angular_velocity_covariance", None)
                q = np.full(4, np.nan)
                if oc is not None and len(oc) == 9 and oc[0] >= 0:
                    qq = _quat(m.orientation)
                    if np.all(np.isfinite(qq)) and np.linalg.norm(qq) > 1e-9:
                        q = qq / np.linalg.norm(qq)
                has_w = wc is None or len(wc) != 9 or wc[0] >= 0
                w = _vec(m.angular_velocity) if has_w else np.full(3, np.nan)
                if np.isfinite(q).all() or np.isfinite(w).all():
                    imu.append((t, *q, float(oc[8]) if oc is not None and len(oc) == 9 else np.nan, *w))
                    self._imu_frame = m.header.frame_id.lstrip("/")
            elif role == "origin":
                if self._origin_geo is None:
                    pos = getattr(m, "position", m)
                    self._origin_geo = (float(pos.longitude), float(pos.latitude), float(pos.altitude))
            elif role == "camera_info":
                if self._camera_info is None:
                    self._camera_info = m
            elif role == "tf":
                for tr in getattr(m, "transforms", [m]):
                    if hasattr(tr, "transform"):  # geometry_msgs/TransformStamped
                        key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                        tfs[key] = _transform(tr.transform.translation, tr.transform.rotation)
                    else:
                        key = (tr.parent_frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                        tfs[key] = _transform(tr.translation, tr.rotation)
        self._nmsg = nmsg
        self._state = state
        topics = []
        for (_f, _cid), (ch, schema) in state.get("channels", {}).items():
            if ch.topic in {t.topic for t in topics}:
                continue
            tname = normalize_type(schema.name) if schema is not None else "(no schema)"
            enc_ok = ch.message_encoding in ("cdr", "protobuf")
            topics.append(TopicInfo(ch.topic, tname, ch.message_encoding, counts.get(ch.topic, 0),
                                    _role_of(ch.topic, tname),
                                    decodable=enc_ok and ch.topic not in undecodable))
        self._topics = topics
        self._selected = self._select(topics)
        # odometry arrays, sorted by time (out-of-order logs), duplicates dropped
        if odom["t"]:
            t = np.asarray(odom["t"])
            order = np.argsort(t, kind="stable")
            t = t[order]
            keep = np.concatenate([[True], np.diff(t) > 0])
            self._odom_t = t[keep]
            self._odom_p = np.asarray(odom["p"])[order][keep]
            self._odom_q = np.asarray(odom["q"])[order][keep]
            cov = odom["cov"]
            self._odom_cov = (np.asarray(cov, dtype=np.float32)[order][keep]
                              if cov and all(c is not None for c in cov) else None)
            tw = odom["tw"]
            self._odom_twist = (np.asarray(tw, float)[order][keep]
                                if tw and len(tw) == len(odom["t"]) and np.any(tw) else None)
            twc = [c for c in odom["twcov"] if c is not None]
            self._twist_var = np.median(np.asarray(twc), axis=0) if twc else None
            if np.any(np.diff(t) < 0) or np.any(np.diff(np.asarray(odom["t"])) < 0):
                self.warnings.append("odometry messages were out of order; sorted by stamp")
        else:
            self._odom_t = np.zeros(0)
            self._odom_p = np.zeros((0, 3))
            self._odom_q = np.zeros((0, 4))
            self._odom_cov = None
            self._odom_twist = None
            self._twist_var = None
        self._fixes = np.asarray(fixes, dtype=float).reshape(-1, 4)
        imu_a = np.asarray(imu, dtype=float).reshape(-1, 9)
        self._imu = imu_a[np.argsort(imu_a[:, 0], kind="stable")] if imu_a.size else imu_a
        self._tfs = tfs
        self._scanned = True

    def _role_for_topic(self, topic, topic_role, counts) -> str | None:
        for role, name in self._overrides.items():
            if name is not None and name == topic:
                tr = topic_role.get(topic)
                ok = tr in (None, role) or {tr, role} == {"fix", "origin"}
                return role if ok else None  # wrong type: refused in _select
        role = topic_role.get(topic)
        if role is not None and self._overrides.get(role) is not None:
            return None  # the user chose another topic for this role
        return role

    def _select(self, topics: list[TopicInfo]) -> dict[str, str | None]:
        names = {t.topic for t in topics}
        sel: dict[str, str | None] = {}
        for role in ROLES:
            over = self._overrides.get(role)
            if over is not None:
                if over not in names:
                    raise InputError(f"--{role.replace('_', '-')}-topic {over}: no such topic; "
                                     + self._inventory().listing())
                t = next(t for t in topics if t.topic == over)
                if t.role is not None and t.role != role and not (role == "fix" and t.role == "origin"):
                    raise InputError(f"--{role.replace('_', '-')}-topic {over}: type {t.type} is not a "
                                     f"{role} type ({', '.join(_TYPES[role])})")
                sel[role] = over
                continue
            cands = [t for t in topics if t.role == role and t.count > 0 and t.decodable]
            if role == "tf":
                cands.sort(key=lambda t: ("static" not in t.topic, t.topic))
            elif role == "image":
                # raw before compressed; then the busiest
                cands.sort(key=lambda t: ("Compressed" in t.type, "compressed" in t.topic, -t.count))
            else:
                cands.sort(key=lambda t: -t.count)
            sel[role] = cands[0].topic if cands else None
        return sel

    def _add_odom(self, m, t, odom) -> None:
        if hasattr(m, "child_frame_id"):  # nav_msgs/Odometry
            pose, cov = m.pose.pose, np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
            self._odom_frames = (m.header.frame_id, m.child_frame_id)
        elif hasattr(m, "pose") and hasattr(m.pose, "covariance"):  # PoseWithCovarianceStamped
            pose, cov = m.pose.pose, np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
            self._odom_frames = (m.header.frame_id, self._odom_frames[1])
        else:  # PoseStamped, foxglove.PoseInFrame
            pose, cov = m.pose, None
            self._odom_frames = (_frame_id(m), self._odom_frames[1])
        if cov is not None and not np.any(cov):
            cov = None
        q = _quat(pose.orientation)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            return
        odom["t"].append(t)
        odom["p"].append(_vec(pose.position))
        odom["q"].append(q / np.linalg.norm(q))
        odom["cov"].append(cov)
        if hasattr(m, "twist"):  # body-frame (child frame) linear and angular velocity
            tw = m.twist.twist
            odom["tw"].append(np.concatenate([_vec(tw.linear), _vec(tw.angular)]))
            tc = np.diag(np.asarray(m.twist.covariance, float).reshape(6, 6))
            odom["twcov"].append(tc if np.all(tc > 0) else None)

    # ------------------------------------------------------------------ public API

    def _inventory(self) -> Inventory:
        return Inventory(self._topics, getattr(self, "_selected", {}), self.damage,
                         bool(self._state.get("summary")), self._nmsg)

    def inventory(self) -> Inventory:
        """Channels, types, counts, the topic selected for each role, and damage found."""
        self._scan()
        return self._inventory()

    @property
    def topics(self) -> dict[str, str | None]:
        """Topic selected for each role (``image``, ``camera_info``, ``odom``, ...)."""
        self._scan()
        return dict(self._selected)

    def _need(self, role: str, what: str) -> str:
        topic = self.topics[role]
        if topic is None:
            raise InputError(f"{self.path}: no {what} topic found; {self._inventory().listing()}")
        return topic

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Odometry stamps (M,) s and base_link positions (M, 3) ENU m (cheap pre-pass)."""
        self._scan()
        self._need("odom", "odometry")
        if self._odom_t.size == 0:
            raise InputError(f"{self.path}: odometry topic {self.topics['odom']} has no usable messages")
        return self._odom_t.copy(), self._odom_p.copy()

    @property
    def origin_geodetic(self) -> tuple[float, float, float] | None:
        """(lon deg, lat deg, ellipsoidal h m) of the odometry frame's origin, or None.

        From the origin topic when present; else anchored by averaging
        ``fix - odometry position`` over all fixes (ENU tangent at the first fix).
        """
        self._scan()
        if self._origin_geo is not None:
            return self._origin_geo
        if len(self._fixes) == 0 or self._odom_t.size == 0:
            return None
        f = self._fixes
        inside = (f[:, 0] >= self._odom_t[0]) & (f[:, 0] <= self._odom_t[-1])
        if not inside.any():
            return None
        f = f[inside]
        ref = LocalFrame(f[0, 1], f[0, 2], f[0, 3], "EPSG:4326")
        enu_fix = ref.geodetic_to_enu(f[:, 1], f[:, 2], f[:, 3])
        p = np.stack([np.interp(f[:, 0], self._odom_t, self._odom_p[:, i]) for i in range(3)], axis=1)
        off = np.mean(enu_fix - p, axis=0)
        lon, lat, h = ref.enu_to_geodetic(off)
        self._origin_geo = (float(lon), float(lat), float(h))
        self.warnings.append("no odometry origin topic: origin anchored on the GNSS fixes")
        return self._origin_geo

    def map_frame(self, crs: str | None = None, geoid_offset: float = 0.0) -> LocalFrame | None:
        """LocalFrame of the odometry origin in ``crs`` (default: local tmerc at the origin)."""
        g = self.origin_geodetic
        if g is None:
            return None
        return LocalFrame(g[0], g[1], g[2], crs or local_tmerc(g[0], g[1]), geoid_offset)

    @property
    def origin(self) -> LocalFrame | None:
        """LocalFrame of the odometry origin (local tmerc CRS, geoid offset 0), or None."""
        return self.map_frame()

    @property
    def camera(self) -> CameraModel:
        """Intrinsics (of the undistorted frames) and extrinsic of the selected camera."""
        self._scan()
        if hasattr(self, "_camera"):
            return self._camera
        img_topic = self._need("image", "image")
        info = self._camera_info
        width = height = 0
        frame_id = ""
        if self._intrinsics is not None:
            K, dist = self._intrinsics
        elif info is not None:
            if hasattr(info, "k"):
                K = np.asarray(info.k, float).reshape(3, 3)
                dist = np.asarray(info.d, float)
            else:
                K = np.asarray(info.K, float).reshape(3, 3)
                dist = np.asarray(info.D, float)
            model = getattr(info, "distortion_model", "")
            if dist.size and np.any(dist) and model not in ("plumb_bob", "rational_polynomial", ""):
                raise InputError(f"camera distortion model {model!r} not supported "
                                 "(plumb_bob or rational_polynomial); pass --intrinsics")
            if K[0, 0] <= 0:
                raise InputError("camera info has no intrinsics (K is zero); pass --intrinsics")
            width, height = int(info.width), int(info.height)
            frame_id = _frame_id(info)
        else:
            raise InputError(f"{self.path}: no camera info topic found for {img_topic}; "
                             "pass --intrinsics fx,fy,cx,cy")
        first = self._first_image()
        if first is not None:
            img, fid = first
            height, width = img.shape
            frame_id = fid or frame_id
        if width <= 0 or height <= 0:
            raise InputError(f"{img_topic}: no decodable image")
        frame_id = (frame_id or "camera_optical").lstrip("/")
        self._camera = CameraModel(K, dist, width, height, self._extrinsic_for(frame_id), frame_id)
        return self._camera

    def _extrinsic_for(self, cam_frame: str) -> np.ndarray:
        if self._extrinsic is not None:
            return np.asarray(self._extrinsic, float)
        base = self._odom_frames[1].lstrip("/")
        parents = {c: (p, T) for (p, c), T in self._tfs.items()}

        def chain(frame):  # T_root_frame and the root
            T = np.eye(4)
            seen = set()
            while frame in parents and frame not in seen:
                seen.add(frame)
                p, Tpc = parents[frame]
                if p in _ENU_ROOTS:
                    break
                T = Tpc @ T
                frame = p
            return frame, T

        root, T_root_cam = chain(cam_frame)
        if cam_frame == base:
            return np.eye(4)
        if not base:
            base = root
        if base == root and (cam_frame in parents):
            return T_root_cam
        if base in parents or base == root:
            rb, T_rb = chain(base)
            if rb == root:
                return np.linalg.inv(T_rb) @ T_root_cam
        raise InputError(f"no transform from {base or 'base_link'} to {cam_frame} in the tf topics; "
                         "pass --camera-extrinsic x,y,z,qx,qy,qz,qw")

    def _first_image(self):
        for img, _t, fid in self._iter_images(limit=1):
            return img, fid
        return None

    def _iter_images(self, limit: int | None = None):
        """Raw images (decoded, not undistorted) in file order: (image, stamp, frame_id)."""
        topic = self._selected["image"]
        dec = self._decoders()
        n = 0
        sink: list[Damage] = []
        for ch, schema, msg in _iter_records(self.files, sink, {}):
            if ch.topic != topic:
                continue
            d = dec.get(ch, schema)
            if d is None:
                raise InputError(f"{topic}: cannot decode messages (encoding {ch.message_encoding!r})")
            try:
                m = d(msg.data)
                img = decode_image(m)
            except InputError:
                raise
            except Exception as exc:
                self.warnings.append(f"{topic}: bad image skipped ({type(exc).__name__})")
                continue
            yield img, _stamp(m, msg.log_time), _frame_id(m).lstrip("/")
            n += 1
            if limit is not None and n >= limit:
                return

    def _savgol(self, window_s: float):
        """Savitzky-Golay (quadratic) smoother over ``window_s`` s of odometry, or None."""
        t = self._odom_t
        if t.size < 7:
            return None
        dt = np.diff(t)
        med = float(np.median(dt))
        if med <= 0 or np.std(dt) > 0.25 * med:
            return None
        n = int(round(window_s / med)) | 1
        if n > t.size:  # short log: the longest odd window that fits
            n = t.size if t.size % 2 else t.size - 1
        if n < 7:
            return None
        return n

    def odometry_noise(self, window_s: float = 1.0) -> dict:
        """High-frequency (white) odometry noise, estimated from the data.

        Residuals of a local quadratic fit over ``window_s`` s (Savitzky-Golay): for a
        linear smoother S, E r^2 = sigma^2 (1 - S_ii). Robust (MAD) per axis, then the
        RMS over axes. Returns ``pos`` (m), ``att`` (rad), ``rate`` (Hz) and the noise
        gain ``gain`` of that smoother (std after smoothing = sqrt(gain) * std before).
        """
        from scipy.signal import savgol_coeffs, savgol_filter

        self._scan()
        n = self._savgol(window_s)
        if n is None:
            return {"pos": float("nan"), "att": float("nan"), "rate": float("nan"), "gain": 1.0}
        c = savgol_coeffs(n, 2)
        s_ii = float(c[n // 2])
        p = self._odom_p_raw if hasattr(self, "_odom_p_raw") else self._odom_p
        q = self._odom_q_raw if hasattr(self, "_odom_q_raw") else self._odom_q
        rv = Rotation.from_quat(q)
        rel = (rv[:-1].inv() * rv[1:]).as_rotvec()          # incremental rotations
        att = np.concatenate([np.zeros((1, 3)), np.cumsum(rel, axis=0)])

        def white(a):
            r = a - savgol_filter(a, n, 2, axis=0, mode="interp")
            mad = np.median(np.abs(r - np.median(r, axis=0)), axis=0) * 1.4826
            return float(np.sqrt(np.mean(mad**2) / max(1.0 - s_ii, 1e-6)))

        return {"pos": white(p), "att": white(att), "rate": 1.0 / float(np.median(np.diff(self._odom_t))),
                "gain": float(np.sum(c * c))}

    def smooth_odometry(self, window_s: float, attitude: bool = False) -> bool:
        """Smooth the odometry (quadratic Savitzky-Golay over ``window_s`` s) in place.

        Removes the white part of the odometry error before poses are interpolated (the
        frame-to-frame motion limits the depth accuracy). Returns False (and leaves the
        odometry as it is) when the odometry is too short or irregularly sampled.
        """
        from scipy.signal import savgol_filter

        self._scan()
        n = self._savgol(window_s)
        if n is None:
            return False
        if not hasattr(self, "_odom_p_raw"):
            self._odom_p_raw, self._odom_q_raw = self._odom_p, self._odom_q
        p, q = self._odom_p_raw, self._odom_q_raw.copy()
        flip = np.concatenate([[False], np.cumsum(np.sum(q[1:] * q[:-1], axis=1) < 0) % 2 == 1])
        q[flip] *= -1  # continuous quaternion sign before averaging components
        self._odom_p = savgol_filter(p, n, 2, axis=0, mode="interp")
        if attitude:  # off by default: real attitude jitter is faster than the window
            qs = savgol_filter(q, n, 2, axis=0, mode="interp")
            self._odom_q = qs / np.linalg.norm(qs, axis=1, keepdims=True)
        return True

    def correct_heading(self, window: float = 4.0) -> dict | None:
        """Remove the odometry's heading drift with the IMU's orientation (in place).

        The logged odometry orientations are rotated about the ENU up axis by the slowly
        varying offset between their heading and the AHRS's (:func:`uavnav.heading.heading_offset`,
        a quadratic fit over ``window`` s), and the yaw variance of the pose covariance is
        set to the fit's. The corrected orientations are what :meth:`pose_at` returns (the
        map poses); :meth:`motion_pose_at` keeps the odometry's own, whose frame-to-frame
        rotation is already good. Call after :meth:`fuse_twist`. The IMU frame is taken to
        be the odometry's child frame unless the tf tree links the two (its rotation is
        removed).

        Returns the figures used (``sigma`` rad, ``max_offset`` rad, ``n_imu``) or None
        when the log has no IMU orientation (odometry left as it is).
        """
        from uavnav.vision.heading import apply_heading_offset, heading_offset

        self._scan()
        imu = self._imu
        imu = imu[np.all(np.isfinite(imu[:, 1:5]), axis=1)] if imu.size else imu
        if imu.shape[0] < 8 or self._odom_t.size < 3:
            return None
        q_imu = imu[:, 1:5]
        base = self._odom_frames[1].lstrip("/")
        T_bi = self._tfs.get((base, self._imu_frame))
        if T_bi is not None and self._imu_frame and self._imu_frame != base:
            q_imu = (Rotation.from_quat(q_imu) * Rotation.from_matrix(T_bi[:3, :3]).inv()).as_quat()
        stated = float(np.sqrt(np.median(imu[:, 5]))) if np.all(imu[:, 5] > 0) else None
        try:
            off, sigma = heading_offset(self._odom_t, self._odom_q, imu[:, 0], q_imu, window, stated)
        except ValueError:
            return None
        ok = np.isfinite(off)
        if not ok.any():
            return None
        # outside the IMU span, hold the nearest offset
        off = np.interp(self._odom_t, self._odom_t[ok], off[ok])
        self._odom_q_map = apply_heading_offset(self._odom_q, off)
        if self._odom_cov is not None:
            cov = self._odom_cov.astype(float)
            cov[:, 5, :] = 0.0
            cov[:, :, 5] = 0.0
            cov[:, 5, 5] = sigma**2 + np.minimum(cov[:, 3, 3], cov[:, 4, 4])
            self._odom_cov = cov.astype(np.float32)
        return {"sigma": float(sigma), "max_offset": float(np.max(np.abs(off))), "n_imu": int(imu.shape[0])}

    def _fuse_gyro(self, w_mid: np.ndarray, bias_window: float = 10.0) -> dict | None:
        """Odometry angular rate over each odometry interval averaged with the IMU gyro's.

        The two are independent measurements of the body rate: the twist's (white noise)
        and the gyro's (white noise, more samples, plus a slowly walking bias). The bias
        is the moving average of gyro - twist over ``bias_window`` s; the two rates are
        then weighted by their white-noise variances, estimated from the data (MAD of
        second differences). Returns ``w`` (N-1, 3) rad/s, the IMU's ``weight`` and the
        fused/twist variance ratio ``var_ratio``, or None without a usable gyro.
        """
        from scipy.integrate import cumulative_trapezoid
        from scipy.ndimage import uniform_filter1d

        imu = self._imu
        imu = imu[np.all(np.isfinite(imu[:, 6:9]), axis=1)] if imu.size else imu
        t = self._odom_t
        if imu.shape[0] < 100:
            return None
        ti, wi = imu[:, 0], imu[:, 6:9]
        base = self._odom_frames[1].lstrip("/")
        T_bi = self._tfs.get((base, self._imu_frame))
        if T_bi is not None and self._imu_frame and self._imu_frame != base:
            wi = wi @ T_bi[:3, :3].T  # IMU frame -> base_link
        keep = np.concatenate([[True], np.diff(ti) > 0])
        ti, wi = ti[keep], wi[keep]
        inside = (t[:-1] >= ti[0]) & (t[1:] <= ti[-1])
        if inside.sum() < 50:
            return None
        W = cumulative_trapezoid(wi, ti, axis=0, initial=0.0)
        Wt = np.stack([np.interp(t, ti, W[:, k]) for k in range(3)], axis=1)
        dt = np.diff(t)
        w_imu = (Wt[1:] - Wt[:-1]) / dt[:, None]  # mean gyro rate over each interval
        d = np.where(inside[:, None], w_imu - w_mid, np.nan)
        k = max(int(round(bias_window / float(np.median(dt)))), 3)
        dd = np.where(np.isfinite(d), d, 0.0)
        cnt = uniform_filter1d(np.isfinite(d[:, 0]).astype(float), k, mode="nearest")
        bias = uniform_filter1d(dd, k, axis=0, mode="nearest") / np.maximum(cnt, 1e-9)[:, None]

        def white_var(x):  # per-sample white-noise variance from second differences
            d2 = np.diff(x, 2, axis=0)
            return (1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)) ** 2 / 6.0

        var_g = white_var(wi)  # per IMU sample
        var_o = white_var(self._odom_twist[:, 3:]) / 2.0  # the trapezoid mean of 2 samples
        n_g = np.maximum(dt * (1.0 / float(np.median(np.diff(ti)))), 1.0)
        var_i = var_g[None, :] / n_g[:, None]
        wgt = var_o[None, :] / (var_o[None, :] + var_i)
        fused = w_mid + wgt * (w_imu - bias - w_mid)
        w = np.where(inside[:, None], fused, w_mid)
        ratio = float(np.mean(np.where(inside[:, None], var_i / (var_o[None, :] + var_i), 1.0)))
        return {"w": w, "weight": float(np.mean(wgt[inside])), "var_ratio": ratio}

    def fuse_twist(self, tau: float = 1.0, use_imu_gyro: bool = True) -> dict | None:
        """Complementary filter of the odometry pose with its own twist (in place).

        Between consecutive odometry samples the pose is propagated with the body-frame
        twist (gyro and velocity: low noise, high bandwidth) and pulled towards the
        logged pose with gain dt/tau (which carries the low-frequency truth). The
        frame-to-frame camera motion then has the twist's small error instead of the
        pose's white noise. With ``use_imu_gyro`` and an IMU in the log, the twist's
        angular rate is averaged with the IMU gyro's (:meth:`_fuse_gyro`). Returns the
        per-sample noise figures used (``lin`` m/s, ``ang`` rad/s, ``pos`` m, ``att``
        rad, ``dt`` s, ``alpha``, ``gyro_weight``) or None when the log has no twist
        (odometry is left as it is).
        """
        self._scan()
        tw = self._odom_twist
        t = self._odom_t
        if tw is None or t.size < 3 or tau <= 0:
            return None
        if not hasattr(self, "_odom_p_raw"):
            self._odom_p_raw, self._odom_q_raw = self._odom_p, self._odom_q
        p_o, q_o = self._odom_p_raw, self._odom_q_raw
        dt = np.diff(t)
        n = t.size
        # increments from the twist (trapezoid), in the body frame
        w_mid = 0.5 * (tw[1:, 3:] + tw[:-1, 3:])
        v_mid = 0.5 * (tw[1:, :3] + tw[:-1, :3])
        gyro = self._fuse_gyro(w_mid) if use_imu_gyro else None
        if gyro is not None:
            w_mid = gyro["w"]
        dq = Rotation.from_rotvec(w_mid * dt[:, None]).as_quat()
        p = np.empty_like(p_o)
        q = np.empty_like(q_o)
        p[0], q[0] = p_o[0], q_o[0]
        alpha = np.clip(dt / tau, 0.0, 1.0)
        qc = q_o[0].copy()
        pc = p_o[0].copy()
        p_dr = np.empty_like(p_o)
        p_dr[0] = p_o[0]
        for i in range(n - 1):  # a scalar recursion over odometry samples (not pixels)
            qm = _qmul(qc, dq[i])
            rm = _qrot(_qmul(qc, _qhalf(dq[i])), v_mid[i] * dt[i])
            p_dr[i + 1] = p_dr[i] + rm
            pm = pc + rm
            qt = q_o[i + 1]
            if np.dot(qm, qt) < 0:
                qt = -qt
            a = alpha[i]
            qc = (1 - a) * qm + a * qt
            qc /= np.sqrt(np.dot(qc, qc))
            pc = (1 - a) * pm + a * p_o[i + 1]
            p[i + 1], q[i + 1] = pc, qc
        self._odom_p, self._odom_q = p, q
        # dead reckoning with the same attitude: its frame-to-frame translation is the
        # body-frame velocity integral, free of the pose's crab error (heading error x
        # track), which the positions keep at low frequency
        self._odom_p_dr = p_dr
        var = self._twist_var
        nz = self.odometry_noise(1.0)
        if var is None:  # no twist covariance: residual of the twist itself
            from scipy.signal import savgol_filter

            k = self._savgol(1.0)
            if k is None:
                var = np.full(6, np.nan)
            else:
                r = tw - savgol_filter(tw, k, 2, axis=0, mode="interp")
                var = (np.median(np.abs(r), axis=0) * 1.4826) ** 2
        # slow velocity error of the pose (drift): pose-derived velocity vs rotated twist
        drift = float("nan")
        k = self._savgol(2.0)
        if k is not None:
            from scipy.signal import savgol_filter

            v_pose = savgol_filter(p_o, k, 2, deriv=1, delta=float(np.median(dt)), axis=0, mode="interp")
            v_tw = Rotation.from_quat(q_o).apply(tw[:, :3])
            v_tw = savgol_filter(v_tw, k, 2, axis=0, mode="interp")
            dv = (v_pose - v_tw)[k // 2: -(k // 2) or None]
            if dv.size:
                drift = float(np.sqrt(np.mean(np.median(np.abs(dv - np.median(dv, axis=0)), axis=0)
                                              * 1.4826) ** 2))
        ang = float(np.sqrt(np.mean(var[3:])))
        if gyro is not None:
            ang *= float(np.sqrt(gyro["var_ratio"]))
        return {"lin": float(np.sqrt(np.mean(var[:3]))), "ang": ang,
                "gyro_weight": None if gyro is None else float(gyro["weight"]),
                "drift": drift,
                "pos": nz["pos"], "att": nz["att"], "dt": float(np.median(dt)),
                "alpha": float(np.median(alpha))}

    def motion_pose_at(self, stamps) -> np.ndarray:
        """Camera-independent T_dr_base (N, 4, 4) in a dead-reckoning frame, for relative motion.

        Positions integrated from the twist (after :meth:`fuse_twist`), orientation as in
        :meth:`pose_at` but without the heading correction (:meth:`correct_heading` fixes
        the absolute heading for the map; the frame-to-frame rotation is the odometry's).
        Only differences between nearby stamps are meaningful. Without :meth:`fuse_twist`
        this is :meth:`pose_at`'s pose.
        """
        T, _cov, _ok = self.pose_at(stamps, map_heading=False)
        if getattr(self, "_odom_p_dr", None) is None:
            return T
        t = np.atleast_1d(np.asarray(stamps, float))
        for i in range(3):
            T[:, i, 3] = np.interp(t, self._odom_t, self._odom_p_dr[:, i])
        return T

    def pose_at(self, stamps, map_heading: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Interpolated odometry at ``stamps`` (s).

        With ``map_heading`` (default) the orientation carries :meth:`correct_heading`'s
        correction when it was made. Returns T_enu_base (N, 4, 4), pose_cov (N, 6, 6) or
        None, and a boolean mask of stamps inside the odometry span (poses outside are NaN).
        """
        self._scan()
        t = np.atleast_1d(np.asarray(stamps, float))
        ot = self._odom_t
        out = np.full((t.size, 4, 4), np.nan)
        ok = (t >= ot[0]) & (t <= ot[-1]) if ot.size >= 2 else np.zeros(t.size, bool)
        cov = None
        if ok.any():
            tt = t[ok]
            pos = np.stack([np.interp(tt, ot, self._odom_p[:, i]) for i in range(3)], axis=1)
            q = self._odom_q
            if map_heading and getattr(self, "_odom_q_map", None) is not None:
                q = self._odom_q_map
            rot = Slerp(ot, Rotation.from_quat(q))(tt)
            T = np.tile(np.eye(4), (tt.size, 1, 1))
            T[:, :3, :3] = rot.as_matrix()
            T[:, :3, 3] = pos
            out[ok] = T
            if self._odom_cov is not None:
                idx = np.clip(np.searchsorted(ot, t), 0, ot.size - 1)
                cov = self._odom_cov[idx].astype(float)
        return out, cov, ok

    def frames(self, max_frames: int | None = None) -> Iterator[Frame]:
        """Undistorted images in stamp order with their interpolated camera poses.

        Images outside the odometry time span are skipped (counted in :attr:`warnings`).
        """
        self._scan()
        self._need("image", "image")
        self._need("odom", "odometry")
        if self._odom_t.size < 2:
            raise InputError(f"{self.path}: odometry topic {self.topics['odom']} has fewer than "
                             "2 usable messages")
        cam = self.camera
        maps = None
        if cam.dist.size and np.any(cam.dist):
            maps = cv2.initUndistortRectifyMap(cam.K, cam.dist, None, cam.K, (cam.width, cam.height),
                                               cv2.CV_16SC2)
        heap: list = []
        last = -np.inf
        n_out = n_late = n_nopose = n_size = 0
        seq = 0

        def emit(item):
            nonlocal n_out, n_nopose, last
            stamp, _s, img, fid = item
            T, cov, ok = self.pose_at([stamp])
            if not ok[0]:
                n_nopose += 1
                return None
            last = stamp
            if maps is not None:
                img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR)
            fr = Frame(stamp, img, T[0] @ cam.T_base_cam, None if cov is None else cov[0], n_out,
                       fid or cam.frame_id, self.motion_pose_at([stamp])[0] @ cam.T_base_cam)
            n_out += 1
            return fr

        try:
            for img, stamp, fid in self._iter_images():
                if img.shape != (cam.height, cam.width):
                    n_size += 1
                    continue
                if stamp <= last:
                    n_late += 1
                    continue
                heapq.heappush(heap, (stamp, seq, img, fid))
                seq += 1
                if len(heap) > _REORDER:
                    fr = emit(heapq.heappop(heap))
                    if fr is not None:
                        yield fr
                        if max_frames is not None and n_out >= max_frames:
                            return
            while heap:
                fr = emit(heapq.heappop(heap))
                if fr is not None:
                    yield fr
                    if max_frames is not None and n_out >= max_frames:
                        return
        finally:
            if n_late:
                self.warnings.append(f"{n_late} images arrived too far out of order (or duplicated) "
                                     "and were skipped")
            if n_nopose:
                self.warnings.append(f"{n_nopose} images outside the odometry time span were skipped")
            if n_size:
                self.warnings.append(f"{n_size} images with a different size were skipped")

    def count_images(self) -> int:
        self._scan()
        topic = self._selected.get("image")
        return next((t.count for t in self._topics if t.topic == topic), 0)


def open_log(path: str | os.PathLike, **overrides) -> FlightLog:
    """Open a flight log (MCAP file or rosbag2 directory of MCAP files).

    Keyword overrides: ``image_topic``, ``camera_info_topic``, ``odom_topic``, ``fix_topic``,
    ``imu_topic``, ``tf_topic``, ``origin_topic`` (topic names); ``intrinsics``
    (``"fx,fy,cx,cy[,k1,k2,p1,p2,k3]"`` or (K, dist)); ``camera_extrinsic``
    (``"x,y,z,qx,qy,qz,qw"`` or a (4,4) T_base_cam). Use as a context manager.
    """
    return FlightLog(path, **overrides)
