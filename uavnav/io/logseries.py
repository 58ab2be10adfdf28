"""The time series a flight log holds, as read: odometry, IMU, GNSS fixes (plain read-only arrays).

Frames: the odometry pose is ``T_enu_base`` (parent frame = ENU at the geodetic origin,
REP 105 ``odom``; child = ``base_link``, FLU); the twist is in the child frame. IMU
orientations are IMU frame -> ENU, its rates in the IMU frame. Quaternions (x, y, z, w);
seconds, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.geo import LocalFrame


def frozen_array(a, dtype=None) -> np.ndarray:
    """A read-only array of ``a`` (not copied when it already is an array of ``dtype``)."""
    a = np.asarray(a, dtype=dtype)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class OdometrySeries:
    """The logged odometry, sorted by stamp, repeated stamps dropped.

    Attributes
    ----------
    t : (N,) float
        Stamps, s, strictly increasing.
    p : (N, 3) float
        base_link positions in the odometry (ENU) frame, m.
    q : (N, 4) float
        base_link -> ENU unit quaternions (x, y, z, w).
    cov : (N, 6, 6) float32 or None
        Pose covariance [x, y, z, roll, pitch, yaw] (m^2, rad^2); None unless every
        message has a non-zero one.
    twist : (N, 6) float or None
        Body-frame [vx, vy, vz, wx, wy, wz] (m/s, rad/s); None unless every message has
        a non-zero one.
    twist_var : (6,) float or None
        Median twist covariance diagonal (m^2/s^2, rad^2/s^2) of the messages stating one.
    frame_id, child_frame_id : str
        The odometry's frames ('' when the messages do not name them).
    """

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    cov: np.ndarray | None = None
    twist: np.ndarray | None = None
    twist_var: np.ndarray | None = None
    frame_id: str = ""
    child_frame_id: str = ""

    @classmethod
    def empty(cls) -> OdometrySeries:
        return cls(frozen_array(np.zeros(0)), frozen_array(np.zeros((0, 3))), frozen_array(np.zeros((0, 4))))

    @property
    def base_frame(self) -> str:
        """The odometry's child frame without a leading ``/`` ('' when not named)."""
        return self.child_frame_id.lstrip("/")


@dataclass(frozen=True)
class ImuSeries:
    """The logged IMU samples, sorted by stamp.

    Attributes
    ----------
    t : (M,) float
        Stamps, s.
    q : (M, 4) float
        Orientation IMU frame -> ENU (x, y, z, w); NaN rows where the IMU gave none.
    yaw_var : (M,) float
        Stated yaw variance (rad^2); NaN without an orientation covariance.
    w : (M, 3) float
        Angular velocity in the IMU frame (rad/s); NaN rows where the IMU gave none.
    frame_id : str
        The IMU's frame (of its last message).
    T_base_imu : (4, 4) float or None
        IMU frame -> base_link from the tf tree; None when the IMU frame is the
        odometry's child frame, unnamed, or not linked to it.
    """

    t: np.ndarray
    q: np.ndarray
    yaw_var: np.ndarray
    w: np.ndarray
    frame_id: str = ""
    T_base_imu: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.t.size)


def anchor_origin(fixes: np.ndarray, odom: OdometrySeries) -> tuple[float, float, float] | None:
    """Geodetic origin of the odometry frame from GNSS fixes, or None.

    The mean of ``fix - odometry position`` over the fixes inside the odometry's time
    span, in the ENU tangent at the first of them. ``fixes`` (K, 4): t s, lon deg,
    lat deg, ellipsoidal altitude m. Returns (lon deg, lat deg, ellipsoidal h m).
    """
    if len(fixes) == 0 or odom.t.size == 0:
        return None
    f = fixes
    inside = (f[:, 0] >= odom.t[0]) & (f[:, 0] <= odom.t[-1])
    if not inside.any():
        return None
    f = f[inside]
    ref = LocalFrame(f[0, 1], f[0, 2], f[0, 3], "EPSG:4326")
    enu_fix = ref.geodetic_to_enu(f[:, 1], f[:, 2], f[:, 3])
    p = np.stack([np.interp(f[:, 0], odom.t, odom.p[:, i]) for i in range(3)], axis=1)
    off = np.mean(enu_fix - p, axis=0)
    lon, lat, h = ref.enu_to_geodetic(off)
    return float(lon), float(lat), float(h)
