"""Renderer speed: a 200-frame 320x240 flight, whole process and renderer alone.

Runs ``uavnav simulate`` in a fresh process (imports, numba cache load, terrain, obstacle
placement, rendering, sensors, MCAP and truth writing) for a 200-frame flight over the
sample world, then times the renderer alone over the same poses (with and without
shading). Prints frames/s. Single-threaded (numba kernels are not parallel).

    .venv/bin/python benchmarks/bench_render.py
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
UAVNAV = Path(sys.executable).with_name("uavnav")
FRAMES = 200


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        # 250 m along the sample line: START -> 2.4 x (GOAL - START).
        cmd = [str(UAVNAV), "simulate", "--seed", "7", "-o", tmp, "--goal", "-122.2782,37.3203",
               "--max-frames", str(FRAMES)]
        env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
        subprocess.run(cmd[:2] + ["--help"], check=True, capture_output=True, env=env)  # warm the OS cache
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        res = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        print(res.stderr.strip().splitlines()[-6].strip())
        print(f"whole process: {FRAMES} frames 320x240 in {wall:.1f} s wall = {FRAMES / wall:.1f} frames/s; "
              f"{cpu:.1f} s CPU = {FRAMES / cpu:.1f} frames/s per core (everything included; wall time "
              f"depends on the machine's load, CPU time much less)")

        from uavnav.sim.truth import Truth

        truth = Truth.load(Path(tmp) / "flight.truth.npz")
        scene, cam = truth.scene, truth.camera
        scene.render(cam, truth.T_map_cam[0], rng=np.random.default_rng(0))
        rng = np.random.default_rng(0)
        t0 = time.process_time()
        for T in truth.T_map_cam:
            scene.render(cam, T, rng=rng)
        t_shade = time.process_time() - t0
        t0 = time.process_time()
        for T in truth.T_map_cam:
            scene.depth(cam, T)
        t_depth = time.process_time() - t0
        n = len(truth)
        print(f"renderer alone (CPU time): image + depth {n / t_shade:.1f} frames/s "
              f"({1e3 * t_shade / n:.1f} ms/frame); "
              f"depth only {n / t_depth:.1f} frames/s ({1e3 * t_depth / n:.1f} ms/frame); "
              f"{len(truth.obstacles)} obstacles, terrain {truth.world.terrain.nx}x{truth.world.terrain.ny}")


if __name__ == "__main__":
    main()
