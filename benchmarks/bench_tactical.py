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


def mcp(costs):
    from skimage.graph import MCP_Geometric  # a bench extra: imported only when run

    t0 = time.perf_counter()
    m = MCP_Geometric(costs, fully_connected=True)
    cum, _ = m.find_costs([(0, 0, 0)], [tuple(n - 1 for n in costs.shape)])
    return cum, time.perf_counter() - t0


def bench(shape, seed, repeat, uniform=True):
    rng = np.random.default_rng(seed)
    costs = make_grid(shape, rng, uniform=uniform)
    ncell = int(np.prod(shape))
    t_ours, t_mcp = [], []
    for _ in range(repeat):
        sol, fields, t = ours(costs)
        t_ours.append(t)
        cum, tm = mcp(costs)
        t_mcp.append(tm)
    J = sol.cost_to_go()
    end = tuple(n - 1 for n in shape)
    both = np.isfinite(J) & np.isfinite(cum) & (cum > 0)
    rel = float(np.max(np.abs(J[both] - cum[both]) / cum[both]))
    rel_end = abs(J[end] - cum[end]) / cum[end]
    to, tm = min(t_ours), min(t_mcp)
    print(f"{shape[2]}x{shape[1]}x{shape[0]} ({ncell / 1e6:.2f} M cells, "
          f"{np.isinf(costs).mean() * 100:.1f}% blocked): corner cost ours {J[end]:.10f} "
          f"MCP {cum[end]:.10f} rel diff {rel_end:.2e}; field max rel diff {rel:.2e} "
          f"over {both.sum()} cells")
    print(f"    time ours {to:.3f} s ({sol.sweeps} sweeps, {sol.updates / ncell:.2f} updates/cell) "
          f"MCP {tm:.3f} s  ratio ours/MCP {to / tm:.3f}   (best of {repeat})")

    # replanning: an obstacle appears on the optimal path half-way from the far corner
    path = sol.path_from(end)
    k, i, j = path[len(path) // 2]
    costs2 = costs.copy()
    sl = tuple(slice(max(c - 1, 0), c + 2) for c in (k, i, j))
    costs2[sl] = np.inf
    ctx = PlanContext(risk=np.zeros(shape), spec=_spec(shape), ground=np.zeros(shape[1:]))
    f2 = cost_fields(WeightedSum([(1.0, CellRateObjective(costs2))]), ctx)
    t_warm, t_copy, t_cold, t_box = [], [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        warm = solve(f2, 1.0, (0, 0, 0), warm=sol)
        t_copy.append(time.perf_counter() - t0)
        prev = copy.deepcopy(sol)
        t0 = time.perf_counter()
        warm = solve(f2, 1.0, (0, 0, 0), warm=prev, inplace=True)
        t_warm.append(time.perf_counter() - t0)
        prev = copy.deepcopy(sol)
        t0 = time.perf_counter()
        boxed = solve(f2, 1.0, (0, 0, 0), warm=prev, inplace=True, changed_box=sl)
        t_box.append(time.perf_counter() - t0)
        assert np.array_equal(boxed.J, warm.J)
        t0 = time.perf_counter()
        cold = solve(f2, 1.0, (0, 0, 0))
        t_cold.append(time.perf_counter() - t0)
    Jw, Jc = warm.cost_to_go(), cold.cost_to_go()
    fin = np.isfinite(Jc)
    same = float(np.max(np.abs(Jw[fin] - Jc[fin]) / np.maximum(Jc[fin], 1e-12)))
    if not np.array_equal(fin, np.isfinite(Jw)):
        same = np.inf
    new_path = warm.path_from(end)
    avoids = not np.any(np.isinf(costs2[tuple(new_path.T)]))
    print(f"    replan after a 3x3x3 obstacle at {(int(k), int(i), int(j))} on the path: warm (in place) "
          f"{min(t_warm):.4f} s ({warm.reset_cells} cells reset, {warm.updates} updates, {warm.sweeps} "
          f"sweeps), cold {min(t_cold):.3f} s, ratio warm/cold {min(t_warm) / min(t_cold):.3f} "
          f"(warm copying the old field: {min(t_copy):.4f} s, ratio {min(t_copy) / min(t_cold):.3f}; "
          f"in place told the changed box: {min(t_box):.4f} s, ratio {min(t_box) / min(t_cold):.3f}); "
          f"field max rel diff warm vs cold {same:.1e}; cost {Jc[end]:.6f} (was {J[end]:.6f}); "
          f"new path avoids it: {avoids}")
    return to / tm, min(t_warm) / min(t_cold), rel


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
    bench_slip((16, 64, 64), args.seed)
    from pathlib import Path

    if (Path(args.samples_out) / "local.geojson").exists() and Path(args.truth).exists():
        bench_samples(args.samples_out, args.truth)
    else:
        print(f"samples: skipped ({args.samples_out}/local.geojson or {args.truth} missing; "
              "run make pipeline)")


if __name__ == "__main__":
    main()
