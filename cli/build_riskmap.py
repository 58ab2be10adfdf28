"""``uavnav build-riskmap``: flight log -> per-pixel depth with variance (-> risk map).

A thin click layer over :mod:`uavnav.vision` (the set-up and the per-frame loop: read
the log, estimate depth and its variance per image, hand each frame to a list of sinks):
the ``depth.mcap`` writer and the risk-map sink of part 2 (:func:`extra_sinks`).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import click
import numpy as np

from uavnav.errors import InputError
from uavnav.riskmap.setup import build_riskmap_sink
from uavnav.vision.pipeline import parse_motion_sigma

from .options import echo, handle_errors, progress
from .riskmap_options import riskmap_options


def _parse_pair(text: str | None, name: str):
    try:
        return parse_motion_sigma(text)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint=name) from None


def extra_sinks(*, log, frame, crs, route, dem, outdir, png, trajectory_map, riskmap_opts=None,
                **_) -> list:
    """Sinks besides depth.mcap: the risk map (part 2), built from the risk-map options.

    Each sink has ``update(stamp, depth, var, K, T_map_cam, pose_cov)``, ``close()`` and
    ``abort()`` and is a context manager.
    """
    if riskmap_opts is None:
        return []
    return [build_riskmap_sink(riskmap_opts, route=route, dem_path=dem, trajectory=trajectory_map,
                               crs=crs, outdir=outdir, png=png)]


def _terrain_navigator(dem, crs):
    """The DEM as a TerrainNavigator in the map CRS (the DEM's own unless --route set another)."""
    from uavnav.geo import as_crs
    from uavnav.io.dem import read_dem
    from uavnav.vision.terrainnav import TerrainNavigator

    hf = read_dem(dem)
    if crs is not None and as_crs(hf.crs) != as_crs(crs):
        echo(f"warning: {dem}: DEM CRS differs from the map CRS {crs}; terrain navigation off")
        return None
    return TerrainNavigator(hf)


@click.command("build-riskmap")
@click.argument("log", type=click.Path(exists=True, dir_okay=True))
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
@click.option("--geoid-offset", type=float, default=None, metavar="N",
              help="Geoid undulation N in m (ellipsoidal = orthometric + N): NavSatFix altitudes "
                   "are ellipsoidal, DEMs orthometric. Default 0 with a warning.")
@click.option("--dem", type=click.Path(exists=True, dir_okay=False), default=None,
              help="DEM GeoTIFF: poses are expressed in its CRS (z m AMSL).")
@click.option("--route", "route_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="route.geojson from plan-global (its CRS is the map CRS without --dem).")
@click.option("--png", type=click.Path(dir_okay=False), default=None,
              help="Write a few frames as image | depth | sigma panels (PNG).")
@click.option("--max-frames", type=click.IntRange(min=1), default=None, help="Process at most N images.")
@click.option("--odom-smoothing", type=click.FloatRange(min=0), default=2.0, show_default=True,
              help="Time constant (s) of the complementary filter of odometry pose and twist (or "
                   "of the position smoothing when the odometry has no twist); 0 = poses as logged.")
@click.option("--motion-sigma", default=None, metavar="M,RAD",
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
@riskmap_options
@handle_errors
def build_riskmap(log, outdir, list_only, image_topic, camera_info_topic, odom_topic, fix_topic,
                  imu_topic, intrinsics, camera_extrinsic, geoid_offset, dem, route_path, png,
                  max_frames, odom_smoothing, motion_sigma, heading_window, imu_gyro, terrain_nav,
                  depth_min, **options) -> None:
    """Depth with per-pixel variance from an MCAP flight log (ROS 2 or Foxglove protobuf).

    \b
    Reads camera images + CameraInfo, odometry (ENU, base_link FLU), /tf_static
    (base_link -> camera optical frame) and the geodetic origin (/odom/origin or NavSatFix).
    Per image: inverse depth from brightness constancy along the known motion field,
    coarse to fine, Kalman-filtered over frames (Sinopoli et al. 2001; REFERENCE.md 2).
    Writes OUTDIR/depth.mcap: /depth/image and /depth/std (sensor_msgs/Image 32FC1,
    metres, NaN = no estimate) with the camera image's stamps and frame id,
    /depth/camera_info, /depth/camera_pose and /tf (camera pose in the map frame).
    Map frame: the DEM's (or route's) CRS, z m AMSL; otherwise a local transverse Mercator
    centred on the odometry origin. Units: metres, seconds, radians.
    """
    from uavnav.io.depth_mcap import DepthMcapSink, PanelRecorder
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import DepthPipeline, prepare_vision

    overrides = dict(image_topic=image_topic, camera_info_topic=camera_info_topic,
                     odom_topic=odom_topic, fix_topic=fix_topic, imu_topic=imu_topic,
                     intrinsics=intrinsics, camera_extrinsic=camera_extrinsic)
    ms = _parse_pair(motion_sigma, "--motion-sigma")
    with open_log(log, **overrides) as flog:
        inv = flog.inventory()
        if list_only:
            click.echo(inv.format())
            sel = flog.topics
            if sel.get("image") is None:
                click.echo("no image topic found")
            return
        if outdir is None:
            raise click.UsageError("missing option -o/--output OUTDIR")
        for d in flog.damage:
            echo(f"warning: {d}")
        cam = flog.camera  # raises "no image topic found; the log holds: ..." clearly
        setup = prepare_vision(flog, dem=dem, route_path=route_path, geoid_offset=geoid_offset,
                               odom_smoothing=odom_smoothing, motion_sigma=ms,
                               heading_window=heading_window, imu_gyro=imu_gyro)
        for w in setup.warnings:
            echo(f"warning: {w}")
        for n in setup.notes:
            echo(f"note: {n}")
        ms = setup.motion_sigma
        nav = _terrain_navigator(dem, setup.crs) if terrain_nav and dem else None
        pipe = DepthPipeline(flog, setup, terrain=nav, depth_min=depth_min)
        est = pipe.estimator
        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        n_img = setup.n_images
        n_total = min(n_img, max_frames) if max_frames else n_img
        more = extra_sinks(log=flog, frame=setup.frame, crs=setup.crs, route=setup.route, dem=dem,
                           outdir=outdir, png=png, trajectory_map=setup.trajectory_map, **options)
        depth_png = png
        if png is not None and more:  # the risk-map figure takes --png; panels go beside it
            depth_png = str(Path(png).with_name(Path(png).stem + "_depth.png"))
        panels = PanelRecorder(depth_png, n_total) if depth_png else None
        t0 = time.perf_counter()
        with contextlib.ExitStack() as stack:
            sinks = [stack.enter_context(DepthMcapSink(outdir / "depth.mcap", frame_id=cam.frame_id,
                                                       metadata=setup.metadata(flog)))]
            sinks += [stack.enter_context(s) for s in more]
            with progress(length=n_total, label="depth") as bar:
                for df in pipe.frames(max_frames=max_frames, sinks=sinks):
                    if panels is not None:
                        panels.offer(df.stamp, df.image, df.depth, df.var)
                    bar.update(1)
            covered = pipe.coverage
            if not covered:
                raise InputError(f"{log}: no image could be paired with an odometry pose")
            summaries = [s.close() for s in sinks]
        if panels is not None:
            panels.write()
        t_sinks = pipe.sink_seconds
        dt = time.perf_counter() - t0
        for w in flog.warnings:
            echo(f"warning: {w}")
        tim = est.timings
        depth_s = sum(tim.values())
        echo(f"{len(covered)} frames in {dt:.1f} s ({len(covered) / dt:.1f} frames/s; depth stage "
             f"{len(covered) / max(depth_s, 1e-9):.1f} frames/s: "
             + ", ".join(f"{k} {1e3 * v / len(covered):.1f} ms" for k, v in tim.items())
             + f"; sinks {1e3 * t_sinks / len(covered):.1f} ms)")
        echo(f"pixels with a depth estimate: {100 * covered[-1]:.0f}% in the last frame, "
             f"{100 * float(np.median(covered)):.0f}% median; motion sigma {ms[0]:.3g} m, {ms[1]:.2g} rad")
        fixes = pipe.terrain_fixes
        if fixes:
            n_up = sum(f.updated for f in fixes)
            o, sg = fixes[-1].offset, fixes[-1].sigma
            echo(f"terrain navigation: {n_up}/{len(fixes)} frames registered to the DEM; final "
                 f"position correction E {o[0]:+.2f} N {o[1]:+.2f} U {o[2]:+.2f} m "
                 f"(+-{sg[0]:.2f} {sg[1]:.2f} {sg[2]:.2f}); "
                 f"{1e3 * pipe.terrain_seconds / len(fixes):.1f} ms/frame")
        echo(f"wrote {outdir / 'depth.mcap'}" + (f" and {depth_png}" if depth_png else ""))
        for s in summaries[1:]:
            if isinstance(s, dict) and "cells_observed" in s:
                from uavnav.riskmap.sink import format_summary

                echo(format_summary(s))
            elif isinstance(s, dict) and "format" not in s:
                echo("; ".join(f"{k}={v}" for k, v in s.items()))
