"""Fleet map: 8 simulated flights over one area, built with 1 and 2 Dask workers.

Prints, from the same run: wall time with 1 and 2 worker processes (``local:1``, ``local:2``,
a ``distributed.LocalCluster``) and the speed-up; the reduce's share of the time; peak memory
per worker; the difference between the fleet map (clamped once, on the sum) and the
sequential single-process map that clamps after every update (OctoMap's semantics); and an
extrapolation to N workers from the measured task and reduce times.

    .venv/bin/python benchmarks/bench_fleet.py [--flights 8] [--frames 40] [--cache DIR]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


def simulate(cache: Path, n: int, frames: int) -> list[str]:
    """n flights over the samples' terrain (same DEM, different lines), cached."""
    rng = np.random.default_rng(2026)
    exe = Path(sys.executable).parent / "uavnav"
    logs = []
    for i in range(n):
        lon = -122.2815 + 0.003 * rng.random(2)
        lat = 37.3195 + 0.003 * rng.random(2)
        d = cache / f"flight{i}_{frames}"
        if not (d / "flight.mcap").exists():
            subprocess.run([str(exe), "simulate", "--seed", str(100 + i), "--dem", str(SAMPLES / "dem.tif"),
                            f"--start={lon[0]:.5f},{lat[0]:.5f}", f"--goal={lon[1]:.5f},{lat[1]:.5f}",
                            "--max-frames", str(frames), "-o", str(d)], check=True, capture_output=True)
        logs.append(str(d / "flight.mcap"))
    return logs


def sequential_clamped(logs, config, vision):
    """One map, every frame of every flight in order, clamped after every update (OctoMap)."""
    from uavnav.fleet.build import _open_setup, plan_tasks
    from uavnav.riskmap.map import RiskMap
    from uavnav.vision.pipeline import DepthPipeline

    common, _ = plan_tasks(logs, config, vision)
    rm = RiskMap(common.map.spec, common.map.prior, sensor=common.map.sensor, r_clamp=config.r_clamp)
    t0 = time.perf_counter()
    for p in logs:
        log, setup = _open_setup(p, vision, common.map.spec.crs)
        with log:
            for df in DepthPipeline(log, setup, terrain=setup.terrain, depth_min=vision.depth_min).frames():
                rm.update(df.depth, df.var, df.K, df.T_map_cam, df.pose_cov)
    return rm, time.perf_counter() - t0


def main(argv=None) -> int:
    from uavnav.fleet.build import VisionSettings, build_fleet_map
    from uavnav.riskmap.setup import RiskMapConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40, help="camera frames per flight")
    ap.add_argument("--cache", type=Path, default=ROOT / "scratch" / "bench_fleet")
    args = ap.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    logs = simulate(args.cache, args.flights, args.frames)
    print(f"{len(logs)} flights x {args.frames} frames simulated/cached in {time.perf_counter() - t0:.0f} s")
    config = RiskMapConfig()
    vision = VisionSettings(dem=str(SAMPLES / "dem.tif"), geoid_offset=-32.0)
    runs = {}
    for sched in ("local:1", "local:2"):
        t = time.perf_counter()
        fm = build_fleet_map(logs, config, vision, scheduler=sched)
        runs[sched] = (time.perf_counter() - t, fm)
    (t1, fm1), (t2, fm2) = runs["local:1"], runs["local:2"]
    assert np.array_equal(fm1.logodds, fm2.logodds), "the engines must give the same map"
    inc = fm2.increment
    s = fm2.spec
    print(f"\ngrid {s.nx}x{s.ny}x{s.nz} cells of {s.cell:g} m, {inc.frames} frames")
    print("workers   wall s    map s  reduce s  reduce %  peak MiB/worker")
    for name, (t, fm) in runs.items():
        print(f"{name.split(':')[1]:>7} {t:8.1f} {fm.seconds_map:8.1f} {fm.seconds_reduce:9.2f} "
              f"{100 * fm.seconds_reduce / t:8.1f}% {fm.increment.peak_rss_mb:16.0f}")
    print(f"speed-up 2 vs 1 workers: {t1 / t2:.2f}x (map phase {fm1.seconds_map / fm2.seconds_map:.2f}x)")
    # the clamping semantics, measured
    rm, t_seq = sequential_clamped(logs, config, vision)
    r_fleet, r_seq = fm2.probability(), rm.probability()
    obs = fm2.increment.on_grid(fm2.spec.shape)[1] > 0
    d = np.abs(r_fleet - r_seq)[obs]
    print(f"\nsequential single-process map clamped after every update (OctoMap): {t_seq:.1f} s")
    print(f"fleet (clamped once) vs sequential clamped, over {obs.sum()} observed cells: "
          f"{100 * np.mean(d > 0.01):.2f} % differ by > 0.01 in R, {100 * np.mean(d > 0.1):.2f} % by > 0.1, "
          f"max |dR| {d.max():.3f}; occupied (R > 0.8): fleet {int((r_fleet[obs] > 0.8).sum())}, "
          f"sequential {int((r_seq[obs] > 0.8).sum())}")
    # extrapolation: tasks are independent (one log each); the tree reduce has log2(F) levels
    task = inc.seconds / inc.flights
    base = fm2.seconds_grid
    print(f"\nper task {task:.1f} s (one log), grid set-up {base:.1f} s, reduce {fm2.seconds_reduce:.2f} s")
    for n in (1, 2, 4, 8, 32, 128):
        for f in (8, 1000):
            per_level = fm2.seconds_reduce / max(math.ceil(math.log2(len(logs))), 1)
            levels = math.ceil(math.log2(max(f, 2)))
            t_est = base * f / len(logs) + math.ceil(f / n) * task + levels * per_level
            tag = " (measured)" if (n, f) == (2, len(logs)) else ""
            print(f"  {n:4d} workers, {f:5d} flights: ~{t_est:8.0f} s{tag}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
