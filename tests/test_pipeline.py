"""End to end: the Makefile chain on the shipped samples, scored against the simulator's truth.

This is the default-run end-to-end test: it runs ``make pipeline`` (the same file rules a
user runs) into a temporary OUT directory and checks each stage's output for what would
be wrong if a stage were wrong: the route joins START to GOAL over the terrain, the risk
map marks the obstacles the camera saw and frees the air it saw through, and the local
trajectory never enters a truly occupied point.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavnav.geo import lonlat_to_crs
from uavnav.io.riskmap_tif import read_riskmap
from uavnav.io.route import read_route
from uavnav.sim.truth import Truth

ROOT = Path(__file__).resolve().parents[1]


def _make_var(name: str) -> str:
    out = subprocess.run(["make", "-s", "-f", "Makefile", f"print-{name}"], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    return out.stdout.strip()


def _inside_truth(truth: Truth, xyz: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """True where a map-frame point is under the terrain or inside an obstacle (+ margin, m)."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    hit = z < truth.ground(x, y)
    for ob in truth.obstacles:
        if hasattr(ob, "r"):
            inside = (x - ob.cx) ** 2 + (y - ob.cy) ** 2 <= (ob.r + margin) ** 2
        else:
            c, s = np.cos(ob.yaw), np.sin(ob.yaw)
            u, v = c * (x - ob.cx) + s * (y - ob.cy), -s * (x - ob.cx) + c * (y - ob.cy)
            inside = (np.abs(u) <= ob.hx + margin) & (np.abs(v) <= ob.hy + margin)
        hit |= inside & (z >= ob.z_base - margin) & (z <= ob.z_top + margin)
    return hit


@pytest.fixture(scope="module")
def pipeline_out(tmp_path_factory):
    if shutil.which("make") is None:
        pytest.skip("make not available")
    if not (ROOT / "samples" / "flight.mcap").exists():
        pytest.skip("samples/ not generated")
    out = tmp_path_factory.mktemp("pipeline")
    bindir = Path(sys.executable).parent
    # BIN points make at the interpreter running the tests; the venv stamp is not needed.
    cmd = ["make", "-s", "pipeline", f"OUT={out}", f"BIN={bindir}", "STAMP="]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res.stderr


def test_pipeline_outputs_exist_and_open(pipeline_out):
    out, _ = pipeline_out
    for name in ["route.geojson", "route.plan", "route.png", "depth.mcap", "riskmap.tif",
                 "riskmap_prior.tif", "riskmap_ground.tif", "riskmap.mcap", "riskmap.png",
                 "local.geojson", "local.csv", "local.plan", "local.png"]:
        assert (out / name).stat().st_size > 0, name
    plan = json.loads((out / "local.plan").read_text())
    assert plan["fileType"] == "Plan" and len(plan["mission"]["items"]) >= 2


def test_route_joins_start_and_goal(pipeline_out):
    out, _ = pipeline_out
    route = read_route(out / "route.geojson")
    start = [float(v) for v in _make_var("START").split(",")]
    goal = [float(v) for v in _make_var("GOAL").split(",")]
    sx, sy = lonlat_to_crs(route.crs, start[0], start[1])
    gx, gy = lonlat_to_crs(route.crs, goal[0], goal[1])
    assert np.hypot(route.xy[0, 0] - sx[0], route.xy[0, 1] - sy[0]) < 10.0
    assert np.hypot(route.xy[-1, 0] - gx[0], route.xy[-1, 1] - gy[0]) < 10.0


def _views(truth: Truth, spec, step: int = 4, far: float = 80.0):
    """Per cell, in how many frames (every ``step``-th) the camera saw through it / saw it.

    A cell is *seen through* when its centre projects into the image in front of the true
    surface by more than two cells, and *seen* when it lies within one cell of that surface
    (visible, unoccluded), both within ``far`` metres along the optical axis.
    """
    z_c, y_c, x_c = np.meshgrid(spec.z_centers(), spec.y_centers(), spec.x_centers(), indexing="ij")
    p = np.stack([x_c.ravel(), y_c.ravel(), z_c.ravel()], 1)
    k, h, w = truth.K, truth.height, truth.width
    through = np.zeros(len(p), np.int32)
    surface = np.zeros(len(p), np.int32)
    for i in range(0, len(truth), step):
        t = truth.T_map_cam[i]
        pc = (p - t[:3, 3]) @ t[:3, :3]
        z = pc[:, 2]
        ok = (z > 1.0) & (z < far)
        zs = np.where(ok, z, 1.0)
        u = np.round(k[0, 0] * pc[:, 0] / zs + k[0, 2]).astype(int)
        v = np.round(k[1, 1] * pc[:, 1] / zs + k[1, 2]).astype(int)
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.full(len(p), np.nan)
        d[ok] = truth.depth(i)[v[ok], u[ok]]
        through += ok & (z < d - 2 * spec.cell)
        surface += ok & (np.abs(z - d) < spec.cell)
    return through.reshape(spec.shape), surface.reshape(spec.shape)


def test_riskmap_against_truth(pipeline_out):
    out, _ = pipeline_out
    rm = read_riskmap(out / "riskmap.tif")
    truth = Truth.load(ROOT / "samples" / "flight.truth.npz")
    terrain, obstacle = truth.occupancy(rm.spec, supersample=2)
    through, surface = _views(truth, rm.spec)
    free = (terrain == 0) & (obstacle == 0) & (through >= 3)
    obst = (obstacle > 0.5) & (terrain < 0.01) & (surface >= 3)
    assert obst.sum() > 100 and free.sum() > 10000
    # Regression guards on the whole chain with estimated depth and odometry poses (the
    # issue's targets, 90 % / 1 %, are reported by benchmarks/bench_riskmap.py; measured
    # here at 95.1 % / 0.48 %). A broken sensor model or update fails these by far.
    assert np.mean(rm.risk[obst] > 0.8) > 0.88
    assert np.mean(rm.risk[free] > 0.8) < 0.01
    # Cells never in view keep their prior; the DEM prior marks cells under the terrain.
    assert np.mean(rm.prior[terrain > 0.99] > 0.8) > 0.99
    unseen = (through == 0) & (surface == 0)
    assert np.median(np.abs(rm.risk[unseen] - rm.prior[unseen])) < 1e-3


def test_local_trajectory_is_safe(pipeline_out):
    out, _ = pipeline_out
    truth = Truth.load(ROOT / "samples" / "flight.truth.npz")
    with open(out / "local.csv") as fh:
        rows = list(csv.DictReader(fh))
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    t = np.array([float(r["t"]) for r in rows])
    assert np.all(np.diff(t) > 0)
    # Densify to 0.25 m so thin poles cannot slip between samples.
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    dense = np.concatenate([
        xyz[i] + np.linspace(0, 1, max(2, int(np.ceil(seg[i] / 0.25))), endpoint=False)[:, None]
        * (xyz[i + 1] - xyz[i]) for i in range(len(seg))] + [xyz[-1:]])
    assert not _inside_truth(truth, dense, margin=0.5).any()
    route = read_route(out / "route.geojson")
    assert np.hypot(*(xyz[-1, :2] - route.xy[-1])) < 5.0
