"""The closed loop's planning side: the risk map as the planner sees it, and replanning.

:class:`PlannerView` keeps, incrementally, the risk map *inflated* by a safety margin: the
maximum of R over a cube of ``2 m + 1`` cells around each cell (a configuration-space
inflation, so a plan that stays at or below the threshold keeps ``m`` cells from every cell
above it); it is refreshed only inside the block each depth map could change (the camera
frustum's, :meth:`uavnav.riskmap.map.RiskMap.frustum_block`).

:class:`LoopPlanner` replans on it with the warm-started tactical planner
(:class:`uavnav.tactical.replan.Replanner`, docs/method.md §4) from the vehicle's estimated
position, and turns the cells into a flyable path with the trajectory smoothing of
:func:`uavnav.tactical.trajectory.smooth_path` (shortcut, fillets), run on the part of the
grid around the path (the distance transform of the whole grid would dominate a replan).
It replans when a cell of the path ahead rises above the threshold, or every
``replan_every`` seconds.

Frames: map x easting, y northing (m) in the risk map's CRS, z m AMSL.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from uavnav.grid import GridSpec
from uavnav.riskmap.map import RiskMap
from uavnav.riskmap.model import sigmoid
from uavnav.tactical.legs import make_legs
from uavnav.tactical.local_plan import LegObjective, LocalPlanConfig
from uavnav.tactical.replan import ReplanEvent, Replanner
from uavnav.tactical.trajectory import SafetyMap, smooth_path


def inflate(risk: np.ndarray, margin: int) -> np.ndarray:
    """Maximum of ``risk`` over a cube of ``2 margin + 1`` cells (the planner's safety margin)."""
    return maximum_filter(risk, size=2 * margin + 1, mode="nearest") if margin > 0 else risk.copy()


def smooth_geometry(points: np.ndarray, sm: SafetyMap, config: LocalPlanConfig) -> np.ndarray:
    """Cell centres (n, 3) -> the dense path (g, 3) of :func:`smooth_path` with the planner's settings."""
    return smooth_path(points, sm, min_turn_radius=config.min_turn_radius, cruise_speed=config.cruise_speed,
                       max_accel=config.max_accel, dt=config.dt).geometry


def sub_grid(spec: GridSpec, box: tuple[slice, slice, slice]) -> GridSpec:
    """The :class:`GridSpec` of the cells ``box`` (k, i, j slices) of ``spec``."""
    ks, is_, js = box
    c = spec.cell
    return GridSpec(
        spec.crs,
        spec.west + js.start * c,
        spec.north - is_.start * c,
        spec.z_bottom + ks.start * c,
        c,
        js.stop - js.start,
        is_.stop - is_.start,
        ks.stop - ks.start,
    )


def _grow(box, pad: int, shape) -> tuple[slice, slice, slice]:
    return tuple(slice(max(s.start - pad, 0), min(s.stop + pad, n)) for s, n in zip(box, shape, strict=True))


class PlannerView:
    """The posterior R and what the planner sees of it, refreshed inside the frustum's block.

    What the planner sees of a cell no depth map has observed yet:

    * at least ``unknown`` (the camera looks ahead and down, so what lies above the flight
      level or in the blind spot at the focus of expansion, where forward motion gives no
      parallax, stays at the low prior; 0.5, the uninformed prior, makes it prefer space
      seen free);
    * above an observed obstacle cell (R > ``threshold``, its bottom at least
      ``standoff`` above the ground) and below the next cell observed free, at least that
      cell's R: what stands on the ground goes on up until it is seen to end. A camera
      that cannot see above its field of view would otherwise offer the unseen upper part
      of a wall as a way over it.

    That, inflated by ``margin`` cells, is what the planner plans on.

    Parameters
    ----------
    riskmap : RiskMap
    margin : int
        Cells of the configuration-space inflation.
    unknown : float
        R assumed in unobserved cells.
    ground : (ny, nx) array, optional
        Terrain per column, m AMSL (None: no extrusion).
    threshold : float
        The planner's risk threshold.
    standoff : float
        m above the ground an observed cell's bottom must be to be extruded (terrain and
        what hugs it is not).
    """

    def __init__(
        self,
        riskmap: RiskMap,
        margin: int,
        unknown: float = 0.5,
        *,
        ground: np.ndarray | None = None,
        threshold: float = 0.7,
        standoff: float = 4.0,
    ):
        self.map = riskmap
        self.margin = int(margin)
        self.unknown = float(unknown)
        self.threshold = float(threshold)
        spec = riskmap.spec
        if ground is None:
            self._extrudable = None
        else:
            z_bottom = spec.z_bottom + spec.cell * np.arange(spec.nz)
            self._extrudable = z_bottom[:, None, None] >= np.asarray(ground, float)[None] + standoff
        self.risk = riskmap.probability().astype(np.float64)
        self.inflated = inflate(self._seen((slice(None),) * 3), self.margin)

    def _seen(self, box: tuple[slice, slice, slice]) -> np.ndarray:
        """What the planner sees (before the margin) in ``box``, whose k slice spans whole columns."""
        risk = self.risk[box]
        obs = self.map.observations[box] > 0
        out = np.where(obs, risk, np.maximum(risk, self.unknown))
        if self._extrudable is None:
            return out
        source = obs & (risk > self.threshold) & self._extrudable[box]
        carry = np.zeros(out.shape[1:])
        for k in range(out.shape[0]):  # bottom to top: an observed cell starts or ends a carry
            carry = np.where(obs[k], np.where(source[k], risk[k], 0.0), carry)
            out[k] = np.maximum(out[k], carry)
        return out

    def escape(self, *cells, threshold: float | None = None) -> np.ndarray:
        """The inflated map, opened around ``cells`` (k, i, j each) to leave or reach the margin.

        When an obstacle seen late puts the vehicle's own cell (or the leg's goal) inside the
        safety margin, the inflated map has no path out (in). Inside the cube of
        ``2 margin + 1`` cells around each of ``cells`` this returns what the planner sees
        without the margin, except that an unobserved cell touching (26-connected) an
        observed cell above the threshold is blocked — most often it is the occluded inside
        of the obstacle; the margin holds everywhere else. The cells themselves get their R.
        """
        out = self.inflated.copy()
        for cell in cells:
            self._open(out, np.asarray(cell, int), self.threshold if threshold is None else float(threshold))
        return out

    def _open(self, out: np.ndarray, c: np.ndarray, thr: float) -> None:
        shape = out.shape
        box = tuple(slice(max(int(v) - self.margin, 0), min(int(v) + self.margin + 1, n))
                    for v, n in zip(c, shape, strict=True))
        outer = _grow(box, 1, shape)
        columns = (slice(0, shape[0]), outer[1], outer[2])
        seen = self._seen(columns)[outer[0]]
        obs = self.map.observations[outer] > 0
        touching = maximum_filter(obs & (self.risk[outer] > thr), size=3, mode="constant")
        opened = np.where(~obs & touching, 1.0, seen)
        rel = tuple(slice(b.start - o.start, b.stop - o.start) for b, o in zip(box, outer, strict=True))
        out[box] = opened[rel]
        out[tuple(c)] = self.risk[tuple(c)]

    def refresh(self, block: tuple[slice, slice, slice] | None) -> None:
        """Recompute R and the inflation inside ``block`` (k, i, j slices) after an update.

        The extrusion runs up whole columns, so the block's columns are recomputed top to bottom.
        """
        if block is None:
            return
        shape = self.risk.shape
        self.risk[block] = sigmoid(self.map.logodds[block].astype(np.float64))
        cols = (slice(0, shape[0]), block[1], block[2])
        outer = _grow(cols, 2 * self.margin, shape)
        inner = _grow(cols, self.margin, shape)
        fil = inflate(self._seen(outer), self.margin)
        rel = tuple(slice(i.start - o.start, i.stop - o.start) for i, o in zip(inner, outer, strict=True))
        self.inflated[inner] = fil[rel]


@dataclass
class Plan:
    """One replan: the event of the tactical planner and the path the vehicle then follows.

    t : s; trigger : "start", "map" (a cell ahead crossed the threshold) or "timer";
    event : ReplanEvent; path : (n, 3) map frame dense path (None without a plan);
    latency_s : wall time of the replan and the smoothing, s.
    """

    t: float
    trigger: str
    event: ReplanEvent
    path: np.ndarray | None
    latency_s: float


class LoopPlanner:
    """Warm-started replanning of the current leg on the inflated map (module docstring).

    Parameters
    ----------
    view : PlannerView
    ground : (ny, nx) terrain per column, m AMSL
    waypoints : (N, 3) the strategic route, map frame
    start : (3,) the vehicle's start, map frame
    config : LocalPlanConfig
        The tactical planner's settings (threshold, weights, turn radius, speed).
    agl : float
        Preferred height above ground, m.
    replan_every : float
        s between replans when nothing on the path changes.
    """

    def __init__(
        self,
        view: PlannerView,
        ground: np.ndarray,
        waypoints: np.ndarray,
        start,
        config: LocalPlanConfig,
        agl: float,
        replan_every: float = 1.0,
    ):
        self.view = view
        self.spec = view.map.spec
        self.config = config
        self.ground = np.asarray(ground, float)
        self.legs = make_legs(self.spec, np.asarray(waypoints, float), start)
        self.objective = LegObjective(config, agl)
        self.replanner = Replanner(
            self.legs, self.objective, self.ground, alpha=config.discount, slip=config.slip
        )
        self.replan_every = float(replan_every)
        self.plans: list[Plan] = []
        self._path_cells: np.ndarray | None = None  # flat indices of the path's cells
        self._path_opened = np.zeros(0, bool)  # which of them were inside the margin when planned
        self._t_last: float | None = None

    @property
    def goal(self) -> np.ndarray:
        """The last leg's goal (3,), map frame."""
        return self.replanner.legs[-1].goal_xyz

    def trigger(self, t: float, position) -> str | None:
        """Why to replan now ("start", "map", "timer") or None."""
        if self._t_last is None:
            return "start"
        if self._path_cells is not None and len(self._path_cells):
            kij = np.array(np.unravel_index(self._path_cells, self.spec.shape)).T
            ahead = np.linalg.norm(self.spec.index_to_world(kij) - np.asarray(position), axis=1)
            near = np.argmin(ahead)
            ahead_cells = self._path_cells[near:]
            # cells planned through the opened margin (escape) count when R itself crosses
            opened = self._path_opened[near:]
            risk, inflated = self.view.risk.ravel(), self.view.inflated.ravel()
            seen = np.where(opened, risk[ahead_cells], inflated[ahead_cells])
            if np.any(seen > self.config.risk_threshold):
                return "map"
        if t - self._t_last >= self.replan_every:
            return "timer"
        return None

    def replan(self, t: float, position, trigger: str) -> Plan:
        """Replan from ``position`` (3,) map frame at time ``t`` s; returns the :class:`Plan`."""
        t0 = time.perf_counter()
        spec = self.spec
        risk = self.view.inflated
        ev = self.replanner.step(t, risk, spec, position)
        if ev.cells is None:
            # the vehicle's cell lies inside the margin (an obstacle seen late): leave it
            # without the margin around the vehicle, keeping it beyond
            goal = self.replanner.legs[self.replanner.current].goal_cell
            risk = self.view.escape(ev.start_cell, goal)
            ev = self.replanner.step(t, risk, spec, position)
            ev.note = "no path with the safety margin; R without it around the vehicle and the goal" + (
                f" ({ev.note})" if ev.note else ""
            )
        path = None
        if ev.cells is not None:
            path = self._smooth(ev.cells, position, risk)
            self._path_cells = np.ravel_multi_index(tuple(np.asarray(ev.cells).T), spec.shape)
            self._path_opened = self.view.inflated.ravel()[self._path_cells] > self.config.risk_threshold
        else:
            self._path_cells = None
        plan = Plan(t, trigger, ev, path, time.perf_counter() - t0)
        self.plans.append(plan)
        self._t_last = t
        return plan

    def _smooth(self, cells: np.ndarray, position, risk: np.ndarray) -> np.ndarray:
        """Shortcut and fillet the cells on the grid around them; the dense path (n, 3)."""
        spec, cfg = self.spec, self.config
        pad = 2 * self.view.margin + 4
        lo, hi = cells.min(axis=0), cells.max(axis=0) + 1
        box = _grow(tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True)), pad, spec.shape)
        sub = sub_grid(spec, box)
        sol = self.replanner.solution
        node = rate = None
        if sol is not None:
            node = sol.node.reshape(sol.padded_shape)[1:-1, 1:-1, 1:-1][box]
            rate = sol.rate.reshape(sol.padded_shape)[1:-1, 1:-1, 1:-1][box]
        sm = SafetyMap(
            risk[box], sub, cfg.risk_threshold, self.ground[box[1], box[2]], node, rate
        )
        pts = spec.index_to_world(cells)
        if len(pts) < 2:
            return np.vstack([np.asarray(position, float), pts])
        return smooth_geometry(pts, sm, cfg)
