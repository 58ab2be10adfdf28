"""The vision pipeline of ``build-riskmap``: flight log -> per-frame depth with variance in the map frame.

This is the library side of ``uavnav build-riskmap`` (the CLI is a thin click layer over
it, and the benchmarks run exactly this code path):

1. :func:`prepare_vision` sets up a :class:`~uavnav.io.flightlog.FlightLog` for depth: the
   output map frame (:func:`map_frame_for`: the DEM's or route's CRS, z m AMSL), the
   conditioned odometry with the frame-to-frame motion error
   (:meth:`uavnav.vision.odometry.Odometry.condition`), the flown trajectory in the map
   frame, optionally the terrain navigator; it returns the notes and warnings as
   strings (the library never prints).
2. :class:`DepthPipeline` runs the per-frame loop (:meth:`DepthPipeline.frames`): each
   image goes through the :class:`~uavnav.vision.depth_filter.DepthEstimator` with the
   fused-twist frame-to-frame motion ``PosedFrame.T_motion_cam`` and the estimated motion
   sigma, its pose is expressed in the map frame (:func:`enu_pose_to_map`) and the
   resulting :class:`DepthFrame` is handed to every sink (``update(stamp, depth, var, K,
   T_map_cam, pose_cov)``, e.g. :class:`uavnav.io.depth_mcap.DepthMcapSink`, the risk-map
   sink) before it is yielded.
3. :func:`write_depth` runs the loop into ``depth.mcap``, the panels PNG and the
   caller's extra sinks, all in one :class:`~uavnav.fileio.OutputSet`: they appear
   together or not at all.

Frames and units: ENU = the odometry frame (local tangent at the geodetic origin); map
frame = x easting, y northing in the planning CRS (m), z orthometric height (m AMSL), or
the ENU frame itself when the log has no geodetic anchor; camera optical frame (x right,
y down, z forward). Metres, seconds, radians.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.geo import LocalFrame
from uavnav.geoid import MODEL as GEOID_MODEL
from uavnav.geoid import geoid_undulation
from uavnav.io.dem import read_dem
from uavnav.vision.odometry import Odometry


def map_frame_for(log, dem: str | None, route_path: str | None, geoid_offset: float | None,
                  crs: str | None = None):
    """(LocalFrame or None, crs string or None, route or None) of the output map frame.

    The CRS is the DEM's planning CRS (``dem``, :class:`uavnav.io.dem.Dem`), else the
    route's (``route_path``), else ``crs``, else the log's local transverse Mercator;
    ``geoid_offset`` N (m, ellipsoidal = orthometric + N) converts the log's ellipsoidal
    heights to the map's orthometric z.
    """
    route = None
    if route_path is not None:
        from uavnav.io.route import read_route

        route = read_route(route_path)
        crs = route.crs
    if dem is not None:
        from uavnav.geo import crs_to_string
        from uavnav.io.dem import Dem

        with Dem(dem) as d:
            crs = crs_to_string(d.crs)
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


@dataclass
class VisionSetup:
    """What :func:`prepare_vision` found and chose (see its docstring)."""

    frame: LocalFrame | None  # odometry ENU -> map frame; None: poses stay in ENU
    crs: str | None  # planning CRS of the map frame
    route: object | None  # uavnav.io.route.Route from route_path
    odometry: Odometry  # the conditioned odometry (poses for the map and for depth)
    motion_sigma: tuple[float, float]  # frame-to-frame motion error used (m, rad)
    motion_sigma_auto: tuple[float, float]  # ... as estimated from the odometry
    n_images: int
    image_dt: float  # s, mean image interval
    trajectory_stamps: np.ndarray  # (M,) s
    trajectory_map: np.ndarray  # (M, 3) flown base positions in the map frame
    geoid_offset: float | None
    geoid_source: str  # "given" or the geoid model's name
    dem: str | None = None  # the DEM path given
    inputs: tuple = ()  # the files read: log, DEM, route (outputs may not overwrite them)
    terrain: object | None = None  # uavnav.vision.terrainnav.TerrainNavigator, or None
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def frame_count(self, max_frames: int | None = None) -> int:
        """Images the run will process (at most ``max_frames``)."""
        return min(self.n_images, max_frames) if max_frames else self.n_images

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
                   heading_window: float = 4.0, imu_gyro: bool = True,
                   terrain_nav: bool = False) -> VisionSetup:
    """Set a flight log up for depth estimation in the map frame, as ``build-riskmap`` does.

    Parameters
    ----------
    log : uavnav.io.flightlog.FlightLog
        Open log (read, not changed).
    dem, route_path, crs : the map frame's CRS (:func:`map_frame_for`).
    geoid_offset : float, optional
        N (m); None is taken as 0 with a warning.
    odom_smoothing : float
        Time constant tau (s) of the pose/twist complementary filter; 0 = as logged.
    motion_sigma : (m, rad), optional
        Frame-to-frame motion error, both >= 0; default estimated from the odometry.
    heading_window : float
        Window (s) of the odometry heading-drift correction with the IMU's orientation,
        for the map poses only; 0 = off.
    imu_gyro : bool
        Average the IMU gyro into the odometry's angular rate.
    terrain_nav : bool
        With ``dem``: register each frame's depth to the DEM (``setup.terrain``,
        :func:`uavnav.vision.terrainnav.terrain_navigator`).

    Returns
    -------
    VisionSetup, with ``warnings`` and ``notes`` (strings) for the caller to report.

    Raises
    ------
    ConfigError
        ``motion_sigma`` negative.
    InputError
        The log has no usable camera or odometry; the DEM or route cannot be read, or the log
        cannot be placed in their CRS.
    """
    if motion_sigma is not None and (len(motion_sigma) != 2 or min(motion_sigma) < 0):
        raise ConfigError("motion_sigma", "must be two numbers (m, rad), both >= 0")
    _ = log.camera  # a log without a usable camera is refused first, with its reason
    warnings: list[str] = []
    stamps, pos_enu = log.trajectory()
    notes: list[str] = []
    geoid_source = "given"
    if geoid_offset is None and log.origin_geodetic is not None:
        lon0, lat0 = log.origin_geodetic[:2]
        geoid_offset = float(geoid_undulation(lon0, lat0))
        geoid_source = GEOID_MODEL
        notes.append(f"geoid undulation N = {geoid_offset:.2f} m from {GEOID_MODEL} at lon {lon0:.5f}, "
                     f"lat {lat0:.5f}: GNSS heights (ellipsoidal) -> map z (orthometric); a given N "
                     "overrides it")
    frame, crs, route = map_frame_for(log, dem, route_path, geoid_offset, crs)
    if frame is None:
        warnings.append("the log has no geodetic origin or GNSS fix: poses stay in the odometry "
                        "ENU frame")
    n_img = log.count_images()
    image_dt = (stamps[-1] - stamps[0]) / max(n_img - 1, 1) if n_img > 1 else 0.1
    odometry = Odometry.condition(log.odometry, log.imu, tau=odom_smoothing, image_dt=image_dt,
                                  imu_gyro=imu_gyro, heading_window=heading_window)
    terrain = None
    if terrain_nav and dem is not None:
        from uavnav.vision.terrainnav import terrain_navigator

        terrain = terrain_navigator(dem, crs, initial_sigma=terrain_initial_sigma(geoid_source))
        if terrain is None:
            warnings.append(f"{dem}: DEM CRS differs from the map CRS {crs}; terrain navigation off")
    traj_map = frame.enu_to_map(pos_enu) if frame is not None else pos_enu
    if dem is not None and frame is not None:
        check_datum(traj_map, dem, crs, geoid_offset, geoid_source)
    ms_auto = odometry.motion_sigma
    return VisionSetup(frame=frame, crs=crs, route=route, odometry=odometry,
                       motion_sigma=tuple(motion_sigma) if motion_sigma else ms_auto,
                       motion_sigma_auto=ms_auto, n_images=n_img, image_dt=float(image_dt),
                       trajectory_stamps=stamps, trajectory_map=traj_map, geoid_offset=geoid_offset,
                       geoid_source=geoid_source,
                       dem=dem, inputs=tuple(p for p in (log.path, dem, route_path) if p is not None),
                       terrain=terrain, notes=notes + list(odometry.notes), warnings=warnings)


#: 1-sigma (m) of a geoid undulation from the EGM96 model (NGA: about ±0.5-1 m); a given
#: N is taken as exact as the odometry's own start (0.1 m).
EGM96_SIGMA_M = 1.0


def terrain_initial_sigma(geoid_source: str) -> tuple[float, float, float]:
    """Initial (east, north, up) 1-sigma of the terrain navigator's offset (m) for a datum source."""
    return (0.1, 0.1, EGM96_SIGMA_M if geoid_source == GEOID_MODEL else 0.1)


#: A vehicle this far below the DEM's terrain (median over its poses, m) means a wrong datum.
DATUM_BELOW_GROUND_M = 2.0


def check_datum(positions_map: np.ndarray, dem: str, crs: str | None, geoid_offset: float | None,
                source: str) -> np.ndarray:
    """Refuse a flight the DEM says flew underground: the log's vertical datum is wrong.

    GNSS heights are ellipsoidal; the map is orthometric (the DEM's datum), z = h − N. A
    wrong N (or none) shifts every pose vertically; tens of metres put the vehicle below
    the terrain, and a map built so is meaningless. This compares the vehicle's map z with
    the DEM under it.

    Parameters
    ----------
    positions_map : (M, 3) vehicle positions in the map frame (m; z m AMSL).
    dem : DEM path; crs : the map CRS. geoid_offset, source : the N used and where it came from.

    Returns
    -------
    (M,) height above the DEM (m; NaN outside it).

    Raises
    ------
    InputError
        The DEM covers none of the flight.
    ConfigError ("geoid_offset")
        The vehicle sits more than ``DATUM_BELOW_GROUND_M`` below the terrain (median).
    """
    hf = read_dem(dem, planning_crs=crs)
    x, y, z = positions_map[:, 0], positions_map[:, 1], positions_map[:, 2]
    inside = hf.contains(x, y)
    if not inside.any():
        w, s, e, n = hf.west, hf.south, hf.east, hf.north
        raise InputError(f"{dem}: the DEM does not cover the flight (DEM x {w:.0f}..{e:.0f}, "
                         f"y {s:.0f}..{n:.0f} m; flight x {np.nanmin(x):.0f}..{np.nanmax(x):.0f}, "
                         f"y {np.nanmin(y):.0f}..{np.nanmax(y):.0f} m, {crs})")
    hag = np.full(len(z), np.nan)
    hag[inside] = z[inside] - hf.height(x[inside], y[inside])
    med = float(np.nanmedian(hag))
    if med < -DATUM_BELOW_GROUND_M:
        n_used = 0.0 if geoid_offset is None else geoid_offset
        bound = n_used + float(np.nanpercentile(hag, 5))
        raise ConfigError("geoid_offset",
                          f"with N = {n_used:.2f} m ({source}) the log's poses put the vehicle {-med:.1f} m "
                          f"below the DEM's terrain (median of {int(inside.sum())} poses): the vertical "
                          f"datum is wrong; an N of at most {bound:.1f} m puts it above the ground")
    return hag


def camera_poses_map(log, setup: VisionSetup, stamps) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Camera poses in the map frame at ``stamps`` from the setup's conditioned odometry.

    The same poses :meth:`DepthPipeline.frames` hands to the sinks. Returns T_map_cam
    (N, 4, 4) (NaN outside the odometry span), pose_cov (N, 6, 6) or None, and the
    mask of valid stamps.
    """
    T_enu_base, cov, ok = setup.odometry.pose_at(stamps)
    T = np.full_like(T_enu_base, np.nan)
    T_base_cam = log.camera.T_base_cam
    for n in np.flatnonzero(ok):
        T[n] = enu_pose_to_map(setup.frame, T_enu_base[n] @ T_base_cam)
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
    result: object = None  # the uavnav.vision.depth_filter.DepthResult


class DepthPipeline:
    """The per-frame loop of ``build-riskmap``: image -> depth with variance -> sinks.

    Parameters
    ----------
    log : uavnav.io.flightlog.FlightLog
        Open log (its images).
    setup : VisionSetup
        From :func:`prepare_vision` (the map frame, the conditioned odometry, the motion sigma).
    terrain : uavnav.vision.terrainnav.TerrainNavigator, optional
        Terrain-referenced correction of the odometry's position drift: each frame's
        depth is registered to the DEM and the sinks get the corrected pose.
    **depth_params
        Extra :class:`~uavnav.vision.depth_filter.DepthEstimator` parameters (e.g. ``depth_min``);
        ``motion_sigma`` is the setup's.

    Attributes
    ----------
    estimator : DepthEstimator
    sink_seconds : float
        Wall time spent in the sinks' ``update``.
    coverage : list of float
        Fraction of pixels with a depth estimate, per frame.
    terrain_fixes : list of uavnav.vision.terrainnav.TerrainFix
        Per frame, with ``terrain``: the registration's state.
    terrain_seconds : float
        Wall time spent in the terrain registration.
    """

    def __init__(self, log, setup: VisionSetup, terrain=None, **depth_params):
        self.log = log
        self.setup = setup
        self._start(log.camera, setup.frame, setup.motion_sigma, terrain, depth_params)

    def _start(self, cam, frame, motion_sigma, terrain, depth_params) -> None:
        from uavnav.vision.depth_filter import DepthEstimator

        self.frame = frame
        self.K = np.asarray(cam.K, float)
        self.estimator = DepthEstimator(cam.K, cam.width, cam.height, motion_sigma=motion_sigma,
                                        **depth_params)
        self.terrain = terrain
        self.terrain_fixes: list = []
        self.terrain_seconds = 0.0
        self.sink_seconds = 0.0
        self.coverage: list[float] = []

    @classmethod
    def live(cls, camera, frame: LocalFrame | None, motion_sigma: tuple[float, float], terrain=None,
             **depth_params) -> DepthPipeline:
        """A pipeline fed image by image (:meth:`process`) instead of from a log (the closed loop).

        ``camera``: anything with ``K`` (3, 3), ``width``, ``height`` (px); ``frame``: the
        odometry ENU -> map frame (None: poses stay as given); ``motion_sigma`` (m, rad).
        Its ``log`` and ``setup`` are None (:meth:`frames` needs them).
        """
        self = cls.__new__(cls)
        self.log = None
        self.setup = None
        self._start(camera, frame, motion_sigma, terrain, depth_params)
        return self

    def process(self, index: int, stamp: float, image: np.ndarray, T_motion_cam: np.ndarray,
                T_enu_cam: np.ndarray, pose_cov: np.ndarray | None, sinks: Sequence = ()) -> DepthFrame:
        """One image with its poses -> depth -> every sink; the body of :meth:`frames`.

        ``T_motion_cam`` (4, 4): dead-reckoning camera pose (frame-to-frame motion only);
        ``T_enu_cam`` (4, 4): camera optical frame -> odometry ENU; ``pose_cov`` (6, 6) or None.
        """
        res = self.estimator.update(image, T_motion_cam, pose_cov)
        T_map_cam = enu_pose_to_map(self.frame, T_enu_cam)
        if self.terrain is not None:
            tn = time.perf_counter()
            self.terrain_fixes.append(
                self.terrain.update(stamp, res.depth, res.var, self.K, T_map_cam, pose_cov))
            T_map_cam, pose_cov = self.terrain.correct(T_map_cam, pose_cov)
            self.terrain_seconds += time.perf_counter() - tn
        ts = time.perf_counter()
        for s in sinks:
            s.update(stamp, res.depth, res.var, self.K, T_map_cam, pose_cov)
        self.sink_seconds += time.perf_counter() - ts
        self.coverage.append(float(np.isfinite(res.depth).mean()))
        return DepthFrame(index, stamp, image, res.depth, res.var, self.K, T_map_cam, pose_cov, T_motion_cam,
                          res)

    def frames(self, max_frames: int | None = None, sinks: Sequence = ()) -> Iterator[DepthFrame]:
        """Process the log's images in time order; each frame goes to ``sinks`` and is yielded.

        Depth uses the dead-reckoned frame-to-frame motion (``PosedFrame.T_motion_cam``);
        the sinks get the map-frame pose of the conditioned odometry and its covariance,
        corrected by ``terrain`` when given.
        """
        for fr in self.setup.odometry.frames(self.log, max_frames=max_frames):
            yield self.process(fr.index, fr.stamp, fr.image, fr.T_motion_cam, fr.T_enu_cam, fr.pose_cov,
                               sinks)


@dataclass
class DepthRun:
    """What :func:`write_depth` did: frames, timings, sink summaries, files written."""

    frames: int
    seconds: float  # wall time of the loop
    timings: dict[str, float]  # the depth estimator's wall time per stage (s, all frames)
    sink_seconds: float
    coverage: list[float]  # fraction of pixels with a depth estimate, per frame
    motion_sigma: tuple[float, float]
    terrain_fixes: list
    terrain_seconds: float
    depth_path: Path
    panels_path: str | None
    summaries: list  # close() of each extra sink, in order

    def report(self) -> list[str]:
        """The summary lines of the run (frames/s, coverage, terrain navigation, files)."""
        n = len(self.coverage)
        depth_s = sum(self.timings.values())
        ms = self.motion_sigma
        lines = [f"{n} frames in {self.seconds:.1f} s ({n / self.seconds:.1f} frames/s; depth stage "
                 f"{n / max(depth_s, 1e-9):.1f} frames/s: "
                 + ", ".join(f"{k} {1e3 * v / n:.1f} ms" for k, v in self.timings.items())
                 + f"; sinks {1e3 * self.sink_seconds / n:.1f} ms)",
                 f"pixels with a depth estimate: {100 * self.coverage[-1]:.0f}% in the last frame, "
                 f"{100 * float(np.median(self.coverage)):.0f}% median; motion sigma {ms[0]:.3g} m, "
                 f"{ms[1]:.2g} rad"]
        fixes = self.terrain_fixes
        if fixes:
            n_up = sum(f.updated for f in fixes)
            o, sg = fixes[-1].offset, fixes[-1].sigma
            lines.append(f"terrain navigation: {n_up}/{len(fixes)} frames registered to the DEM; final "
                         f"position correction E {o[0]:+.2f} N {o[1]:+.2f} U {o[2]:+.2f} m "
                         f"(+-{sg[0]:.2f} {sg[1]:.2f} {sg[2]:.2f}); "
                         f"{1e3 * self.terrain_seconds / len(fixes):.1f} ms/frame")
        lines.append(f"wrote {self.depth_path}" + (f" and {self.panels_path}" if self.panels_path else ""))
        return lines


def write_depth(log, setup: VisionSetup, outdir, *, png=None, max_frames: int | None = None,
                extra_sinks: Callable[[VisionSetup, Path, str | None], list] | None = None,
                on_frame: Callable[[DepthFrame], None] | None = None, **depth_params) -> DepthRun:
    """Run :class:`DepthPipeline` into ``outdir/depth.mcap`` and the caller's sinks, all or nothing.

    Parameters
    ----------
    log : uavnav.io.flightlog.FlightLog
    setup : VisionSetup
        From :func:`prepare_vision`; its ``terrain`` navigator corrects the poses.
    outdir : path
        Output directory (created if needed).
    png : path, optional
        Panels (image | depth | sigma) of a few frames; when ``extra_sinks`` gives sinks
        (whose figure takes ``png``) they go beside it as ``STEM_depth.png``.
    max_frames : int, optional
    extra_sinks : callable, optional
        ``extra_sinks(setup, outdir, png) -> [sink, ...]``, called inside the output set:
        sinks with ``update(stamp, depth, var, K, T_map_cam, pose_cov)`` and ``close()``
        returning a summary, usable as context managers (e.g. the risk-map sink).
    on_frame : callable, optional
        Called with each :class:`DepthFrame` (progress).
    **depth_params
        :class:`~uavnav.vision.depth_filter.DepthEstimator` parameters (e.g. ``depth_min``).

    Every output is written inside one :class:`~uavnav.fileio.OutputSet` whose inputs are
    the setup's: on any failure none of them appears and existing ones are left as they were.

    Raises
    ------
    InputError
        No image could be paired with an odometry pose; an output would overwrite an input.
    """
    import contextlib

    from uavnav.fileio import OutputSet
    from uavnav.io.depth_mcap import DepthMcapSink, PanelRecorder

    outdir = Path(outdir)
    pipe = DepthPipeline(log, setup, terrain=setup.terrain, **depth_params)
    with OutputSet(inputs=setup.inputs) as out:
        out.check_target(outdir / "depth.mcap")
        more = extra_sinks(setup, outdir, png) if extra_sinks is not None else []
        depth_png = png
        if png is not None and more:  # the extra sinks' figure takes png; panels go beside it
            depth_png = str(Path(png).with_name(Path(png).stem + "_depth.png"))
        if depth_png is not None:
            out.check_target(depth_png)
        panels = PanelRecorder(depth_png, setup.frame_count(max_frames)) if depth_png else None
        t0 = time.perf_counter()
        with contextlib.ExitStack() as stack:
            sinks = [stack.enter_context(DepthMcapSink.for_log(outdir / "depth.mcap", log,
                                                               metadata=setup.metadata(log)))]
            sinks += [stack.enter_context(s) for s in more]
            for df in pipe.frames(max_frames=max_frames, sinks=sinks):
                if panels is not None:
                    panels.offer(df.stamp, df.image, df.depth, df.var)
                if on_frame is not None:
                    on_frame(df)
            if not pipe.coverage:
                raise InputError(f"{log.path}: no image could be paired with an odometry pose")
            summaries = [s.close() for s in sinks]
        if panels is not None:
            panels.write()
        seconds = time.perf_counter() - t0
    return DepthRun(frames=len(pipe.coverage), seconds=seconds, timings=dict(pipe.estimator.timings),
                    sink_seconds=pipe.sink_seconds, coverage=pipe.coverage, motion_sigma=setup.motion_sigma,
                    terrain_fixes=pipe.terrain_fixes, terrain_seconds=pipe.terrain_seconds,
                    depth_path=outdir / "depth.mcap", panels_path=depth_png,
                    summaries=summaries[1:])
