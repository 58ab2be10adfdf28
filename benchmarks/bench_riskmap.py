"""Risk-map benchmark: accuracy against the simulator's true occupancy, OctoMap baseline, speed.

For each flight (``FLIGHT.mcap`` + ``FLIGHT.truth.npz``) the same depth maps are fused
into

* the uavnav risk map (:class:`uavnav.riskmap.map.RiskMap`: sensor model (5), law (4), DEM prior),
  with the grid and prior ``uavnav build-riskmap`` builds (:func:`uavnav.riskmap.setup.build_riskmap`;
  ``--route`` sizes it on the route's corridor, as the command's ``--route``);
* its twin with the footprint's sensor-model values averaged instead of ranked
  (``--footprint-rank 0``, the previous default; "uav-mean"; ``--no-mean`` skips it);
* OctoMap (``octomap-python``, ``OcTree.insertPointCloud``: ray casting, hit/miss 0.7/0.4,
  clamping 0.12/0.97) at the same cell size, its voxel lattice aligned with the grid,

and both are scored at the same grid against ``Truth.occupancy``:

* **detection**: true obstacle cells (obstacle fraction >= 0.5; terrain excluded) that
  were in view, unoccluded and within range in >= 3 frames (from the TRUE depth and
  pose), fraction ending with R > 0.8 (also given for the cells >= 90 % filled alone:
  the half-filled cells at obstacle boundaries are the hard ones);
* **false alarms**: true free cells (no terrain, no obstacle in the cell) in view in
  >= 3 frames, fraction ending with R > 0.8 (also given for >= 1 frame);
* **unseen**: cells never inside any frustum keep their prior exactly; cells inside
  but never unoccluded stay within 0.01 of it.

"In view, unoccluded" in a frame: the cell centre is in front of the camera within
``--max-range``, projects into the image, and lies no more than half a cell diagonal
behind the true surface at that pixel.

Depth inputs (``--depth``):

* ``noisy`` — the simulator's true depth (rendered at the true pose) with the errors of
  a depth-from-motion estimator: inverse-depth noise σ_ρ (default 4e-4 1/m, i.e. σ_d =
  σ_ρ d², 0.16 m at 20 m, 1 m at 50 m), spatially correlated over ~3 px, 2 % outliers
  (uniform inverse depth, same reported variance), 10 % of pixels without depth (blobs),
  no depth on the sky; reported variance = (σ_ρ d̂²)²;
* ``estimated`` — part 1's depth on the logged images through the same library code path
  as ``uavnav build-riskmap`` (:mod:`uavnav.vision`: twist-fused odometry, dead-reckoned
  frame-to-frame motion, estimated motion sigma); ``--depth-param KEY=VALUE`` overrides
  one of :data:`uavnav.vision.depth_filter.DEFAULTS` (e.g. ``warp_interpolation=cubic``).

Poses (``--pose``): ``odom`` (default) — the map update uses the pose the pipeline uses
(the log's odometry conditioned as in ``build-riskmap``, mapped to the CRS) and its
covariance; ``true`` — the true pose.

Speed: wall and CPU time of ``RiskMap.update`` per frame; the kernel runs the grid's layers
on ``--threads`` threads (default all cores; ``--threads 1`` for the one-core figure).

Run:  .venv/bin/python benchmarks/bench_riskmap.py samples/flight.mcap [more.mcap ...] [--route route.geojson]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from uavnav.grid import GridSpec
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.setup import RiskMapConfig, build_riskmap
from uavnav.sim.truth import Truth

THRESH = 0.8


# ---------------------------------------------------------------------------------------
# depth inputs
# ---------------------------------------------------------------------------------------


def noisy_depth(
    d_true: np.ndarray,
    rng: np.random.Generator,
    sigma_rho: float = 4e-4,
    outliers: float = 0.02,
    holes: float = 0.10,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth-from-motion-like errors on a true depth map; returns (depth, var) in m, m²."""
    h, w = d_true.shape
    rho = np.where(np.isfinite(d_true), 1.0 / np.maximum(d_true, 1e-3), np.nan)
    n = gaussian_filter(rng.standard_normal((h, w)), 1.5)
    n *= 1.0 / n.std()
    rho_m = rho + sigma_rho * n
    out = rng.random((h, w)) < outliers
    rho_m[out] = rng.uniform(1.0 / 300.0, 0.5, out.sum())
    blobs = gaussian_filter(rng.standard_normal((h, w)), 6.0)
    hole = blobs > np.quantile(blobs, 1.0 - holes)
    rho_m[hole | ~(rho_m > 1.0 / 1000.0)] = np.nan
    depth = (1.0 / rho_m).astype(np.float32)
    var = ((sigma_rho * depth.astype(np.float64) ** 2) ** 2).astype(np.float32)
    return depth, var


#: where the vision stage's geoid undulation comes from: "truth" (the simulated N, as a user
#: passing --geoid-offset) or "egm96" (none given: build-riskmap's EGM96 default); set by --geoid
GEOID_SOURCE = "truth"


#: extra uavnav.vision.terrainnav.TerrainNavigator parameters (benchmarks/bench_suite.py --terrain-param)
TERRAIN_PARAMS: dict = {}


def vision_geoid(truth: Truth) -> float | None:
    return truth.geoid_offset if GEOID_SOURCE == "truth" else None


class EstimatedDepth:
    """Part 1's depth on the logged images, through the CLI's own code path.

    :func:`uavnav.vision.pipeline.prepare_vision` + :class:`uavnav.vision.pipeline.DepthPipeline` (odometry
    fused with its twist, the dead-reckoned frame-to-frame motion, the estimated motion
    sigma), exactly as ``uavnav build-riskmap`` runs them; frames in the log's order.
    """

    def __init__(self, log_path: Path, n: int, truth: Truth, odom_smoothing: float = 2.0,
                 depth_params: dict | None = None, heading_window: float = 4.0,
                 terrain_nav: bool = True):
        from uavnav.io.flightlog import open_log
        from uavnav.vision.pipeline import DepthPipeline, prepare_vision, terrain_initial_sigma
        from uavnav.vision.terrainnav import TerrainNavigator

        self._log = open_log(log_path)
        self.setup = prepare_vision(self._log, crs=truth.crs, geoid_offset=vision_geoid(truth),
                                    odom_smoothing=odom_smoothing, heading_window=heading_window)
        # the DEM the flight was simulated on (what --dem gives build-riskmap)
        sigma0 = terrain_initial_sigma(self.setup.geoid_source)
        nav = (TerrainNavigator(truth.world.terrain, initial_sigma=sigma0, **TERRAIN_PARAMS)
               if terrain_nav else None)
        self.pipeline = DepthPipeline(self._log, self.setup, terrain=nav, **(depth_params or {}))
        self._frames = self.pipeline.frames(max_frames=n)

    def next(self):
        """The next :class:`uavnav.vision.pipeline.DepthFrame` (depth, var, T_map_cam, pose_cov...)."""
        return next(self._frames)


# ---------------------------------------------------------------------------------------
# visibility from the true depth
# ---------------------------------------------------------------------------------------


def project_block(rm: RiskMap, K, w, h, T, far):
    """Flat grid indices, optical-axis distances and pixel indices of the frustum's cells."""
    block = rm.frustum_block(K, w, h, T, far)
    if block is None:
        return None
    sp = rm.spec
    ks, is_, js = block
    R, t = T[:3, :3], T[:3, 3]
    dx = sp.x_centers()[js] - t[0]
    dy = sp.y_centers()[is_] - t[1]
    dz = sp.z_centers()[ks] - t[2]
    cam = [
        R[0, a] * dx[None, None, :] + R[1, a] * dy[None, :, None] + R[2, a] * dz[:, None, None]
        for a in range(3)
    ]
    zc = cam[2]
    sel = np.flatnonzero((zc > rm.sensor.min_range) & (zc < far))
    x, y, z = cam[0].ravel()[sel], cam[1].ravel()[sel], zc.ravel()[sel]
    ui = np.rint(K[0, 0] * x / z + K[0, 1] * y / z + K[0, 2]).astype(np.int64)
    vi = np.rint(K[1, 1] * y / z + K[1, 2]).astype(np.int64)
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    sel, z, ui, vi = sel[ok], z[ok], ui[ok], vi[ok]
    ni, nj = is_.stop - is_.start, js.stop - js.start
    kk, rem = np.divmod(sel, ni * nj)
    ii, jj = np.divmod(rem, nj)
    gidx = ((kk + ks.start) * sp.ny + (ii + is_.start)) * sp.nx + (jj + js.start)
    return gidx, z, vi * w + ui


# ---------------------------------------------------------------------------------------
# OctoMap baseline
# ---------------------------------------------------------------------------------------


class OctoMapBaseline:
    """OctoMap fed the same depth maps; read back onto the risk-map grid."""

    def __init__(self, spec: GridSpec, max_range: float):
        import octomap

        self.spec = spec
        self.max_range = max_range
        self.tree = octomap.OcTree(spec.cell)
        self.tree.setProbHit(0.7)
        self.tree.setProbMiss(0.4)
        self.tree.setClampingThresMin(0.12)
        self.tree.setClampingThresMax(0.97)
        self.tree.setOccupancyThres(0.5)
        # octree keys are 16 bit: work relative to the grid's corner (a multiple of the cell,
        # so OctoMap's voxels coincide with the grid's cells)
        self.offset = np.array([spec.west, spec.south, spec.z_bottom], float)
        self.seconds = 0.0
        self.cpu_seconds = 0.0
        self.frames = 0

    def insert(self, depth, usable, K, T):
        h, w = depth.shape
        v, u = np.nonzero(usable)
        d = depth[v, u].astype(float)
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(d)], 1)
        pts = (rays * d[:, None]) @ T[:3, :3].T + T[:3, 3] - self.offset
        t0 = time.perf_counter()
        c0 = time.process_time()
        self.tree.insertPointCloud(np.ascontiguousarray(pts), T[:3, 3] - self.offset, maxrange=self.max_range)
        self.seconds += time.perf_counter() - t0
        self.cpu_seconds += time.process_time() - c0
        self.frames += 1

    def probability(self) -> np.ndarray:
        """OctoMap occupancy at the grid's cells (0.5 where OctoMap has no node)."""
        sp = self.spec
        out = np.full(sp.shape, 0.5, np.float32)
        for leaf in self.tree.begin_leafs():
            c = np.asarray(leaf.getCoordinate()) + self.offset
            half = 0.5 * leaf.getSize()
            j0 = int(round((c[0] - half - sp.west) / sp.cell))
            i0 = int(round((sp.north - (c[1] + half)) / sp.cell))
            k0 = int(round((c[2] - half - sp.z_bottom) / sp.cell))
            n = max(1, int(round(2 * half / sp.cell)))
            if j0 >= sp.nx or i0 >= sp.ny or k0 >= sp.nz or j0 + n <= 0 or i0 + n <= 0 or k0 + n <= 0:
                continue
            out[max(k0, 0) : k0 + n, max(i0, 0) : i0 + n, max(j0, 0) : j0 + n] = leaf.getOccupancy()
        return out


# ---------------------------------------------------------------------------------------
# one flight
# ---------------------------------------------------------------------------------------


def odom_poses(log_path: Path, truth: Truth, odom_smoothing: float = 2.0, heading_window: float = 4.0):
    """T_map_cam and pose covariance at the image stamps, as ``build-riskmap`` hands them to the map.

    The log's odometry conditioned like the CLI does (:func:`uavnav.vision.pipeline.prepare_vision`:
    pose fused with its twist) and mapped to the truth's CRS.
    """
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import camera_poses_map, prepare_vision

    with open_log(log_path) as log:
        setup = prepare_vision(log, crs=truth.crs, geoid_offset=vision_geoid(truth),
                               odom_smoothing=odom_smoothing, heading_window=heading_window)
        T, cov, _ok = camera_poses_map(log, setup, truth.stamps)
    return T, cov


def cli_riskmap(log_path: Path, truth: Truth, args) -> RiskMap:
    """The fresh risk map ``uavnav build-riskmap LOG --dem DEM [--route R]`` fuses into.

    Built by the command's own :func:`uavnav.riskmap.setup.build_riskmap` from the same inputs:
    the DEM beside the log (``dem.tif``: prior and terrain; without it, the flat prior),
    the route if ``--route`` is given (corridor sizing), else the log's odometry
    trajectory in the map frame (as :func:`uavnav.vision.pipeline.prepare_vision` gives it) plus
    ``--max-range``. So the scores are those of the grid and prior the command writes.
    """
    from uavnav.io.flightlog import open_log
    from uavnav.io.route import read_route
    from uavnav.vision.pipeline import prepare_vision

    with open_log(log_path) as log:
        setup = prepare_vision(log, crs=truth.crs, geoid_offset=vision_geoid(truth),
                               odom_smoothing=args.odom_smoothing)
    route = None if args.route is None else read_route(args.route)
    if route is not None and route.crs != setup.crs:
        raise SystemExit(f"{args.route}: route CRS {route.crs} is not the truth's {setup.crs}")
    dem = log_path.with_name("dem.tif")
    config = RiskMapConfig(
        cell=args.cell,
        xi=args.xi,
        max_range=args.max_range,
        sigma_max=args.sigma_max,
        footprint=bool(args.footprint),
        footprint_rank=getattr(args, "footprint_rank", RiskMapConfig.footprint_rank),
        p_clamp=(args.p_min, 0.98),
    )
    return build_riskmap(
        config,
        route=route,
        dem_path=dem if dem.exists() else None,
        trajectory=setup.trajectory_map,
        crs=setup.crs,
    ).map


def image_camera(log_path: Path, truth: Truth):
    """The pinhole camera of the images the pipeline sees (the log's undistorted ``K``).

    Without lens distortion it is the simulated camera; with it, the valid-region pinhole
    the reader undistorts to, so the true depth and the visibility are those of the
    pipeline's pixels.
    """
    from uavnav.io.flightlog import open_log
    from uavnav.sim.camera import PinholeCamera

    with open_log(log_path) as log:
        K = log.camera.K
    return PinholeCamera(truth.width, truth.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


def run_flight(log_path: Path, args, on_frame=None) -> dict:
    """Score one flight (module docstring); ``on_frame(i, depth_frame, true_depth)`` is called
    for every frame with estimated depth (the true depth at the true pose, same pixels)."""
    truth_path = log_path.with_name(log_path.name.replace(".mcap", ".truth.npz"))
    truth = Truth.load(truth_path)
    n = len(truth) if args.frames is None else min(args.frames, len(truth))
    cam = image_camera(log_path, truth)
    K, w, h = cam.K, truth.width, truth.height
    T_true = truth.T_map_cam[:n]
    if args.pose == "odom":
        T_use, cov = odom_poses(log_path, truth, args.odom_smoothing, args.heading_window)
        T_use = T_use[:n]
        cov = None if cov is None else cov[:n]
    else:
        T_use, cov = T_true, None
    good = np.all(np.isfinite(T_use.reshape(n, -1)), axis=1)

    rm = cli_riskmap(log_path, truth, args)
    # the same map with the footprint's values averaged (the previous default), same depth maps
    rm_mean = None
    if getattr(args, "mean", False) and rm.sensor.footprint:
        import argparse as _ap

        rm_mean = cli_riskmap(log_path, truth, _ap.Namespace(**{**vars(args), "footprint_rank": 0}))
    spec = rm.spec
    t0 = time.perf_counter()
    terr, obst = truth.occupancy(spec)
    t_occ = time.perf_counter() - t0
    print(
        f"  grid {spec.nx}x{spec.ny}x{spec.nz} = {np.prod(spec.shape) / 1e6:.1f} M cells of {spec.cell:g} m; "
        f"{n} frames; truth occupancy in {t_occ:.1f} s",
        file=sys.stderr,
    )

    octo = OctoMapBaseline(spec, args.max_range) if args.octomap else None
    vis = np.zeros(np.prod(spec.shape), np.uint16)  # unoccluded views within --max-range
    vis_near = np.zeros(np.prod(spec.shape), np.uint16)  # ... within --score-range
    in_frustum = np.zeros(np.prod(spec.shape), bool)
    min_s = np.full(np.prod(spec.shape), np.inf, np.float32)  # least depth behind the true surface
    rng = np.random.default_rng(args.seed)
    est = (EstimatedDepth(log_path, n, truth, args.odom_smoothing, getattr(args, "depth_param", None),
                          args.heading_window, args.terrain_nav)
           if args.depth == "estimated" else None)
    t_update, c_update = [], []
    diag = np.sqrt(3) / 2 * spec.cell
    cache = None
    if args.cache is not None:
        cache_file = Path(args.cache) / f"{log_path.stem}.{truth_path.stat().st_size}.true_depth.npy"
        if cache_file.exists():
            cache = np.load(cache_file, mmap_mode="r")
        else:
            cache_file.parent.mkdir(parents=True, exist_ok=True)
            cache = np.lib.format.open_memmap(cache_file, "w+", np.float32, (len(truth), h, w))
            for i in range(len(truth)):
                cache[i] = truth.depth(i, cam)
            cache.flush()
    t_est = 0.0
    for i in range(n):
        d_true = truth.depth(i, cam) if cache is None else np.asarray(cache[i])
        if est is not None:
            te = time.perf_counter()
            try:
                df = est.next()
            except StopIteration:  # the log's last images outside its odometry span: scored up to here
                n = i
                T_use, T_true = T_use[:n], T_true[:n]
                break
            t_est += time.perf_counter() - te
            if on_frame is not None:
                on_frame(i, df, d_true)
            depth, var = df.depth, df.var
            if abs(df.stamp - truth.stamps[i]) > 1e-6:
                raise RuntimeError(f"frame {i}: log stamp {df.stamp} != truth stamp {truth.stamps[i]}")
            if args.pose == "odom":  # the very pose and covariance the CLI's sinks receive
                T_use[i] = df.T_map_cam
                if cov is not None and df.pose_cov is not None:
                    cov[i] = df.pose_cov
        else:
            depth, var = noisy_depth(d_true, rng, args.sigma_rho)
        # bookkeeping of what the camera truly saw (true pose, true depth)
        pr = project_block(rm, K, w, h, T_true[i], args.max_range)
        if pr is not None:
            gidx, z, pix = pr
            in_frustum[gidx] = True
            s_true = z - d_true.ravel()[pix]
            min_s[gidx] = np.minimum(min_s[gidx], s_true)
            ok = s_true <= diag
            seen = gidx[ok]
            vis[seen] = np.minimum(vis[seen], 65534) + 1
            near = gidx[ok & (z <= args.score_range)]
            vis_near[near] = np.minimum(vis_near[near], 65534) + 1
        if not good[i]:
            continue
        pr_used = project_block(rm, K, w, h, T_use[i], args.max_range)
        if pr_used is not None:
            in_frustum[pr_used[0]] = True
        ps = 0.0 if cov is None else cov[i]
        t0, c0 = time.perf_counter(), time.process_time()  # CPU of all the kernel's threads
        rm.update(depth, var, K, T_use[i], ps)
        t_update.append(time.perf_counter() - t0)
        c_update.append(time.process_time() - c0)
        if rm_mean is not None:
            rm_mean.update(depth, var, K, T_use[i], ps)
        if octo is not None:
            sig = np.sqrt(var)
            usable = (
                (depth > 0) & np.isfinite(depth) & (sig <= rm.sensor.sigma_max)
                & (sig <= 0.15 * depth + spec.cell)
            )
            octo.insert(depth, usable, K, T_use[i])
        if (i + 1) % 50 == 0:
            print(f"  frame {i + 1}/{n}", file=sys.stderr)

    R = rm.probability().ravel()
    res_extra = {"T_used": T_use, "T_true": T_true, "depth_seconds": t_est,
                 "terrain_fixes": list(est.pipeline.terrain_fixes) if est is not None else []}
    obstacle = obst.ravel() >= 0.5
    free = (terr.ravel() == 0) & (obst.ravel() == 0)
    res = {
        "flight": log_path.name,
        "frames": n,
        "grid": spec.shape,
        "cells": int(R.size),
        "depth": args.depth,
        "pose": args.pose,
        **res_extra,
    }
    maps = {"uavnav": R}
    if rm_mean is not None:
        maps["uav-mean"] = rm_mean.probability().ravel()
    if octo is not None:
        t0 = time.perf_counter()
        maps["octomap"] = octo.probability().ravel()
        res["octomap_readback_s"] = time.perf_counter() - t0

    def frac(m, sel):
        return float(np.mean(m[sel] > THRESH)) if sel.any() else float("nan")

    for tag, vv in (("", vis_near), ("_all", vis)):
        det_set = obstacle & (vv >= 3)
        fa3 = free & (vv >= 3)
        fa1 = free & (vv >= 1)
        res[f"n_obstacle_cells_seen3{tag}"] = int(det_set.sum())
        res[f"n_free_cells_seen3{tag}"] = int(fa3.sum())
        res[f"n_free_cells_seen1{tag}"] = int(fa1.sum())
        full = det_set & (obst.ravel() >= 0.9)  # cells at least 90 % filled (not boundary cells)
        res[f"n_obstacle_cells_full{tag}"] = int(full.sum())
        for name, m in maps.items():
            res[f"{name}_detection{tag}"] = frac(m, det_set)
            res[f"{name}_detection_full{tag}"] = frac(m, full)
            res[f"{name}_false_alarm3{tag}"] = frac(m, fa3)
            res[f"{name}_false_alarm1{tag}"] = frac(m, fa1)
        if "octomap" in maps and fa3.any() and det_set.any():
            # OctoMap with its threshold raised until its false alarms are no more than uavnav's
            # (its values are discrete, piled at the clamps: sweep its distinct levels, R >= level)
            fa_u = res[f"uavnav_false_alarm3{tag}"]
            om = maps["octomap"]
            best = None
            for lev in np.unique(om[fa3 | det_set]):
                fa_o = float(np.mean(om[fa3] >= lev))
                if fa_o <= fa_u:
                    best = (float(lev), fa_o, float(np.mean(om[det_set] >= lev)))
                    break
            if best is None:
                lev = float(om[fa3 | det_set].max())
                best = (lev, float(np.mean(om[fa3] >= lev)), float(np.mean(om[det_set] >= lev)))
            res[f"octomap_matched_threshold{tag}"] = best[0]
            res[f"octomap_fa_at_matched{tag}"] = best[1]
            res[f"octomap_detection_at_matched_fa{tag}"] = best[2]

    p0 = rm.prior.ravel()
    never = ~in_frustum
    hidden = in_frustum & (min_s > 4 * args.xi + 2 * spec.cell)  # always deep behind a surface
    res["unseen_never_in_frustum_max_dev"] = (
        float(np.max(np.abs(R[never] - p0[never]))) if never.any() else 0.0
    )
    res["unseen_hidden_frac_within_0.01"] = (
        float(np.mean(np.abs(R[hidden] - p0[hidden]) < 0.01)) if hidden.any() else 1.0
    )
    res["_arrays"] = {
        "R": R,
        "prior": p0,
        "obstacle_frac": obst.ravel(),
        "terrain_frac": terr.ravel(),
        "vis": vis,
        "vis_near": vis_near,
        "spec": spec,
        **({"octomap": maps["octomap"]} if "octomap" in maps else {}),
    }
    tu = np.array(t_update)
    import numba

    res["threads"] = numba.get_num_threads()
    res["uavnav_update_ms_mean"] = 1e3 * tu.mean()
    res["uavnav_update_ms_median"] = 1e3 * np.median(tu)
    res["uavnav_frames_per_s"] = 1.0 / tu.mean()
    cu = np.array(c_update[1:])  # the first call includes loading the compiled kernel
    res["uavnav_update_cpu_ms_mean"] = 1e3 * cu.mean()
    res["uavnav_cpu_frames_per_s"] = 1.0 / cu.mean()
    if octo is not None:
        res["octomap_insert_ms_mean"] = 1e3 * octo.seconds / max(octo.frames, 1)
        res["octomap_insert_cpu_ms_mean"] = 1e3 * octo.cpu_seconds / max(octo.frames, 1)
    return res


def depth_param(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` -> (key, value), the value parsed as a Python literal when it is one."""
    import ast

    key, sep, val = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(val)
    except (ValueError, SyntaxError):
        return key, val


def parser() -> argparse.ArgumentParser:
    """The benchmark's options (also how benchmarks/bench_suite.py configures :func:`run_flight`)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("logs", nargs="*", type=Path, default=[Path("samples/flight.mcap")])
    ap.add_argument("--depth", choices=["noisy", "estimated"], default="estimated")
    ap.add_argument("--depth-param", type=depth_param, action="append", default=None, metavar="KEY=VALUE",
                    help="a uavnav.vision.depth_filter.DEFAULTS override for --depth estimated, e.g. "
                         "warp_interpolation=cubic (repeatable)")
    ap.add_argument("--pose", choices=["odom", "true"], default="odom")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--cell", type=float, default=2.0)
    ap.add_argument("--xi", type=float, default=3.0)
    ap.add_argument("--max-range", type=float, default=150.0)
    ap.add_argument("--sigma-max", type=float, default=None,
                    help="as build-riskmap --sigma-max (m); default 4 with the DEM prior, 2 without")
    ap.add_argument("--route", default=None,
                    help="route.geojson: size the grid on its corridor, as build-riskmap --route")
    ap.add_argument(
        "--score-range",
        type=float,
        default=80.0,
        help="score cells seen unoccluded within this distance (m along the optical axis)",
    )
    ap.add_argument("--sigma-rho", type=float, default=4e-4)
    ap.add_argument("--odom-smoothing", type=float, default=2.0,
                    help="as build-riskmap --odom-smoothing (s): pose/twist complementary filter")
    ap.add_argument("--heading-window", type=float, default=4.0,
                    help="odometry heading fitted to the IMU orientation over this window (s); 0 = off")
    ap.add_argument("--no-terrain-nav", dest="terrain_nav", action="store_false",
                    help="no terrain-referenced position correction (build-riskmap --no-terrain-nav)")
    ap.add_argument("--p-min", type=float, default=0.02, help="lower clamp of the sensor model p")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--geoid", choices=["truth", "egm96"], default="truth",
                    help="geoid undulation of the vision stage: the simulated one (as --geoid-offset) or "
                         "none given (build-riskmap's EGM96 default)")
    ap.add_argument("--no-octomap", dest="octomap", action="store_false")
    ap.add_argument(
        "--centre-only",
        dest="footprint",
        action="store_false",
        help="the paper's centre-pixel comparison only (no footprint / pose sampling; faster)",
    )
    ap.add_argument("--footprint-rank", type=int, default=RiskMapConfig.footprint_rank,
                    help="as build-riskmap --footprint-rank")
    ap.add_argument("--cache", default=None, help="directory to cache the rendered true depth maps in")
    ap.add_argument("--threads", type=int, default=None,
                    help="threads of the map-update kernel (numba; default: all cores)")
    ap.add_argument("--no-mean", dest="mean", action="store_false",
                    help="skip the twin map with the footprint's values averaged (--footprint-rank 0)")
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    global GEOID_SOURCE
    GEOID_SOURCE = args.geoid
    args.depth_param = dict(args.depth_param or [])
    if args.threads is not None:
        import numba

        numba.set_num_threads(args.threads)
    for log in args.logs:
        if not log.exists():
            print(f"skip {log}: not found (run `make samples`)", file=sys.stderr)
            continue
        print(f"== {log} (depth: {args.depth}, pose: {args.pose})", file=sys.stderr)
        r = run_flight(log, args)
        print(
            f"flight {r['flight']}: {r['frames']} frames, grid {r['grid']} ({r['cells'] / 1e6:.1f} M "
            f"cells of {args.cell:g} m), depth={r['depth']}, pose={r['pose']}"
        )
        for tag, rng_ in (("", args.score_range), ("_all", args.max_range)):
            print(
                f"  cells seen within {rng_:g} m: {r['n_obstacle_cells_seen3' + tag]} obstacle "
                f"(>= 3 frames), {r['n_free_cells_seen3' + tag]} free (>= 3), "
                f"{r['n_free_cells_seen1' + tag]} free (>= 1)"
            )
            for name in ("uavnav", "uav-mean", "octomap"):
                if f"{name}_detection{tag}" in r:
                    print(
                        f"    {name:8s} detection {100 * r[f'{name}_detection{tag}']:6.2f} %   false alarms "
                        f"{100 * r[f'{name}_false_alarm3{tag}']:5.2f} % (>=3 views), "
                        f"{100 * r[f'{name}_false_alarm1{tag}']:5.2f} % (>=1 view); "
                        f"detection of the {r['n_obstacle_cells_full' + tag]} cells >= 90 % filled "
                        f"{100 * r[f'{name}_detection_full{tag}']:.1f} %"
                    )
            if f"octomap_matched_threshold{tag}" in r:
                print(
                    f"    octomap with its threshold raised to R >= "
                    f"{r['octomap_matched_threshold' + tag]:.3f} "
                    f"(false alarms {100 * r['octomap_fa_at_matched' + tag]:.2f} %): detection "
                    f"{100 * r['octomap_detection_at_matched_fa' + tag]:.2f} %"
                )
        print(
            f"  unseen: never-in-frustum cells max |R-R0| = {r['unseen_never_in_frustum_max_dev']:.2g}; "
            f"always hidden deeper than 4 xi + 2 cells behind the true surface: "
            f"{100 * r['unseen_hidden_frac_within_0.01']:.2f} % within 0.01 of the prior"
        )
        line = (
            f"  speed: uavnav update {r['uavnav_update_ms_mean']:.2f} ms/frame wall mean "
            f"({r['uavnav_update_ms_median']:.2f} median) = {r['uavnav_frames_per_s']:.0f} frames/s; "
            f"CPU {r['uavnav_update_cpu_ms_mean']:.2f} ms/frame = "
            f"{r['uavnav_cpu_frames_per_s']:.0f} frames/s "
            f"({r['threads']} kernel thread(s); load average {os.getloadavg()[0]:.1f} "
            f"on {os.cpu_count()} cores)"
        )
        if "octomap_insert_ms_mean" in r:
            line += (
                f"\n  octomap insertPointCloud {r['octomap_insert_ms_mean']:.1f} ms/frame wall, "
                f"{r['octomap_insert_cpu_ms_mean']:.1f} ms CPU (all its OpenMP threads); wall ratio "
                f"octomap/uavnav {r['octomap_insert_ms_mean'] / r['uavnav_update_ms_mean']:.1f}x"
            )
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
