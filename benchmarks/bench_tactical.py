"""Tactical planner benchmark: value iteration vs scikit-image ``MCP_Geometric`` (issue 6).

Problem (identical for both solvers): a 3D grid (nz, ny, nx) of unit cells, ~20% of them
impassable (chosen at random), the others with a per-metre cost ``c = 1`` (or, with
``--random-costs``, uniform in [1, 2): optimal paths then bend everywhere, the hard case for
sweeping).
The cost of a move between 26-neighbours a -> b is ``|b - a| * (c[a] + c[b]) / 2``, which is
``MCP_Geometric``'s documented convention; ours gets the same problem from
``CellRateObjective(costs)`` (rate = c, node = 0, +inf where impassable) with alpha = 1, no slip,
no gain. Because the move costs are symmetric, our cost-to-go *to* the corner (0, 0, 0) equals
MCP's cumulative cost *from* it, so the whole field is compared, not only the far corner.

Measured:

* optimal corner-to-corner cost and max relative difference over all reachable cells;
* wall time of ours (``uavnav.solver.solve``; numba compiled beforehand) and of
  ``MCP_Geometric(costs, fully_connected=True).find_costs([start], [end])`` (which stops when the
  far corner is settled), both in this process, and the ratio ours / MCP;
* replanning: a 3x3x3 block of obstacles dropped on the optimal path half-way; the warm-started
  ``solve(..., warm=previous)`` against a cold solve of the changed grid (same cost to 1e-9).

* ``--riskmap OUT``: the costs ``plan-local`` builds (``tactical_objective`` with the default
  weights, ``--agl 25`` as in the Makefile) from ``OUT/riskmap.tif`` and ``OUT/route.geojson`` of
  ``make pipeline OUT=...``, first leg's goal; MCP gets the same per-metre costs (``rate``, +inf
  where forbidden: the default per-metre form has no node cost) with ``sampling`` = cell size,
  timed over the whole field (``find_costs([goal])``, what our solve computes) and stopped at
  the leg's start.

Every problem ends in a table row: figure, ours, MCP, ratio, goal (issue 18).

Run: ``.venv/bin/python benchmarks/bench_tactical.py [--sizes 64x64x16,128x128x32,256x256x48]``
(scikit-image is a bench extra; never imported by uavnav/ or the default tests).
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from uavnav.objectives import WeightedSum
from uavnav.tactical.objectives import CellRateObjective, PlanContext, cost_fields
from uavnav.tactical.solver import CostFields, bellman_residual, solve


def make_grid(shape, rng, frac=0.2, uniform=True):
    costs = np.ones(shape) if uniform else rng.uniform(1.0, 2.0, size=shape)
    costs[rng.uniform(size=shape) < frac] = np.inf
    costs[0, 0, 0] = costs[-1, -1, -1] = 1.0
    return costs


def ours(costs):
    ctx = PlanContext(risk=np.zeros(costs.shape), spec=_spec(costs.shape),
                      ground=np.zeros(costs.shape[1:]))
    fields = cost_fields(WeightedSum([(1.0, CellRateObjective(costs))]), ctx)
    t0 = time.perf_counter()
    sol = solve(fields, 1.0, (0, 0, 0))
    return sol, fields, time.perf_counter() - t0


def _spec(shape):
    from uavnav.grid import GridSpec
    nz, ny, nx = shape
    return GridSpec("EPSG:32610", 0.0, float(ny), 0.0, 1.0, nx, ny, nz)


def mcp(costs, start=(0, 0, 0), end=None, cell=1.0):
    """MCP_Geometric's cumulative cost from ``start`` (stopped when ``end`` is settled, if given)."""
    from skimage.graph import MCP_Geometric  # a bench extra: imported only when run

    t0 = time.perf_counter()
    m = MCP_Geometric(costs, fully_connected=True, sampling=(cell,) * 3)
    ends = None if end is None else [tuple(end)] if end != "corner" else [tuple(n - 1 for n in costs.shape)]
    cum, _ = m.find_costs([tuple(start)], ends)
    return cum, time.perf_counter() - t0


ROWS: list[tuple[str, float, float, float, str]] = []


def bench(shape, seed, repeat, uniform=True):
    rng = np.random.default_rng(seed)
    costs = make_grid(shape, rng, uniform=uniform)
    ctx = PlanContext(risk=np.zeros(shape), spec=_spec(shape), ground=np.zeros(shape[1:]))
    fields = cost_fields(WeightedSum([(1.0, CellRateObjective(costs))]), ctx)
    end = tuple(n - 1 for n in shape)
    label = (f"tactical {shape[2]}x{shape[1]}x{shape[0]}, "
             + ("uniform cost" if uniform else "costs in [1, 2) (--random-costs)"))
    compare(label, fields, costs, 1.0, (0, 0, 0), end, repeat, "corner",
            goal_ratio=0.1 if uniform else 0.25)


def compare(label, fields, costs, cell, goal, end, repeat, mcp_end, goal_ratio, mcp_full=False):
    """Time our cold solve against MCP (same process), check the fields, then a replan."""
    shape = costs.shape
    ncell = int(np.prod(shape))
    t_ours, t_mcp, t_full = [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = solve(fields, cell, goal)
        t_ours.append(time.perf_counter() - t0)
        cum, tm = mcp(costs, goal, mcp_end, cell)
        t_mcp.append(tm)
        if mcp_full:
            cum, tf = mcp(costs, goal, None, cell)
            t_full.append(tf)
    J = sol.cost_to_go()
    both = np.isfinite(J) & np.isfinite(cum) & (cum > 0)
    rel = float(np.max(np.abs(J[both] - cum[both]) / cum[both]))
    rel_end = abs(J[end] - cum[end]) / cum[end]
    to, tm = min(t_ours), min(t_mcp)
    print(f"{label}: {shape[2]}x{shape[1]}x{shape[0]} ({ncell / 1e6:.2f} M cells, "
          f"{np.isinf(costs).mean() * 100:.1f}% blocked, cost roughness "
          f"{sol.stats.get('roughness', 0):.3f}): "
          f"cost from {end} ours {J[end]:.10f} MCP {cum[end]:.10f} rel diff {rel_end:.2e}; field max rel "
          f"diff {rel:.2e} over {both.sum()} cells")
    print(f"    time ours {to:.3f} s ({sol.stats.get('method')}: {sol.sweeps} sweeps, "
          f"{sol.updates / ncell:.2f} updates/cell) MCP {tm:.3f} s{' to ' + str(end) if mcp_full else ''} "
          f" ratio ours/MCP {to / tm:.3f}   (best of {repeat})")
    if mcp_full:
        tf = min(t_full)
        print(f"    MCP over the whole field (what our solve computes): {tf:.3f} s, ratio ours/MCP "
              f"{to / tf:.3f}")
        ROWS.append((label + ", whole field", to, tf, to / tf, f"<= {goal_ratio}"))
    ROWS.append((label + (f", MCP stopped at {end}" if mcp_full else ""), to, tm, to / tm,
                 f"<= {goal_ratio}"))

    # replanning: an obstacle appears on the optimal path half-way from the far cell
    path = sol.path_from(end)
    k, i, j = path[len(path) // 2]
    sl = tuple(slice(max(c - 1, 0), c + 2) for c in (k, i, j))
    node2 = fields.node.copy()
    node2[sl] = np.inf
    node2[goal] = fields.node[goal]
    f2 = CostFields(node2, fields.rate)
    blocked2 = np.isinf(node2)
    t_warm, t_copy, t_cold, t_box = [], [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        warm = solve(f2, cell, goal, warm=sol)
        t_copy.append(time.perf_counter() - t0)
        prev = copy.deepcopy(sol)
        t0 = time.perf_counter()
        warm = solve(f2, cell, goal, warm=prev, inplace=True)
        t_warm.append(time.perf_counter() - t0)
        prev = copy.deepcopy(sol)
        t0 = time.perf_counter()
        boxed = solve(f2, cell, goal, warm=prev, inplace=True, changed_box=sl)
        t_box.append(time.perf_counter() - t0)
        assert np.array_equal(boxed.J, warm.J)
        t0 = time.perf_counter()
        cold = solve(f2, cell, goal)
        t_cold.append(time.perf_counter() - t0)
    Jw, Jc = warm.cost_to_go(), cold.cost_to_go()
    fin = np.isfinite(Jc)
    same = float(np.max(np.abs(Jw[fin] - Jc[fin]) / np.maximum(Jc[fin], 1e-12)))
    if not np.array_equal(fin, np.isfinite(Jw)):
        same = np.inf
    new_path = warm.path_from(end)
    avoids = not np.any(blocked2[tuple(new_path.T)])
    print(f"    replan after a 3x3x3 obstacle at {(int(k), int(i), int(j))} on the path: warm (in place) "
          f"{min(t_warm):.4f} s ({warm.reset_cells} cells reset, {warm.updates} updates, {warm.sweeps} "
          f"sweeps), cold {min(t_cold):.3f} s, ratio warm/cold {min(t_warm) / min(t_cold):.3f} "
          f"(warm copying the old field: {min(t_copy):.4f} s, ratio {min(t_copy) / min(t_cold):.3f}; "
          f"in place told the changed box: {min(t_box):.4f} s, ratio {min(t_box) / min(t_cold):.3f}); "
          f"field max rel diff warm vs cold {same:.1e}; cost {Jc[end]:.6f} (was {J[end]:.6f}); "
          f"new path avoids it: {avoids}")
    return to / tm, min(t_warm) / min(t_cold), rel


def bench_riskmap(out_dir, repeat, agl=25.0):
    """The costs plan-local builds from ``OUT/riskmap.tif`` (first leg), against MCP."""
    from uavnav.tactical.legs import make_legs
    from uavnav.tactical.local_plan import LegObjective, LocalPlanConfig, _read_inputs

    cfg = LocalPlanConfig(agl=agl)
    inp = _read_inputs(f"{out_dir}/riskmap.tif", f"{out_dir}/route.geojson", cfg, None, lambda m: None)
    spec = inp.ctx.spec
    leg = [lg for lg in make_legs(spec, inp.waypoints) if lg.start_cell[0] >= 0][0]
    fields = cost_fields(LegObjective(cfg, inp.agl)(leg), inp.ctx)
    free = np.isfinite(fields.node)
    if np.any(fields.node[free] != 0):
        print("riskmap: skipped (node costs present: not representable by MCP_Geometric)")
        return
    costs = np.where(free, fields.rate, np.inf)
    compare(f"tactical, risk-map costs ({out_dir}/riskmap.tif, {spec.cell:g} m cells)", fields, costs,
            spec.cell, leg.goal_cell, leg.start_cell, repeat, leg.start_cell, 0.25, mcp_full=True)


def bench_slip(shape, seed, p=0.1):
    """The stochastic solver (no peer): time, sweeps and Bellman residual with slip p."""
    rng = np.random.default_rng(seed)
    costs = make_grid(shape, rng)
    ctx = PlanContext(risk=np.zeros(shape), spec=_spec(shape), ground=np.zeros(shape[1:]))
    fields = cost_fields(WeightedSum([(1.0, CellRateObjective(costs))]), ctx)
    t0 = time.perf_counter()
    sol = solve(fields, 1.0, (0, 0, 0), slip=p)
    t = time.perf_counter() - t0
    det = solve(fields, 1.0, (0, 0, 0))
    end = tuple(n - 1 for n in shape)
    print(f"slip {p} on {shape[2]}x{shape[1]}x{shape[0]}: {t:.3f} s ({sol.sweeps} sweeps after "
          f"{sol.stats['deterministic_init_sweeps']} deterministic ones, {sol.updates / costs.size:.1f} "
          f"updates/cell), Bellman residual {bellman_residual(sol):.1e} (tol {sol.tol:.0e}); "
          f"corner cost {sol.cost_to_go()[end]:.3f} vs deterministic {det.cost_to_go()[end]:.3f}")


def bench_samples(out_dir, truth_path):
    """Safety of ``OUT/local.geojson`` (from ``make pipeline``) against the simulator's truth."""
    from pathlib import Path

    from scipy.ndimage import distance_transform_edt

    from uavnav.io.localpath import read_local_geojson
    from uavnav.sim.truth import Truth

    out = Path(out_dir)
    local = read_local_geojson(out / "local.geojson")
    spec = local.spec
    xyz = local.xyz
    kij_cells = local.cells
    truth = Truth.load(truth_path)
    terrain, obstacle = truth.occupancy(spec, supersample=4)
    occupied = (terrain + obstacle) > 0.0  # any part of the cell truly occupied
    # dense samples of the flown curve (0.25 m) so no cell it passes through is missed
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    dense = np.concatenate([xyz[n] + np.linspace(0, 1, max(int(seg[n] / 0.25), 1), endpoint=False)[:, None]
                            * (xyz[n + 1] - xyz[n]) for n in range(len(seg))] + [xyz[-1:]])
    kij = spec.world_to_index(dense)
    inside = spec.contains_index(kij)
    hit = occupied[tuple(kij[inside].T)]
    clear = distance_transform_edt(~occupied) * spec.cell
    c = clear[tuple(kij[inside].T)].min() - 0.5 * spec.cell
    # shortest safe path with full knowledge: length only, truly occupied cells forbidden
    node = np.where(occupied, np.inf, 0.0)
    fields = CostFields(node, np.ones(spec.shape))
    start, goal = tuple(kij_cells[0]), tuple(kij_cells[-1])
    sol = solve(fields, spec.cell, goal)
    legs_len = sol.cost_to_go()[start]
    print(f"samples ({out}): trajectory {local.summary['length_m']:.1f} m through "
          f"{inside.sum()} samples inside the map; truly occupied cells crossed: {int(hit.sum())} "
          f"samples in {len({tuple(v) for v in kij[inside][hit]})} cells; min clearance to truly occupied "
          f"cells {c:.1f} m (planner reported {local.summary['min_clearance_m']} m to "
          f"cells above its threshold); shortest safe path with the truth (start to goal cell, "
          f"26-connected) {legs_len:.1f} m, ratio {local.summary['length_m'] / legs_len:.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64x64x16,128x128x32,256x256x48",
                    help="comma list of NXxNYxNZ")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--random-costs", action="store_true",
                    help="free cells cost uniform in [1, 2) per metre instead of 1 (a harder problem "
                         "for sweeping: optimal paths bend everywhere)")
    ap.add_argument("--samples-out", default="out",
                    help="directory of `make pipeline` outputs (riskmap.tif, local.geojson) to check "
                         "against the simulator truth; skipped when absent")
    ap.add_argument("--truth", default="samples/flight.truth.npz")
    ap.add_argument("--riskmap", default=None, metavar="OUT",
                    help="also time the costs plan-local builds from OUT/riskmap.tif, OUT/route.geojson "
                         "(make pipeline OUT=...)")
    ap.add_argument("--no-slip", action="store_true", help="skip the stochastic solver's figures")
    args = ap.parse_args()
    # compile the numba kernels outside the timings
    ours(make_grid((4, 5, 6), np.random.default_rng(0)))
    s0 = ours(make_grid((4, 5, 6), np.random.default_rng(0)))
    s0[1].node[2, 2, 2] = np.inf
    solve(s0[1], 1.0, (0, 0, 0), warm=copy.deepcopy(s0[0]))
    solve(s0[1], 1.0, (0, 0, 0), warm=copy.deepcopy(s0[0]), inplace=True)
    solve(s0[1], 1.0, (0, 0, 0), warm=s0[0], inplace=True, changed_box=np.s_[2:3, 2:3, 2:3])
    for size in args.sizes.split(","):
        nx, ny, nz = (int(v) for v in size.lower().split("x"))
        bench((nz, ny, nx), args.seed, args.repeat, uniform=not args.random_costs)
    if args.riskmap:
        bench_riskmap(args.riskmap, args.repeat)
    if not args.no_slip:
        bench_slip((16, 64, 64), args.seed)
    from pathlib import Path

    if (Path(args.samples_out) / "local.geojson").exists() and Path(args.truth).exists():
        bench_samples(args.samples_out, args.truth)
    else:
        print(f"samples: skipped ({args.samples_out}/local.geojson or {args.truth} missing; "
              "run make pipeline)")
    print("\n| figure | uavnav | MCP_Geometric | ratio | goal |\n|---|---|---|---|---|")
    for label, a, b, r, g in ROWS:
        print(f"| {label} | {a:.3f} s | {b:.3f} s | {r:.3f} | {g} |")


if __name__ == "__main__":
    main()
