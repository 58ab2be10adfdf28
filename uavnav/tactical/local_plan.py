"""``plan_local()``: the tactical stage as one call (risk map + route -> local path and trajectory).

Reads the risk map (``riskmap.tif`` with its ``_prior`` and ``_ground`` files) and the strategic
route, plans one DP leg per pair of consecutive waypoints inside the map (docs/method.md §4),
joins, shortcuts, rounds and times the cells (:mod:`uavnav.tactical.trajectory`), optionally
replans on every snapshot of a ``riskmap.mcap`` (paper §4.3), and writes ``local.geojson`` /
``local.csv`` (:mod:`uavnav.io.localpath`), a QGroundControl ``.plan``
(:mod:`uavnav.io.missions`) and a figure (:mod:`uavnav.tactical.figure`), all in one
:class:`~uavnav.fileio.OutputSet`: they appear together or not at all.

Frames: map x = easting, y = northing (m) in the risk map's CRS, z = m AMSL.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uavnav.clearance import leg_clearances
from uavnav.errors import ConfigError, InputError
from uavnav.fileio import OutputSet
from uavnav.geo import as_crs, crs_to_lonlat, lonlat_to_crs
from uavnav.grid import GridSpec
from uavnav.io.localpath import LocalPath, write_local_csv, write_local_geojson, write_local_gpkg
from uavnav.io.missions import MissionPath, MissionSettings, write_qgc_plan
from uavnav.io.riskmap_mcap import iter_snapshots
from uavnav.io.riskmap_tif import read_riskmap, riskmap_paths
from uavnav.io.route import read_route
from uavnav.tactical.legs import Leg, LegPlan, make_legs, plan_legs
from uavnav.tactical.objectives import (
    DEFAULT_WEIGHTS,
    PlanContext,
    cost_fields,
    ground_from_prior,
    tactical_objective,
)
from uavnav.tactical.replan import ReplanEvent, Replanner
from uavnav.tactical.trajectory import SafetyMap, Trajectory, smooth_path

WEIGHT_NAMES = ("k_r", "k_l", "k_h", "k_e", "k_t")


def _check(name: str, value: float, allow_zero: bool = True) -> None:
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(name, f"must be {'>= 0' if allow_zero else '> 0'}, got {value}")


@dataclass(frozen=True)
class LocalPlanConfig:
    """Settings of the tactical planner.

    Attributes
    ----------
    risk_threshold : float
        Cells with occupancy probability R above it are never entered, in (0, 1].
    agl : float or None
        Preferred height above ground, m (None: the route's ``agl_m``, else 40 m, lowered to
        fit under the risk map's top).
    cost_form : "metre" or "cell"
        Per-cell terms charged per metre flown or once per cell entered
        (:mod:`uavnav.tactical.objectives`).
    k_r, k_l, k_h, k_e, k_t : float or None
        Weights of risk, length, altitude, exploration gain and leg distance, >= 0
        (None: :data:`~uavnav.tactical.objectives.DEFAULT_WEIGHTS` of the cost form).
    discount : float
        Discount alpha in (0, 1]; 1 = stochastic shortest path.
    slip : float
        Probability in [0, 1) that a move lands in a neighbour of its target.
    cruise_speed : float
        m/s, > 0.
    max_accel : float
        m/s^2 along the path and laterally in turns, > 0.
    min_turn_radius : float
        m, > 0: corners are rounded by arcs of this radius, or flown as stop-and-turn.
    dt : float
        Trajectory sample period, s, > 0.
    geoid_offset : float or None
        Geoid undulation N (m; ellipsoidal = AMSL + N); None: from the route or risk-map metadata.
    dem : path or None
        The source DEM the trajectory's terrain clearance is measured on (None: the route's
        ``dem`` property, if that file exists; without one the clearance is not measured and
        the summary says so).
    terrain_margin : float or None
        m: every segment of the trajectory must clear the source DEM's cells under it by this
        much (None: one cell of the risk map).

    Raises
    ------
    ConfigError
        On construction, for a value out of range (``field`` = the attribute's name).
    """

    risk_threshold: float = 0.8
    agl: float | None = None
    cost_form: str = "metre"
    k_r: float | None = None
    k_l: float | None = None
    k_h: float | None = None
    k_e: float | None = None
    k_t: float | None = None
    discount: float = 1.0
    slip: float = 0.0
    cruise_speed: float = 5.0
    max_accel: float = 2.0
    min_turn_radius: float = 10.0
    dt: float = 0.5
    geoid_offset: float | None = None
    dem: str | None = None
    terrain_margin: float | None = None

    def __post_init__(self):
        if self.cost_form not in DEFAULT_WEIGHTS:
            raise ConfigError("cost_form", f"must be 'metre' or 'cell', got {self.cost_form!r}")
        for name in WEIGHT_NAMES:
            if getattr(self, name) is not None:
                _check(name, getattr(self, name))
        for name in ("cruise_speed", "max_accel", "min_turn_radius", "dt"):
            _check(name, getattr(self, name), allow_zero=False)
        if not 0 < self.risk_threshold <= 1:
            raise ConfigError("risk_threshold", f"must be in (0, 1], got {self.risk_threshold}")
        if not 0 < self.discount <= 1:
            raise ConfigError("discount", f"must be in (0, 1], got {self.discount}")
        if not 0 <= self.slip < 1:
            raise ConfigError("slip", f"must be in [0, 1), got {self.slip}")
        if self.agl is not None:
            _check("agl", self.agl)
        if self.terrain_margin is not None:
            _check("terrain_margin", self.terrain_margin)

    def weights(self) -> dict[str, float]:
        """The five weights, defaults of the cost form filled in."""
        w = dict(DEFAULT_WEIGHTS[self.cost_form])
        for name in WEIGHT_NAMES:
            if getattr(self, name) is not None:
                w[name] = getattr(self, name)
        return w


@dataclass(frozen=True)
class LegObjective:
    """``leg -> WeightedSum``: the objective of one leg (terms (i)-(v), the leg for term (v))."""

    config: LocalPlanConfig
    agl: float

    def __call__(self, leg: Leg):
        c, w = self.config, self.config.weights()
        return tactical_objective(threshold=c.risk_threshold, agl=self.agl, k_r=w["k_r"], k_l=w["k_l"],
                                  k_h=w["k_h"], k_e=w["k_e"], k_t=w["k_t"], leg=(leg.start_xyz, leg.goal_xyz),
                                  per=c.cost_form)


@dataclass
class LocalPlanResult:
    """What :func:`plan_local` found.

    Attributes
    ----------
    local : LocalPath
        The stored form (``local.geojson``): trajectory samples, vertices, cells, summary,
        parameters, notes, replans.
    trajectory : Trajectory
        The timed trajectory (map frame).
    cells : ndarray (n, 3) int
        The DP's cells (k, i, j), legs joined.
    legs : list of Leg
        Every leg of the route (those outside the map with ``start_cell[0] < 0``).
    plans : list of LegPlan
        The solved legs.
    agl : float
        Preferred height above ground used, m.
    discrete_length : float
        Length (m) of the polyline through the cells' centres.
    max_risk : float
        Largest R crossed by the flown curve.
    min_clearance : float
        Smallest distance (m) from the flown curve to a cell above the threshold (inf: none).
    height_above_ground : (float, float)
        Range (m) of the flown curve's height above ground.
    solve_time_s, plan_time_s : float
        DP time and total planning time (s, wall clock).
    """

    local: LocalPath
    trajectory: Trajectory
    cells: np.ndarray
    legs: list[Leg]
    plans: list[LegPlan]
    agl: float
    discrete_length: float
    max_risk: float
    min_clearance: float
    height_above_ground: tuple[float, float]
    solve_time_s: float
    plan_time_s: float

    @property
    def spec(self) -> GridSpec:
        return self.local.spec

    @property
    def summary(self) -> dict:
        return self.local.summary

    @property
    def replans(self) -> list[dict]:
        return self.local.replans


@dataclass
class _Inputs:
    """The risk map and the route, in the risk map's frame."""

    ctx: PlanContext
    prior: np.ndarray
    waypoints: np.ndarray  # (N, 3) map frame
    start_xyz: np.ndarray | None
    geoid_offset: float | None
    ground_source: str
    agl: float
    dem: str | None = None  # the source DEM to measure the terrain clearance on
    notes: list[str] = field(default_factory=list)


def measure_terrain_clearance(dem, xyz: np.ndarray, crs, margin: float) -> float:
    """Lowest clearance (m) of the polyline ``xyz`` (map frame) over the source DEM's cells under it.

    Measured with :func:`uavnav.clearance.leg_clearances` on the DEM as the user gave it
    (its own cells, CRS, units), not on the risk map's averaged ground.

    Raises
    ------
    InputError
        A segment clears the terrain by less than ``margin`` m, or crosses nodata.
    """
    legs = leg_clearances(dem, xyz[:, :2], xyz[:, 2], crs)
    low = int(np.argmin([lg.clearance if lg.measured else -np.inf for lg in legs]))
    worst = legs[low]
    x, y = xyz[low, :2]
    if not worst.measured:
        raise InputError(f"the local path leaves {dem} or crosses its nodata near x={x:.0f}, y={y:.0f} m "
                         f"({crs}): its terrain clearance cannot be measured")
    if worst.clearance < margin:
        raise InputError(f"the local path clears the terrain of {dem} by only {worst.clearance:.1f} m near "
                         f"x={x:.0f}, y={y:.0f} m ({crs}), less than the {margin:g} m margin (the risk map's "
                         "ground is coarser than the DEM there): raise agl or use a finer cell")
    return float(worst.clearance)


def _start_point(start, spec: GridSpec, first_z: float) -> np.ndarray | None:
    if start is None:
        return None
    if len(start) == 3:
        return np.array(start)
    x, y = lonlat_to_crs(spec.crs, [start[0]], [start[1]])
    return np.array([x[0], y[0], first_z])


def _read_inputs(riskmap_path, route_path, config: LocalPlanConfig, start, log) -> _Inputs:
    data = read_riskmap(riskmap_path)
    spec = data.spec
    route = read_route(route_path)
    xy = route.xy
    if as_crs(route.crs) != as_crs(spec.crs):
        lon, lat = crs_to_lonlat(route.crs, xy[:, 0], xy[:, 1])
        xy = np.column_stack(lonlat_to_crs(spec.crs, lon, lat))
        log(f"route waypoints transformed from {route.crs} to the risk map's {spec.crs}")
    wps = np.column_stack([xy, route.alt_amsl])
    geoid_offset = config.geoid_offset
    if geoid_offset is None:
        for src in (route.props, data.tags):
            for key in ("geoid_offset_m", "geoid_offset", "UAVNAV_GEOID_OFFSET"):
                if key in src:
                    try:
                        geoid_offset = float(src[key])
                    except (TypeError, ValueError):
                        pass
    ground = data.ground
    ground_src = "DEM (riskmap_ground.tif)"
    if not np.isfinite(ground).any():
        ground = ground_from_prior(data.prior, spec)
        ground_src = "the prior (top of the cells with R0 > 0.5)"
    else:
        ground = np.where(np.isfinite(ground), ground, ground_from_prior(data.prior, spec))
    agl = config.agl
    room = spec.z_top - float(np.nanmedian(ground)) - spec.cell
    top = max(spec.z_top - float(np.nanmin(ground)) - spec.cell, spec.cell)
    if agl is not None and not spec.cell <= agl <= top:
        # below one cell the plan hugs the ground (and obstacles); above the map it ignores the map
        raise ConfigError("agl", f"must be between {spec.cell:g} m (one cell) and {top:.0f} m "
                                 f"(the risk map's top over its lowest ground), got {agl:g}")
    if agl is None:
        agl = float(route.props.get("agl_m", 40.0))
        if agl > room:
            log(f"the route's agl {agl:g} m is above the risk map's top over the median ground; "
                f"preferring {room:.0f} m above ground (set agl to choose)")
            agl = max(room, spec.cell)
        _check("agl", agl)
    dem = config.dem
    if dem is None and route.props.get("dem") and Path(route.props["dem"]).exists():
        dem = str(route.props["dem"])
    return _Inputs(PlanContext(np.asarray(data.risk, float), spec, ground), data.prior, wps,
                   _start_point(start, spec, wps[0, 2]), geoid_offset, ground_src, agl, dem)


def _join(plans: list[LegPlan]) -> tuple[np.ndarray, list[int]]:
    """The legs' cells end to end (a shared join cell once) and the indices of the joins."""
    cells = [plans[0].cells]
    keep = []
    for p in plans[1:]:
        keep.append(sum(len(c) for c in cells) - 1)
        c = p.cells
        if tuple(c[0]) == tuple(cells[-1][-1]):
            c = c[1:]
        cells.append(c)
    return np.concatenate(cells), keep


def _describe(ev: ReplanEvent, t_first: float) -> str:
    where = ""
    if ev.changed and ev.diverge_xyz is not None:
        x, y, z = ev.diverge_xyz
        where = f", plan changed at ({x:.1f}, {y:.1f}, {z:.1f} m AMSL)"
    elif ev.cells is not None and ev.warm:
        where = ", plan unchanged"
    # times from the log's first snapshot (absolute stamps are Unix epochs: unreadable)
    return (f"replay t={ev.t - t_first:.2f} s leg {ev.leg}: {ev.latency_s * 1e3:.1f} ms "
            f"({'warm' if ev.warm else 'cold'}, {ev.sweeps} sweeps, {ev.updates} updates), cost "
            f"{ev.cost:.1f}{where}{'; ' + ev.note if ev.note else ''}")


def replay(path, legs: list[Leg], objective_for_leg, ground: np.ndarray, spec: GridSpec, *,
           alpha: float = 1.0, slip: float = 0.0, log: Callable[[str], None] = lambda m: None) -> list[dict]:
    """Replan on each snapshot of ``riskmap.mcap`` from the vehicle's position then, warm-started.

    Parameters
    ----------
    legs : list of Leg
        The legs on ``spec``; re-made on the snapshots' grid when it differs.
    ground : ndarray (ny, nx)
        Terrain (m AMSL) on ``spec``.

    Returns
    -------
    list of dict
        One entry per replanned snapshot (t, leg, latency_s, warm, sweeps, updates, changed,
        changed_at_xyz, cost, note), as stored in ``local.geojson``'s ``replans``.
    """
    rp = None
    out = []
    t_first = None
    for snap in iter_snapshots(path):
        t_first = snap.t if t_first is None else t_first
        if not np.all(np.isfinite(snap.position)):
            log(f"replay t={snap.t - t_first:.2f} s: no vehicle position yet, skipped")
            continue
        if rp is None:
            if snap.spec != spec:
                legs = make_legs(snap.spec, np.array([legs[0].start_xyz] + [leg.goal_xyz for leg in legs]))
            rp = Replanner(legs, objective_for_leg, ground if snap.spec == spec else
                           np.full(snap.spec.shape[1:], np.nan), alpha=alpha, slip=slip)
        ev = rp.step(snap.t, snap.risk.astype(float), snap.spec, snap.position)
        log(_describe(ev, t_first))
        out.append({"t": round(ev.t, 3), "leg": ev.leg, "latency_s": round(ev.latency_s, 5),
                    "warm": ev.warm, "sweeps": ev.sweeps, "updates": ev.updates, "changed": ev.changed,
                    "changed_at_xyz": None if ev.diverge_xyz is None else [round(float(v), 2) for v in
                                                                          ev.diverge_xyz],
                    "cost": None if not np.isfinite(ev.cost) else round(ev.cost, 3), "note": ev.note})
    if rp is None:
        log(f"replay: no usable snapshot in {path}")
    return out


def plan_local(riskmap_path, route_path, config: LocalPlanConfig | None = None, *, start=None,
               output=None, csv_path=None, qgc_plan=None, png=None, replay_path=None, gpkg=None,
               mission: MissionSettings | None = None,
               log: Callable[[str], None] | None = None) -> LocalPlanResult:
    """Plan the local path between the route's waypoints on the risk map, and write it.

    Parameters
    ----------
    riskmap_path : path
        ``riskmap.tif`` (with ``riskmap_prior.tif`` and ``riskmap_ground.tif`` beside it).
    route_path : path
        ``route.geojson`` (waypoints with x, y in the planning CRS and ``alt_amsl_m``).
    config : LocalPlanConfig, optional
        Settings (default: the defaults of :class:`LocalPlanConfig`).
    start : (x, y, z) or (lon, lat), optional
        Start instead of the first waypoint: map-frame metres (z m AMSL), or WGS 84 degrees
        (altitude of the first waypoint).
    output, csv_path, qgc_plan, png : path, optional
        ``local.geojson``, ``local.csv``, QGroundControl ``.plan`` and figure (PNG) to write.
    gpkg : path, optional
        ``local.gpkg``: the GeoJSON's layers as a GeoPackage (:func:`uavnav.io.localpath.write_local_gpkg`).
    replay_path : path, optional
        ``riskmap.mcap``: replan on every snapshot (see :func:`replay`).
    log : callable, optional
        Receives one line per note (transformed route, clipped legs, replans).

    Returns
    -------
    LocalPlanResult

    Raises
    ------
    ConfigError
        A bad setting or ``start``.
    InputError
        Unreadable inputs, a route outside the map, an output that is an input, no convergence.
    NoPathError
        A start or goal inside an obstacle, or no safe path for a leg.
    """
    config = LocalPlanConfig() if config is None else config
    log = log if log is not None else (lambda m: None)
    if start is not None and len(start) not in (2, 3):
        raise ConfigError("start", f"must be X,Y,Z (map frame, m) or LON,LAT (degrees), got {start!r}")
    outputs = OutputSet(inputs=[*riskmap_paths(riskmap_path), route_path, replay_path])
    for p in (output, csv_path, qgc_plan, png, gpkg):
        if p is not None:
            outputs.check_target(p)
    inp = _read_inputs(riskmap_path, route_path, config, start, log)
    ctx, spec = inp.ctx, inp.ctx.spec
    legs = make_legs(spec, inp.waypoints, inp.start_xyz)
    for leg in legs:
        for note in leg.notes:
            log(note)
    objective_for_leg = LegObjective(config, inp.agl)
    k_t = config.weights()["k_t"]

    t0 = time.perf_counter()
    plans = plan_legs(ctx, legs, objective_for_leg, alpha=config.discount, slip=config.slip,
                      keep_fields=bool(k_t))
    solve_time = sum(p.solve_time for p in plans)
    for p in plans:
        if not p.converged:
            raise InputError(f"leg {p.leg.index}: value iteration did not converge")
    cells, keep = _join(plans)
    pts = spec.index_to_world(cells)
    sm = SafetyMap(ctx.risk, spec, config.risk_threshold, ctx.ground)
    if k_t:
        # the leg-distance term differs per leg: shortcut each leg under its own costs
        ranges = [sm.with_costs(p.fields.node, p.fields.rate) for p in plans]
    else:
        # identical costs on every leg: the shortcut may smooth across the waypoints
        ranges, keep = None, []
        f0 = cost_fields(objective_for_leg(plans[0].leg), ctx)
        sm = sm.with_costs(f0.node, f0.rate)
    traj = smooth_path(pts, sm, min_turn_radius=config.min_turn_radius, cruise_speed=config.cruise_speed,
                       max_accel=config.max_accel, dt=config.dt, keep=keep, range_maps=ranges)
    plan_time = time.perf_counter() - t0

    # safety figures along the flown curve
    gk = spec.world_to_index(traj.geometry)
    inside = spec.contains_index(gk)
    gi = tuple(gk[inside].T)
    max_risk = float(ctx.risk[gi].max())
    clear = float(sm.clearance[gi].min()) - 0.5 * spec.cell
    discrete_len = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    column = (np.clip(gk[:, 1], 0, spec.ny - 1), np.clip(gk[:, 2], 0, spec.nx - 1))
    hag = traj.geometry[:, 2] - ctx.ground[column]

    terrain_clear = None
    if inp.dem is not None:
        margin = config.terrain_margin if config.terrain_margin is not None else spec.cell
        terrain_clear = measure_terrain_clearance(inp.dem, traj.geometry, spec.crs, margin)

    events = []
    if replay_path:
        events = replay(replay_path, legs, objective_for_leg, ctx.ground, spec, alpha=config.discount,
                        slip=config.slip, log=log)

    summary = {
        "length_m": round(traj.length, 2),
        "discrete_length_m": round(discrete_len, 2),
        "duration_s": round(traj.duration, 2),
        "max_risk_crossed": round(max_risk, 4),
        "min_clearance_m": round(clear, 2) if np.isfinite(clear) else None,
        "solve_time_s": round(solve_time, 4),
        "sweeps": int(sum(p.sweeps for p in plans)),
        "cell_updates": int(sum(p.updates for p in plans)),
        "stops": len(traj.stops),
        "legs_planned": [p.leg.index for p in plans],
        "cost": round(sum(p.cost for p in plans), 3),
        "terrain_clearance_m": None if terrain_clear is None else round(terrain_clear, 2),
        "terrain_clearance_measured_on": inp.dem,
    }
    w = config.weights()
    params = dict(risk_threshold=config.risk_threshold, agl_m=inp.agl, cost_form=config.cost_form,
                  **w, discount=config.discount, slip=config.slip, cruise_speed_mps=config.cruise_speed,
                  max_accel_mps2=config.max_accel, min_turn_radius_m=config.min_turn_radius, dt_s=config.dt,
                  ground=inp.ground_source)
    local = LocalPath(spec=spec, t=traj.t, xyz=traj.xyz, speed=traj.speed, vertices=traj.vertices,
                      stops=list(traj.stops), cells=cells, cells_xyz=pts, cells_risk=ctx.risk[tuple(cells.T)],
                      geoid_offset=inp.geoid_offset, summary=summary, parameters=params,
                      notes=[n for leg in legs for n in leg.notes], replans=events)
    result = LocalPlanResult(local=local, trajectory=traj, cells=cells, legs=legs, plans=plans, agl=inp.agl,
                             discrete_length=discrete_len,
                             max_risk=max_risk, min_clearance=clear,
                             height_above_ground=(float(np.nanmin(hag)), float(np.nanmax(hag))),
                             solve_time_s=solve_time, plan_time_s=plan_time)
    with outputs:
        if output:
            write_local_geojson(output, local)
        if csv_path:
            write_local_csv(csv_path, local)
        if gpkg:
            write_local_gpkg(gpkg, local)
        if qgc_plan:
            vlon, vlat = local.lonlat(traj.vertices)
            vk = np.clip(spec.world_to_index(traj.vertices), 0, np.array(spec.shape) - 1)
            vground = np.asarray(ctx.ground, float)[vk[:, 1], vk[:, 2]]
            path = MissionPath(lon=vlon, lat=vlat, alt_amsl=traj.vertices[:, 2], home_amsl=float(vground[0]),
                               terrain_amsl=vground)
            settings = mission or MissionSettings()
            if settings.cruise_speed != config.cruise_speed:  # the trajectory is timed at the config's
                settings = dataclasses.replace(settings, cruise_speed=config.cruise_speed)
            write_qgc_plan(qgc_plan, path, settings)
        if png:
            from uavnav.tactical.figure import plot_local

            plot_local(png, ctx.risk, spec, ctx.ground, config.risk_threshold, inp.waypoints, pts,
                       traj.geometry, inp.agl,
                       title=f"plan-local: {traj.length:.0f} m, max R crossed {max_risk:.2f}, "
                             f"min clearance {clear:.1f} m, {len(traj.stops)} stop-and-turn corners")
    return result
