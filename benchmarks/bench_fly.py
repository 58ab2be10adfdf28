"""Closed-loop benchmark (issue 17): ``uavnav fly`` on every obstacle scenario x seed.

Per scenario and seed it flies the loop (:func:`uavnav.loop.fly.fly`) and prints: truly
occupied cells entered, minimum clearance to the true obstacles (m and cells), the flown
length over the shortest safe path with full knowledge (the same tactical solver on the
true occupancy, ``ratio``) and over scikit-image's ``MCP_Geometric`` shortest 26-connected
path on the same inflated true occupancy (``ratio_mcp``, an independent implementation;
bench extra), replans, replan latency median / p95, on-board cost per frame against the
camera period, and whole-loop frames/s. Then the medians and worst cases against the
targets: 0 collisions and clearance >= 1 cell everywhere; ratio <= 1.15 median, <= 1.3 worst;
median replan latency <= 50 ms; on board faster than the camera.

    python benchmarks/bench_fly.py                       # 5 scenarios x 3 seeds, 320x240 @ 20 Hz
    python benchmarks/bench_fly.py --small               # 160x120 @ 10 Hz, 160 m routes (quick)
    python benchmarks/bench_fly.py --scenarios wall,pole --seeds 0,1,2,3
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from uavnav.loop.config import FlyConfig
from uavnav.loop.fly import fly
from uavnav.loop.planning import inflate
from uavnav.loop.score import true_occupied
from uavnav.sim.obstacle_scenarios import SCENARIOS, build


def mcp_length(occupied: np.ndarray, spec, start, goal, margin: int) -> float | None:
    """Shortest 26-connected path length (m) through the free cells (scikit-image MCP_Geometric)."""
    try:
        from skimage.graph import MCP_Geometric
    except ImportError:
        return None
    blocked = inflate(occupied.astype(float), margin) > 0.5
    costs = np.where(blocked, np.inf, 1.0)
    a, b = (
        tuple(int(v) for v in np.clip(spec.world_to_index(p), 0, np.array(spec.shape) - 1))
        for p in (start, goal)
    )
    if blocked[a] or blocked[b]:
        return None
    m = MCP_Geometric(costs, fully_connected=True, sampling=(spec.cell,) * 3)
    cum, _ = m.find_costs([a], [b])
    return float(cum[b]) if np.isfinite(cum[b]) else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--small", action="store_true", help="160x120 px at 10 Hz, 160 m routes")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="a uavnav.loop.config.FlyConfig field (repeatable)")
    args = ap.parse_args()
    import ast

    overrides = {k: ast.literal_eval(v) for k, v in (kv.split("=", 1) for kv in args.param)}
    kw = dict(rate=10, width=160, height=120, length=160) if args.small else {}
    rows = []
    cols = [("scenario", 9, "<"), ("seed", 4, ">"), ("outcome", 8, "<"), ("hits", 4, ">"),
            ("clear_m", 7, ">"), ("cells", 5, ">"), ("ratio", 6, ">"), ("r_mcp", 6, ">"), ("replans", 7, ">"),
            ("lat_med", 7, ">"), ("lat_p95", 7, ">"), ("onb_ms", 6, ">"), ("per_ms", 6, ">"), ("fps", 5, ">")]
    hdr = " ".join(f"{n:{a}{w}s}" for n, w, a in cols)
    print(hdr)
    for name in args.scenarios.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            fw = build(name, seed, **kw)
            cfg = FlyConfig(seed=seed, **overrides)
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                res = fly(fw, cfg, tmp)
            s = res.score
            spec = res.run.planner.spec
            occ, _ = true_occupied(fw.world, spec)
            lm = mcp_length(occ, spec, res.run.flown.positions[0], res.run.planner.goal, cfg.margin_cells)
            c, p, r, tm = s["collisions"], s["path"], s["replans"], s["timing"]
            row = dict(
                name=name,
                seed=seed,
                outcome=s["outcome"],
                hits=c["occupied_cells_entered"],
                clear=c["min_clearance_m"] or 0.0,
                clear_cells=c["min_clearance_cells"] or 0.0,
                ratio=p["ratio"] or np.nan,
                ratio_mcp=p["flown_length_m"] / lm if lm else np.nan,
                replans=r["count"],
                lat_med=r["latency_median_ms"],
                lat_p95=r["latency_p95_ms"],
                onboard=tm["onboard_median_ms"],
                period=tm["camera_period_ms"],
                fps=tm["loop_frames_per_s"],
                wall=time.perf_counter() - t0,
            )
            rows.append(row)
            print(
                f"{name:9s} {seed:4d} {row['outcome']:8s} {row['hits']:4d} {row['clear']:7.2f} "
                f"{row['clear_cells']:5.2f} {row['ratio']:6.3f} {row['ratio_mcp']:6.3f} {row['replans']:7d} "
                f"{row['lat_med']:7.1f} {row['lat_p95']:7.1f} {row['onboard']:6.1f} {row['period']:6.1f} "
                f"{row['fps']:5.1f}",
                flush=True,
            )
    ratio = np.array([r["ratio"] for r in rows])
    print(
        f"\nruns {len(rows)}; collisions: {sum(r['hits'] > 0 for r in rows)} runs with occupied cells "
        "entered "
        f"(target 0); clearance < 1 cell: {sum(r['clear_cells'] < 1 for r in rows)} runs (target 0)"
    )
    print(
        f"path ratio median {np.nanmedian(ratio):.3f} (target <= 1.15), worst {np.nanmax(ratio):.3f} "
        f"(target <= 1.3); replan latency median of medians {np.median([r['lat_med'] for r in rows]):.1f} ms "
        f"(target <= 50); on board median {np.median([r['onboard'] for r in rows]):.1f} ms per frame vs the "
        f"camera period {rows[0]['period']:.0f} ms"
    )


if __name__ == "__main__":
    main()
