"""Planning legs: the strategic route cut into legs on the risk map, and their solution.

A leg joins two consecutive waypoints of the route (map frame: x easting, y northing in the
risk map's CRS, z metres AMSL), clipped to the risk map's footprint and altitudes; each leg
is solved by the DP of :mod:`uavnav.tactical.solver` towards its goal cell
(docs/method.md §4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import InputError, NoPathError
from uavnav.grid import GridSpec
from uavnav.tactical.objectives import PlanContext, cost_fields
from uavnav.tactical.solver import CostFields, Solution, solve


@dataclass
class Leg:
    """One planning leg between two points of the route, clipped to the risk map.

    Attributes
    ----------
    index : int
        Leg n joins waypoints n and n + 1 of the route.
    start_xyz, goal_xyz : ndarray (3,)
        Its (clipped) ends, map frame (x easting, y northing in m, z m AMSL).
    start_cell, goal_cell : (k, i, j)
        Their cells; ``(-1, -1, -1)`` when the leg lies outside the map (not planned).
    notes : list of str
        What was clipped or clamped, in words.
    """

    index: int
    start_xyz: np.ndarray
    goal_xyz: np.ndarray
    start_cell: tuple[int, int, int]
    goal_cell: tuple[int, int, int]
    notes: list[str] = field(default_factory=list)


def _clip_segment_2d(p0, p1, xmin, xmax, ymin, ymax):
    """Liang-Barsky: parameters (t0, t1) of the part of p0->p1 inside the box, or None."""
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for pv, qv in ((-d[0], p0[0] - xmin), (d[0], xmax - p0[0]), (-d[1], p0[1] - ymin), (d[1], ymax - p0[1])):
        if pv == 0:
            if qv < 0:
                return None
            continue
        r = qv / pv
        if pv < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return t0, t1


def point_to_cell(spec: GridSpec, xyz) -> tuple[int, int, int]:
    """Cell (k, i, j) containing map point ``xyz``, clamped into the grid."""
    kij = spec.world_to_index(np.asarray(xyz, float))
    kij = np.clip(kij, 0, np.array(spec.shape) - 1)
    return tuple(int(v) for v in kij)


def make_legs(spec: GridSpec, waypoints_xyz: np.ndarray, start_xyz=None) -> list[Leg]:
    """Legs between consecutive waypoints (map frame, metres), each clipped to the grid.

    The horizontal part is clipped to the map's footprint (shrunk by half a cell, so clipped
    ends are cell centres inside); altitudes outside the grid's vertical extent are clamped.
    Every clip is recorded in ``Leg.notes``.

    Raises
    ------
    InputError
        If no leg of the route crosses the risk map.
    """
    wp = np.asarray(waypoints_xyz, float).copy()
    if start_xyz is not None:
        wp[0] = np.asarray(start_xyz, float)
    h = 0.5 * spec.cell
    xmin, xmax, ymin, ymax = spec.west + h, spec.east - h, spec.south + h, spec.north - h
    zmin, zmax = spec.z_bottom + h, spec.z_top - h
    legs: list[Leg] = []
    for n in range(len(wp) - 1):
        a, b = wp[n], wp[n + 1]
        notes = []
        tt = _clip_segment_2d(a[:2], b[:2], xmin, xmax, ymin, ymax)
        if tt is None:
            notes.append(f"leg {n} (waypoint {n} -> {n + 1}) lies outside the risk map: skipped")
            legs.append(Leg(n, a, b, (-1, -1, -1), (-1, -1, -1), notes))
            continue
        sa = a + tt[0] * (b - a)
        sb = a + tt[1] * (b - a)
        if tt[0] > 0:
            notes.append(f"leg {n}: start clipped to the map edge, {tt[0] * np.linalg.norm(b - a):.0f} m "
                         f"after waypoint {n}")
        if tt[1] < 1:
            notes.append(f"leg {n}: end clipped to the map edge, {(1 - tt[1]) * np.linalg.norm(b - a):.0f} m "
                         f"before waypoint {n + 1}")
        for name, p in (("start", sa), ("end", sb)):
            if not zmin <= p[2] <= zmax:
                z = float(np.clip(p[2], zmin, zmax))
                notes.append(f"leg {n}: {name} altitude {p[2]:.1f} m AMSL outside the map's "
                             f"[{spec.z_bottom:.1f}, {spec.z_top:.1f}] m: clamped to {z:.1f} m")
                p[2] = z
        legs.append(Leg(n, sa, sb, point_to_cell(spec, sa), point_to_cell(spec, sb), notes))
    if not any(leg.start_cell[0] >= 0 for leg in legs):
        raise InputError(
            f"the route lies outside the risk map (x {spec.west:.0f}..{spec.east:.0f}, "
            f"y {spec.south:.0f}..{spec.north:.0f} in {spec.crs})")
    return legs


@dataclass
class LegPlan:
    """One solved leg: its cells, optimal cost and solver figures (the big arrays only on request).

    Attributes
    ----------
    cells : ndarray (n, 3) int
        Cells (k, i, j) from the leg's start to its goal.
    cost : float
        Optimal cost-to-go of the start cell (cost units, metres of flight).
    sweeps, updates, solve_time, converged
        Solver figures (``solve_time`` in s).
    solution, fields
        The leg's :class:`Solution` and :class:`CostFields` when kept, else None.
    """

    leg: Leg
    cells: np.ndarray
    cost: float
    sweeps: int
    updates: int
    solve_time: float
    converged: bool
    solution: Solution | None = None
    fields: CostFields | None = None


def plan_legs(ctx: PlanContext, legs: list[Leg], objective_for_leg, *, alpha: float = 1.0,
              slip: float = 0.0, tol: float | None = None, keep_solutions: bool = False,
              keep_fields: bool = False) -> list[LegPlan]:
    """Solve every leg inside the map; ``objective_for_leg(leg) -> Objective`` (e.g. a WeightedSum).

    ``keep_solutions`` / ``keep_fields`` keep each leg's cost-to-go field and cost fields
    (several arrays of the grid's size per leg) in the returned plans.

    Raises
    ------
    NoPathError
        Goal or start inside an obstacle, or no safe path for a leg.
    """
    plans = []
    for leg in legs:
        if leg.start_cell[0] < 0:
            continue
        fields = cost_fields(objective_for_leg(leg), ctx)
        for name, c in (("goal", leg.goal_cell), ("start", leg.start_cell)):
            if not np.isfinite(fields.node[c]):
                x, y, z = leg.goal_xyz if name == "goal" else leg.start_xyz
                raise NoPathError(
                    f"leg {leg.index}: {name} ({x:.1f}, {y:.1f}, {z:.1f} m AMSL) lies inside an obstacle "
                    f"(risk {ctx.risk[c]:.2f} above the threshold)")
        sol = solve(fields, ctx.spec.cell, leg.goal_cell, alpha=alpha, slip=slip, tol=tol)
        try:
            cells = sol.path_from(leg.start_cell)
        except NoPathError as exc:
            raise NoPathError(f"leg {leg.index}: {exc}") from None
        plans.append(LegPlan(leg, cells, float(sol.cost_to_go()[leg.start_cell]), sol.sweeps, sol.updates,
                             sol.solve_time, sol.converged, sol if keep_solutions else None,
                             fields if keep_fields else None))
        del sol
    return plans
