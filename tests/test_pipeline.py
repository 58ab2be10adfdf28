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
from uavnav.grid import read_riskmap
from uavnav.route import read_route
from uavnav.truth import Truth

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


def test_riskmap_against_truth(pipeline_out):
    out, _ = pipeline_out
    rm = read_riskmap(out / "riskmap.tif")
    truth = Truth.load(ROOT / "samples" / "flight.truth.npz")
    terrain, obstacle = truth.occupancy(rm.spec, supersample=2)
    seen = np.abs(rm.risk - rm.prior) > 0.05
    obst = (obstacle > 0.5) & (terrain < 0.01) & seen
    free = (obstacle == 0) & (terrain == 0) & seen
    assert obst.sum() > 50 and free.sum() > 1000
    # Observed obstacle cells end up mostly occupied, observed free air mostly not.
    assert np.mean(rm.risk[obst] > 0.5) > 0.6
    assert np.mean(rm.risk[free] > 0.8) < 0.05
    # The DEM prior marks cells well below the terrain as occupied.
    assert np.mean(rm.prior[terrain > 0.99] > 0.8) > 0.99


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
