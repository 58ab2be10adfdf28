"""Replanning on each new risk map (paper §4.3, docs/method.md §4): warm-started DP from the
vehicle's position, reporting where the plan changed."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from uavnav.errors import InputError, NoPathError
from uavnav.grid import GridSpec
from uavnav.tactical.legs import Leg, point_to_cell
from uavnav.tactical.objectives import PlanContext, cost_fields, ground_from_prior
from uavnav.tactical.solver import Solution, solve


@dataclass
class ReplanEvent:
    """Result of replanning on one risk-map snapshot.

    Attributes
    ----------
    t : float
        Snapshot time, s.
    leg : int
        Index of the leg replanned.
    start_cell : (k, i, j)
        The vehicle's cell.
    latency_s : float
        Wall time of the replan, s.
    sweeps, updates : int
        Solver figures.
    warm : bool
        Whether the previous cost-to-go was repaired (else solved from scratch).
    changed : bool
        Whether the path from the vehicle differs from the previous plan's.
    diverge_cell, diverge_xyz : (k, i, j), ndarray (3,) or None
        Where it starts to differ (cell, and its centre in the map frame, m).
    cost : float
        Cost-to-go from the vehicle (+inf: no path).
    cells : ndarray (n, 3) int or None
        The new path's cells.
    note : str
        Why no path was found, if so.
    """

    t: float
    leg: int
    start_cell: tuple[int, int, int]
    latency_s: float
    sweeps: int
    updates: int
    warm: bool
    changed: bool
    diverge_cell: tuple[int, int, int] | None
    diverge_xyz: np.ndarray | None
    cost: float
    cells: np.ndarray | None
    note: str = ""


class Replanner:
    """Replan from the vehicle's position on each new map, warm-started from the last cost-to-go.

    Parameters
    ----------
    legs : list of Leg
        From :func:`make_legs` on the snapshots' grid.
    objective_for_leg : callable
        ``leg -> Objective`` (e.g. a WeightedSum).
    ground : (ny, nx) array
        Terrain per column (m AMSL) for the altitude term.
    alpha, slip, tol
        As for :func:`solve`.
    """

    def __init__(self, legs: list[Leg], objective_for_leg, ground: np.ndarray, *, alpha: float = 1.0,
                 slip: float = 0.0, tol: float | None = None):
        self.legs = [leg for leg in legs if leg.start_cell[0] >= 0]
        if not self.legs:
            raise InputError("no leg of the route lies inside the risk map")
        self.objective_for_leg = objective_for_leg
        self.ground = ground
        self.alpha, self.slip, self.tol = alpha, slip, tol
        self.current = 0
        self._objectives: dict[int, object] = {}
        self.solution: Solution | None = None
        self.spec: GridSpec | None = None

    def _leg_for(self, spec: GridSpec, position) -> int:
        """Advance to the leg whose goal the vehicle has not reached (projection on the leg)."""
        while self.current < len(self.legs) - 1:
            leg = self.legs[self.current]
            d = leg.goal_xyz - leg.start_xyz
            dd = float(d @ d)
            t = 1.0 if dd == 0 else float((np.asarray(position) - leg.start_xyz) @ d / dd)
            if t < 1.0 and np.linalg.norm(np.asarray(position) - leg.goal_xyz) > spec.cell:
                break
            self.current += 1
            self.solution = None
        return self.current

    def step(self, t: float, risk: np.ndarray, spec: GridSpec, position) -> ReplanEvent:
        """Replan on snapshot (t s, risk (nz, ny, nx), spec, vehicle position (3,) map frame)."""
        t0 = time.perf_counter()
        if self.spec is not None and spec != self.spec:
            self.solution = None
        self.spec = spec
        li = self._leg_for(spec, position)
        leg = self.legs[li]
        ground = self.ground if self.ground.shape == spec.shape[1:] else ground_from_prior(risk, spec)
        ctx = PlanContext(risk=risk, spec=spec, ground=ground)
        if li not in self._objectives:  # one objective per leg: its terms keep what does not change
            self._objectives[li] = self.objective_for_leg(leg)
        fields = cost_fields(self._objectives[li], ctx)
        start = point_to_cell(spec, position)
        prev = self.solution
        old_cells = None
        if prev is not None:
            try:
                old_cells = prev.path_from(start)
            except NoPathError:
                old_cells = None
        warm = prev is not None
        try:
            # the previous solution is ours alone: repair it in place
            sol = solve(fields, spec.cell, leg.goal_cell, alpha=self.alpha, slip=self.slip, tol=self.tol,
                        warm=prev, inplace=True)
        except NoPathError as exc:
            return ReplanEvent(t, leg.index, start, time.perf_counter() - t0, 0, 0, warm, False, None, None,
                               np.inf, None, note=str(exc))
        self.solution = sol
        try:
            cells = sol.path_from(start)
        except NoPathError as exc:
            return ReplanEvent(t, leg.index, start, time.perf_counter() - t0, sol.sweeps, sol.updates, warm,
                               False, None, None, np.inf, None, note=str(exc))
        changed, where = False, None
        if old_cells is not None:
            n = min(len(old_cells), len(cells))
            diff = np.flatnonzero(np.any(old_cells[:n] != cells[:n], axis=1))
            if diff.size or len(old_cells) != len(cells):
                changed = True
                idx = int(diff[0]) - 1 if diff.size else n - 1
                where = tuple(int(v) for v in cells[max(idx, 0)])
        latency = time.perf_counter() - t0
        return ReplanEvent(t, leg.index, start, latency, sol.sweeps, sol.updates, warm, changed, where,
                           None if where is None else spec.index_to_world(where),
                           float(sol.cost_to_go()[start]), cells)
