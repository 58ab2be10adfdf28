"""The closed loop itself: fly, see, map, replan — frame by frame.

At every camera frame (``rate`` Hz, simulated time):

1. the simulator renders the image from the vehicle's *true* pose
   (:class:`uavnav.sim.render.Scene`, read noise of :class:`~uavnav.sim.flight.SensorNoise`);
2. the vehicle's odometry gives its pose in ENU with the simulator's drift and noise, and
   the dead-reckoned pose of its twist (:class:`uavnav.sim.vehicle.OdometryModel`);
3. the very per-frame code of ``build-riskmap`` runs on them:
   :meth:`uavnav.vision.pipeline.DepthPipeline.process` (depth with variance, pose to the
   map frame) into the risk-map sink (:class:`uavnav.riskmap.sink.RiskMapSink`, law (4)
   with the sensor model (5));
4. the planner's view of the map is refreshed in the frustum's block and the tactical
   planner replans when the path ahead is blocked or the timer expires
   (:class:`uavnav.loop.planning.LoopPlanner`);
5. the vehicle (:class:`uavnav.sim.vehicle.PointMassVehicle`) tracks the current path
   between frames at its own step, feeding back its *estimated* position.

Only the on-board work (2-4) counts towards the real-time budget; with ``realtime`` a frame
that arrives while it is still busy is skipped. The simulator's own work (rendering, the
vehicle) is timed apart. The truth is never read here except to render.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.loop.config import FlyConfig
from uavnav.loop.planning import LoopPlanner, Plan, PlannerView
from uavnav.riskmap.sink import RiskMapSink
from uavnav.sim.obstacle_scenarios import FlightWorld
from uavnav.sim.render import Scene
from uavnav.sim.vehicle import FlownTrajectory, OdometryModel, PointMassVehicle, VehicleLimits
from uavnav.tactical.local_plan import LocalPlanConfig
from uavnav.tactical.objectives import ground_from_prior
from uavnav.vision.odometry import MOTION_SIGMA_FLOOR
from uavnav.vision.pipeline import DepthPipeline

EPOCH_S = 1_700_000_000  # log time of t = 0, s since the Unix epoch (as ``uavnav simulate``)


@dataclass
class FrameRecord:
    """One processed frame: t (s), the image (H, W) uint8, the true and estimated camera poses
    (4, 4, camera optical -> map) and wall times (s) of each part."""

    t: float
    image: np.ndarray
    T_map_cam_true: np.ndarray
    T_map_cam_est: np.ndarray
    coverage: float
    seconds: dict


@dataclass
class LoopRun:
    """Everything one flight produced (inputs of the scoring and the outputs)."""

    world: FlightWorld
    config: FlyConfig
    rate: float
    flown: FlownTrajectory
    frames: list[FrameRecord]
    plans: list[Plan]
    outcome: str  # "reached", "timeout"
    skipped: int  # frames skipped (realtime)
    first_above: np.ndarray  # (nz, ny, nx) s: first time R crossed the threshold (inf: never)
    risk: np.ndarray  # (nz, ny, nx) final R
    ground: np.ndarray  # (ny, nx) m AMSL, the planner's terrain
    planner: LoopPlanner
    odometry: OdometryModel
    wall_seconds: float
    motion_sigma: tuple[float, float]
    notes: list[str] = field(default_factory=list)


def _step_dt(period: float) -> float:
    """Vehicle step (<= 10 ms) dividing the camera period."""
    return period / math.ceil(period / 0.01 - 1e-9)


def run_loop(
    fw: FlightWorld, config: FlyConfig, sink: RiskMapSink, on_frame: Callable[[float], None] | None = None
) -> LoopRun:
    """Fly ``fw``'s route closing the loop through ``sink`` (see the module docstring)."""
    t_wall = time.perf_counter()
    rm = sink.map
    spec = rm.spec
    rate = float(config.rate or fw.rate)
    period = 1.0 / rate
    dt = _step_dt(period)
    rng_img, rng_odom = (np.random.default_rng([config.seed, k]) for k in (1, 2))
    wp = fw.route.xyz.astype(float)
    start = wp[0].copy()
    d0 = wp[1] - wp[0]
    limits = VehicleLimits(
        cruise_speed=config.cruise_speed,
        max_speed=config.max_speed,
        max_climb=config.max_climb,
        max_accel=config.max_accel,
        max_turn_rate=config.max_turn_rate,
    )
    veh = PointMassVehicle(start, math.atan2(d0[1], d0[0]), limits, dt)
    route_len = float(np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1)))
    max_time = config.max_time or 3.0 * route_len / config.cruise_speed + 30.0
    odom = OdometryModel(fw.noise, rng_odom, max_time + 2.0)
    ms = odom.motion_sigma(period, dt)
    ms = (max(ms[0], MOTION_SIGMA_FLOOR[0]), max(ms[1], MOTION_SIGMA_FLOOR[1]))
    cam, origin, T_bc = fw.camera, fw.origin, fw.T_base_cam
    pipe = DepthPipeline.live(cam, origin, ms, depth_min=config.depth_min)
    ground = np.where(np.isfinite(sink.ground), sink.ground, ground_from_prior(rm.prior, spec))
    view = PlannerView(rm, config.margin_cells, config.unknown_risk, ground=ground,
                       threshold=config.risk_threshold)
    lcfg = LocalPlanConfig(
        risk_threshold=config.risk_threshold,
        k_r=config.k_r,
        cruise_speed=config.cruise_speed,
        max_accel=config.max_accel,
        min_turn_radius=config.min_turn_radius,
    )
    planner = LoopPlanner(view, ground, wp, start, lcfg, fw.agl, config.replan_every)
    scene = Scene(fw.world, **fw.scene_params)
    R_enu_map = origin.rotation_enu_to_map(origin.map_to_enu(start)).T
    T_cb = np.linalg.inv(T_bc)
    first = np.full(spec.shape, np.inf, np.float32)
    frames: list[FrameRecord] = []
    skipped, k, next_t = 0, 0, 0.0
    goal = planner.goal
    outcome = "timeout"
    R_prev = Rotation.from_matrix(veh.T_map_base()[:3, :3])

    def true_enu(T_map_base):
        T = np.eye(4)
        T[:3, :3] = R_enu_map @ T_map_base[:3, :3]
        T[:3, 3] = origin.map_to_enu(T_map_base[:3, 3])
        return T

    odom.start(true_enu(veh.T_map_base()))
    while True:
        t = veh.t
        if t >= next_t - 1e-9:
            T_mb = veh.T_map_base()
            T_mc = T_mb @ T_bc
            t0 = time.perf_counter()
            image = scene.render(cam, T_mc, noise_sigma=fw.noise.image_noise, rng=rng_img).image
            t1 = time.perf_counter()
            T_eb, cov = odom.absolute(t, true_enu(T_mb))
            T_motion = odom.T_motion
            sink_s = pipe.sink_seconds
            df = pipe.process(k, EPOCH_S + t, image, T_motion @ T_bc, T_eb @ T_bc, cov, sinks=[sink])
            t2 = time.perf_counter()
            block = rm.frustum_block(cam.K, cam.width, cam.height, df.T_map_cam, rm.sensor.max_range)
            view.refresh(block)
            if block is not None:
                f = first[block]
                f[(view.risk[block] > config.risk_threshold) & np.isinf(f)] = t
            pos_est = (df.T_map_cam @ T_cb)[:3, 3]
            t3 = time.perf_counter()
            why = planner.trigger(t, pos_est)
            if why is not None:
                plan = planner.replan(t, pos_est, why)
                veh.set_path(plan.path if plan.path is not None else pos_est[None], pos_est)
            t4 = time.perf_counter()
            map_s = pipe.sink_seconds - sink_s
            secs = {"render": t1 - t0, "depth": t2 - t1 - map_s, "map": map_s + (t3 - t2), "plan": t4 - t3}
            secs["onboard"] = t4 - t1
            frames.append(FrameRecord(t, image, T_mc, df.T_map_cam, pipe.coverage[-1], secs))
            if on_frame is not None:
                on_frame(t)
            n_next = max(1, math.ceil(secs["onboard"] / period - 1e-9)) if config.realtime else 1
            skipped += n_next - 1
            k += 1
            next_t = t + n_next * period
        p_est = veh.p + odom.error_map_xy(t)
        if np.linalg.norm(p_est - goal) < spec.cell and np.linalg.norm(veh.v) < 0.5:
            outcome = "reached"
            break
        if t > max_time:
            break
        veh.step(p_est)
        T_mb = veh.T_map_base()
        R_now = Rotation.from_matrix(T_mb[:3, :3])
        omega = (R_prev.inv() * R_now).as_rotvec() / dt
        odom.dead_reckon(dt, T_mb[:3, :3].T @ veh.v, omega)
        R_prev = R_now
    return LoopRun(
        world=fw,
        config=config,
        rate=rate,
        flown=veh.flown(),
        frames=frames,
        plans=planner.plans,
        outcome=outcome,
        skipped=skipped,
        first_above=first,
        risk=view.risk,
        ground=ground,
        planner=planner,
        odometry=odom,
        wall_seconds=time.perf_counter() - t_wall,
        motion_sigma=ms,
    )
