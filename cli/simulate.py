"""``uavnav simulate``: a synthetic world, a flight over it, its MCAP log and ground truth.

The scenario is :func:`uavnav.sim.scenario.simulate`; this module declares its options.
"""

from __future__ import annotations

import dataclasses

import click
from click.core import ParameterSource

from uavnav.sim import scenario, suite
from uavnav.sim.flight import NOISE_TEXT, NOISE_UNITS, SensorNoise
from uavnav.sim.render import TEXTURES

from .options import (
    agl_opt,
    echo,
    floats_callback,
    geoid_offset_opt,
    handle_errors,
    png_opt,
    progress,
    route_opt,
    verbosity_options,
)

D = scenario.SimulationConfig()  # the defaults


def _noise_help() -> str:
    d = D.noise.as_dict()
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
  NAME.truth.npz   ground truth (uavnav.sim.truth.Truth.load): true poses, intrinsics,
                   terrain, obstacles, noise figures; true depth re-rendered on demand

\b
Frames: map = x east, y north in the CRS, z m AMSL; odom = ENU tangent frame at the
geodetic origin (the start point on the ground, REP 105); base_link FLU;
camera_optical x right, y down, z forward. Units: metres, seconds, radians (degrees
where an option says so).

\b
Scenario suite: --scenario NAME starts from one of the suite's seeded worlds x flights
(--list-scenarios prints them); options given on the command line override it.

\b
Sensor noise (1 sigma; change with --noise NAME=VALUE; defaults in brackets):
""" + _noise_help()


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
    names = D.noise.as_dict()
    for item in values:
        if "=" not in item:
            raise click.BadParameter(f"{item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        if k not in names:
            raise click.BadParameter(f"unknown noise figure {k!r}; known: {', '.join(names)}")
        try:
            out[k] = float(v)
        except ValueError:
            raise click.BadParameter(f"{item!r}: value must be a number") from None
    return out


def _pair(v) -> str:
    return f"{v[0]},{v[1]}"


@click.command("simulate", help=HELP, context_settings={"max_content_width": 100})
@verbosity_options
@click.option("-o", "--outdir", type=click.Path(file_okay=False), default=None,
              help="Output directory: dem.tif, NAME.mcap, NAME.truth.npz (written together, or none). "
                   "Required unless --list-scenarios.")
@click.option("--scenario", "scenario_name", default=None, metavar="NAME",
              help="Start from this scenario of the suite (its name or number); options given "
                   "explicitly override its settings.")
@click.option("--list-scenarios", is_flag=True,
              help="Print the scenario suite (name, half, settings) and exit.")
@click.option("--name", default=D.name, show_default=True, help="Base name of the log and truth files.")
@click.option("--seed", type=int, default=D.seed, show_default=True,
              help="Random seed: terrain, obstacles, attitude disturbance and all sensor noise. "
                   "The same seed gives byte-identical files.")
@click.option("--dem", "dem_path", type=click.Path(dir_okay=False), default=None,
              help="Use this DEM (any GDAL raster, heights m AMSL; read in its planning CRS, as "
                   "plan-global does) instead of a procedural one; dem.tif is then not written.")
@route_opt("Fly the waypoint polyline of this route.geojson (from plan-global) at --agl above "
           "the terrain, smoothed; default: the straight-ish line --start -> --goal.")
@click.option("--start", callback=_lonlat, default=_pair(D.start), show_default=True,
              help="Start of the default flight line, LON,LAT (WGS 84 degrees).")
@click.option("--goal", callback=_lonlat, default=_pair(D.goal), show_default=True,
              help="End of the default flight line, LON,LAT (WGS 84 degrees).")
@click.option("--terrain-only", is_flag=True, help="Write only dem.tif (then plan a route on it and "
              "fly it with --dem OUT/dem.tif --route route.geojson).")
@click.option("--center", callback=_lonlat, default=_pair(D.center), show_default=True,
              help="Centre of the procedural DEM, LON,LAT (WGS 84 degrees).")
@click.option("--size", type=click.FloatRange(200, 20000), default=D.size, show_default=True,
              help="Side of the square procedural DEM, metres.")
@click.option("--cell", type=click.FloatRange(0.5, 100), default=D.cell, show_default=True,
              help="Cell size of the procedural DEM, metres.")
@click.option("--relief", type=click.FloatRange(0, 3000), default=D.relief, show_default=True,
              help="Relief of the procedural DEM (lowest valley to highest crest), metres.")
@click.option("--crs", default=D.crs, show_default=True,
              help="Projected CRS of the procedural DEM (UTM 10N for La Honda).")
@geoid_offset_opt(D.geoid_offset, "Geoid undulation N, metres (ellipsoidal height = orthometric + N); "
                  "the GPS and the odometry origin report ellipsoidal heights.")
@agl_opt(D.agl, "Minimum flight height above the ground along the track, metres.",
         type=click.FloatRange(2, 500))
@click.option("--speed", type=click.FloatRange(0.5, 40), default=D.speed, show_default=True,
              help="Horizontal ground speed, m/s.")
@click.option("--turn-sigma", type=click.FloatRange(0, 500), default=D.turn_sigma, show_default=True,
              help="Smoothing length of the track (rounds corners), metres.")
@click.option("--max-frames", type=click.IntRange(1), default=None,
              help="Stop after this many camera frames (default: fly the whole line).")
@click.option("--rate", type=click.FloatRange(1, 60), default=D.rate, show_default=True,
              help="Camera frame rate, Hz.")
@click.option("--width", type=click.IntRange(16, 4096), default=D.width, show_default=True,
              help="Image width, px.")
@click.option("--height", type=click.IntRange(16, 4096), default=D.height, show_default=True,
              help="Image height, px.")
@click.option("--hfov", type=click.FloatRange(5, 150), default=D.hfov, show_default=True,
              help="Horizontal field of view, degrees (square pixels, centred principal point).")
@click.option("--pitch", type=click.FloatRange(-10, 90), default=D.pitch, show_default=True,
              help="Camera depression below the body's forward axis, degrees (positive looks down).")
@click.option("--distortion", "dist", callback=floats_callback((5,), "k1,k2,p1,p2,k3"), default=None,
              metavar="K1,K2,P1,P2,K3",
              help="plumb_bob lens distortion of the rendered images (written to the CameraInfo); "
                   "default none.")
@click.option("--buildings", type=click.FloatRange(0), default=D.buildings, show_default=True,
              help="Buildings (yawed boxes, 6-25 m tall) per 100 m of flight line.")
@click.option("--trees", type=click.FloatRange(0), default=D.trees, show_default=True,
              help="Trees (cylinders r 1.5-4 m, 8-30 m tall) per 100 m of flight line.")
@click.option("--poles", type=click.FloatRange(0), default=D.poles, show_default=True,
              help="Poles/towers (thin cylinders, 0.7-1.6 x --agl tall) per 100 m of flight line.")
@click.option("--crowns", type=click.FloatRange(0), default=D.crowns, show_default=True,
              help="Tree-like crowns (a ball r 1.5-5 m on a trunk) per 100 m of flight line.")
@click.option("--pole-radius", callback=floats_callback((2,), "min,max"), default=None, metavar="MIN,MAX",
              help=f"Range of the pole radii, metres [default: {_pair(D.pole_radius)}].")
@click.option("--corridor", type=click.FloatRange(5, 1000), default=D.corridor, show_default=True,
              help="Obstacles are placed within this distance of the flight line, metres.")
@click.option("--noise", multiple=True, callback=_noise_overrides, metavar="NAME=VALUE",
              help="Override a sensor noise figure (repeatable), e.g. --noise gps_white_h=2. "
                   "Names, units and defaults: see 'Sensor noise' above.")
@png_opt
@click.option("--encoding", type=click.Choice(scenario.ENCODINGS), default=D.encoding, show_default=True,
              help="ros2: ROS 2 messages in CDR (ros2msg schemas); protobuf: Foxglove schemas.")
@click.option("--compressed", type=click.Choice(scenario.COMPRESSIONS), default=D.compressed,
              show_default=True, help="Log CompressedImage (jpeg/png) instead of raw mono8 images.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=D.jpeg_quality, show_default=True,
              help="JPEG quality with --compressed jpeg.")
@click.option("--texture", type=click.Choice(tuple(TEXTURES)), default=D.texture, show_default=True,
              help="Terrain texture: grass, rock, snow (bright, little texture) or urban (blocks).")
@click.option("--exposure", type=click.FloatRange(0.05, 20), default=D.exposure, show_default=True,
              help="Radiance gain of the camera (1 nominal; the sensor saturates at 255 DN).")
@click.option("--ambient", type=click.FloatRange(0, 1), default=D.ambient, show_default=True,
              help="Ambient fraction of the illumination.")
@click.option("--sun-elevation", type=click.FloatRange(0, 90, min_open=True), default=None,
              help="Sun elevation above the horizon, degrees [default: 55, from the south-west].")
@click.option("--sun-azimuth", type=float, default=D.sun_azimuth, show_default=True,
              help="Sun azimuth clockwise from north, degrees (with --sun-elevation).")
@click.option("--shadows/--no-shadows", default=D.shadows, show_default=True, help="Cast shadows.")
@click.option("--imu-orientation/--no-imu-orientation", default=D.imu_orientation, show_default=True,
              help="The IMU reports an orientation; without, rates and accelerations only (REP 145).")
@handle_errors(flags={"dem_path": "--dem", "route_path": "--route", "noise": "--noise",
                     "dist": "--distortion",
                     "scenario": "--scenario"})
def simulate(outdir, png, noise, scenario_name, list_scenarios, **settings) -> None:
    if list_scenarios:
        for sc in suite.SUITE:
            click.echo(sc.describe())
        return
    if outdir is None:
        raise click.UsageError("Missing option '-o' / '--outdir'.")
    settings = {k: v for k, v in settings.items() if v is not None or k == "max_frames"}
    if scenario_name is None:
        config = scenario.SimulationConfig(noise=SensorNoise(**noise), **settings)
    else:
        base = suite.scenario(scenario_name).config
        ctx = click.get_current_context()
        given = {k: v for k, v in settings.items()
                 if ctx.get_parameter_source(k) == ParameterSource.COMMANDLINE}
        config = dataclasses.replace(base, noise=dataclasses.replace(base.noise, **noise), **given)
    summary = scenario.simulate(config, outdir, png=png,
                                progress=lambda frames: progress(frames, label="rendering"))
    for line in summary.lines():
        echo(line)
