"""Simulation scenarios: a world, a flight over it, its MCAP log and its ground truth.

:func:`simulate` runs one scenario (:class:`SimulationConfig`) end to end:

1. **terrain**: a procedural DEM (:func:`~uavnav.sim.terrain.sample_heightfield`) or a
   given one (:func:`~uavnav.io.dem.read_dem`);
2. **flight line**: the waypoints (or refined path) of a ``route.geojson``, or a gentle
   dog-leg from ``start`` to ``goal``; the terrain-following
   :class:`~uavnav.sim.flight.FlightTrajectory` along it;
3. **obstacles** along the flown part (buildings, trees, poles per 100 m,
   :func:`~uavnav.sim.world.place_obstacles`), the terrain within 4 km of the flight
   kept for the world;
4. **rendering** of every camera frame (:class:`~uavnav.sim.render.Scene`) and the
   noisy **sensors** (:func:`~uavnav.sim.flight.simulate_sensors`);
5. **outputs**, in one :class:`~uavnav.fileio.OutputSet` (all or none): ``dem.tif``
   (procedural terrain only), ``NAME.mcap`` (ROS 2 or Foxglove protobuf,
   :mod:`uavnav.sim.logwriter`), ``NAME.truth.npz`` (:class:`~uavnav.sim.truth.Truth`) and
   the optional overview PNG (:mod:`uavnav.sim.figure`).

Frames: map = x east, y north in the CRS, z m AMSL; odom = ENU at the origin (the start
point on the ground); base_link FLU; camera_optical x right, y down, z forward. Units:
metres, seconds, radians (degrees where a field says so). The same seed gives
byte-identical files: five random generators ``default_rng([seed, k])`` feed the
terrain, the obstacles, the attitude disturbance, the sensors and the image noise.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.fileio import OutputSet
from uavnav.geo import LocalFrame, as_crs, crs_to_lonlat, crs_to_string, lonlat_to_crs
from uavnav.io.dem import Heightfield, read_dem, write_dem
from uavnav.io.route import read_route
from uavnav.sim.camera import PinholeCamera, base_to_camera
from uavnav.sim.figure import write_overview
from uavnav.sim.flight import EnuRotations, FlightTrajectory, SensorNoise, simulate_sensors
from uavnav.sim.logwriter import LogInputs, write_protobuf_log, write_ros2_log
from uavnav.sim.render import DEFAULT_SUN, TEXTURES, Scene, sun_vector
from uavnav.sim.terrain import crop_heightfield, sample_heightfield
from uavnav.sim.truth import Truth
from uavnav.sim.world import World, place_obstacles

# The sample world: around La Honda, California (the paper's test site), UTM 10N.
SAMPLE_CENTER = (-122.2740, 37.3190)
SAMPLE_START = (-122.2808, 37.3215)
SAMPLE_GOAL = (-122.2797, 37.3210)
SAMPLE_GEOID = -32.0
EPOCH_S = 1_700_000_000  # log time of t = 0 (2023-11-14T22:13:20Z), fixed for reproducibility
WORLD_MARGIN = 4000.0  # m of terrain kept around the flight (what the camera can see)
ENCODINGS = ("ros2", "protobuf")
COMPRESSIONS = ("none", "jpeg", "png")
_RATES = ("gps_rate", "imu_rate", "odom_rate")


def _lonlat_ok(v) -> bool:
    return len(v) == 2 and -180 <= v[0] <= 180 and -90 <= v[1] <= 90


@dataclass(frozen=True)
class SimulationConfig:
    """One scenario of the simulator (see the module docstring).

    Parameters
    ----------
    name : str
        Base name of the log and truth files (``NAME.mcap``, ``NAME.truth.npz``).
    seed : int
        Random seed of the terrain, obstacles, attitude disturbance and sensor noise.
    dem_path, route_path : str, optional
        A DEM to fly over instead of a procedural one (then no ``dem.tif`` is written);
        a ``route.geojson`` whose polyline is flown instead of ``start`` -> ``goal``.
    start, goal, center : (lon, lat)
        WGS 84 degrees: ends of the default flight line; centre of the procedural DEM.
    terrain_only : bool
        Write only the procedural ``dem.tif``.
    size, cell, relief : float
        Side and cell size of the square procedural DEM, and its relief (lowest valley
        to highest crest), metres.
    crs : str
        Projected CRS of the procedural DEM.
    geoid_offset : float
        Geoid undulation N, m (ellipsoidal = orthometric + N): GPS and odometry origin
        report ellipsoidal heights.
    agl, speed, turn_sigma : float
        Minimum height above the ground along the track (m), horizontal ground speed
        (m/s), smoothing length of the track (m).
    max_frames : int, optional
        Stop after this many camera frames (default: the whole line).
    rate : float
        Camera frame rate, Hz.
    width, height : int
        Image size, px.
    hfov, pitch : float
        Horizontal field of view; camera depression below the body's forward axis
        (positive looks down); degrees.
    dist : (5,) float
        plumb_bob lens distortion k1, k2, p1, p2, k3 of the rendered images (written to
        the CameraInfo); zeros = ideal pinhole.
    buildings, trees, poles, crowns : float
        Obstacles per 100 m of flight line (crowns: tree-like, a ball on a trunk).
    pole_radius : (float, float)
        Range of the pole radii, m.
    corridor : float
        Obstacles are placed within this distance of the flight line, m.
    obstacles_ahead : float
        Obstacles are also placed this far (m) along the line beyond the last frame's
        position (a short flight's forward camera sees them).
    noise : SensorNoise
        Sensor noise figures (1 sigma).
    encoding : str
        ``ros2`` (CDR, ros2msg schemas) or ``protobuf`` (Foxglove schemas).
    compressed : str
        ``none`` (raw mono8 images), ``jpeg`` or ``png`` (CompressedImage).
    jpeg_quality : int
        JPEG quality (1-100) with ``compressed="jpeg"``.
    texture : str
        Terrain texture kind (:data:`uavnav.sim.render.TEXTURES`).
    exposure, ambient : float
        Radiance gain (the sensor saturates at 255 DN); ambient fraction of the light.
    sun_elevation, sun_azimuth : float
        Sun above the horizon and clockwise from north, degrees (elevation None: the
        default sun, 55 deg from the south-west).
    shadows : bool
        Cast shadows.
    imu_orientation : bool
        The IMU reports an orientation (AHRS); False: rates and accelerations only
        (``orientation_covariance[0] = -1``, REP 145).

    Raises
    ------
    ConfigError
        A field out of its range (``field`` = its name; ``noise`` for a noise figure).
    """

    name: str = "flight"
    seed: int = 7
    dem_path: str | None = None
    route_path: str | None = None
    start: tuple[float, float] = SAMPLE_START
    goal: tuple[float, float] = SAMPLE_GOAL
    terrain_only: bool = False
    center: tuple[float, float] = SAMPLE_CENTER
    size: float = 2500.0
    cell: float = 5.0
    relief: float = 380.0
    crs: str = "EPSG:32610"
    geoid_offset: float = SAMPLE_GEOID
    agl: float = 25.0
    speed: float = 9.0
    turn_sigma: float = 25.0
    max_frames: int | None = None
    rate: float = 10.0
    width: int = 320
    height: int = 240
    hfov: float = 70.0
    pitch: float = 25.0
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    buildings: float = 3.0
    trees: float = 12.0
    poles: float = 2.0
    crowns: float = 0.0
    pole_radius: tuple[float, float] = (0.3, 1.2)
    corridor: float = 60.0
    obstacles_ahead: float = 0.0
    noise: SensorNoise = field(default_factory=SensorNoise)
    encoding: str = "ros2"
    compressed: str = "none"
    jpeg_quality: int = 90
    texture: str = "grass"
    exposure: float = 1.0
    ambient: float = 0.35
    sun_elevation: float | None = None
    sun_azimuth: float = 232.0
    shadows: bool = True
    imu_orientation: bool = True

    def __post_init__(self):
        # numbers as the types the outputs record (25 and 25.0 give the same files)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "float" or (f.type == "float | None" and v is not None):
                object.__setattr__(self, f.name, float(v))
            elif f.type == "int" or (f.type == "int | None" and v is not None):
                object.__setattr__(self, f.name, int(v))
            elif f.type.startswith("tuple[float"):
                object.__setattr__(self, f.name, tuple(float(x) for x in v))
            elif f.type == "bool":
                object.__setattr__(self, f.name, bool(v))
        self._check()

    def _check(self) -> None:
        def need(ok: bool, name: str, reason: str) -> None:
            if not ok:
                raise ConfigError(name, reason)

        need(bool(self.name) and not any(c in self.name for c in "/\\\0") and self.name not in (".", ".."),
             "name", f"must be a plain file name (written inside the output directory), got {self.name!r}")
        for name in ("start", "goal", "center"):
            need(_lonlat_ok(getattr(self, name)), name, "must be LON,LAT with longitude in [-180, 180] "
                 "and latitude in [-90, 90] degrees")
        need(not (self.terrain_only and self.dem_path), "terrain_only",
             "writes a procedural DEM; it cannot be combined with a given DEM (dem_path)")
        if not self.dem_path:  # the procedural DEM
            need(self.cell > 0, "cell", f"must be > 0 m, got {self.cell:g}")
            need(self.size >= 8 * self.cell, "size", f"must be at least 8 cells ({8 * self.cell:g} m)")
            need(self.relief >= 0, "relief", f"must be >= 0 m, got {self.relief:g}")
            try:
                crs = as_crs(self.crs)
            except Exception:  # noqa: BLE001 - rasterio raises its own CRSError family
                crs = None
            need(crs is not None, "crs", f"{self.crs!r} is not a CRS")
            need(not crs.is_geographic, "crs", f"{self.crs} is geographic (degrees); the DEM needs a "
                 "projected CRS in metres, e.g. the UTM zone of the area (EPSG:326zz north, 327zz south)")
        need(self.obstacles_ahead >= 0, "obstacles_ahead", "must be >= 0 m")
        for name, lo in (("agl", 0.0), ("speed", 0.0), ("rate", 0.0), ("corridor", 0.0)):
            need(getattr(self, name) > lo, name, f"must be > {lo:g}, got {getattr(self, name):g}")
        for name in ("turn_sigma", "buildings", "trees", "poles", "crowns"):
            need(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name):g}")
        need(self.max_frames is None or self.max_frames >= 1, "max_frames", "must be >= 1")
        need(self.width >= 2 and self.height >= 2, "width" if self.width < 2 else "height",
             "images need at least 2 px a side")
        need(1.0 < self.hfov < 179.0, "hfov", f"must be in (1, 179) degrees, got {self.hfov:g}")
        need(-90.0 <= self.pitch <= 90.0, "pitch", f"must be in [-90, 90] degrees, got {self.pitch:g}")
        need(self.encoding in ENCODINGS, "encoding", f"must be one of {', '.join(ENCODINGS)}")
        need(self.compressed in COMPRESSIONS, "compressed", f"must be one of {', '.join(COMPRESSIONS)}")
        need(1 <= self.jpeg_quality <= 100, "jpeg_quality", f"must be in [1, 100], got {self.jpeg_quality}")
        need(self.texture in TEXTURES, "texture", f"must be one of {', '.join(TEXTURES)}")
        need(self.exposure > 0, "exposure", f"must be > 0, got {self.exposure:g}")
        need(0 <= self.ambient <= 1, "ambient", f"must be in [0, 1], got {self.ambient:g}")
        need(self.sun_elevation is None or 0 < self.sun_elevation <= 90, "sun_elevation",
             "must be in (0, 90] degrees")
        need(0 < self.pole_radius[0] <= self.pole_radius[1], "pole_radius", "must be 0 < min <= max, m")
        need(len(self.dist) == 5 and all(map(math.isfinite, self.dist)), "dist",
             "must be 5 finite numbers k1, k2, p1, p2, k3")
        for name, v in self.noise.as_dict().items():
            need(math.isfinite(v) and v >= 0, "noise", f"{name} must be >= 0, got {v:g}")
        for name in _RATES:
            need(getattr(self.noise, name) > 0, "noise", f"{name} must be > 0")


@dataclass(frozen=True)
class SimulationSummary:
    """What :func:`simulate` did: the files it wrote and figures for the command's report.

    ``terrain`` describes a procedural DEM (None for a given one); the flight fields
    are zero / empty with ``terrain_only``. Times in seconds, lengths in metres.
    """

    files: tuple[Path, ...]
    terrain: str | None
    duration: float = 0.0
    distance: float = 0.0
    speed: float = 0.0
    height_above_ground: tuple[float, float] = (0.0, 0.0)
    obstacles: dict = field(default_factory=dict)
    frames: int = 0
    image_size: tuple[int, int] = (0, 0)
    render_seconds: float = 0.0
    messages: dict = field(default_factory=dict)
    seconds: float = 0.0

    def lines(self) -> list[str]:
        """The report, one line per fact (as ``uavnav simulate`` prints it)."""
        out = [f"terrain: {self.terrain}"] if self.terrain else []
        if self.frames:
            n_obs = sum(self.obstacles.values())
            o = self.obstacles
            out.append(f"simulated {self.duration:.1f} s, {self.distance:.0f} m at {self.speed:g} m/s, "
                       f"{self.height_above_ground[0]:.0f}-{self.height_above_ground[1]:.0f} m above "
                       f"ground; {n_obs} obstacles ({o.get('building', 0)} buildings, {o.get('tree', 0)} "
                       f"trees, {o.get('pole', 0)} poles, {o.get('crown', 0)} crowns)")
            m = self.messages
            out.append(f"rendered {self.frames} frames {self.image_size[0]}x{self.image_size[1]} in "
                       f"{self.render_seconds:.1f} s ({self.frames / max(self.render_seconds, 1e-9):.1f} "
                       f"frames/s); {m['gps']} fixes, {m['imu']} IMU, {m['odom']} odometry messages")
        out += [f"wrote {p} ({p.stat().st_size / 1e6:.2f} MB)" for p in self.files]
        out.append(f"total {self.seconds:.1f} s")
        return out


def _terrain(config: SimulationConfig, rng: np.random.Generator) -> Heightfield:
    if config.dem_path:
        return read_dem(config.dem_path)
    return sample_heightfield(config.center[0], config.center[1], config.size, config.cell,
                              int(rng.integers(2**31)), crs=config.crs, relief=config.relief)


def _dem_tags(config: SimulationConfig) -> dict:
    return {"UAVNAV_SEED": config.seed, "UAVNAV_GEOID_OFFSET_M": config.geoid_offset,
            "UAVNAV_SOURCE": "uavnav simulate (procedural fBm + ridged noise)"}


def _describe(hf: Heightfield) -> str:
    return (f"{hf.nx}x{hf.ny} cells of {hf.dx:g} m, {hf.z.min():.0f}-{hf.z.max():.0f} m AMSL, "
            f"{crs_to_string(hf.crs)}")


def flight_line(config: SimulationConfig, hf: Heightfield) -> np.ndarray:
    """The polyline to fly (M, 2), map metres in ``hf.crs``.

    The route's refined path (its waypoints if it has none, or if its CRS is another),
    or a gentle dog-leg from ``start`` to ``goal`` so that the flight has a turn.

    Raises
    ------
    InputError, ConfigError
        The line leaves the terrain (the route's file, or ``start`` / ``goal``).
    """
    if config.route_path:
        route = read_route(config.route_path)
        same_crs = crs_to_string(route.crs) == crs_to_string(hf.crs)
        if not same_crs:
            lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
            x, y = lonlat_to_crs(hf.crs, lon, lat)
            line = np.column_stack([x, y])
        else:
            line = route.xy.copy()
        if route.path_xy is not None and same_crs:
            line = route.path_xy.copy()
        if not np.all(hf.contains(line[:, 0], line[:, 1])):
            raise InputError(f"{config.route_path}: the route leaves the DEM")
        return line
    sx, sy = lonlat_to_crs(hf.crs, [config.start[0], config.goal[0]], [config.start[1], config.goal[1]])
    a, b = np.array([sx[0], sy[0]]), np.array([sx[1], sy[1]])
    d = b - a
    nrm = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
    line = np.array([a, a + 0.45 * d + 0.06 * np.linalg.norm(d) * nrm, b])
    if not np.all(hf.contains(line[:, 0], line[:, 1])):
        raise ConfigError("start", "the flight line from start to goal leaves the DEM; choose both "
                                   "inside it (or give a route)")
    return line


def _obstacles(config: SimulationConfig, hf: Heightfield, traj: FlightTrajectory, duration: float,
               rng: np.random.Generator) -> tuple[list, np.ndarray]:
    """Obstacles along the flown part of the line (and ``obstacles_ahead`` metres beyond it,
    what the forward camera sees at the end), and that part (K, 2) map metres."""
    span = min(traj.duration, duration + config.obstacles_ahead / config.speed)
    flown = traj.position(np.linspace(0, span, max(int(span * config.speed / 2), 2)))[:, :2]
    per = traj.speed * span / 100.0
    track = traj.position(np.linspace(0, span, len(flown)))

    def flight_z(x, y):
        return float(track[np.argmin(np.hypot(track[:, 0] - x, track[:, 1] - y)), 2])

    obstacles = place_obstacles(hf, flown, rng, n_buildings=int(round(config.buildings * per)),
                                n_trees=int(round(config.trees * per)),
                                n_poles=int(round(config.poles * per)),
                                n_crowns=int(round(config.crowns * per)), pole_radius=config.pole_radius,
                                corridor=config.corridor, agl=config.agl, flight_z=flight_z)
    return obstacles, flown


def _render(scene: Scene, camera: PinholeCamera, T_map_cam: np.ndarray, noise_sigma: float,
            rng: np.random.Generator, progress) -> np.ndarray:
    """The noisy 8-bit frames (N, H, W) at the poses ``T_map_cam`` (N, 4, 4)."""
    n = len(T_map_cam)
    images = np.empty((n, camera.height, camera.width), np.uint8)
    frames = range(n)
    with progress(frames) if progress is not None else contextlib.nullcontext(frames) as bar:
        for i in bar:
            images[i] = scene.render(camera, T_map_cam[i], noise_sigma=noise_sigma, rng=rng).image
    return images


def simulate(config: SimulationConfig, outdir, png=None,
             progress: Callable[[Iterable], contextlib.AbstractContextManager] | None = None
             ) -> SimulationSummary:
    """Run one scenario and write its outputs into ``outdir`` (all or none).

    Parameters
    ----------
    config : SimulationConfig
        The scenario.
    outdir : str or PathLike
        Output directory (created if missing): ``dem.tif`` (procedural terrain only),
        ``NAME.mcap``, ``NAME.truth.npz``.
    png : str or PathLike, optional
        Also write the overview figure here.
    progress : callable, optional
        ``progress(iterable)`` -> a context manager yielding the iterable (e.g. a
        progress bar) wrapped around the rendering loop.

    Returns
    -------
    SimulationSummary

    Raises
    ------
    InputError
        Unreadable DEM or route, a flight line off the terrain, or an output that would
        overwrite an input.
    """
    t_start = time.perf_counter()
    out = Path(outdir)
    inputs = [config.dem_path, config.route_path]
    rng_terrain, rng_obst, rng_att, rng_sens, rng_img = (np.random.default_rng([config.seed, k])
                                                         for k in range(5))
    hf = _terrain(config, rng_terrain)
    dem_out = None if config.dem_path else out / "dem.tif"
    terrain = None if config.dem_path else _describe(hf)
    if config.terrain_only:
        with OutputSet(inputs=inputs):
            write_dem(dem_out, hf, tags=_dem_tags(config))
        return SimulationSummary((dem_out,), terrain, seconds=time.perf_counter() - t_start)

    line = flight_line(config, hf)
    traj = FlightTrajectory(hf, line, config.agl, config.speed, rng_att, turn_sigma=config.turn_sigma)
    n_frames = int(np.floor(traj.duration * config.rate)) + 1
    if config.max_frames:
        n_frames = min(n_frames, config.max_frames)
    cam_t = np.arange(n_frames) / config.rate
    duration = float(cam_t[-1])
    obstacles, flown = _obstacles(config, hf, traj, duration, rng_obst)
    m = WORLD_MARGIN
    world = World(crop_heightfield(hf, flown[:, 0].min() - m, flown[:, 0].max() + m,
                                   flown[:, 1].min() - m, flown[:, 1].max() + m), obstacles)
    sun = (DEFAULT_SUN if config.sun_elevation is None
           else sun_vector(config.sun_elevation, config.sun_azimuth))
    scene = Scene(world, sun=sun, ambient=config.ambient, shadows=config.shadows, texture=config.texture,
                  exposure=config.exposure)
    camera = PinholeCamera.from_hfov(config.width, config.height, config.hfov, config.dist)
    T_base_cam = base_to_camera(config.pitch)

    # odometry origin: the start point on the ground
    p0 = traj.position([0.0])[0]
    lon0, lat0 = crs_to_lonlat(hf.crs, p0[0], p0[1])
    ground0 = float(hf.height(p0[0], p0[1]))
    origin = LocalFrame(float(lon0[0]), float(lat0[0]), ground0 + config.geoid_offset, crs_to_string(hf.crs),
                        config.geoid_offset)
    enu_rot = EnuRotations(origin, traj)

    poses = traj.pose(cam_t)
    T_map_base = poses.matrices()
    T_map_cam = T_map_base @ T_base_cam
    T_enu_cam = np.tile(np.eye(4), (n_frames, 1, 1))
    T_enu_cam[:, :3, :3] = enu_rot(cam_t).as_matrix() @ T_map_cam[:, :3, :3]
    T_enu_cam[:, :3, 3] = origin.map_to_enu(T_map_cam[:, :3, 3])
    t_r = time.perf_counter()
    images = _render(scene, camera, T_map_cam, config.noise.image_noise, rng_img, progress)
    t_render = time.perf_counter() - t_r
    sens = simulate_sensors(traj, origin, config.noise, rng_sens, enu_rot)
    # up to the first odometry message at or after the last image, so every image has a pose
    later = sens.odom_t[sens.odom_t >= duration - 1e-9]
    sens = sens.until(float(later[0]) if later.size else duration)

    inp = LogInputs(epoch_ns=EPOCH_S * 1_000_000_000, camera_t=cam_t, images=images, camera=camera,
                    T_base_cam=T_base_cam, sensors=sens, origin=origin,
                    imu_orientation=config.imu_orientation, jpeg_quality=config.jpeg_quality)
    noise = config.noise.as_dict()
    meta = {"seed": config.seed, "crs": crs_to_string(hf.crs), "geoid_offset_m": config.geoid_offset,
            "agl_m": config.agl, "speed_mps": config.speed, "noise": json.dumps(noise, sort_keys=True),
            "truth": f"{config.name}.truth.npz"}

    def enu_true(t):
        return origin.map_to_enu(traj.position(t))

    truth = Truth(stamps=EPOCH_S + cam_t, K=camera.K, width=config.width, height=config.height,
                  T_map_cam=T_map_cam, T_map_base=T_map_base, T_base_cam=T_base_cam,
                  crs=crs_to_string(hf.crs), origin=origin, world=world,
                  noise={**noise, "geoid_offset": config.geoid_offset, "agl": config.agl,
                         "speed": config.speed, "camera_rate": config.rate, "pitch_deg": config.pitch},
                  scene_params={"ambient": scene.ambient, "haze_range": scene.haze_range,
                                "max_range": scene.max_range, "shadows": scene.shadows,
                                "sun": tuple(scene.sun), "texture": scene.texture,
                                "exposure": scene.exposure},
                  dist=camera.dist,
                  T_enu_cam=T_enu_cam,
                  extra={"odom_t": EPOCH_S + sens.odom_t, "odom_true": enu_true(sens.odom_t),
                         "gps_t": EPOCH_S + sens.gps_t, "gps_true": enu_true(sens.gps_t),
                         "route_xy": line, "epoch": np.float64(EPOCH_S)})
    log_path = out / f"{config.name}.mcap"
    truth_path = out / f"{config.name}.truth.npz"
    comp = None if config.compressed == "none" else config.compressed
    write_log = write_ros2_log if config.encoding == "ros2" else write_protobuf_log
    with OutputSet(inputs=inputs):
        if dem_out is not None:
            write_dem(dem_out, hf, tags=_dem_tags(config))
        write_log(log_path, inp, compressed=comp, metadata=meta)
        truth.save(truth_path)
        if png:
            write_overview(png, truth, images, line)
    hag = traj.height_above_ground(cam_t)
    files = tuple(Path(p) for p in (dem_out, log_path, truth_path, png) if p is not None)
    kinds = {k: sum(o.kind == k for o in obstacles) for k in ("building", "tree", "pole", "crown")}
    return SimulationSummary(
        files, terrain, duration=duration, distance=traj.speed * duration, speed=config.speed,
        height_above_ground=(float(hag.min()), float(hag.max())), obstacles=kinds, frames=n_frames,
        image_size=(config.width, config.height), render_seconds=t_render,
        messages={"gps": len(sens.gps_t), "imu": len(sens.imu_t), "odom": len(sens.odom_t)},
        seconds=time.perf_counter() - t_start)

