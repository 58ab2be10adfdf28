"""plan-global's promise, measured at the output: every straight leg clears the *source* DEM.

The legs of route.geojson are sampled here with this file's own code (dense sampling of
the raster's own cells in its own CRS and units), independently of the planner and of
``uavnav.clearance``: a clearance below ``--agl`` anywhere fails the test.
"""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from conftest import REAL_DEMS
from rasterio.transform import from_origin
from rasterio.warp import transform as warp
from uavnav.cli.main import cli

from uavnav.io.route import read_route

AGL = 60.0
REAL = REAL_DEMS
FT = {"ft": 0.3048, "us-ft": 1200 / 3937}


def run(args):
    return CliRunner().invoke(cli, ["plan-global", *map(str, args)])


def measured_leg_clearances(dem_path, route, assume_crs=None, step_px=0.05):
    """min over each leg of (lower end altitude - highest source cell under its track), metres."""
    with rasterio.open(dem_path) as src:
        z = src.read(1, masked=True).astype(float)
        unit = FT.get((src.units[0] or "").lower(), 0.3048 if str(dem_path).endswith(".dem") else 1.0)
        z = z * unit
        crs = assume_crs or src.crs
        inv = ~src.transform
        out = []
        for i in range(len(route.xy) - 1):
            a, b = route.xy[i], route.xy[i + 1]
            ex, ey = warp(route.crs, crs, [a[0], b[0]], [a[1], b[1]])
            n_px = np.hypot(*np.subtract(inv @ (ex[1], ey[1]), inv @ (ex[0], ey[0])))
            s = np.linspace(0, 1, int(n_px / step_px) + 2)
            x, y = warp(route.crs, crs, a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))
            x, y = np.asarray(x), np.asarray(y)
            col = np.floor(inv.a * x + inv.b * y + inv.c).astype(int)
            row = np.floor(inv.d * x + inv.e * y + inv.f).astype(int)
            v = z[row, col]
            assert not np.ma.getmaskarray(v).any(), f"leg {i} crosses nodata"
            assert np.isfinite(v.filled(np.nan)).all(), f"leg {i} crosses a non-finite cell"
            out.append(min(route.alt_amsl[i], route.alt_amsl[i + 1]) - float(v.max()))
    return np.array(out)


def _ends(path, fr=((0.2, 0.2), (0.8, 0.75))):
    with rasterio.open(path) as d:
        ok = ~np.ma.getmaskarray(d.read(1, masked=True))
        rr, cc = np.nonzero(ok)
        pts = []
        for fy, fx in fr:
            i = np.argmin(np.hypot(rr - fy * d.height, cc - fx * d.width))
            pts.append(d.xy(rr[i], cc[i]))
    return pts


@pytest.mark.parametrize(("name", "extra"), REAL, ids=[r[0].split("/")[-1] for r in REAL])
def test_every_leg_clears_the_source_dem(shared_data, tmp_path, name, extra):
    path = shared_data / "dem" / name
    s, g = _ends(path)
    res = run([path, "--start", f"{s[0]},{s[1]}", "--goal", f"{g[0]},{g[1]}", "--coords-crs", "dem",
               "--agl", AGL, "-o", tmp_path / "r.geojson", *extra])
    assert res.exit_code == 0, res.output
    route = read_route(tmp_path / "r.geojson")
    assume = extra[1] if extra else None
    clear = measured_leg_clearances(path, route, assume)
    assert clear.min() >= AGL - 0.01, clear
    # the route reports what was measured, never more
    reported = np.array([w["min_clearance_m"] for w in route.waypoint_props[:-1]], float)
    assert np.all(reported <= clear + 0.01)


def test_legs_never_cross_a_nodata_wall(tmp_path):
    # a ridge of nodata with one gap; the refined path goes through the gap, and the
    # straight legs must not cut the corners across the wall
    z = np.full((120, 120), 200.0, np.float32)
    z[:, 60] = -9999.0
    z[95:99, 60] = 200.0
    z[40:44, 80] = np.inf
    t = from_origin(560000.0, 4131000.0, 10.0, 10.0)
    p = tmp_path / "wall.tif"
    with rasterio.open(p, "w", driver="GTiff", width=120, height=120, count=1, dtype="float32",
                       crs="EPSG:32610", transform=t, nodata=-9999.0) as dst:
        dst.write(z, 1)
    s = t @ (10.5, 10.5)
    g = t @ (110.5, 15.5)
    res = run([p, "--start", f"{s[0]},{s[1]}", "--goal", f"{g[0]},{g[1]}", "--coords-crs", "dem",
               "--agl", AGL, "-o", tmp_path / "r.geojson", "--simplify", "500"])
    assert res.exit_code == 0, res.output
    route = read_route(tmp_path / "r.geojson")
    clear = measured_leg_clearances(p, route)
    assert clear.min() >= AGL - 0.01


def test_the_local_trajectory_clears_the_source_dem_measured_independently(tmp_path):
    import csv
    from types import SimpleNamespace

    from conftest import SAMPLES

    if not (SAMPLES / "flight.mcap").exists():
        pytest.skip("samples/ not generated")
    dem = SAMPLES / "dem.tif"
    start, goal = "--start=-122.2808,37.3215", "--goal=-122.2797,37.3210"
    assert run([dem, start, goal, "--agl", 25, "-o", tmp_path / "r.geojson"]).exit_code == 0
    res = CliRunner().invoke(cli, ["build-riskmap", str(SAMPLES / "flight.mcap"), "--route",
                                   str(tmp_path / "r.geojson"), "--dem", str(dem), "--geoid-offset", "-32",
                                   "--max-frames", "20", "-o", str(tmp_path / "m")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["plan-local", str(tmp_path / "m" / "riskmap.tif"), "--route",
                                   str(tmp_path / "r.geojson"), "--dem", str(dem), "--agl", "20",
                                   "-o", str(tmp_path / "l.geojson"), "--csv", str(tmp_path / "l.csv")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(tmp_path / "l.csv")))
    xyz = np.array([[float(r[k]) for k in ("x", "y", "z")] for r in rows])
    track = SimpleNamespace(xy=xyz[:, :2], alt_amsl=xyz[:, 2], crs=read_route(tmp_path / "r.geojson").crs)
    clear = measured_leg_clearances(dem, track)
    assert clear.min() >= 2.0  # one cell of the risk map, plan-local's default margin
    reported = float(res.output.split("terrain clearance ")[1].split(" m")[0])
    assert reported <= clear.min() + 0.05  # never more than measured
