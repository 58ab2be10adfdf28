"""``uavnav build-riskmap``: flight log -> per-pixel depth with variance (-> risk map).

A thin click layer: it opens the log (:func:`uavnav.io.flightlog.open_log`), sets it up
(:func:`uavnav.vision.pipeline.prepare_vision`) and runs the per-frame loop into
``depth.mcap`` and the risk-map sink (:func:`uavnav.vision.pipeline.write_depth`, with
:func:`uavnav.riskmap.setup.build_riskmap_sink` as its extra sink); then prints the summary.
"""

from __future__ import annotations

import click
import numpy as np

from uavnav.riskmap.setup import build_riskmap_sink

from .options import (
    echo,
    floats_callback,
    geoid_offset_opt,
    handle_errors,
    progress,
    route_opt,
    verbosity_options,
)
from .riskmap_options import riskmap_options


def _riskmap_sinks(riskmap_opts):
    """The extra sinks of :func:`~uavnav.vision.pipeline.write_depth`: the risk map (part 2)."""

    def make(setup, outdir, png) -> list:
        return [build_riskmap_sink(riskmap_opts, route=setup.route, dem_path=setup.dem,
                                   trajectory=setup.trajectory_map, crs=setup.crs, outdir=outdir, png=png)]

    return make


@click.command("build-riskmap")
@verbosity_options
@click.argument("logs", metavar="LOG [LOG ...]", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=True))
@click.option("-o", "--output", "outdir", type=click.Path(file_okay=False), default=None,
              help="Output directory (depth.mcap, riskmap.tif, ...). Required unless --list.")
@click.option("--list", "list_only", is_flag=True,
              help="Only list the log's topics, their types and counts, the topic chosen for each "
                   "role, and any damage; then exit.")
@click.option("--image-topic", default=None, help="Camera image topic (sensor_msgs/Image, "
              "CompressedImage, foxglove.RawImage/CompressedImage). Default: found by type.")
@click.option("--camera-info-topic", default=None, help="CameraInfo / foxglove.CameraCalibration topic.")
@click.option("--odom-topic", default=None, help="Odometry topic (nav_msgs/Odometry, PoseStamped, "
              "foxglove.PoseInFrame): pose of base_link in ENU (REP 105 odom).")
@click.option("--fix-topic", default=None, help="NavSatFix / foxglove.LocationFix topic (anchors "
              "the odometry when there is no origin topic).")
@click.option("--imu-topic", default=None, help="Imu topic (sensor_msgs/Imu): its orientation "
              "corrects the odometry's heading drift (--heading-window), its gyro is averaged into "
              "the odometry's angular rate (--imu-gyro).")
@click.option("--intrinsics", default=None, metavar="FX,FY,CX,CY[,K1,K2,P1,P2[,K3]]",
              help="Camera intrinsics in pixels (+ plumb_bob distortion), instead of CameraInfo.")
@click.option("--camera-extrinsic", default=None, metavar="X,Y,Z,QX,QY,QZ,QW",
              help="Camera optical frame in base_link (m; quaternion, or roll,pitch,yaw rad), "
                   "instead of /tf_static.")
@geoid_offset_opt(None, help="Geoid undulation N in m (ellipsoidal = orthometric + N): NavSatFix "
                  "altitudes are ellipsoidal, DEMs orthometric. Default: the EGM96 geoid at the log's origin "
                  "(±1 m). With --dem, a flight the DEM puts below ground is refused (wrong datum).")
@click.option("--dem", type=click.Path(exists=True, dir_okay=False), default=None,
              help="DEM GeoTIFF: poses are expressed in its CRS (z m AMSL).")
@route_opt("route.geojson from plan-global (its CRS is the map CRS without --dem).", exists=True)
@click.option("--png", type=click.Path(dir_okay=False), default=None,
              help="Write a few frames as image | depth | sigma panels (PNG).")
@click.option("--max-frames", type=click.IntRange(min=1), default=None, help="Process at most N images.")
@click.option("--odom-smoothing", type=click.FloatRange(min=0), default=2.0, show_default=True,
              help="Time constant (s) of the complementary filter of odometry pose and twist (or "
                   "of the position smoothing when the odometry has no twist); 0 = poses as logged.")
@click.option("--motion-sigma", default=None, metavar="M,RAD", callback=floats_callback((2,), "M,RAD"),
              help="1-sigma error of the frame-to-frame camera motion (translation m, rotation "
                   "rad) used in the depth variance. Default: estimated from the odometry.")
@click.option("--heading-window", type=click.FloatRange(min=0), default=4.0, show_default=True,
              help="Window (s) over which the odometry's heading is fitted to the IMU's absolute "
                   "orientation to remove its yaw drift (rad about the ENU up axis); 0 = off.")
@click.option("--imu-gyro/--no-imu-gyro", default=True, show_default=True,
              help="Average the IMU gyro (bias removed) into the odometry's angular rate (rad/s, "
                   "base_link) for the frame-to-frame rotation depth needs.")
@click.option("--terrain-nav/--no-terrain-nav", default=True, show_default=True,
              help="With --dem: register each depth map's ground points to the DEM and remove the "
                   "odometry's position drift (m, map frame) from the poses the risk map and "
                   "depth.mcap get (terrain-aided navigation). Turn it off when the DEM is poor "
                   "(a surface model with trees and roofs, or older than the terrain).")
@click.option("--depth-min", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Nearest depth searched (m).")
@click.option("--scheduler", default=None, metavar="NAME|ADDRESS",
              help="With several logs: sync, threads, processes, local (a Dask LocalCluster, one worker "
                   "per core; the default) or a Dask scheduler address (tcp://host:8786).")
@riskmap_options
@handle_errors(flags={"route_path": "--route", "dem_path": "--dem"})
def build_riskmap(logs, outdir, list_only, image_topic, camera_info_topic, odom_topic, fix_topic,
                  imu_topic, intrinsics, camera_extrinsic, geoid_offset, dem, route_path, png,
                  max_frames, odom_smoothing, motion_sigma, heading_window, imu_gyro, terrain_nav,
                  depth_min, scheduler, riskmap_opts) -> None:
    """Depth with per-pixel variance from an MCAP flight log (ROS 2 or Foxglove protobuf).

    \b
    Reads camera images + CameraInfo, odometry (ENU, base_link FLU), /tf_static
    (base_link -> camera optical frame) and the geodetic origin (/odom/origin or NavSatFix).
    Per image: inverse depth from brightness constancy along the known motion field,
    coarse to fine, Kalman-filtered over frames (Sinopoli et al. 2001; docs/method.md §2).
    Writes OUTDIR/depth.mcap: /depth/image and /depth/std (sensor_msgs/Image 32FC1,
    metres, NaN = no estimate) with the camera image's stamps and frame id,
    /depth/camera_info, /depth/camera_pose and /tf (camera pose in the map frame).
    Map frame: the DEM's (or route's) CRS, z m AMSL; otherwise a local transverse Mercator
    centred on the odometry origin. Units: metres, seconds, radians.
    """
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import prepare_vision, write_depth

    if len(logs) > 1 or scheduler is not None:
        if list_only or any((image_topic, camera_info_topic, odom_topic, fix_topic, imu_topic, intrinsics,
                             camera_extrinsic, motion_sigma)):
            raise click.UsageError("with several logs (a fleet map) --list, topic overrides, --intrinsics, "
                                   "--camera-extrinsic and --motion-sigma are not available")
        if outdir is None:
            raise click.UsageError("missing option -o/--output OUTDIR")
        _fleet(logs, outdir, riskmap_opts, scheduler or "local", png=png, dem=dem, route_path=route_path,
               geoid_offset=geoid_offset, odom_smoothing=odom_smoothing, heading_window=heading_window,
               imu_gyro=imu_gyro, terrain_nav=terrain_nav, depth_min=depth_min, max_frames=max_frames)
        return
    log = logs[0]
    overrides = dict(image_topic=image_topic, camera_info_topic=camera_info_topic,
                     odom_topic=odom_topic, fix_topic=fix_topic, imu_topic=imu_topic,
                     intrinsics=intrinsics, camera_extrinsic=camera_extrinsic)
    with open_log(log, **overrides) as flog:
        if list_only:
            click.echo(flog.inventory().format())
            if flog.topics.get("image") is None:
                click.echo("no image topic found")
            return
        if outdir is None:
            raise click.UsageError("missing option -o/--output OUTDIR")
        for d in flog.damage:
            echo(f"warning: {d}")
        setup = prepare_vision(flog, dem=dem, route_path=route_path, geoid_offset=geoid_offset,
                               odom_smoothing=odom_smoothing, motion_sigma=motion_sigma,
                               heading_window=heading_window, imu_gyro=imu_gyro,
                               terrain_nav=terrain_nav)
        for w in setup.warnings:
            echo(f"warning: {w}")
        for n in setup.notes:
            echo(f"note: {n}")
        with progress(length=setup.frame_count(max_frames), label="depth") as bar:
            run = write_depth(flog, setup, outdir, png=png, max_frames=max_frames,
                              extra_sinks=_riskmap_sinks(riskmap_opts), on_frame=lambda _df: bar.update(1),
                              depth_min=depth_min)
        for w in flog.warnings:
            echo(f"warning: {w}")
    for line in run.report():
        echo(line)
    for s in run.summaries:
        if isinstance(s, dict) and "cells_observed" in s:
            from uavnav.riskmap.sink import format_summary

            echo(format_summary(s))
        elif isinstance(s, dict) and "format" not in s:
            echo("; ".join(f"{k}={v}" for k, v in s.items()))


def _fleet(logs, outdir, riskmap_opts, scheduler, *, png, **vision_kw) -> None:
    """Several logs on one map: per-flight increments on Dask, tree-summed (uavnav.fleet)."""
    from uavnav.fleet.build import VisionSettings, build_fleet_map, write_fleet_map

    vision = VisionSettings(**vision_kw)
    echo(f"fleet: {len(logs)} logs, scheduler {scheduler}")
    fm = build_fleet_map(list(logs), riskmap_opts, vision, scheduler=scheduler)
    inputs = [*logs, vision.dem, vision.route_path]
    written = write_fleet_map(fm, outdir, inputs=inputs, png=png)
    inc, spec = fm.increment, fm.spec
    echo(f"fleet: {inc.flights} flights, {inc.frames} frames on a {spec.nx}x{spec.ny}x{spec.nz} grid of "
         f"{spec.cell:g} m; grid {fm.seconds_grid:.1f} s, map {fm.seconds_map:.1f} s (tasks "
         f"{inc.seconds:.1f} s summed, peak {inc.peak_rss_mb:.0f} MiB per worker), reduce "
         f"{fm.seconds_reduce:.2f} s; "
         f"{int(np.count_nonzero(inc.obs))} cells observed; clamped once, on the sum. Wrote "
         + ", ".join(str(p) for p in written))
