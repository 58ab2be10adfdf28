"""Specifications of the tactical planner (uavnav.tactical): DP against independent solvers."""

import itertools

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from uavnav.errors import InputError, NoPathError
from uavnav.grid import GridSpec
from uavnav.objectives import WeightedSum
from uavnav.tactical.legs import make_legs
from uavnav.tactical.objectives import (
    LegDistanceObjective,
    LengthObjective,
    PlanContext,
    RiskObjective,
    cost_fields,
    tactical_objective,
)
from uavnav.tactical.replan import Replanner
from uavnav.tactical.solver import CostFields, bellman_residual, path_cost, solve

MOVES = np.array([m for m in itertools.product((-1, 0, 1), repeat=3) if m != (0, 0, 0)])


def spec_for(shape, cell=5.0, z_bottom=100.0):
    nz, ny, nx = shape
    return GridSpec("EPSG:32610", 500000.0, 4130000.0, z_bottom, cell, nx, ny, nz)


def random_fields(shape, rng, frac=0.2):
    node = rng.uniform(0.0, 2.0, shape)
    node[rng.uniform(size=shape) < frac] = np.inf
    rate = rng.uniform(0.5, 2.0, shape)
    return CostFields(node, rate)


def dijkstra_cost_to_go(fields, cell, goal):
    """Independent reference: the explicit 26-connected digraph solved by scipy's Dijkstra."""
    node, rate = fields.node, fields.rate
    shape = node.shape
    idx = np.arange(node.size).reshape(shape)
    rows, cols, w = [], [], []
    for m in MOVES:
        a = tuple(slice(max(0, -d), n - max(0, d)) for d, n in zip(m, shape, strict=True))
        b = tuple(slice(max(0, d), n - max(0, -d)) for d, n in zip(m, shape, strict=True))
        ia, ib = idx[a].ravel(), idx[b].ravel()
        c = node.ravel()[ib] + cell * np.linalg.norm(m) * 0.5 * (rate.ravel()[ia] + rate.ravel()[ib])
        ok = np.isfinite(c) & np.isfinite(node.ravel()[ia])
        rows.append(ia[ok])
        cols.append(ib[ok])
        w.append(c[ok])
    W = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(node.size, node.size)).tocsr()
    # distances from the goal on the reversed graph = cost-to-go to the goal
    return dijkstra(W.T, indices=idx[goal]).reshape(shape)


def numpy_value_iteration(fields, cell, goal, alpha, slip, crash, iters=20000, tol=1e-13):
    """Independent brute-force twin: Jacobi value iteration in plain numpy."""
    node, rate = fields.node, fields.rate
    shape = node.shape
    P = tuple(n + 2 for n in shape)
    nodep = np.full(P, np.inf)
    nodep[1:-1, 1:-1, 1:-1] = node
    ratep = np.zeros(P)
    ratep[1:-1, 1:-1, 1:-1] = rate
    free = np.isfinite(node)
    J = np.zeros(shape)
    nbr = [[v for v in range(26) if v != m and np.max(np.abs(MOVES[v] - MOVES[m])) <= 1] for m in range(26)]

    def shifted(a, m):
        return a[tuple(slice(1 + d, 1 + d + n) for d, n in zip(m, shape, strict=True))]

    for _ in range(iters):
        Jp = np.zeros(P)
        Jp[1:-1, 1:-1, 1:-1] = np.where(free, J, 0.0)
        out = []
        for m in MOVES:
            nt = shifted(nodep, m)
            c = nt + cell * np.linalg.norm(m) * 0.5 * (rate + shifted(ratep, m)) + alpha * shifted(Jp, m)
            out.append(np.where(np.isfinite(nt), c, crash))
        out = np.array(out)
        Q = np.empty_like(out)
        for m in range(26):
            q = out[m] if slip == 0 else (1 - slip) * out[m] + slip * out[nbr[m]].mean(axis=0)
            Q[m] = np.where(np.isfinite(shifted(nodep, MOVES[m])), q, np.inf)
        new = Q.min(axis=0)
        new[goal] = 0.0
        new[~free] = np.inf
        d = np.max(np.abs(np.where(free, new, 0.0) - np.where(free, J, 0.0)), initial=0.0)
        J = new
        if d < tol:
            break
    return J


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dp_equals_dijkstra(seed):
    rng = np.random.default_rng(seed)
    shape = (5, 9, 11)
    f = random_fields(shape, rng)
    goal = (2, 4, 5)
    f.node[goal] = 0.4
    sol = solve(f, 3.0, goal)
    ref = dijkstra_cost_to_go(f, 3.0, goal)
    J = sol.cost_to_go()
    assert sol.converged
    assert np.array_equal(np.isfinite(J), np.isfinite(ref))
    fin = np.isfinite(ref) & (ref > 0)
    assert np.max(np.abs(J[fin] - ref[fin]) / ref[fin]) < 1e-9
    # the path read off the greedy policy has exactly the optimal cost
    start = tuple(np.argwhere(fin)[-1])
    cells = sol.path_from(start)
    assert tuple(cells[-1]) == goal
    assert path_cost(f, 3.0, cells) == pytest.approx(J[start], rel=1e-12)


@pytest.mark.parametrize("method", ["dial", "dial, default buckets", "sweeps", "sweeps then dial",
                                    "wide buckets"])
def test_every_deterministic_method_equals_dijkstra(method, monkeypatch):
    """Dial's bucket Dijkstra (one-move buckets: label setting), wider buckets (label correcting),
    the fast sweeps and the hand-over between them all reach scipy's Dijkstra field, and the
    warm start of each equals a cold solve after a change."""
    import uavnav.tactical.solver as solver

    rough, budget, buckets, moves = {
        "dial": (0.0, 32, 4096, 1), "dial, default buckets": (0.0, 32, 4096, 64),
        "sweeps": (np.inf, 10**6, 4096, 64), "sweeps then dial": (np.inf, 1, 4096, 64),
        "wide buckets": (0.0, 32, 2, 64)}[method]
    monkeypatch.setattr(solver, "_ROUGH_SWEEPS", rough)
    monkeypatch.setattr(solver, "_SWEEP_BUDGET", budget)
    monkeypatch.setattr(solver, "_MAX_BUCKETS", buckets)
    monkeypatch.setattr(solver, "_BUCKET_MOVES", moves)
    rng = np.random.default_rng(11)
    shape = (6, 12, 13)
    f = random_fields(shape, rng)
    f.rate *= rng.choice([1.0, 30.0], size=shape)  # a wide range of move costs
    goal = (3, 5, 6)
    f.node[goal] = 0.3
    sol = solve(f, 2.0, goal)
    ref = dijkstra_cost_to_go(f, 2.0, goal)
    fin = np.isfinite(ref) & (ref > 0)
    assert np.array_equal(np.isfinite(sol.cost_to_go()), np.isfinite(ref))
    assert np.max(np.abs(sol.cost_to_go()[fin] - ref[fin]) / ref[fin]) < 1e-12
    assert sol.converged and bellman_residual(sol) < 1e-9 * np.max(ref[fin])
    start = tuple(np.argwhere(fin)[0])
    assert path_cost(f, 2.0, sol.path_from(start)) == pytest.approx(ref[start], rel=1e-12)
    f2 = CostFields(f.node.copy(), f.rate.copy())
    box = np.s_[1:4, 3:8, 2:9]
    f2.node[box] = np.where(rng.uniform(size=f2.node[box].shape) < 0.5, np.inf, 0.1)
    f2.rate[box] *= rng.uniform(0.3, 3.0, size=f2.rate[box].shape)
    f2.node[goal] = 0.3
    ref2 = dijkstra_cost_to_go(f2, 2.0, goal)
    warm = solve(f2, 2.0, goal, warm=sol, inplace=True, changed_box=box)
    fin2 = np.isfinite(ref2) & (ref2 > 0)
    assert np.array_equal(np.isfinite(warm.cost_to_go()), np.isfinite(ref2))
    assert np.max(np.abs(warm.cost_to_go()[fin2] - ref2[fin2]) / ref2[fin2]) < 1e-12


def test_dial_on_a_grid_larger_than_its_first_entry_pool():
    """~100k queue entries: the bucket queue's entry pool is compacted and grown mid-solve."""
    rng = np.random.default_rng(12)
    shape = (24, 60, 60)
    f = random_fields(shape, rng, frac=0.1)
    goal = (12, 30, 30)
    f.node[goal] = 0.0
    sol = solve(f, 1.0, goal)
    assert sol.stats["method"] == "dial" and sol.updates > 1 << 16
    ref = dijkstra_cost_to_go(f, 1.0, goal)
    fin = np.isfinite(ref) & (ref > 0)
    assert np.array_equal(np.isfinite(sol.cost_to_go()), np.isfinite(ref))
    assert np.max(np.abs(sol.cost_to_go()[fin] - ref[fin]) / ref[fin]) < 1e-12


def test_bellman_residual_below_tolerance():
    rng = np.random.default_rng(3)
    f = random_fields((4, 8, 8), rng)
    goal = (1, 1, 1)
    f.node[goal] = 0.1
    det = solve(f, 2.0, goal)
    assert bellman_residual(det) == pytest.approx(0.0, abs=1e-9)
    for alpha, slip in ((0.9, 0.0), (1.0, 0.2), (0.95, 0.1)):
        sol = solve(f, 2.0, goal, alpha=alpha, slip=slip, tol=1e-7)
        assert sol.converged
        # documented guarantee: residual <= alpha * tol
        assert bellman_residual(sol) <= alpha * 1e-7 + 1e-12
        # and the field is not the trivial one
        assert np.isfinite(sol.cost_to_go()[np.isfinite(f.node)]).all()


@pytest.mark.parametrize("alpha,slip", [(0.9, 0.0), (1.0, 0.15), (0.9, 0.3)])
def test_discount_and_slip_match_numpy_twin(alpha, slip):
    rng = np.random.default_rng(4)
    f = random_fields((3, 6, 7), rng, frac=0.15)
    goal = (1, 2, 3)
    f.node[goal] = 0.2
    sol = solve(f, 1.5, goal, alpha=alpha, slip=slip, tol=1e-11)
    ref = numpy_value_iteration(f, 1.5, goal, alpha, slip, sol.crash_cost)
    J = sol.cost_to_go()
    fin = np.isfinite(ref)
    assert np.array_equal(fin, np.isfinite(J))
    assert np.max(np.abs(J[fin] - ref[fin])) < 1e-7 * max(1.0, np.max(ref[fin]))


def _corridor_problem():
    # a horizontal slab of obstacles running beside the straight start-goal line
    shape = (7, 9, 40)
    risk = np.full(shape, 0.1)
    risk[:, 5:, 5:35] = 0.95  # wall south of row 4, the straight line runs along row 4
    spec = spec_for(shape, cell=2.0)
    ctx = PlanContext(risk, spec, np.full(shape[1:], 0.0))
    obj = tactical_objective(threshold=0.8, k_r=1.0, k_l=1.0, k_h=0.0)
    return ctx, cost_fields(obj, ctx), (3, 4, 1), (3, 4, 38)


def min_clearance(cells, blocked):
    d = distance_transform_edt(~blocked)
    return float(d[tuple(np.asarray(cells).T)].min())


def test_slip_keeps_a_larger_distance_from_obstacles():
    ctx, f, start, goal = _corridor_problem()
    blocked = ~np.isfinite(f.node)
    det = solve(f, 2.0, goal).path_from(start)
    slip = solve(f, 2.0, goal, slip=0.2).path_from(start)
    c_det, c_slip = min_clearance(det, blocked), min_clearance(slip, blocked)
    assert c_det == 1.0  # the shortest path hugs the wall
    assert c_slip >= 2.0 > c_det
    assert not blocked[tuple(slip.T)].any()


def test_cells_above_threshold_never_entered():
    rng = np.random.default_rng(5)
    shape = (6, 20, 20)
    risk = rng.uniform(0.0, 1.0, shape)
    risk[:, :, 10] = 0.99  # a wall with one gap
    risk[3, 10, 10] = 0.3
    spec = spec_for(shape)
    ctx = PlanContext(risk, spec, np.zeros(shape[1:]))
    for thr in (0.8, 0.6):
        f = cost_fields(tactical_objective(threshold=thr, k_h=0.0), ctx)
        start, goal = (3, 2, 2), (3, 17, 17)
        risk[start] = risk[goal] = 0.1
        f = cost_fields(tactical_objective(threshold=thr, k_h=0.0), ctx)
        cells = solve(f, spec.cell, goal).path_from(start)
        assert (risk[tuple(cells.T)] <= thr).all()
        assert [3, 10, 10] in cells.tolist()  # the only way through the wall
        steps = np.abs(np.diff(cells, axis=0))
        assert steps.max() == 1 and (steps.sum(axis=1) > 0).all()  # 26-neighbour moves


@pytest.mark.parametrize("per", ["metre", "cell"])
def test_altitude_term_holds_preferred_height_over_flat_ground(per):
    shape = (20, 5, 60)
    spec = spec_for(shape, cell=5.0, z_bottom=100.0)
    ground = np.full(shape[1:], 100.0)  # flat terrain at 100 m AMSL
    risk = np.full(shape, 0.1)
    ctx = PlanContext(risk, spec, ground)
    start, goal = (13, 2, 1), (13, 2, 58)  # 67.5 m above ground; preferred 32.5 m
    f = cost_fields(tactical_objective(agl=32.5, k_h=0.5, per=per), ctx)
    cells = solve(f, spec.cell, goal).path_from(start)
    hag = spec.z_centers()[cells[:, 0]] - 100.0
    mid = hag[len(hag) // 4: 3 * len(hag) // 4]
    assert np.all(np.abs(mid - 32.5) <= 0.5 * spec.cell)
    flat = cost_fields(tactical_objective(agl=32.5, k_h=0.0, per=per), ctx)
    cells0 = solve(flat, spec.cell, goal).path_from(start)
    assert np.all(cells0[:, 0] == 13)  # without the term the path stays at the start altitude


def test_warm_start_equals_cold_after_random_changes():
    rng = np.random.default_rng(6)
    shape = (6, 14, 15)
    spec = spec_for(shape)
    risk = rng.uniform(0.0, 0.7, shape)
    goal = (2, 3, 4)
    risk[goal] = 0.1
    ctx = PlanContext(risk, spec, np.zeros(shape[1:]))
    obj = tactical_objective(k_h=0.0)
    sol = solve(cost_fields(obj, ctx), spec.cell, goal)
    for _ in range(4):
        r2 = ctx.risk.copy()
        box = tuple(slice(s, s + 3) for s in (rng.integers(0, 3), rng.integers(0, 11), rng.integers(0, 12)))
        r2[box] = rng.uniform(0.0, 1.0, r2[box].shape)  # rises, falls, new and removed obstacles
        if r2[goal] > 0.8:
            r2[goal] = 0.5
        ctx = PlanContext(r2, spec, ctx.ground)
        f2 = cost_fields(obj, ctx)
        cold = solve(f2, spec.cell, goal)
        warm = solve(f2, spec.cell, goal, warm=sol)
        inplace = solve(f2, spec.cell, goal, warm=sol, inplace=True, changed_box=box)
        for w in (warm, inplace):
            a, b = w.cost_to_go(), cold.cost_to_go()
            assert np.array_equal(np.isfinite(a), np.isfinite(b))
            fin = np.isfinite(b)
            assert np.allclose(a[fin], b[fin], rtol=1e-12, atol=0)
        sol = inplace


def synthetic_snapshots(spec, risk0, obstacle_box, positions):
    """(t, risk, spec, position) tuples: the map gains an obstacle at the second snapshot."""
    out = []
    for n, p in enumerate(positions):
        r = risk0.copy()
        if n >= 1:
            r[obstacle_box] = 0.97
        out.append((float(n), r.astype(np.float32), spec, np.asarray(p, float)))
    return out


def test_replanning_after_adding_an_obstacle_avoids_it():
    shape = (8, 12, 40)
    spec = spec_for(shape, cell=4.0, z_bottom=100.0)
    risk0 = np.full(shape, 0.2)
    ground = np.full(shape[1:], 90.0)
    a = spec.index_to_world((4, 6, 1))
    b = spec.index_to_world((4, 6, 38))
    legs = make_legs(spec, np.array([a, b]))
    rp = Replanner(legs, lambda leg: tactical_objective(agl=28.0, k_h=0.2), ground)
    box = np.s_[2:7, 4:9, 20:23]  # a block across the straight path, half-way
    snaps = synthetic_snapshots(spec, risk0, box, [a, spec.index_to_world((4, 6, 8)),
                                                   spec.index_to_world((4, 6, 10))])
    events = [rp.step(*s) for s in snaps]
    assert not events[0].warm and events[1].warm
    first = events[0].cells
    blocked = np.zeros(shape, bool)
    blocked[box] = True
    assert blocked[tuple(first.T)].any()  # the first plan went through where the block appears
    ev = events[1]
    assert ev.changed and ev.diverge_cell is not None
    assert not blocked[tuple(ev.cells.T)].any()
    assert tuple(ev.cells[0]) == (4, 6, 8) and tuple(ev.cells[-1]) == legs[0].goal_cell
    assert ev.diverge_cell[2] < 20  # the plan changes before the block
    # warm-started field equals a cold solve of the same map
    ctx = PlanContext(snaps[1][1], spec, ground)
    cold = solve(cost_fields(tactical_objective(agl=28.0, k_h=0.2), ctx), spec.cell, legs[0].goal_cell)
    assert path_cost(cost_fields(tactical_objective(agl=28.0, k_h=0.2), ctx), spec.cell, ev.cells) == \
        pytest.approx(cold.cost_to_go()[ev.start_cell], rel=1e-12)
    assert not events[2].changed  # nothing new in the third map
    assert events[2].latency_s >= 0 and ev.latency_s >= 0


def test_errors_goal_in_obstacle_no_path_negative_cost_outside():
    shape = (4, 6, 6)
    spec = spec_for(shape)
    risk = np.full(shape, 0.1)
    risk[2, 3, 3] = 0.9
    ctx = PlanContext(risk, spec, np.zeros(shape[1:]))
    f = cost_fields(tactical_objective(k_h=0.0), ctx)
    with pytest.raises(NoPathError, match="obstacle"):
        solve(f, spec.cell, (2, 3, 3))
    enclosed = risk.copy()
    enclosed[:, :, 2] = 0.95  # a full wall
    f2 = cost_fields(tactical_objective(k_h=0.0), PlanContext(enclosed, spec, ctx.ground))
    sol = solve(f2, spec.cell, (1, 1, 4))
    with pytest.raises(NoPathError, match="no safe path"):
        sol.path_from((1, 1, 0))
    half = PlanContext(np.full(shape, 0.5), spec, ctx.ground)
    with pytest.raises(InputError, match="k_e"):
        solve(cost_fields(tactical_objective(k_h=0.0, k_e=200.0), half), spec.cell, (0, 0, 0))
    far = np.array([[0.0, 0.0, 120.0], [10.0, 10.0, 120.0]])
    with pytest.raises(InputError, match="outside the risk map"):
        make_legs(spec, far)


def test_legs_are_clipped_to_the_map_and_say_so():
    shape = (4, 10, 10)
    spec = spec_for(shape, cell=10.0, z_bottom=100.0)
    inside = spec.index_to_world((1, 5, 5))
    outside = inside + np.array([500.0, 0.0, 0.0])
    high = inside + np.array([0.0, 30.0, 200.0])
    legs = make_legs(spec, np.array([inside, outside, outside + [0, 1000.0, 0], high]))
    assert legs[0].start_cell == (1, 5, 5) and legs[0].goal_cell[2] == 9
    assert any("end clipped" in n for n in legs[0].notes)
    assert legs[1].start_cell[0] < 0 and "outside" in legs[1].notes[0]
    assert any("clamped" in n for n in legs[2].notes)


def test_exploration_gain_attracts_the_path_to_unexplored_cells():
    shape = (3, 11, 21)
    spec = spec_for(shape, cell=2.0)
    risk = np.full(shape, 0.2)
    risk[:, 5, 3:18] = 0.95  # a long wall between two equal corridors
    risk[:, 6:, 3:18] = 0.5  # the southern corridor is unexplored (R = 0.5)
    ctx = PlanContext(risk, spec, np.zeros(shape[1:]))
    start, goal = (1, 5, 1), (1, 5, 19)
    south = []
    for k_e in (0.0, 1.0):
        f = cost_fields(tactical_objective(k_r=1.0, k_h=0.0, k_e=k_e), ctx)
        cells = solve(f, spec.cell, goal).path_from(start)
        south.append(np.mean(cells[:, 1] > 5))
    assert south[0] == 0.0 and south[1] > 0.5


def test_leg_distance_term_pulls_the_path_onto_the_strategic_leg():
    shape = (9, 5, 30)
    spec = spec_for(shape, cell=2.0)
    risk = np.full(shape, 0.1)
    risk[:5, :, 14:16] = 0.95  # a low wall: over it (on the leg) or higher (shorter in cost)
    ctx = PlanContext(risk, spec, np.zeros(shape[1:]))
    a, b = spec.index_to_world((2, 2, 1)), spec.index_to_world((2, 2, 28))
    dist = []
    for k_t in (0.0, 2.0):
        f = cost_fields(tactical_objective(k_h=0.0, k_t=k_t, leg=(a, b)), ctx)
        cells = solve(f, spec.cell, (2, 2, 28)).path_from((2, 2, 1))
        d = LegDistanceObjective(a, b).value(ctx)[tuple(cells.T)]
        dist.append(d.mean())
    assert dist[1] < dist[0]


def test_weighted_sum_keeps_hard_constraints_at_weight_zero():
    """The shared WeightedSum: weights scale costs; a term's forbidden cells stay forbidden."""
    risk = np.where(np.arange(24).reshape(2, 3, 4) == 23, 0.9, 0.3)  # the last cell above 0.8
    ctx = PlanContext(risk, spec_for(risk.shape), np.zeros(risk.shape[1:]))
    f = cost_fields(WeightedSum([(0.0, RiskObjective(0.8)), (2.0, LengthObjective())]), ctx)
    assert np.isposinf(f.node[1, 2, 3]) and np.isposinf(f.node).sum() == 1
    assert np.all(f.node[np.isfinite(f.node)] == 0.0) and np.all(f.rate == 2.0)
    g = cost_fields(WeightedSum([(4.0, RiskObjective(0.8)), (2.0, LengthObjective())]), ctx)
    assert np.array_equal(np.isposinf(g.node), np.isposinf(f.node))
    assert g.rate[0, 0, 0] == pytest.approx(4.0 * 0.3 + 2.0)
    assert g.rate[1, 2, 3] == pytest.approx(4.0 * 0.9 + 2.0)
