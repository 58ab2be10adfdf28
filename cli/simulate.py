"""``uavnav simulate``: a synthetic world, a flight over it, its MCAP log and ground truth."""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import fields
from pathlib import Path

import click
import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import atomic_path
from uavnav.geo import LocalFrame, crs_to_lonlat, crs_to_string, lonlat_to_crs
from uavnav.io.dem import Heightfield, read_dem, write_dem
from uavnav.io.route import read_route
from uavnav.sim.camera import PinholeCamera, base_to_camera
from uavnav.sim.flight import EnuRotations, SensorNoise, Trajectory, simulate_sensors
from uavnav.sim.logwriter import LogInputs, write_protobuf_log, write_ros2_log
from uavnav.sim.render import Scene
from uavnav.sim.terrain import sample_heightfield
from uavnav.sim.truth import Truth
from uavnav.sim.world import World, place_obstacles

from .options import echo, handle_errors, png_opt, progress

# The sample world: around La Honda, California (the paper's test site), UTM 10N.
SAMPLE_CENTER = (-122.2740, 37.3190)
SAMPLE_START = (-122.2808, 37.3215)
SAMPLE_GOAL = (-122.2797, 37.3210)
SAMPLE_GEOID = -32.0
EPOCH_S = 1_700_000_000  # log time of t = 0 (2023-11-14T22:13:20Z), fixed for reproducibility

NOISE_FIELDS = [f.name for f in fields(SensorNoise)]


NOISE_UNITS = {
    "gps_rate": "Hz", "gps_white_h": "m", "gps_white_v": "m", "gps_markov_h": "m", "gps_markov_v": "m",
    "gps_tau": "s", "imu_rate": "Hz", "gyro_noise": "rad/s", "gyro_bias": "rad/s",
    "gyro_bias_walk": "rad/s/sqrt(s)", "accel_noise": "m/s^2", "accel_bias": "m/s^2", "orient_rp": "rad",
    "orient_yaw": "rad", "odom_rate": "Hz", "odom_drift_vel_h": "m/s", "odom_drift_vel_v": "m/s",
    "odom_drift_tau": "s", "odom_yaw_drift_rate": "rad/s", "odom_pos_white": "m", "odom_att_white": "rad",
    "odom_vel_noise": "m/s", "image_noise": "DN (8-bit)",
}
NOISE_TEXT = {
    "gps_white_h": "GPS white error, east/north", "gps_white_v": "GPS white error, up",
    "gps_markov_h": "GPS Gauss-Markov error, east/north", "gps_markov_v": "GPS Gauss-Markov error, up",
    "gps_tau": "GPS Gauss-Markov time constant", "gps_rate": "GPS fix rate",
    "imu_rate": "IMU rate", "gyro_noise": "gyro white noise per sample", "gyro_bias": "gyro constant bias",
    "gyro_bias_walk": "gyro bias random walk", "accel_noise": "accelerometer white noise",
    "accel_bias": "accelerometer bias", "orient_rp": "IMU orientation error, roll/pitch",
    "orient_yaw": "IMU orientation error, yaw", "odom_rate": "odometry rate",
    "odom_drift_vel_h": "odometry drift velocity (OU), horizontal",
    "odom_drift_vel_v": "odometry drift velocity (OU), vertical",
    "odom_drift_tau": "odometry drift time constant",
    "odom_yaw_drift_rate": "odometry yaw drift rate (OU)", "odom_pos_white": "odometry white position noise",
    "odom_att_white": "odometry white attitude noise", "odom_vel_noise": "odometry twist noise",
    "image_noise": "camera read noise",
}


def _noise_help() -> str:
    d = SensorNoise().as_dict()
    return "\n".join(f"  {k:20s} {NOISE_TEXT[k]} [{d[k]:g} {NOISE_UNITS[k]}]" for k in d)


HELP = """Simulate a low-altitude flight over a synthetic world and write its log and truth.

\b
Outputs in OUTDIR:
  dem.tif          procedural DEM (float32 m AMSL, nodata -9999, CRS --crs); not with --dem
  NAME.mcap        flight log, ROS 2 topics (CDR, zstd chunks, summary):
                   /camera/image_raw (Image mono8) or /camera/image_raw/compressed,
                   /camera/camera_info, /fix (NavSatFix, 5 Hz, ellipsoidal altitude),
                   /imu/data (Imu, 100 Hz), /odom (Odometry, 50 Hz, ENU frame 'odom',
                   child base_link FLU), /odom/origin (GeoPointStamped), /tf_static
                   (base_link -> camera_optical)
  NAME.truth.npz   ground truth (uavnav.truth.Truth.load): true poses, intrinsics,
                   terrain, obstacles, noise figures; true depth re-rendered on demand

\b
Frames: map = x east, y north in the CRS, z m AMSL; odom = ENU at the origin
(the start point on the ground); base_link FLU; camera_optical x right, y down,
z forward. Units: metres, seconds, radians (degrees where an option says so).

\b
Sensor noise (1 sigma; change with --noise NAME=VALUE; defaults in brackets):
""" + _noise_help()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _lonlat(ctx, param, value):
    if value is None:
        return None
    try:
        lon, lat = (float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter("expected LON,LAT in degrees, e.g. -122.276,37.318") from None
    if not (-180 <= lon <= 180 and -90 <= lat <= 90):
        raise click.BadParameter("longitude must be in [-180, 180], latitude in [-90, 90]")
    return lon, lat


def _noise_overrides(ctx, param, values):
    out = {}
    for item in values:
        if "=" not in item:
            raise click.BadParameter(f"{item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        if k not in NOISE_FIELDS:
            raise click.BadParameter(f"unknown noise figure {k!r}; known: {', '.join(NOISE_FIELDS)}")
        try:
            out[k] = float(v)
        except ValueError:
            raise click.BadParameter(f"{item!r}: value must be a number") from None
        if out[k] < 0:
            raise click.BadParameter(f"{item!r}: noise figures must be >= 0")
    return out


def _write_overview(path, truth: Truth, images: np.ndarray, line: np.ndarray) -> None:
    """Overview figure: hillshade + track + obstacles, and two frames with their true depth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    from uavnav.sim.world import Box

    hf = truth.world.terrain
    p = truth.T_map_base[:, :3, 3]
    m = 150.0
    x0, x1 = p[:, 0].min() - m, p[:, 0].max() + m
    y0, y1 = p[:, 1].min() - m, p[:, 1].max() + m
    j0, j1 = max(int((x0 - hf.west) / hf.dx), 0), min(int((x1 - hf.west) / hf.dx) + 1, hf.nx)
    i0, i1 = max(int((hf.north - y1) / hf.dy), 0), min(int((hf.north - y0) / hf.dy) + 1, hf.ny)
    z = hf.z[i0:i1, j0:j1].astype(float)
    gy, gx = np.gradient(z, hf.dy, hf.dx)
    az, el = np.radians(315.0), np.radians(45.0)
    shade = (np.clip(np.sin(el) + np.cos(el) * (-gx * np.sin(az) + gy * np.cos(az)), 0, None)
             / np.sqrt(1 + gx**2 + gy**2))
    ext = (hf.west + j0 * hf.dx, hf.west + j1 * hf.dx, hf.north - i1 * hf.dy, hf.north - i0 * hf.dy)
    fig = plt.figure(figsize=(12, 5.4), dpi=80)
    ax = fig.add_axes([0.04, 0.08, 0.42, 0.86])
    ax.imshow(z, extent=ext, cmap="terrain", alpha=0.9)
    ax.imshow(shade, extent=ext, cmap="gray", alpha=0.35)
    ax.plot(line[:, 0], line[:, 1], "w--", lw=1, label="planned line")
    ax.plot(p[:, 0], p[:, 1], "r-", lw=2, label="flown track")
    ax.plot(*p[0, :2], "go", label="start")
    ax.plot(*p[-1, :2], "bs", label="end")
    for o in truth.obstacles:
        if isinstance(o, Box):
            c, s_ = np.cos(o.yaw), np.sin(o.yaw)
            corners = np.array([[o.hx, o.hy], [-o.hx, o.hy], [-o.hx, -o.hy], [o.hx, -o.hy]])
            xy = corners @ np.array([[c, s_], [-s_, c]]) + [o.cx, o.cy]
            ax.add_patch(Polygon(xy, fc="saddlebrown", ec="k", lw=0.5))
        else:
            ax.add_patch(Circle((o.cx, o.cy), max(o.r, 1.0), fc="darkgreen" if o.kind == "tree" else "k",
                                ec="k", lw=0.5))
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_title(f"terrain (m AMSL, {truth.crs}) and obstacles", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="lower right")
    for col, k in enumerate((0, len(truth) // 2)):
        a = fig.add_axes([0.50 + 0.25 * col, 0.52, 0.23, 0.42])
        a.imshow(images[k], cmap="gray", vmin=0, vmax=255)
        a.set_title(f"frame {k} (t = {truth.stamps[k] - truth.stamps[0]:.1f} s)", fontsize=9)
        a.axis("off")
        b = fig.add_axes([0.50 + 0.25 * col, 0.06, 0.23, 0.42])
        d = truth.depth(k)
        vmax = float(np.percentile(d[np.isfinite(d)], 98)) if np.isfinite(d).any() else 1.0
        im = b.imshow(np.where(np.isfinite(d), d, np.nan), cmap="viridis", vmin=0, vmax=vmax)
        b.set_title("true depth (m along the optical axis)", fontsize=9)
        b.axis("off")
        fig.colorbar(im, ax=b, fraction=0.04, pad=0.02).ax.tick_params(labelsize=7)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _crop(hf: Heightfield, xmin, xmax, ymin, ymax) -> Heightfield:
    j0 = max(int(np.floor((xmin - hf.west) / hf.dx)), 0)
    j1 = min(int(np.ceil((xmax - hf.west) / hf.dx)), hf.nx)
    i0 = max(int(np.floor((hf.north - ymax) / hf.dy)), 0)
    i1 = min(int(np.ceil((hf.north - ymin) / hf.dy)), hf.ny)
    if j1 - j0 >= hf.nx and i1 - i0 >= hf.ny:
        return hf
    return Heightfield(hf.z[i0:i1, j0:j1].copy(), hf.west + j0 * hf.dx, hf.north - i0 * hf.dy, hf.dx, hf.dy,
                       hf.crs, None if hf.valid is None else hf.valid[i0:i1, j0:j1].copy())


@click.command("simulate", help=HELP, context_settings={"max_content_width": 100})
@click.option("-o", "--outdir", type=click.Path(file_okay=False), required=True,
              help="Output directory: dem.tif, NAME.mcap, NAME.truth.npz (each written atomically).")
@click.option("--name", default="flight", show_default=True, help="Base name of the log and truth files.")
@click.option("--seed", type=int, default=7, show_default=True,
              help="Random seed: terrain, obstacles, attitude disturbance and all sensor noise. "
                   "The same seed gives byte-identical files.")
@click.option("--dem", "dem_path", type=click.Path(dir_okay=False), default=None,
              help="Use this DEM (GeoTIFF, projected CRS in metres, heights m AMSL) instead of a "
                   "procedural one; dem.tif is then not written.")
@click.option("--route", "route_path", type=click.Path(dir_okay=False), default=None,
              help="Fly the waypoint polyline of this route.geojson (from plan-global) at --agl above "
                   "the terrain, smoothed; default: the straight-ish line --start -> --goal.")
@click.option("--start", callback=_lonlat, default=f"{SAMPLE_START[0]},{SAMPLE_START[1]}",
              show_default=True, help="Start of the default flight line, LON,LAT (WGS 84 degrees).")
@click.option("--goal", callback=_lonlat, default=f"{SAMPLE_GOAL[0]},{SAMPLE_GOAL[1]}",
              show_default=True, help="End of the default flight line, LON,LAT (WGS 84 degrees).")
@click.option("--terrain-only", is_flag=True, help="Write only dem.tif (then plan a route on it and "
              "fly it with --dem OUT/dem.tif --route route.geojson).")
@click.option("--center", callback=_lonlat, default=f"{SAMPLE_CENTER[0]},{SAMPLE_CENTER[1]}",
              show_default=True, help="Centre of the procedural DEM, LON,LAT (WGS 84 degrees).")
@click.option("--size", type=click.FloatRange(200, 20000), default=2500.0, show_default=True,
              help="Side of the square procedural DEM, metres.")
@click.option("--cell", type=click.FloatRange(0.5, 100), default=5.0, show_default=True,
              help="Cell size of the procedural DEM, metres.")
@click.option("--relief", type=click.FloatRange(0, 3000), default=380.0, show_default=True,
              help="Relief of the procedural DEM (lowest valley to highest crest), metres.")
@click.option("--crs", default="EPSG:32610", show_default=True,
              help="Projected CRS of the procedural DEM (UTM 10N for La Honda).")
@click.option("--geoid-offset", type=float, default=SAMPLE_GEOID, show_default=True,
              help="Geoid undulation N, metres (ellipsoidal height = orthometric + N); the GPS and the "
                   "odometry origin report ellipsoidal heights.")
@click.option("--agl", type=click.FloatRange(2, 500), default=25.0, show_default=True,
              help="Minimum flight height above the ground along the track, metres.")
@click.option("--speed", type=click.FloatRange(0.5, 40), default=9.0, show_default=True,
              help="Horizontal ground speed, m/s.")
@click.option("--turn-sigma", type=click.FloatRange(0, 500), default=25.0, show_default=True,
              help="Smoothing length of the track (rounds corners), metres.")
@click.option("--max-frames", type=click.IntRange(1), default=None,
              help="Stop after this many camera frames (default: fly the whole line).")
@click.option("--rate", type=click.FloatRange(1, 60), default=10.0, show_default=True,
              help="Camera frame rate, Hz.")
@click.option("--width", type=click.IntRange(16, 4096), default=320, show_default=True,
              help="Image width, px.")
@click.option("--height", type=click.IntRange(16, 4096), default=240, show_default=True,
              help="Image height, px.")
@click.option("--hfov", type=click.FloatRange(5, 150), default=70.0, show_default=True,
              help="Horizontal field of view, degrees (square pixels, centred principal point).")
@click.option("--pitch", type=click.FloatRange(-10, 90), default=25.0, show_default=True,
              help="Camera depression below the body's forward axis, degrees (positive looks down).")
@click.option("--buildings", type=click.FloatRange(0), default=3.0, show_default=True,
              help="Buildings (yawed boxes, 6-25 m tall) per 100 m of flight line.")
@click.option("--trees", type=click.FloatRange(0), default=12.0, show_default=True,
              help="Trees (cylinders r 1.5-4 m, 8-30 m tall) per 100 m of flight line.")
@click.option("--poles", type=click.FloatRange(0), default=2.0, show_default=True,
              help="Poles/towers (thin cylinders, 0.7-1.6 x --agl tall) per 100 m of flight line.")
@click.option("--corridor", type=click.FloatRange(5, 1000), default=60.0, show_default=True,
              help="Obstacles are placed within this distance of the flight line, metres.")
@click.option("--noise", "noise_kv", multiple=True, callback=_noise_overrides, metavar="NAME=VALUE",
              help="Override a sensor noise figure (repeatable), e.g. --noise gps_white_h=2. "
                   "Names, units and "
                   "defaults: see 'Sensor noise' above.")
@png_opt
@click.option("--encoding", type=click.Choice(["ros2", "protobuf"]), default="ros2", show_default=True,
              help="ros2: ROS 2 messages in CDR (ros2msg schemas); protobuf: Foxglove schemas.")
@click.option("--compressed", type=click.Choice(["none", "jpeg", "png"]), default="none", show_default=True,
              help="Log CompressedImage (jpeg/png) instead of raw mono8 images.")
@handle_errors
def simulate(outdir, name, seed, dem_path, route_path, start, goal, terrain_only, center, size, cell,
             relief, crs, geoid_offset, agl, speed, turn_sigma, max_frames, rate, width, height, hfov,
             pitch, buildings, trees, poles, corridor, noise_kv, png, encoding, compressed) -> None:
    t_start = time.perf_counter()
    out = Path(outdir)
    noise = SensorNoise(**{**SensorNoise().as_dict(), **noise_kv})
    for f in ("gps_rate", "imu_rate", "odom_rate"):
        if getattr(noise, f) <= 0:
            raise InputError(f"--noise {f} must be > 0")
    rng_terrain, rng_obst, rng_att, rng_sens, rng_img = (np.random.default_rng([seed, k]) for k in range(5))

    # -- terrain -------------------------------------------------------------------------
    if dem_path:
        hf = read_dem(dem_path)
        dem_out = None
    else:
        hf = sample_heightfield(center[0], center[1], size, cell, int(rng_terrain.integers(2**31)),
                                crs=crs, relief=relief)
        dem_out = out / "dem.tif"
        dem_tags = {"UAVNAV_SEED": seed, "UAVNAV_GEOID_OFFSET_M": geoid_offset,
                    "UAVNAV_SOURCE": "uavnav simulate (procedural fBm + ridged noise)"}
        echo(f"terrain: {hf.nx}x{hf.ny} cells of {hf.dx:g} m, {hf.z.min():.0f}-{hf.z.max():.0f} m AMSL, "
             f"{crs_to_string(hf.crs)}")
        if terrain_only:
            write_dem(dem_out, hf, tags=dem_tags)
            os.chmod(dem_out, 0o644 & ~_umask())
            echo(f"wrote {dem_out}")
            return
    if terrain_only:
        raise InputError("--terrain-only writes a procedural DEM; it cannot be combined with --dem")

    # -- flight line -----------------------------------------------------------------------
    if route_path:
        route = read_route(route_path)
        if crs_to_string(route.crs) != crs_to_string(hf.crs):
            lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
            x, y = lonlat_to_crs(hf.crs, lon, lat)
            line = np.column_stack([x, y])
        else:
            line = route.xy.copy()
        if route.path_xy is not None and crs_to_string(route.crs) == crs_to_string(hf.crs):
            line = route.path_xy.copy()
    else:
        sx, sy = lonlat_to_crs(hf.crs, [start[0], goal[0]], [start[1], goal[1]])
        a, b = np.array([sx[0], sy[0]]), np.array([sx[1], sy[1]])
        d = b - a
        nrm = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
        # A gentle dog-leg so the flight has a turn: "straight-ish".
        line = np.array([a, a + 0.45 * d + 0.06 * np.linalg.norm(d) * nrm, b])
    if not np.all(hf.contains(line[:, 0], line[:, 1])):
        raise InputError("the flight line leaves the DEM; choose --start/--goal (or a route) inside it")

    traj = Trajectory(hf, line, agl, speed, rng_att, turn_sigma=turn_sigma)
    n_frames = int(np.floor(traj.duration * rate)) + 1
    if max_frames:
        n_frames = min(n_frames, max_frames)
    cam_t = np.arange(n_frames) / rate
    duration = float(cam_t[-1])

    # Obstacles along the flown part of the line.
    flown = traj.position(np.linspace(0, duration, max(int(duration * speed / 2), 2)))[:, :2]
    per = traj.speed * duration / 100.0
    track_t = np.linspace(0, duration, len(flown))
    track = traj.position(track_t)

    def flight_z(x, y):
        return float(track[np.argmin(np.hypot(track[:, 0] - x, track[:, 1] - y)), 2])

    obstacles = place_obstacles(hf, flown, rng_obst, n_buildings=int(round(buildings * per)),
                                n_trees=int(round(trees * per)), n_poles=int(round(poles * per)),
                                corridor=corridor, agl=agl, flight_z=flight_z)
    # Keep the terrain that can be seen (within 4 km of the flight) for the truth and the renderer.
    m = 4000.0
    hf_w = _crop(hf, flown[:, 0].min() - m, flown[:, 0].max() + m,
                 flown[:, 1].min() - m, flown[:, 1].max() + m)
    world = World(hf_w, obstacles)
    scene = Scene(world)
    camera = PinholeCamera.from_hfov(width, height, hfov)
    T_base_cam = base_to_camera(pitch)

    # -- odometry origin: the start point on the ground ------------------------------------
    p0 = traj.position([0.0])[0]
    lon0, lat0 = crs_to_lonlat(hf.crs, p0[0], p0[1])
    ground0 = float(hf.height(p0[0], p0[1]))
    origin = LocalFrame(float(lon0[0]), float(lat0[0]), ground0 + geoid_offset, crs_to_string(hf.crs),
                        geoid_offset)
    enu_rot = EnuRotations(origin, traj)

    # -- render ----------------------------------------------------------------------------
    poses = traj.pose(cam_t)
    T_map_base = poses.matrices()
    T_map_cam = T_map_base @ T_base_cam
    r_enu_map = enu_rot(cam_t).as_matrix()
    T_enu_cam = np.tile(np.eye(4), (n_frames, 1, 1))
    T_enu_cam[:, :3, :3] = r_enu_map @ T_map_cam[:, :3, :3]
    T_enu_cam[:, :3, 3] = origin.map_to_enu(T_map_cam[:, :3, 3])
    images = np.empty((n_frames, height, width), np.uint8)
    t_r = time.perf_counter()
    with progress(range(n_frames), label="rendering") as bar:
        for i in bar:
            images[i] = scene.render(camera, T_map_cam[i], noise_sigma=noise.image_noise, rng=rng_img).image
    t_render = time.perf_counter() - t_r

    # -- sensors and log --------------------------------------------------------------------
    sens = simulate_sensors(traj, origin, noise, rng_sens, enu_rot)
    keep = lambda t: t <= duration + 1e-9  # noqa: E731
    for pre in ("gps", "imu", "odom"):
        sel = keep(getattr(sens, f"{pre}_t"))
        for f in fields(sens):
            v = getattr(sens, f.name)
            if (f.name.startswith(pre + "_") and isinstance(v, np.ndarray) and v.ndim >= 1
                    and len(v) == len(sel)):
                setattr(sens, f.name, v[sel])
    inp = LogInputs(epoch_ns=EPOCH_S * 1_000_000_000, camera_t=cam_t, images=images, camera=camera,
                    T_base_cam=T_base_cam, sensors=sens, origin=origin)
    meta = {"seed": seed, "crs": crs_to_string(hf.crs), "geoid_offset_m": geoid_offset, "agl_m": agl,
            "speed_mps": speed, "noise": json.dumps(noise.as_dict(), sort_keys=True),
            "truth": f"{name}.truth.npz"}
    log_path = out / f"{name}.mcap"
    truth_path = out / f"{name}.truth.npz"
    comp = None if compressed == "none" else compressed

    # -- truth -------------------------------------------------------------------------------
    enu_true = lambda t: origin.map_to_enu(traj.position(t))  # noqa: E731
    truth = Truth(stamps=EPOCH_S + cam_t, K=camera.K, width=width, height=height, T_map_cam=T_map_cam,
                  T_map_base=T_map_base, T_base_cam=T_base_cam, crs=crs_to_string(hf.crs), origin=origin,
                  world=world, noise={**noise.as_dict(), "geoid_offset": geoid_offset, "agl": agl,
                                      "speed": speed, "camera_rate": rate, "pitch_deg": pitch},
                  scene_params={"ambient": scene.ambient, "haze_range": scene.haze_range,
                                "max_range": scene.max_range, "shadows": scene.shadows,
                                "sun": tuple(scene.sun)},
                  T_enu_cam=T_enu_cam,
                  extra={"odom_t": EPOCH_S + sens.odom_t, "odom_true": enu_true(sens.odom_t),
                         "gps_t": EPOCH_S + sens.gps_t, "gps_true": enu_true(sens.gps_t),
                         "route_xy": line, "epoch": np.float64(EPOCH_S)})
    # The DEM, the log and the truth appear together or not at all (no stale mix).
    with contextlib.ExitStack() as stack:
        tmp_dem = stack.enter_context(atomic_path(dem_out)) if dem_out is not None else None
        tmp_log = stack.enter_context(atomic_path(log_path))
        tmp_truth = stack.enter_context(atomic_path(truth_path))
        if tmp_dem is not None:
            write_dem(tmp_dem, hf, tags=dem_tags)
        if encoding == "ros2":
            write_ros2_log(tmp_log, inp, compressed=comp, metadata=meta)
        else:
            write_protobuf_log(tmp_log, inp, compressed=comp, metadata=meta)
        truth.save(tmp_truth)

    if png:
        _write_overview(png, truth, images, line)
    hag = traj.height_above_ground(cam_t)
    files = [Path(p) for p in (dem_out, log_path, truth_path, png) if p is not None]
    for p in files:  # temporary files are private (0600); outputs are ordinary files
        os.chmod(p, 0o644 & ~_umask())
    echo(f"simulated {duration:.1f} s, {traj.speed * duration:.0f} m at {speed:g} m/s, "
         f"{hag.min():.0f}-{hag.max():.0f} m above ground; {len(obstacles)} obstacles "
         f"({sum(o.kind == 'building' for o in obstacles)} buildings, "
         f"{sum(o.kind == 'tree' for o in obstacles)} "
         f"trees, {sum(o.kind == 'pole' for o in obstacles)} poles)")
    echo(f"rendered {n_frames} frames {width}x{height} in {t_render:.1f} s "
         f"({n_frames / max(t_render, 1e-9):.1f} "
         f"frames/s); {len(sens.gps_t)} fixes, {len(sens.imu_t)} IMU, {len(sens.odom_t)} odometry messages")
    for p in files:
        echo(f"wrote {p} ({p.stat().st_size / 1e6:.2f} MB)")
    echo(f"total {time.perf_counter() - t_start:.1f} s")
