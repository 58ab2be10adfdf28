"""One risk map from many flights: per-flight increments, computed in parallel, tree-summed.

``build_fleet_map(logs, config, outdir, scheduler=...)`` is what ``uavnav build-riskmap LOG
LOG ...`` runs:

1. **Grid**: one common grid for all flights (:func:`uavnav.riskmap.setup.build_riskmap` on
   the union of their trajectories, or the route / bounds), its prior and ground from the DEM.
2. **Map**: one task per log (:func:`flight_increment`): the log's depth maps, exactly as
   ``build-riskmap`` makes them (:mod:`uavnav.vision.pipeline`), fused into a
   :class:`~uavnav.riskmap.map.RiskMap` on the block of the common grid the flight can see
   (its trajectory plus the camera range to the image corners), unclamped
   (:mod:`uavnav.fleet.increment`); the task returns the block's log-odds increment. Memory
   per task is that block, not the whole grid.
3. **Reduce**: a pairwise tree sum of the increments (``dask.delayed``), then one clamp.

The engine is Dask: ``scheduler`` is ``"sync"``, ``"threads"``, ``"processes"``, ``"local"``
(a ``distributed.LocalCluster`` of one single-threaded worker process per core; ``"local:N"``
with N workers) or the address
of a running scheduler (``tcp://host:8786``, e.g. ``dask-scheduler`` + ``dask-worker``, or a
Dask Kubernetes / jobqueue cluster). The logs must be readable at the same paths from the
workers.
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.fleet.increment import UNCLAMPED, Increment, clamped_logodds, tree_sum
from uavnav.grid import GridSpec
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.model import SensorModel
from uavnav.riskmap.setup import RiskMapConfig, build_riskmap

SCHEDULERS = ("sync", "threads", "processes", "local")


@dataclass(frozen=True)
class VisionSettings:
    """How each log is read and its depth estimated (the build-riskmap options of part 1)."""

    dem: str | None = None
    route_path: str | None = None
    geoid_offset: float | None = None
    odom_smoothing: float = 2.0
    heading_window: float = 4.0
    imu_gyro: bool = True
    terrain_nav: bool = True
    depth_min: float = 2.0
    max_frames: int | None = None


@dataclass(frozen=True)
class FlightTask:
    """One log's share of the work: everything a worker needs, picklable."""

    log: str
    spec: GridSpec  # the block of the common grid (all layers)
    i0: int
    j0: int
    prior: np.ndarray  # (nz, h, w) R0 of the block
    sensor: SensorModel
    vision: VisionSettings
    crs: str | None
    numba_threads: int | None = None


@dataclass
class FleetMap:
    """The merged map: log-odds, prior, ground on the common grid, and how it was made."""

    spec: GridSpec
    logodds: np.ndarray  # (nz, ny, nx) float32, clamped once
    prior: np.ndarray
    ground: np.ndarray
    increment: Increment
    tags: dict = field(default_factory=dict)
    seconds_map: float = 0.0  # wall time of the map phase (tasks)
    seconds_reduce: float = 0.0  # wall time of the reduce and the final clamp
    seconds_grid: float = 0.0

    def probability(self) -> np.ndarray:
        return (1.0 / (1.0 + np.exp(-self.logodds.astype(np.float64)))).astype(np.float32)


def _open_setup(log_path: str, vision: VisionSettings, crs: str | None = None):
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import prepare_vision

    log = open_log(log_path)
    setup = prepare_vision(log, dem=vision.dem, route_path=vision.route_path,
                           geoid_offset=vision.geoid_offset, crs=crs, odom_smoothing=vision.odom_smoothing,
                           heading_window=vision.heading_window, imu_gyro=vision.imu_gyro,
                           terrain_nav=vision.terrain_nav)
    return log, setup


def flight_increment(task: FlightTask) -> Increment:
    """Run one log's depth into an unclamped risk map on its block; return the log-odds increment."""
    from uavnav.vision.pipeline import DepthPipeline

    if task.numba_threads:
        # one task per core: the kernels' own threads (numba, OpenCV) would only oversubscribe it
        import cv2
        import numba

        numba.set_num_threads(min(task.numba_threads, numba.config.NUMBA_NUM_THREADS))
        cv2.setNumThreads(task.numba_threads)
    t0 = time.perf_counter()
    log, setup = _open_setup(task.log, task.vision, task.crs)
    with log:
        rm = RiskMap(task.spec, task.prior, sensor=task.sensor, r_clamp=UNCLAMPED)
        l0 = rm.logodds.copy()
        pipe = DepthPipeline(log, setup, terrain=setup.terrain, depth_min=task.vision.depth_min)
        frames = 0
        for df in pipe.frames(max_frames=task.vision.max_frames):
            rm.update(df.depth, df.var, df.K, df.T_map_cam, 0.0 if df.pose_cov is None else df.pose_cov)
            frames += 1
    dl = rm.logodds.astype(np.float64) - l0.astype(np.float64)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return Increment(task.i0, task.j0, dl, rm.observations.astype(np.uint32), frames=frames, flights=1,
                     seconds=time.perf_counter() - t0, peak_rss_mb=rss)


def _block(spec: GridSpec, traj: np.ndarray, reach: float) -> tuple[int, int, int, int]:
    """Rows/cols (i0, i1, j0, j1) of the common grid a flight can see: trajectory ± reach, clipped."""
    x, y = traj[:, 0], traj[:, 1]
    j0 = int(np.floor((x.min() - reach - spec.west) / spec.cell))
    j1 = int(np.ceil((x.max() + reach - spec.west) / spec.cell))
    i0 = int(np.floor((spec.north - (y.max() + reach)) / spec.cell))
    i1 = int(np.ceil((spec.north - (y.min() - reach)) / spec.cell))
    return max(i0, 0), min(i1, spec.ny), max(j0, 0), min(j1, spec.nx)


def plan_tasks(logs: Sequence[str], config: RiskMapConfig, vision: VisionSettings, numba_threads=None):
    """The common grid (a :class:`~uavnav.riskmap.setup.FlightRiskMap`) and one task per log."""
    from uavnav.io.route import read_route

    trajs, reaches, crs = [], [], None
    for p in logs:
        log, setup = _open_setup(p, vision, crs)
        with log:
            crs = crs or setup.crs
            trajs.append(np.asarray(setup.trajectory_map, float))
            cam = log.camera
            # max_range is along the optical axis: a ray to the image corner reaches farther
            corner = np.hypot(cam.width / (2 * cam.K[0, 0]), cam.height / (2 * cam.K[1, 1]))
            reaches.append(config.max_range * float(np.sqrt(1.0 + corner**2)) + 2.0 * config.cell)
    route = read_route(vision.route_path) if vision.route_path else None
    common = build_riskmap(config, route=route, dem_path=vision.dem, trajectory=np.concatenate(trajs),
                           crs=crs)
    spec = common.map.spec
    tasks = []
    for p, traj, reach in zip(logs, trajs, reaches, strict=True):
        i0, i1, j0, j1 = _block(spec, traj, reach)
        if i1 <= i0 or j1 <= j0:
            raise ConfigError("bounds", f"{p}: the flight sees no part of the common grid")
        sub = GridSpec(spec.crs, spec.west + j0 * spec.cell, spec.north - i0 * spec.cell, spec.z_bottom,
                       spec.cell, j1 - j0, i1 - i0, spec.nz)
        tasks.append(FlightTask(str(p), sub, i0, j0, np.ascontiguousarray(common.map.prior[:, i0:i1, j0:j1]),
                                common.map.sensor, vision, crs, numba_threads))
    return common, tasks


def _compute(task_graph, scheduler: str):
    import dask

    if scheduler in ("sync", "threads", "processes"):
        name = {"sync": "synchronous"}.get(scheduler, scheduler)
        return dask.compute(task_graph, scheduler=name)[0]
    from distributed import Client, LocalCluster

    if scheduler == "local" or scheduler.startswith("local:"):
        n = int(scheduler.split(":")[1]) if ":" in scheduler else (os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        with cluster, Client(cluster) as client:
            return client.compute(task_graph).result()
    if not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise ConfigError("scheduler", f"must be one of {', '.join(SCHEDULERS)} or a scheduler address "
                                       f"such as tcp://host:8786, got {scheduler!r}")
    with Client(scheduler) as client:
        return client.compute(task_graph).result()


def build_fleet_map(logs: Sequence[str], config: RiskMapConfig, vision: VisionSettings, *,
                    scheduler: str = "local", fleet_clamp: bool = True) -> FleetMap:
    """One risk map from all ``logs`` (see the module docstring).

    Parameters
    ----------
    logs : paths of MCAP files / rosbag2 directories
    config : RiskMapConfig
        The grid, prior and sensor-model settings (as for one log).
    vision : VisionSettings
    scheduler : str
        ``sync``, ``threads``, ``processes``, ``local`` or a Dask scheduler address.
    fleet_clamp : bool
        True: clamp only the final sum (exact and order-free); False is not offered for
        merging (per-update clamping is order-dependent) and raises.
    """
    import dask

    if not logs:
        raise InputError("no log given")
    if not fleet_clamp:
        raise ConfigError("fleet_clamp", "per-update clamping makes a merged map order-dependent")
    t0 = time.perf_counter()
    threads = 1 if scheduler not in ("sync",) else None
    common, tasks = plan_tasks([str(p) for p in logs], config, vision, numba_threads=threads)
    t1 = time.perf_counter()
    parts = [dask.delayed(flight_increment)(t) for t in tasks]
    total = tree_sum(parts, lambda a, b: dask.delayed(Increment.__add__)(a, b))
    inc = _compute(total, scheduler)
    t2 = time.perf_counter()
    spec = common.map.spec
    dl, _ = inc.on_grid(spec.shape)
    l0 = np.log(common.map.prior.astype(np.float64) / (1.0 - common.map.prior.astype(np.float64)))
    logodds = clamped_logodds(l0, dl, config.r_clamp)
    t3 = time.perf_counter()
    tags = dict(common.tags)
    tags.update({"UAVNAV_FLIGHTS": str(len(tasks)),
                 "UAVNAV_FLEET_CLAMP": "final sum only (see uavnav.fleet)"})
    return FleetMap(spec=spec, logodds=logodds, prior=common.map.prior, ground=common.ground, increment=inc,
                    tags=tags, seconds_grid=t1 - t0, seconds_map=t2 - t1, seconds_reduce=t3 - t2)


def write_fleet_map(fm: FleetMap, outdir, *, inputs: Sequence = (), png=None) -> list[Path]:
    """Write ``riskmap.tif`` (+ prior, ground), the increment files and the figure, as one set."""
    from uavnav.fileio import OutputSet
    from uavnav.io.riskmap_increment import increment_paths, write_increment
    from uavnav.io.riskmap_tif import riskmap_paths, write_riskmap

    outdir = Path(outdir)
    risk = fm.probability()
    dl, obs = fm.increment.on_grid(fm.spec.shape)
    with OutputSet(inputs=inputs):
        write_riskmap(outdir / "riskmap.tif", risk, fm.prior, fm.ground, fm.spec, fm.tags)
        write_increment(outdir, dl, obs, fm.spec, fm.tags)
        if png:
            from uavnav.riskmap.figure import plot_riskmap

            plot_riskmap(png, risk, fm.prior, fm.ground, fm.spec, np.zeros((0, 3)), obs)
    return [*riskmap_paths(outdir / "riskmap.tif"), *increment_paths(outdir)] + ([Path(png)] if png else [])
