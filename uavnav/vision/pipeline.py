"""The vision pipeline of ``build-riskmap``: flight log -> per-frame depth with variance in the map frame.

This is the library side of ``uavnav build-riskmap`` (the CLI is a thin click layer over
it, and the benchmarks run exactly this code path):

1. :func:`prepare_vision` sets up a :class:`~uavnav.mcaplog.FlightLog` for depth: the
   output map frame (:func:`map_frame_for`: the DEM's or route's CRS, z m AMSL), the
   odometry conditioning and the frame-to-frame motion error (:func:`prepare_odometry`),
   the flown trajectory in the map frame; it returns the notes and warnings as strings
   (the library never prints).
2. :class:`DepthPipeline` runs the per-frame loop (:meth:`DepthPipeline.frames`): each
   image goes through the :class:`~uavnav.depth.DepthEstimator` with the fused-twist
   frame-to-frame motion ``Frame.T_motion_cam`` and the estimated motion sigma, its pose
   is expressed in the map frame (:func:`enu_pose_to_map`) and the resulting
   :class:`DepthFrame` is handed to every sink (``update(stamp, depth, var, K,
   T_map_cam, pose_cov)``, e.g. :class:`uavnav.depth_io.DepthMcapSink`,
   :class:`uavnav.riskmap_io.RiskMapSink`) before it is yielded.

Frames and units: ENU = the odometry frame (local tangent at the geodetic origin); map
frame = x easting, y northing in the planning CRS (m), z orthometric height (m AMSL), or
the ENU frame itself when the log has no geodetic anchor; camera optical frame (x right,
y down, z forward). Metres, seconds, radians.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import InputError
from uavnav.geo import LocalFrame

MOTION_SIGMA_FLOOR = (0.002, 1e-4)  # m, rad: stand for the slow drift of the odometry


def parse_motion_sigma(text: str | None) -> tuple[float, float] | None:
    """``"M,RAD"`` -> (translation m, rotation rad), both >= 0; None passes through.

    Raises ``ValueError`` with a one-line message on bad input.
    """
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"expected two numbers M,RAD, got {text!r}") from None
    if a < 0 or b < 0:
        raise ValueError("must be >= 0")
    return a, b


def map_frame_for(log, dem: str | None, route_path: str | None, geoid_offset: float | None,
                  crs: str | None = None):
    """(LocalFrame or None, crs string or None, route or None) of the output map frame.

    The CRS is the DEM's (``dem``), else the route's (``route_path``), else ``crs``, else
    the log's local transverse Mercator; ``geoid_offset`` N (m, ellipsoidal = orthometric
    + N) converts the log's ellipsoidal heights to the map's orthometric z.
    """
    route = None
    if route_path is not None:
        from uavnav.io.route import read_route

        route = read_route(route_path)
        crs = route.crs
    if dem is not None:
        import rasterio

        from uavnav.geo import crs_to_string

        try:
            with rasterio.open(dem) as ds:
                if ds.crs is None:
                    raise InputError(f"{dem}: DEM has no CRS")
                crs = crs_to_string(ds.crs)
        except rasterio.errors.RasterioIOError as exc:
            raise InputError(f"{dem}: cannot open DEM ({exc})") from None
    frame = log.map_frame(crs, geoid_offset or 0.0)
    if frame is None and crs is not None:
        raise InputError("cannot express poses in the DEM/route CRS: the log has no odometry origin "
                         "(GeoPointStamped) and no NavSatFix to anchor the odometry")
    return frame, (frame.crs if frame is not None else None), route


def enu_pose_to_map(frame: LocalFrame | None, T_enu_cam: np.ndarray) -> np.ndarray:
    """Camera pose ENU -> map frame (x, y in the CRS, z orthometric): T_map_cam (4, 4).

    The rotation includes the grid convergence at the camera's position. With
    ``frame`` None the pose stays in ENU.
    """
    if frame is None:
        return T_enu_cam
    p = T_enu_cam[:3, 3]
    T = np.eye(4)
    T[:3, 3] = frame.enu_to_map(p.reshape(1, 3))[0]
    T[:3, :3] = frame.rotation_enu_to_map(p) @ T_enu_cam[:3, :3]
    return T


def prepare_odometry(log, tau: float, image_dt: float,
                     imu_gyro: bool = True) -> tuple[tuple[float, float], str]:
    """Condition the odometry for depth; return the frame-to-frame motion error and a note.

    With a twist in the odometry (nav_msgs/Odometry): complementary filter of pose and
    twist over ``tau`` s (:meth:`FlightLog.fuse_twist`) for the attitude, dead reckoning
    with the twist for the frame-to-frame translation (``Frame.T_motion_cam``); the
    relative motion error over ``image_dt`` s is the integrated twist noise (translation:
    s_v^2 dt image_dt) plus, for the rotation, the pull towards the noisy pose
    ((alpha s_att)^2 image_dt / dt). Without twist: the
    positions are smoothed (Savitzky-Golay over ``tau`` s) and the attitude is used as
    logged; the error comes from the odometry's own high-frequency noise, estimated
    from the data. Floors (2 mm, 0.1 mrad) stand for the slow drift.

    Returns
    -------
    (sigma_t m, sigma_r rad), note : 1-sigma frame-to-frame motion error and a one-line
        description of the conditioning applied.
    """
    from scipy.signal import savgol_coeffs

    f_t, f_r = MOTION_SIGMA_FLOOR
    info = log.fuse_twist(tau, use_imu_gyro=imu_gyro) if tau > 0 else None
    if info is not None and np.isfinite(info["lin"]) and np.isfinite(info["pos"]):
        n = max(image_dt / info["dt"], 1.0)
        # the depth stage uses the dead-reckoned translation (twist integral) and the fused
        # attitude (twist integral pulled towards the pose)
        st = np.sqrt(info["lin"] ** 2 * info["dt"] * image_dt)
        sr = np.sqrt(info["ang"] ** 2 * info["dt"] * image_dt + (info["alpha"] * info["att"]) ** 2 * n)
        note = f"odometry pose fused with its twist (tau {tau:g} s)"
        if info.get("gyro_weight") is not None:
            note += f"; angular rate averaged with the IMU gyro (weight {info['gyro_weight']:.2f})"
        return (max(float(st), f_t), max(float(sr), f_r)), note
    nz = log.odometry_noise(max(tau, 1.0))
    pos, att, rate = nz["pos"], nz["att"], nz["rate"]
    if not np.isfinite(pos):
        return (0.05, 0.003), "odometry used as logged (too short/irregular to assess its noise)"
    g_att = np.sqrt(2.0)
    g_pos = g_att
    if tau > 0 and log.smooth_odometry(tau):
        k = max(int(round(rate * image_dt)), 1)
        c = savgol_coeffs(log._savgol(tau), 2)
        pad = np.concatenate([c, np.zeros(k)])
        g_pos = float(np.linalg.norm(pad - np.roll(pad, k)))
        note = f"odometry positions smoothed over {tau:g} s (no twist in the log)"
    else:
        note = "odometry used as logged"
    return (max(pos * g_pos, f_t), max(att * g_att, f_r)), note


@dataclass
class VisionSetup:
    """What :func:`prepare_vision` found and chose (see its docstring)."""

    frame: LocalFrame | None  # odometry ENU -> map frame; None: poses stay in ENU
    crs: str | None  # planning CRS of the map frame
    route: object | None  # uavnav.route.Route from route_path
    motion_sigma: tuple[float, float]  # frame-to-frame motion error used (m, rad)
    motion_sigma_auto: tuple[float, float]  # ... as estimated from the odometry
    n_images: int
    image_dt: float  # s, mean image interval
    trajectory_stamps: np.ndarray  # (M,) s
    trajectory_map: np.ndarray  # (M, 3) flown base positions in the map frame
    geoid_offset: float | None
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def metadata(self, log) -> dict[str, str]:
        """The ``depth.mcap`` metadata record of this run."""
        ms = self.motion_sigma
        return {"map_crs": self.crs or "odometry ENU (no geodetic origin)",
                "camera_frame": log.camera.frame_id,
                "image_topic": log.topics["image"], "odom_topic": log.topics["odom"],
                "motion_sigma_m_rad": f"{ms[0]:.4g},{ms[1]:.4g}",
                "geoid_offset_m": f"{self.geoid_offset or 0.0:g}"}


def prepare_vision(log, *, dem: str | None = None, route_path: str | None = None,
                   geoid_offset: float | None = None, crs: str | None = None,
                   odom_smoothing: float = 2.0,
                   motion_sigma: tuple[float, float] | None = None,
                   heading_window: float = 4.0, imu_gyro: bool = True) -> VisionSetup:
    """Set a flight log up for depth estimation in the map frame, as ``build-riskmap`` does.

    Parameters
    ----------
    log : uavnav.mcaplog.FlightLog
        Open log; its odometry is conditioned in place (:func:`prepare_odometry`).
    dem, route_path, crs : the map frame's CRS (:func:`map_frame_for`).
    geoid_offset : float, optional
        N (m); None is taken as 0 with a warning.
    odom_smoothing : float
        Time constant tau (s) of the pose/twist complementary filter; 0 = as logged.
    motion_sigma : (m, rad), optional
        Frame-to-frame motion error; default estimated from the odometry.
    heading_window : float
        Window (s) of the odometry heading-drift correction with the IMU's orientation
        (:meth:`FlightLog.correct_heading`), for the map poses only; 0 = off.
    imu_gyro : bool
        Average the IMU gyro into the odometry's angular rate (:meth:`FlightLog.fuse_twist`).

    Returns
    -------
    VisionSetup, with ``warnings`` and ``notes`` (strings) for the caller to report.
    """
    warnings: list[str] = []
    stamps, pos_enu = log.trajectory()
    if geoid_offset is None:
        warnings.append("--geoid-offset not given: assuming N = 0 m (map z = ellipsoidal height); "
                        "NavSatFix altitudes are ellipsoidal, DEMs orthometric")
    frame, crs, route = map_frame_for(log, dem, route_path, geoid_offset, crs)
    if frame is None:
        warnings.append("the log has no geodetic origin or GNSS fix: poses stay in the odometry "
                        "ENU frame")
    n_img = log.count_images()
    image_dt = (stamps[-1] - stamps[0]) / max(n_img - 1, 1) if n_img > 1 else 0.1
    ms_auto, note = prepare_odometry(log, odom_smoothing, image_dt, imu_gyro)
    notes = [note]
    if heading_window > 0:
        hd = log.correct_heading(heading_window)
        if hd is not None:
            notes.append(f"odometry heading drift removed with the IMU orientation (up to "
                         f"{1e3 * hd['max_offset']:.1f} mrad; heading now +-{1e3 * hd['sigma']:.1f} mrad)")
    traj_map = frame.enu_to_map(pos_enu) if frame is not None else pos_enu
    return VisionSetup(frame=frame, crs=crs, route=route, motion_sigma=motion_sigma or ms_auto,
                       motion_sigma_auto=ms_auto, n_images=n_img, image_dt=float(image_dt),
                       trajectory_stamps=stamps, trajectory_map=traj_map, geoid_offset=geoid_offset,
                       notes=notes, warnings=warnings)


def camera_poses_map(log, frame: LocalFrame | None,
                     stamps) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Camera poses in the map frame at ``stamps`` from the (conditioned) odometry.

    The same poses :meth:`DepthPipeline.frames` hands to the sinks. Returns T_map_cam
    (N, 4, 4) (NaN outside the odometry span), pose_cov (N, 6, 6) or None, and the
    mask of valid stamps.
    """
    T_enu_base, cov, ok = log.pose_at(stamps)
    T = np.full_like(T_enu_base, np.nan)
    T_base_cam = log.camera.T_base_cam
    for n in np.flatnonzero(ok):
        T[n] = enu_pose_to_map(frame, T_enu_base[n] @ T_base_cam)
    return T, cov, ok


@dataclass
class DepthFrame:
    """One processed image: depth with variance and the camera pose in the map frame."""

    index: int  # frame index in the log (0-based, images with a pose)
    stamp: float  # s
    image: np.ndarray  # (H, W) undistorted grey image
    depth: np.ndarray  # (H, W) float32 m along the optical axis, NaN = no estimate
    var: np.ndarray  # (H, W) float32 m^2
    K: np.ndarray  # (3, 3) intrinsics, pixels
    T_map_cam: np.ndarray  # (4, 4) camera optical frame -> map frame
    pose_cov: np.ndarray | None  # (6, 6) [x, y, z, roll, pitch, yaw] m^2, rad^2
    T_motion_cam: np.ndarray | None = None  # (4, 4) dead-reckoning pose the depth stage used
    result: object = None  # the uavnav.depth.DepthResult


class DepthPipeline:
    """The per-frame loop of ``build-riskmap``: image -> depth with variance -> sinks.

    Parameters
    ----------
    log : uavnav.mcaplog.FlightLog
        Open log, set up by :func:`prepare_vision`.
    setup : VisionSetup
    terrain : uavnav.terrainnav.TerrainNavigator, optional
        Terrain-referenced correction of the odometry's position drift: each frame's
        depth is registered to the DEM and the sinks get the corrected pose.
    **depth_params
        Extra :class:`~uavnav.depth.DepthEstimator` parameters (e.g. ``depth_min``);
        ``motion_sigma`` is the setup's.

    Attributes
    ----------
    estimator : DepthEstimator
    sink_seconds : float
        Wall time spent in the sinks' ``update``.
    coverage : list of float
        Fraction of pixels with a depth estimate, per frame.
    terrain_fixes : list of uavnav.terrainnav.TerrainFix
        Per frame, with ``terrain``: the registration's state.
    terrain_seconds : float
        Wall time spent in the terrain registration.
    """

    def __init__(self, log, setup: VisionSetup, terrain=None, **depth_params):
        from uavnav.vision.depth_filter import DepthEstimator

        self.log = log
        self.setup = setup
        cam = log.camera
        self.K = np.asarray(cam.K, float)
        self.estimator = DepthEstimator(cam.K, cam.width, cam.height, motion_sigma=setup.motion_sigma,
                                        **depth_params)
        self.terrain = terrain
        self.terrain_fixes: list = []
        self.terrain_seconds = 0.0
        self.sink_seconds = 0.0
        self.coverage: list[float] = []

    def frames(self, max_frames: int | None = None, sinks: Sequence = ()) -> Iterator[DepthFrame]:
        """Process the log's images in time order; each frame goes to ``sinks`` and is yielded.

        Depth uses the dead-reckoned frame-to-frame motion (``Frame.T_motion_cam``, or the
        pose when the log has none); the sinks get the map-frame pose of the conditioned
        odometry and its covariance, corrected by ``terrain`` when given.
        """
        est = self.estimator
        frame = self.setup.frame
        for fr in self.log.frames(max_frames=max_frames):
            T_motion = fr.T_motion_cam if fr.T_motion_cam is not None else fr.T_enu_cam
            res = est.update(fr.image, T_motion, fr.pose_cov)
            T_map_cam = enu_pose_to_map(frame, fr.T_enu_cam)
            pose_cov = fr.pose_cov
            if self.terrain is not None:
                tn = time.perf_counter()
                self.terrain_fixes.append(
                    self.terrain.update(fr.stamp, res.depth, res.var, self.K, T_map_cam, pose_cov))
                T_map_cam, pose_cov = self.terrain.correct(T_map_cam, pose_cov)
                self.terrain_seconds += time.perf_counter() - tn
            ts = time.perf_counter()
            for s in sinks:
                s.update(fr.stamp, res.depth, res.var, self.K, T_map_cam, pose_cov)
            self.sink_seconds += time.perf_counter() - ts
            self.coverage.append(float(np.isfinite(res.depth).mean()))
            yield DepthFrame(fr.index, fr.stamp, fr.image, res.depth, res.var, self.K, T_map_cam,
                             pose_cov, T_motion, res)
