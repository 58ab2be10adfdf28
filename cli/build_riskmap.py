"""``uavnav build-riskmap``: flight log -> per-pixel depth with variance (-> risk map).

Part 1 (this module): read the log, estimate depth and its variance per image and hand
each frame to a list of sinks (``depth.mcap`` writer; the risk-map sink of part 2 is
added by :func:`extra_sinks`).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import click
import numpy as np

from uavnav.errors import InputError

from .options import echo, handle_errors, progress
from .riskmap_options import make_riskmap_sink, riskmap_options


def _parse_pair(text: str | None, name: str):
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"expected two numbers M,RAD, got {text!r}", param_hint=name) from None
    if a < 0 or b < 0:
        raise click.BadParameter("must be >= 0", param_hint=name)
    return a, b


def map_frame_for(log, dem: str | None, route_path: str | None, geoid_offset: float | None):
    """(LocalFrame or None, crs string or None, route or None) of the output map frame."""
    crs = None
    route = None
    if route_path is not None:
        from uavnav.route import read_route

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


def enu_pose_to_map(frame, T_enu_cam: np.ndarray) -> np.ndarray:
    """Camera pose ENU -> map frame (x, y in the CRS, z orthometric): T_map_cam (4, 4)."""
    if frame is None:
        return T_enu_cam
    p = T_enu_cam[:3, 3]
    T = np.eye(4)
    T[:3, 3] = frame.enu_to_map(p.reshape(1, 3))[0]
    T[:3, :3] = frame.rotation_enu_to_map(p) @ T_enu_cam[:3, :3]
    return T


def prepare_odometry(log, tau: float, image_dt: float) -> tuple[tuple[float, float], str]:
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
    """
    from scipy.signal import savgol_coeffs

    info = log.fuse_twist(tau) if tau > 0 else None
    if info is not None and np.isfinite(info["lin"]) and np.isfinite(info["pos"]):
        n = max(image_dt / info["dt"], 1.0)
        # the depth stage uses the dead-reckoned translation (twist integral) and the fused
        # attitude (twist integral pulled towards the pose)
        st = np.sqrt(info["lin"] ** 2 * info["dt"] * image_dt)
        sr = np.sqrt(info["ang"] ** 2 * info["dt"] * image_dt + (info["alpha"] * info["att"]) ** 2 * n)
        note = f"odometry pose fused with its twist (tau {tau:g} s)"
        return (max(float(st), 0.002), max(float(sr), 1e-4)), note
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
    return (max(pos * g_pos, 0.002), max(att * g_att, 1e-4)), note


def extra_sinks(*, log, frame, crs, route, dem, outdir, png, trajectory_map, riskmap_opts=None,
                **_) -> list:
    """Sinks besides depth.mcap: the risk map (part 2), built from the risk-map options.

    Each sink has ``update(stamp, depth, var, K, T_map_cam, pose_cov)``, ``close()`` and
    ``abort()`` and is a context manager.
    """
    if riskmap_opts is None:
        return []
    return [make_riskmap_sink(riskmap_opts, route=route, dem_path=dem, trajectory=trajectory_map,
                              crs=crs, outdir=outdir, png=png)]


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
@click.option("--imu-topic", default=None, help="Imu topic (listed only: orientation is taken "
              "from the odometry).")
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
@click.option("--depth-min", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Nearest depth searched (m).")
@riskmap_options
@handle_errors
def build_riskmap(log, outdir, list_only, image_topic, camera_info_topic, odom_topic, fix_topic,
                  imu_topic, intrinsics, camera_extrinsic, geoid_offset, dem, route_path, png,
                  max_frames, odom_smoothing, motion_sigma, depth_min, **options) -> None:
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
    from uavnav.depth import DepthEstimator
    from uavnav.depth_io import DepthMcapSink, PanelRecorder
    from uavnav.mcaplog import open_log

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
        stamps, pos_enu = flog.trajectory()
        if geoid_offset is None:
            echo("warning: --geoid-offset not given: assuming N = 0 m (map z = ellipsoidal height); "
                 "NavSatFix altitudes are ellipsoidal, DEMs orthometric")
        frame, crs, route = map_frame_for(flog, dem, route_path, geoid_offset)
        if frame is None:
            echo("warning: the log has no geodetic origin or GNSS fix: poses stay in the odometry "
                 "ENU frame")
        n_img = flog.count_images()
        image_dt = (stamps[-1] - stamps[0]) / max(n_img - 1, 1) if n_img > 1 else 0.1
        ms_auto, note = prepare_odometry(flog, odom_smoothing, image_dt)
        echo(f"note: {note}")
        ms = ms or ms_auto
        traj_map = frame.enu_to_map(pos_enu) if frame is not None else pos_enu
        est = DepthEstimator(cam.K, cam.width, cam.height, motion_sigma=ms, depth_min=depth_min)
        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        n_total = min(n_img, max_frames) if max_frames else n_img
        meta = {"map_crs": crs or "odometry ENU (no geodetic origin)", "camera_frame": cam.frame_id,
                "image_topic": flog.topics["image"], "odom_topic": flog.topics["odom"],
                "motion_sigma_m_rad": f"{ms[0]:.4g},{ms[1]:.4g}",
                "geoid_offset_m": f"{geoid_offset or 0.0:g}"}
        more = extra_sinks(log=flog, frame=frame, crs=crs, route=route, dem=dem, outdir=outdir, png=png,
                           trajectory_map=traj_map, **options)
        depth_png = png
        if png is not None and more:  # the risk-map figure takes --png; panels go beside it
            depth_png = str(Path(png).with_name(Path(png).stem + "_depth.png"))
        panels = PanelRecorder(depth_png, n_total) if depth_png else None
        covered = []
        t0 = time.perf_counter()
        t_sinks = 0.0
        with contextlib.ExitStack() as stack:
            sinks = [stack.enter_context(DepthMcapSink(outdir / "depth.mcap", frame_id=cam.frame_id,
                                                       metadata=meta))]
            sinks += [stack.enter_context(s) for s in more]
            with progress(length=n_total, label="depth") as bar:
                for fr in flog.frames(max_frames=max_frames):
                    T_motion = fr.T_motion_cam if fr.T_motion_cam is not None else fr.T_enu_cam
                    res = est.update(fr.image, T_motion, fr.pose_cov)
                    T_map_cam = enu_pose_to_map(frame, fr.T_enu_cam)
                    ts = time.perf_counter()
                    for s in sinks:
                        s.update(fr.stamp, res.depth, res.var, cam.K, T_map_cam, fr.pose_cov)
                    t_sinks += time.perf_counter() - ts
                    covered.append(float(np.isfinite(res.depth).mean()))
                    if panels is not None:
                        panels.offer(fr.stamp, fr.image, res.depth, res.var)
                    bar.update(1)
            if not covered:
                raise InputError(f"{log}: no image could be paired with an odometry pose")
            summaries = [s.close() for s in sinks]
        if panels is not None:
            panels.write()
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
        echo(f"wrote {outdir / 'depth.mcap'}" + (f" and {depth_png}" if depth_png else ""))
        for s in summaries[1:]:
            if isinstance(s, dict) and "cells_observed" in s:
                from uavnav.riskmap_io import format_summary

                echo(format_summary(s))
            elif isinstance(s, dict) and "format" not in s:
                echo("; ".join(f"{k}={v}" for k, v in s.items()))
