"""Decoded flight-log messages -> numbers: stamps, frames, poses, IMU samples, fixes, transforms, images.

The message objects come from the ROS 2 (CDR) or Foxglove protobuf decoders; each
function here reads either flavour. Quaternions are (x, y, z, w); times in seconds;
positions in metres; rates in rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.errors import InputError


class Stamp(float):
    """A message stamp: its value is seconds (a float, as everywhere else), ``ns`` the exact
    integer nanoseconds of the message (a float64 of Unix seconds resolves only ~240 ns), so
    outputs that repeat the stamp (``depth.mcap``) repeat it to the nanosecond."""

    ns: int

    def __new__(cls, seconds: float, ns: int):
        obj = super().__new__(cls, seconds)
        obj.ns = int(ns)
        return obj

    def __reduce__(self):
        return (Stamp, (float(self), self.ns))


def stamp_ns(t: float) -> int:
    """Integer nanoseconds of a stamp: exact for a :class:`Stamp`, else ``round(t * 1e9)``."""
    return t.ns if isinstance(t, Stamp) else int(round(float(t) * 1e9))


def stamp_of(msg, log_time_ns: int) -> Stamp:
    """Header stamp (ROS) or timestamp (Foxglove) in seconds (with the exact ns); the log time when zero."""
    st = ns = None
    h = getattr(msg, "header", None)
    if h is not None and hasattr(h, "stamp"):
        st = h.stamp.sec + h.stamp.nanosec * 1e-9
        ns = h.stamp.sec * 1_000_000_000 + h.stamp.nanosec
    elif hasattr(msg, "timestamp"):
        st = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9
        ns = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
    if not st:
        st, ns = log_time_ns * 1e-9, log_time_ns
    return Stamp(float(st), ns)


def frame_id_of(msg) -> str:
    """The header's (ROS) or the message's (Foxglove) frame id."""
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


@dataclass(frozen=True)
class OdomSample:
    """One odometry message: pose of the child frame in the parent frame, and its twist.

    frame_id : parent frame; child_frame_id : child frame, None when the message type
    does not name it; valid : the attitude is a usable quaternion (else the numbers are
    not to be used); p : (3,) m; q : (4,) unit quaternion (x, y, z, w); cov : (6, 6) pose
    covariance [x, y, z, roll, pitch, yaw] (m^2, rad^2) or None; twist : (6,) body-frame
    [vx, vy, vz, wx, wy, wz] (m/s, rad/s) or None (the type has no twist); twist_var :
    (6,) its covariance diagonal, or None when not all positive.
    """

    frame_id: str
    child_frame_id: str | None
    valid: bool
    p: np.ndarray | None = None
    q: np.ndarray | None = None
    cov: np.ndarray | None = None
    twist: np.ndarray | None = None
    twist_var: np.ndarray | None = None


def odom_sample(m) -> OdomSample:
    """Odometry, PoseWithCovarianceStamped, PoseStamped or foxglove.PoseInFrame -> :class:`OdomSample`."""
    child = None
    if hasattr(m, "child_frame_id"):  # nav_msgs/Odometry
        pose, cov = m.pose.pose, np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
        frame, child = m.header.frame_id, m.child_frame_id
    elif hasattr(m, "pose") and hasattr(m.pose, "covariance"):  # PoseWithCovarianceStamped
        pose, cov = m.pose.pose, np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
        frame = m.header.frame_id
    else:  # PoseStamped, foxglove.PoseInFrame
        pose, cov = m.pose, None
        frame = frame_id_of(m)
    if cov is not None and not np.any(cov):
        cov = None
    q = _quat(pose.orientation)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        return OdomSample(frame, child, False)
    tw = tw_var = None
    if hasattr(m, "twist"):  # body-frame (child frame) linear and angular velocity
        t = m.twist.twist
        tw = np.concatenate([_vec(t.linear), _vec(t.angular)])
        tc = np.diag(np.asarray(m.twist.covariance, float).reshape(6, 6))
        tw_var = tc if np.all(tc > 0) else None
    return OdomSample(frame, child, True, _vec(pose.position), q / np.linalg.norm(q), cov, tw, tw_var)


def imu_sample(m) -> tuple[np.ndarray, float, np.ndarray] | None:
    """``sensor_msgs/Imu`` -> (orientation (4,), yaw variance rad^2, angular velocity (3,) rad/s).

    The orientation (x, y, z, w) is NaN when the IMU gives none, the rates likewise (REP
    145: covariance[0] = -1 marks a field the IMU does not provide); the yaw variance is
    NaN when the message has no orientation covariance. None when it gives neither.
    """
    oc = getattr(m, "orientation_covariance", None)
    wc = getattr(m, "angular_velocity_covariance", None)
    q = np.full(4, np.nan)
    if oc is not None and len(oc) == 9 and oc[0] >= 0:
        qq = _quat(m.orientation)
        if np.all(np.isfinite(qq)) and np.linalg.norm(qq) > 1e-9:
            q = qq / np.linalg.norm(qq)
    has_w = wc is None or len(wc) != 9 or wc[0] >= 0
    w = _vec(m.angular_velocity) if has_w else np.full(3, np.nan)
    if not (np.isfinite(q).all() or np.isfinite(w).all()):
        return None
    return q, float(oc[8]) if oc is not None and len(oc) == 9 else np.nan, w


def fix_of(m) -> tuple[float, float, float] | None:
    """NavSatFix / LocationFix -> (lon deg, lat deg, ellipsoidal altitude m); None without a fix."""
    if hasattr(m, "status") and m.status.status < 0:
        return None
    return m.longitude, m.latitude, m.altitude


def origin_of(m) -> tuple[float, float, float]:
    """GeoPointStamped (or a fix type) -> (lon deg, lat deg, ellipsoidal h m)."""
    pos = getattr(m, "position", m)
    return float(pos.longitude), float(pos.latitude), float(pos.altitude)


def transforms_of(m) -> list[tuple[tuple[str, str], np.ndarray]]:
    """TFMessage / foxglove.FrameTransform(s) -> [((parent, child), T_parent_child (4, 4))]."""
    out = []
    for tr in getattr(m, "transforms", [m]):
        if hasattr(tr, "transform"):  # geometry_msgs/TransformStamped
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            out.append((key, _transform(tr.transform.translation, tr.transform.rotation)))
        else:
            key = (tr.parent_frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            out.append((key, _transform(tr.translation, tr.rotation)))
    return out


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
