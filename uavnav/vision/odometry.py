"""The odometry conditioned for depth and the map: one immutable object, built in one call.

A flight log's raw odometry (:class:`uavnav.io.logseries.OdometrySeries`) is conditioned
by :meth:`Odometry.condition`, always in this order:

1. with a twist in the odometry (``nav_msgs/Odometry``): complementary filter of pose
   and twist over ``tau`` s for the attitude, the angular rate averaged with the IMU
   gyro's, and the translation dead reckoned with the twist for the frame-to-frame
   motion (:func:`~uavnav.vision.odometry_filters.fuse_twist`); without a twist the
   positions are smoothed (Savitzky-Golay over ``tau`` s) and the attitude used as
   logged;
2. the 1-sigma frame-to-frame motion error the depth variance needs (``docs/method.md
   §2``), estimated from the odometry's own noise;
3. the heading drift removed with the IMU's absolute orientation, for the map poses only
   (:func:`uavnav.vision.heading.correct_heading`).

The result interpolates poses (:meth:`Odometry.pose_at` for the map,
:meth:`Odometry.motion_pose_at` for frame-to-frame motion) and pairs a log's images with
them (:meth:`Odometry.frames`). Frames: ``T_enu_base`` (base_link FLU -> ENU of the
odometry), camera optical frame (x right, y down, z forward). Metres, seconds, radians.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from uavnav.io.logseries import ImuSeries, OdometrySeries, frozen_array
from uavnav.vision.heading import correct_heading
from uavnav.vision.odometry_filters import fuse_twist, odometry_noise, savgol_window, smooth_positions

MOTION_SIGMA_FLOOR = (0.002, 1e-4)  # m, rad: stand for the slow drift of the odometry


@dataclass(frozen=True)
class PosedFrame:
    """One camera image with its poses.

    stamp : s; image : (H, W) uint8 (or float32 0..255 for 16-bit sources), undistorted;
    T_enu_cam : (4, 4) camera optical frame -> ENU (m), for the map; pose_cov : (6, 6)
    odometry pose covariance [x, y, z, roll, pitch, yaw] (m^2, rad^2) or None when the
    log has none; index : running number of the frame (0 first); frame_id : the image's
    optical frame; T_motion_cam : (4, 4) camera pose in a locally consistent
    dead-reckoning frame (for frame-to-frame motion only).
    """

    stamp: float
    image: np.ndarray
    T_enu_cam: np.ndarray
    pose_cov: np.ndarray | None
    index: int
    frame_id: str
    T_motion_cam: np.ndarray


def _smoothing_gain(window: int, rate: float, image_dt: float) -> float:
    """Noise gain of the difference of two positions ``image_dt`` s apart after smoothing."""
    from scipy.signal import savgol_coeffs

    k = max(int(round(rate * image_dt)), 1)
    c = savgol_coeffs(window, 2)
    pad = np.concatenate([c, np.zeros(k)])
    return float(np.linalg.norm(pad - np.roll(pad, k)))


@dataclass(frozen=True)
class Odometry:
    """Conditioned odometry (see the module docstring); build with :meth:`condition`.

    Attributes
    ----------
    t : (N,) float
        Stamps, s (the log's).
    p : (N, 3) float
        base_link positions for the map, m ENU (fused, smoothed or as logged).
    q : (N, 4) float
        base_link -> ENU attitude (x, y, z, w), fused with the twist when it could be;
        its frame-to-frame rotation is what depth uses.
    q_map : (N, 4) float or None
        ``q`` with the heading drift removed, for the map; None: no correction.
    p_motion : (N, 3) float or None
        Positions dead reckoned with the twist (only differences between nearby stamps
        are meaningful); None: the frame-to-frame motion uses ``p``.
    q_motion : (N, 4) float or None
        Attitudes dead reckoned with the (gyro-fused) twist rates alone, for the
        frame-to-frame rotation; None: it uses ``q``.
    cov : (N, 6, 6) float32 or None
        Pose covariance [x, y, z, roll, pitch, yaw] (m^2, rad^2); its yaw variance is
        the heading fit's when the heading was corrected.
    motion_sigma : (m, rad) or None
        1-sigma frame-to-frame motion error estimated by :meth:`condition`.
    fusion : dict or None
        The twist fusion's noise figures (:func:`~uavnav.vision.odometry_filters.fuse_twist`).
    heading : dict or None
        The heading correction's ``sigma`` (rad), ``max_offset`` (rad), ``n_imu``.
    notes : tuple of str
        One line per conditioning step applied, for the caller to report.
    """

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    q_map: np.ndarray | None = None
    p_motion: np.ndarray | None = None
    cov: np.ndarray | None = None
    motion_sigma: tuple[float, float] | None = None
    fusion: dict | None = None
    heading: dict | None = None
    notes: tuple[str, ...] = ()
    q_motion: np.ndarray | None = None

    @classmethod
    def as_logged(cls, odom: OdometrySeries) -> Odometry:
        """The logged odometry, not conditioned (no motion sigma)."""
        return cls(odom.t, odom.p, odom.q, cov=odom.cov)

    @classmethod
    def condition(cls, odom: OdometrySeries, imu: ImuSeries | None = None, *, tau: float = 2.0,
                  image_dt: float = 0.1, imu_gyro: bool = True, heading_window: float = 4.0) -> Odometry:
        """Condition the logged odometry for depth and the map (the steps of the module docstring).

        Parameters
        ----------
        odom : OdometrySeries
        imu : ImuSeries, optional
            Its gyro is averaged into the angular rate (``imu_gyro``), its orientation
            corrects the heading (``heading_window``).
        tau : float
            Time constant (s) of the pose/twist complementary filter, or window of the
            position smoothing without a twist; 0 = as logged.
        image_dt : float
            Mean image interval (s): the frame-to-frame motion error is for this interval.
            With a twist it is the integrated twist noise (translation: s_v^2 dt
            image_dt) plus, for the rotation, the pull towards the noisy pose ((alpha
            s_att)^2 image_dt / dt); otherwise the odometry's own white noise through
            the smoother. Floors (:data:`MOTION_SIGMA_FLOOR`: 2 mm, 0.1 mrad) stand for
            the slow drift.
        imu_gyro : bool
        heading_window : float
            Window (s) of the heading-drift fit; 0 = off.
        """
        f_t, f_r = MOTION_SIGMA_FLOOR
        p, q, p_motion, q_motion = odom.p, odom.q, None, None
        fused = fuse_twist(odom, imu if imu_gyro else None, tau) if tau > 0 else None
        info = None
        if fused is not None:
            p, q, p_motion, q_motion, info = fused.p, fused.q, fused.p_dr, fused.q_dr, fused.info
        if info is not None and np.isfinite(info["lin"]) and np.isfinite(info["pos"]):
            # depth uses the motion dead reckoned with the twist alone: its rate and
            # velocity noise integrated over the image interval
            st = np.sqrt(info["lin"] ** 2 * info["dt"] * image_dt)
            sr = np.sqrt(info["ang"] ** 2 * info["dt"] * image_dt)
            note = f"odometry pose fused with its twist (tau {tau:g} s)"
            if info.get("gyro_weight") is not None:
                note += f"; angular rate averaged with the IMU gyro (weight {info['gyro_weight']:.2f})"
            sigma = (max(float(st), f_t), max(float(sr), f_r))
        else:
            nz = odometry_noise(odom, max(tau, 1.0))
            if not np.isfinite(nz["pos"]):
                sigma = (0.05, 0.003)
                note = "odometry used as logged (too short/irregular to assess its noise)"
            else:
                g_att = np.sqrt(2.0)
                g_pos = g_att
                window = savgol_window(odom.t, tau) if tau > 0 else None
                if window is not None:
                    p = smooth_positions(odom, window)
                    g_pos = _smoothing_gain(window, nz["rate"], image_dt)
                    note = f"odometry positions smoothed over {tau:g} s (no twist in the log)"
                else:
                    note = "odometry used as logged"
                sigma = (max(nz["pos"] * g_pos, f_t), max(nz["att"] * g_att, f_r))
        notes = [note]
        q_map, cov, heading = None, odom.cov, None
        hc = correct_heading(odom.t, q, odom.cov, imu, heading_window) \
            if heading_window > 0 and imu is not None else None
        if hc is not None:
            q_map, cov = hc.q_map, hc.cov
            heading = {"sigma": hc.sigma, "max_offset": hc.max_offset, "n_imu": hc.n_imu}
            notes.append(f"odometry heading drift removed with the IMU orientation (up to "
                         f"{1e3 * hc.max_offset:.1f} mrad; heading now +-{1e3 * hc.sigma:.1f} mrad)")

        def ro(a):
            return None if a is None else frozen_array(a)

        return cls(odom.t, ro(p), ro(q), ro(q_map), ro(p_motion), ro(cov), sigma, info, heading, tuple(notes),
                   ro(q_motion))

    # ------------------------------------------------------------------ poses

    def pose_at(self, stamps, map_heading: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Interpolated pose at ``stamps`` (s): positions linearly, orientations by slerp.

        With ``map_heading`` (default) the orientation is the heading-corrected one
        (``q_map``) when there is one. Returns T_enu_base (N, 4, 4), pose_cov (N, 6, 6)
        (of the next odometry sample) or None, and a boolean mask of stamps inside the
        odometry span (poses outside are NaN).
        """
        t = np.atleast_1d(np.asarray(stamps, float))
        ot = self.t
        out = np.full((t.size, 4, 4), np.nan)
        ok = (t >= ot[0]) & (t <= ot[-1]) if ot.size >= 2 else np.zeros(t.size, bool)
        cov = None
        if ok.any():
            tt = t[ok]
            pos = np.stack([np.interp(tt, ot, self.p[:, i]) for i in range(3)], axis=1)
            q = self.q_map if map_heading and self.q_map is not None else self.q
            rot = Slerp(ot, Rotation.from_quat(q))(tt)
            T = np.tile(np.eye(4), (tt.size, 1, 1))
            T[:, :3, :3] = rot.as_matrix()
            T[:, :3, 3] = pos
            out[ok] = T
            if self.cov is not None:
                idx = np.clip(np.searchsorted(ot, t), 0, ot.size - 1)
                cov = self.cov[idx].astype(float)
        return out, cov, ok

    def motion_pose_at(self, stamps) -> np.ndarray:
        """T_dr_base (N, 4, 4) in a dead-reckoning frame, for relative motion.

        Positions and orientations integrated from the twist (``p_motion``,
        ``q_motion``), without the pull towards the logged pose or the heading
        correction (which fix the absolute attitude for the map and would pass its
        slow drift on to the frame-to-frame rotation). Only differences between nearby
        stamps are meaningful. Without ``p_motion`` this is :meth:`pose_at`'s pose with
        ``map_heading=False``.
        """
        T, _cov, ok = self.pose_at(stamps, map_heading=False)
        if self.p_motion is None:
            return T
        t = np.atleast_1d(np.asarray(stamps, float))
        for i in range(3):
            T[:, i, 3] = np.interp(t, self.t, self.p_motion[:, i])
        if self.q_motion is not None and ok.any():
            T[ok, :3, :3] = Slerp(self.t, Rotation.from_quat(self.q_motion))(t[ok]).as_matrix()
        return T

    def frames(self, log, max_frames: int | None = None) -> Iterator[PosedFrame]:
        """The images of ``log`` (a :class:`uavnav.io.flightlog.FlightLog`) with their camera poses.

        ``T_enu_cam = T_enu_base(t) @ T_base_cam`` at each image stamp (:meth:`pose_at`)
        and the dead-reckoning pose ``T_motion_cam`` (:meth:`motion_pose_at`); in stamp
        order, at most ``max_frames``.
        """
        T_base_cam = log.camera.T_base_cam
        for im in log.images(max_frames=max_frames):
            T, cov, _ok = self.pose_at([im.stamp])
            yield PosedFrame(im.stamp, im.image, T[0] @ T_base_cam, None if cov is None else cov[0],
                             im.index, im.frame_id, self.motion_pose_at([im.stamp])[0] @ T_base_cam)
