"""Heading drift of the odometry, removed with the IMU's absolute orientation (AHRS).

A fused odometry (visual-inertial, or an EKF between GNSS fixes) integrates the gyro for
its heading, so its yaw error is a slow drift: the simulator models it as an integrated
Ornstein-Uhlenbeck rate, tens of mrad after a minute. An AHRS (``sensor_msgs/Imu``
orientation, magnetometer-referenced) has the opposite character: a large white error
(about 10 mrad per 100 Hz sample) but no drift. The difference of the two headings is
therefore the odometry's drift plus white noise; a local quadratic fit over a window of
a few seconds (:func:`heading_offset`) averages the white noise away (σ/√N, N samples
in the window) while following the drift, whose rate changes on a ~20 s scale.

Why it matters for the risk map: the map places each depth pixel with the camera's
absolute attitude; a yaw error δ moves a surface at range r sideways by δ·r (1 m at
50 m for 20 mrad), and the odometry's stated yaw covariance, which grows with the
drift, widens every footprint. For the depth stage the correction also removes the
drift *rate* from the frame-to-frame rotation.

Frames: orientations are body (FLU ``base_link``) -> ENU; yaw is the rotation about the
ENU up axis, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.spatial.transform import Rotation

from uavnav.io.logseries import ImuSeries

__all__ = ["heading_offset", "apply_heading_offset", "correct_heading", "HeadingCorrection"]


def heading_offset(t_odom, q_odom, t_imu, q_imu, window: float = 4.0,
                   imu_yaw_sigma: float | None = None) -> tuple[np.ndarray, float]:
    """Slowly varying yaw offset of the odometry relative to the AHRS, at the odometry stamps.

    Parameters
    ----------
    t_odom : (N,) float
        Odometry stamps (s), increasing.
    q_odom : (N, 4) float
        Odometry orientations (x, y, z, w), base -> ENU.
    t_imu : (M,) float
        IMU stamps (s), increasing.
    q_imu : (M, 4) float
        AHRS orientations (x, y, z, w), base -> ENU (the IMU mounting already removed).
    window : float
        Length (s) of the local quadratic fit (Savitzky-Golay). Longer averages more
        white noise; shorter follows a faster drift.
    imu_yaw_sigma : float, optional
        1-sigma white yaw error of one AHRS sample (rad); default estimated from the
        residual of the fit.

    Returns
    -------
    offset : (N,) float
        δ(t) (rad) such that ``Rz(-δ) · R_odom`` has the AHRS's heading; NaN outside the
        IMU's time span.
    sigma : float
        1-sigma error of δ (rad): the white AHRS error reduced by the fit.

    Raises
    ------
    ValueError
        Fewer IMU samples inside the odometry span than the fit needs.
    """
    t_odom = np.asarray(t_odom, float)
    t_imu = np.asarray(t_imu, float)
    inside = (t_imu >= t_odom[0]) & (t_imu <= t_odom[-1])
    t_i = t_imu[inside]
    if t_i.size < 8:
        raise ValueError("too few IMU orientations inside the odometry's time span")
    r_odom = _slerp(t_odom, np.asarray(q_odom, float), t_i)
    # error rotation in the ENU frame; its rotation vector's up component is the yaw offset
    e = (r_odom * Rotation.from_quat(np.asarray(q_imu, float)[inside]).inv()).as_rotvec()[:, 2]
    e = np.unwrap(e)
    # a uniform time base for the fit (IMU streams can jitter or drop samples)
    dt = float(np.median(np.diff(t_i)))
    tu = np.arange(t_i[0], t_i[-1] + 0.5 * dt, dt)
    eu = np.interp(tu, t_i, e)
    k = int(round(window / dt)) | 1
    k = min(k, (tu.size - 1) | 1 if tu.size % 2 == 0 else tu.size)
    k = max(k, 5)
    if k > tu.size:
        raise ValueError("the IMU span is shorter than the heading fit's window")
    fit = savgol_filter(eu, k, 2, mode="interp")
    if imu_yaw_sigma is None:
        r = eu - fit
        imu_yaw_sigma = float(1.4826 * np.median(np.abs(r - np.median(r))))
    gain = float(np.linalg.norm(savgol_coeffs(k, 2)))  # central point; the ends are ~2x worse
    off = np.interp(t_odom, tu, fit, left=np.nan, right=np.nan)
    return off, imu_yaw_sigma * gain


def apply_heading_offset(q, offset) -> np.ndarray:
    """Rotate orientations (x, y, z, w; base -> ENU) by Rz(-offset) about the ENU up axis
    (NaN offsets leave the orientation as it is)."""
    off = np.nan_to_num(np.asarray(offset, float), nan=0.0)
    rz = Rotation.from_rotvec(np.outer(-off, [0.0, 0.0, 1.0]))
    return (rz * Rotation.from_quat(np.asarray(q, float))).as_quat()


def _slerp(t, q, t_new) -> Rotation:
    from scipy.spatial.transform import Slerp

    return Slerp(t, Rotation.from_quat(q))(np.clip(t_new, t[0], t[-1]))


@dataclass(frozen=True)
class HeadingCorrection:
    """The odometry's attitude with its heading drift removed (:func:`correct_heading`).

    q_map : (N, 4) orientations base -> ENU (x, y, z, w) for the map poses;
    cov : (N, 6, 6) float32 pose covariance with the yaw variance of the fit, or None;
    sigma : 1-sigma heading error after the correction (rad); max_offset : largest
    correction applied (rad); n_imu : IMU orientations used.
    """

    q_map: np.ndarray
    cov: np.ndarray | None
    sigma: float
    max_offset: float
    n_imu: int


def correct_heading(t_odom, q_odom, cov, imu: ImuSeries, window: float = 4.0) -> HeadingCorrection | None:
    """Remove the odometry's heading drift with the IMU's orientation.

    The orientations ``q_odom`` (N, 4; base -> ENU at the stamps ``t_odom``) are rotated
    about the ENU up axis by the slowly varying offset between their heading and the
    AHRS's (:func:`heading_offset`, a quadratic fit over ``window`` s; outside the IMU's
    span the nearest offset is held), and the yaw variance of the pose covariance
    ``cov`` (N, 6, 6 or None) is set to the fit's (plus the smaller of the roll and pitch
    variances), its yaw correlations to 0. The IMU's mounting (``imu.T_base_imu``) is
    removed from its orientations first.

    Returns None when the IMU gives fewer than 8 orientations, the odometry has fewer
    than 3 samples, or the fit is impossible.
    """
    ok_q = np.all(np.isfinite(imu.q), axis=1)
    if int(ok_q.sum()) < 8 or t_odom.size < 3:
        return None
    t_imu, q_imu, yaw_var = imu.t[ok_q], imu.q[ok_q], imu.yaw_var[ok_q]
    if imu.T_base_imu is not None:
        q_imu = (Rotation.from_quat(q_imu) * Rotation.from_matrix(imu.T_base_imu[:3, :3]).inv()).as_quat()
    stated = float(np.sqrt(np.median(yaw_var))) if np.all(yaw_var > 0) else None
    try:
        off, sigma = heading_offset(t_odom, q_odom, t_imu, q_imu, window, stated)
    except ValueError:
        return None
    ok = np.isfinite(off)
    if not ok.any():
        return None
    # outside the IMU span, hold the nearest offset
    off = np.interp(t_odom, t_odom[ok], off[ok])
    q_map = apply_heading_offset(q_odom, off)
    if cov is not None:
        cov = cov.astype(float)
        cov[:, 5, :] = 0.0
        cov[:, :, 5] = 0.0
        cov[:, 5, 5] = sigma**2 + np.minimum(cov[:, 3, 3], cov[:, 4, 4])
        cov = cov.astype(np.float32)
    return HeadingCorrection(q_map, cov, float(sigma), float(np.max(np.abs(off))), int(t_imu.size))
