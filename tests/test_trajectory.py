"""Specifications of the trajectory planner (uavnav.tactical.trajectory)."""

import numpy as np
import pytest

from uavnav.grid import GridSpec
from uavnav.tactical.objectives import PlanContext, cost_fields, tactical_objective
from uavnav.tactical.solver import solve
from uavnav.tactical.trajectory import SafetyMap, discrete_curvature, fillet, shortcut, smooth_path


def spec_for(shape, cell=4.0, z_bottom=100.0):
    nz, ny, nx = shape
    return GridSpec("EPSG:32610", 500000.0, 4130000.0, z_bottom, cell, nx, ny, nz)


def l_shaped_world():
    """A building block with the start west of it and the goal north of it: the path turns."""
    shape = (6, 40, 40)
    spec = spec_for(shape)
    risk = np.full(shape, 0.1)
    risk[:, 12:40, 0:28] = 0.95  # a block filling the south-west; the way round is north-east
    return spec, risk, (2, 6, 3), (2, 36, 34)


def plan(spec, risk, start, goal, slip=0.0):
    ctx = PlanContext(risk, spec, np.full(spec.shape[1:], np.nan))
    f = cost_fields(tactical_objective(k_h=0.0), ctx)
    cells = solve(f, spec.cell, goal, slip=slip).path_from(start)
    return spec.index_to_world(cells)


@pytest.mark.parametrize("radius", [6.0, 12.0])
def test_smoothed_trajectory_respects_curvature_bound_and_threshold(radius):
    spec, risk, start, goal = l_shaped_world()
    pts = plan(spec, risk, start, goal)
    sm = SafetyMap(risk, spec, 0.8, np.full(spec.shape[1:], np.nan))
    traj = smooth_path(pts, sm, min_turn_radius=radius, cruise_speed=6.0, max_accel=2.0, dt=0.2)
    kappa = discrete_curvature(traj.geometry)
    corner = np.zeros(len(kappa), bool)
    for v in traj.vertices[traj.stops]:
        # a corner kept because its arc would enter the block: the vehicle stops there
        at = np.flatnonzero(np.linalg.norm(traj.geometry - v, axis=1) < 1e-9)
        assert at.size == 1
        corner[max(at[0] - 2, 0): at[0] + 1] = True
        assert traj.speed[np.argmin(np.linalg.norm(traj.xyz - v, axis=1))] < 0.5
    if radius <= 6.0:
        assert traj.stops == []  # the world leaves room for these fillets
    else:
        assert traj.stops  # a 12 m radius cannot round the block's corner 2 m from its face
    assert kappa[~corner].max() <= (1.0 + 1e-6) / radius
    if radius <= 6.0:
        assert kappa.max() >= 0.9 / radius  # the path does turn, at the bound
    for p in (traj.geometry, traj.xyz):
        kij = spec.world_to_index(p)
        assert spec.contains_index(kij).all()
        assert (risk[tuple(kij.T)] <= 0.8).all()
    assert np.allclose(traj.geometry[0], pts[0]) and np.allclose(traj.geometry[-1], pts[-1])
    # fewer vertices than cells, never longer than the cell path
    assert len(traj.vertices) < len(pts)
    assert traj.length <= np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)) + 1e-9


def test_timing_respects_cruise_speed_and_acceleration():
    spec, risk, start, goal = l_shaped_world()
    pts = plan(spec, risk, start, goal)
    sm = SafetyMap(risk, spec, 0.8, np.full(spec.shape[1:], np.nan))
    traj = smooth_path(pts, sm, min_turn_radius=8.0, cruise_speed=5.0, max_accel=1.5, dt=0.1)
    assert traj.speed[0] == 0 and traj.speed[-1] == pytest.approx(0, abs=1e-9)
    assert traj.speed.max() <= 5.0 + 1e-9 and traj.speed.max() > 4.9
    assert np.all(np.diff(traj.t) > 0)
    dv = np.abs(np.diff(traj.speed)) / np.diff(traj.t)
    assert dv.max() <= 1.5 * 1.05
    # the distance covered by the samples is the length of the curve
    step = np.linalg.norm(np.diff(traj.xyz, axis=0), axis=1).sum()
    assert step == pytest.approx(traj.length, rel=0.01)


def test_shortcut_straightens_a_staircase_in_free_space():
    spec = spec_for((8, 30, 30))
    risk = np.full(spec.shape, 0.1)
    cells = np.array([(2 + (n > 10), n, n // 2) for n in range(25)])
    pts = spec.index_to_world(cells)
    sm = SafetyMap(risk, spec, 0.8, np.full(spec.shape[1:], np.nan))
    assert shortcut(pts, sm).tolist() == [0, 24]


def test_shortcut_keeps_the_clearance_a_slip_policy_chose():
    shape = (7, 9, 40)
    spec = spec_for(shape, cell=2.0)
    risk = np.full(shape, 0.1)
    risk[:, 5:, 5:35] = 0.95
    sm = SafetyMap(risk, spec, 0.8, np.full(shape[1:], np.nan))
    pts = plan(spec, risk, (3, 4, 1), (3, 4, 38), slip=0.2)
    c_path = sm.clearance[tuple(spec.world_to_index(pts).T)].min()
    traj = smooth_path(pts, sm, min_turn_radius=4.0)
    c_traj = sm.clearance[tuple(spec.world_to_index(traj.geometry[1:-1]).T)].min()
    assert c_path >= 4.0  # two cells of margin from the slip-aware policy
    assert c_traj >= c_path - 1e-9


def test_corners_that_cannot_be_rounded_become_stops():
    spec = spec_for((4, 40, 40))
    risk = np.full(spec.shape, 0.1)
    sm = SafetyMap(risk, spec, 0.8, np.full(spec.shape[1:], np.nan))
    base = spec.index_to_world((1, 20, 5))
    V = base + np.array([[0, 0, 0], [8.0, 0, 0], [8.0, 8.0, 0], [16.0, 8.0, 0], [16.0, 60.0, 0]])
    geom, curv, stops = fillet(V, 20.0, sm)  # 90-degree corners need 20 m of segment each
    assert stops  # short segments: some corners are stop-and-turn
    assert curv.max() <= 1 / 20.0
    geom2, curv2, stops2 = fillet(V, 3.0, sm)
    assert stops2 == [] and discrete_curvature(geom2).max() <= (1 + 1e-6) / 3.0


def test_traverse_gives_exact_lengths_per_cell():
    from uavnav.tactical.trajectory import traverse

    spec = spec_for((10, 10, 10), cell=2.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        p0 = spec.index_to_world(rng.uniform(0, 9, 3) - 0.5)
        p1 = spec.index_to_world(rng.uniform(0, 9, 3) - 0.5)
        kij, length = traverse(spec, p0, p1)
        assert length.sum() == pytest.approx(np.linalg.norm(p1 - p0), rel=1e-12)
        assert np.all(np.abs(np.diff(kij, axis=0)).sum(axis=1) == 1)  # face-adjacent, in order
        # dense sampling agrees on the length inside each cell
        t = (np.arange(40000) + 0.5) / 40000
        pts = p0 + t[:, None] * (p1 - p0)
        cells, counts = np.unique(spec.world_to_index(pts), axis=0, return_counts=True)
        dense = dict(zip(map(tuple, cells), counts * np.linalg.norm(p1 - p0) / len(t), strict=True))
        for c, ln in zip(map(tuple, kij), length, strict=True):
            assert dense[c] == pytest.approx(ln, abs=2e-3)
