"""``uavnav plan-global`` end to end: outputs, argument forms, every error path, real DEMs."""

import json

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from conftest import REAL_DEMS
from rasterio.transform import from_origin
from test_dem import write_tif
from uavnav.cli.main import cli

from uavnav.geo import crs_to_lonlat
from uavnav.io.dem import FOOT
from uavnav.io.route import read_route

X0, Y0 = 560000.0, 4130000.0  # UTM 10N, near La Honda


def hills(n=160, m=180):
    y, x = np.mgrid[0:n, 0:m] / 40.0
    return 200 + 80 * np.sin(x) * np.cos(1.3 * y) + 20 * x


def lonlat(r, c, cell=30.0):
    lo, la = crs_to_lonlat("EPSG:32610", X0 + (c + 0.5) * cell, Y0 - (r + 0.5) * cell)
    return f"{lo[0]:.6f},{la[0]:.6f}"


def run(args):
    res = CliRunner().invoke(cli, ["plan-global", *map(str, args)])
    return res


@pytest.fixture
def dem_tif(tmp_path):
    return write_tif(tmp_path / "dem.tif", hills())


def test_end_to_end_outputs(dem_tif, tmp_path):
    out = tmp_path / "out"
    res = run([dem_tif, f"--start={lonlat(20, 10)}", "--goal", lonlat(140, 170), "-o", out / "route.geojson",
               "--qgc-plan", out / "route.plan", "--wpl", out / "route.waypoints", "--png", out / "route.png",
               "--png-levels", "0,2", "--level", "2", "--agl", "50"])
    assert res.exit_code == 0, res.output
    assert "plan-global:" in res.stderr and "waypoints" in res.stderr and "km" in res.stderr
    doc = json.loads((out / "route.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and doc["properties"]["crs"] == "EPSG:32610"
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds[0] == "path" and set(kinds[1:]) == {"waypoint", "path_vertex"}
    line = np.array(doc["features"][0]["geometry"]["coordinates"])
    assert line.shape[1] == 2 and np.all(np.abs(line[:, 0] + 122.3) < 0.2)
    wp = [f["properties"] for f in doc["features"] if f["properties"]["kind"] == "waypoint"]
    for p in wp[:-1]:
        assert p["min_clearance_m"] >= 50 - 0.01 and p["leg_length_m"] > 0
        assert {"x", "y", "alt_amsl_m", "terrain_m"} <= set(p)
    route = read_route(out / "route.geojson")
    assert len(route.xy) == len(wp) >= 2
    # the first waypoint is the requested start, to the centimetre
    lo, la = map(float, lonlat(20, 10).split(","))
    assert doc["features"][1]["geometry"]["coordinates"] == pytest.approx([lo, la], abs=1e-6)
    plan = json.loads((out / "route.plan").read_text())
    assert plan["fileType"] == "Plan"
    items = plan["mission"]["items"]
    # take-off, speed, the waypoints, return to launch
    nav = [i for i in items if i["command"] == 16]
    assert [i["command"] for i in items] == [22, 178] + [16] * len(wp) + [20]
    assert len(nav) == len(wp) and all(i["AltitudeMode"] == 2 for i in nav)
    assert plan["mission"]["plannedHomePosition"][:2] == pytest.approx([la, lo], abs=1e-6)
    assert [i["Altitude"] for i in nav] == pytest.approx([p["alt_amsl_m"] for p in wp], abs=0.01)
    wpl = (out / "route.waypoints").read_text().splitlines()
    assert wpl[0] == "QGC WPL 110" and len(wpl) == len(items) + 2
    assert all(len(row.split("\t")) == 12 for row in wpl[1:])
    assert (out / "route.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_leading_minus_both_forms_and_dem_coords(dem_tif, tmp_path):
    a = run([dem_tif, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "-o", tmp_path / "a.geojson"])
    b = run([dem_tif, f"--start={lonlat(20, 10)}", f"--goal={lonlat(140, 170)}",
             "-o", tmp_path / "b.geojson"])
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    ra, rb = read_route(tmp_path / "a.geojson"), read_route(tmp_path / "b.geojson")
    np.testing.assert_allclose(ra.xy, rb.xy)
    # the same points as DEM (UTM) coordinates
    s = f"{X0 + 10.5 * 30},{Y0 - 20.5 * 30}"
    g = f"{X0 + 170.5 * 30},{Y0 - 140.5 * 30}"
    c = run([dem_tif, "--start", s, "--goal", g, "--coords-crs", "dem", "-o", tmp_path / "c.geojson"])
    assert c.exit_code == 0, c.output
    np.testing.assert_allclose(read_route(tmp_path / "c.geojson").xy, ra.xy, atol=0.01)
    d = run([dem_tif, "--start", s, "--goal", g, "--coords-crs", "EPSG:32610", "--algorithm", "dijkstra",
             "-o", tmp_path / "d.geojson"])
    assert d.exit_code == 0
    np.testing.assert_allclose(read_route(tmp_path / "d.geojson").xy, ra.xy, atol=0.01)


def _nodata_dem(tmp_path):
    z = hills(64, 64)
    z[20:40, 20] = z[20:40, 40] = z[20, 20:41] = z[40, 20:41] = -9999  # closed ring
    z[5, 5] = -9999
    return write_tif(tmp_path / "nd.tif", z, nodata=-9999)


def _error_cases(tmp_path, dem_tif):
    nd = _nodata_dem(tmp_path)
    txt = tmp_path / "garbage.tif"
    txt.write_text("this is not a raster")
    nocrs = write_tif(tmp_path / "nocrs.tif", hills(32, 32), crs=None)
    s, g = lonlat(20, 10), lonlat(140, 170)
    return {
        "start outside": ([dem_tif, "--start", "-122.9,37.0", "--goal", g], "outside"),
        "goal outside": ([dem_tif, "--start", s, "--goal", "10,10"], "outside"),
        "start on nodata": ([nd, "--start", lonlat(5, 5), "--goal", lonlat(60, 60)], "nodata"),
        "no path": ([nd, "--start", lonlat(2, 2), "--goal", lonlat(30, 30)], "no path"),
        "negative weight": ([dem_tif, "--start", s, "--goal", g, "--weights", "1,-2,0"], "weights"),
        "two weights": ([dem_tif, "--start", s, "--goal", g, "--weights", "1,2"], "three"),
        "zero weights": ([dem_tif, "--start", s, "--goal", g, "--weights", "0,0,0"], "weight"),
        "nan weight": ([dem_tif, "--start", s, "--goal", g, "--weights", "1,nan,1"], "weights"),
        "huge weight": ([dem_tif, "--start", s, "--goal", g, "--weights", "1,1e300,1"], "weights"),
        "text weights": ([dem_tif, "--start", s, "--goal", g, "--weights", "a,b,c"], "numbers"),
        "bad start": ([dem_tif, "--start", "abc", "--goal", g], "X,Y"),
        "garbage raster": ([txt, "--start", s, "--goal", g], "cannot read"),
        "missing raster": ([tmp_path / "nope.tif", "--start", s, "--goal", g], "not found"),
        "no crs": ([nocrs, "--start", s, "--goal", g], "assume-crs"),
        "bad band": ([dem_tif, "--start", s, "--goal", g, "--band", "3"], "band"),
        "bad level": ([dem_tif, "--start", s, "--goal", g, "--level", "12"], "level"),
        "bad coords crs": ([dem_tif, "--start", s, "--goal", g, "--coords-crs", "EPSG:0"], "CRS"),
        "bad agl": ([dem_tif, "--start", s, "--goal", g, "--agl", "-5"], "agl"),
    }


def test_every_error_path_is_one_line_and_leaves_no_file(tmp_path, dem_tif):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.geojson").write_text("old")
    for name, (args, needle) in _error_cases(tmp_path, dem_tif).items():
        res = run([*args, "-o", out / "route.geojson", "--qgc-plan", out / "route.plan",
                   "--png", out / "r.png"])
        assert res.exit_code != 0, name
        msg = res.stderr.strip().splitlines()
        assert len(msg) == 1 and msg[0].startswith("Error:"), (name, res.stderr)
        assert needle.lower() in msg[0].lower(), (name, msg)
        assert "Traceback" not in res.output
        assert sorted(p.name for p in out.iterdir()) == ["keep.geojson"], name
        # an existing output is never clobbered by a failed run
        res = run([*args, "-o", out / "keep.geojson"])
        assert res.exit_code != 0 and (out / "keep.geojson").read_text() == "old", name


def _valid_ends(path, fr=((0.3, 0.25), (0.7, 0.8))):
    """Two valid cells near the given raster fractions, as raster-CRS coordinates."""
    with rasterio.open(path) as d:
        a = d.read(1, masked=True)
        ok = ~np.ma.getmaskarray(a)
        rr, cc = np.nonzero(ok)
        pts = []
        for fy, fx in fr:
            i = np.argmin(np.hypot(rr - fy * d.height, cc - fx * d.width))
            pts.append(d.xy(rr[i], cc[i]))
        return pts, a


REAL = REAL_DEMS


@pytest.mark.parametrize(("name", "extra"), REAL, ids=[r[0].split("/")[-1] for r in REAL])
def test_real_dems_plan_or_refuse(shared_data, tmp_path, name, extra):
    path = shared_data / "dem" / name
    (s, g), a = _valid_ends(path)
    args = [path, "--start", f"{s[0]},{s[1]}", "--goal", f"{g[0]},{g[1]}", "--coords-crs", "dem",
            "-o", tmp_path / "r.geojson", "--png", tmp_path / "r.png", "--agl", "30"]
    if extra:  # without georeference: refuse clearly first
        res = run(args)
        assert res.exit_code != 0 and "--assume-crs" in res.stderr and not (tmp_path / "r.geojson").exists()
    res = run(args + extra)
    assert res.exit_code == 0, res.output
    r = read_route(tmp_path / "r.geojson")
    scale = FOOT if name.endswith(".dem") else 1.0  # the USGS DEM is in feet
    zmax = float(a.max()) * scale
    zmin = float(a.min()) * scale
    terrain = np.array([w["terrain_m"] for w in r.waypoint_props], float)
    assert np.all((terrain >= zmin - 1) & (terrain <= zmax + 1))
    assert np.all(r.alt_amsl >= terrain + 30 - 0.01) and np.all(r.alt_amsl <= zmax + 30 + 1)
    assert min(w["min_clearance_m"] for w in r.waypoint_props[:-1]) >= 30 - 0.01
    if "wgs84" in name or name.endswith(".hgt"):
        assert "planning in EPSG:32610" in res.stderr


def test_feet_override_changes_altitudes(shared_data, tmp_path):
    path = shared_data / "dem/edge/sanfranciscos.dem"
    (s, g), _ = _valid_ends(path)
    base = [path, "--start", f"{s[0]},{s[1]}", "--goal", f"{g[0]},{g[1]}", "--coords-crs", "dem",
            "--agl", "0"]
    assert run([*base, "-o", tmp_path / "ft.geojson"]).exit_code == 0
    assert run([*base, "--z-units", "m", "--weights", "1,0,0", "--climb-weight", "0",
                "-o", tmp_path / "m.geojson"]).exit_code == 0
    res = run([*base, "--weights", "1,0,0", "--climb-weight", "0", "-o", tmp_path / "f2.geojson"])
    assert res.exit_code == 0
    rf, rm = read_route(tmp_path / "f2.geojson"), read_route(tmp_path / "m.geojson")
    # same planar route (planar distance only); altitudes scale by exactly one foot
    np.testing.assert_allclose(rf.xy, rm.xy)
    np.testing.assert_allclose(rf.alt_amsl, rm.alt_amsl * FOOT, rtol=1e-5, atol=0.01)


def test_help_names_units_and_frames():
    res = CliRunner().invoke(cli, ["plan-global", "--help"])
    assert res.exit_code == 0
    for word in ("LON,LAT", "metres", "AMSL", "--assume-crs", "UTM", "--z-units"):
        assert word in res.output


def test_rotated_geotransform_is_warped(tmp_path):
    from affine import Affine

    z = hills(80, 80)
    t = from_origin(X0, Y0, 30, 30) @ Affine.rotation(20)
    p = write_tif(tmp_path / "rot.tif", z, transform=t)
    res = run([p, "--start", lonlat(30, 20), "--goal", lonlat(60, 60), "-o", tmp_path / "r.geojson"])
    assert res.exit_code == 0, res.output
    assert "rotated" in res.stderr


def test_failed_late_write_removes_this_runs_outputs(dem_tif, tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    out = tmp_path / "o"
    res = run([dem_tif, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "-o", out / "route.geojson",
               "--png", out / "r.png", "--qgc-plan", out / "r.plan", "--wpl", blocker / "r.waypoints"])
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()  # nothing of the failed run remains, not even the directory it made


def test_heights_checked_on_every_cell(dem_tif, tmp_path):
    # plan-global checks the heights' plausibility in its coarse pass, on every cell: one
    # spike that a decimated read would likely miss is refused like a wrong unit
    z = hills()
    z[77, 93] = 25000.0
    p = write_tif(tmp_path / "spike.tif", z)
    res = run([p, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "-o", tmp_path / "r.geojson"])
    assert res.exit_code == 1 and "not terrain elevations" in res.stderr and "--z-units" in res.stderr
    assert not (tmp_path / "r.geojson").exists()
    cm = write_tif(tmp_path / "cm.tif", hills() * 100.0)  # centimetres without a unit
    res = run([cm, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "-o", tmp_path / "r.geojson"])
    assert res.exit_code == 1 and "not terrain elevations" in res.stderr
    # an explicit unit is the user's override, as before
    res = run([cm, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "--z-units", "m",
               "-o", tmp_path / "r.geojson"])
    assert res.exit_code == 0, res.output


def test_command_loads_no_jit_nor_unused_stacks(dem_tif, tmp_path):
    # the command's start-up is part of its time: planning a route loads neither numba nor
    # scipy nor matplotlib, and pymavlink only when a mission file is written
    import subprocess
    import sys

    code = ("import sys; from uavnav.cli.main import cli\n"
            "try:\n    cli(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print(' '.join(m for m in ('numba', 'scipy', 'matplotlib', 'pymavlink') if m in sys.modules))")
    base = ["plan-global", str(dem_tif), "--start", lonlat(20, 10), "--goal", lonlat(140, 170)]
    out = subprocess.run([sys.executable, "-c", code, *base, "-o", str(tmp_path / "a.geojson")],
                         capture_output=True, text=True, check=True)
    assert out.stdout.split() == [], out.stdout
    out = subprocess.run([sys.executable, "-c", code, *base, "-o", str(tmp_path / "b.geojson"), "--qgc-plan",
                          str(tmp_path / "b.plan")], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["pymavlink"], out.stdout


def test_route_file_layout(dem_tif, tmp_path):
    # written by json's C encoder: one top-level member per line, each feature on its own line
    out = tmp_path / "route.geojson"
    assert run([dem_tif, "--start", lonlat(20, 10), "--goal", lonlat(140, 170), "-o", out]).exit_code == 0
    text = out.read_text()
    doc = json.loads(text)
    lines = text.splitlines()
    assert lines[0] == "{" and lines[-1] == "}" and text.endswith("}\n")
    feature_lines = [ln for ln in lines if ln.startswith('  {"type": "Feature"')]
    assert len(feature_lines) == len(doc["features"]) > 2
    assert [json.loads(ln.rstrip(",")) for ln in feature_lines] == doc["features"]
