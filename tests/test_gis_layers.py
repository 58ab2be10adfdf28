"""GIS-ready vector outputs, read back with GDAL (pyogrio) as QGIS / ogrinfo would.

Each field of route.geojson / local.geojson has one type (no list fields), the GeoPackage
holds one named layer per feature kind with one geometry type each, the readers read the
files back to the values written, and the .plan's geofence is the planning corridor.
"""

from __future__ import annotations

import json

import numpy as np
import pyogrio
import pytest
import shapely
from click.testing import CliRunner
from uavnav.cli.main import cli

from uavnav.geo import lonlat_to_crs
from uavnav.grid import GridSpec
from uavnav.io.localpath import LocalPath, read_local_geojson, write_local_geojson, write_local_gpkg
from uavnav.io.missions import corridor_fence
from uavnav.io.route import read_route

SAMPLE_START, SAMPLE_GOAL = "-122.2808,37.3215", "-122.2797,37.3210"


def _no_list_fields(path, layer=None):
    info = pyogrio.read_info(path, layer=layer)
    bad = [(f, t) for f, t in zip(info["fields"], info["dtypes"], strict=True) if "list" in str(t)]
    assert not bad, f"{path}: list-typed fields {bad}"
    return dict(zip(info["fields"], info["dtypes"], strict=True))


def _segment_distance(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (m) of points p (K, 2) to the polyline (M, 2), by projection on every segment."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("kmi,mi->km", p[:, None] - a[None], ab) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - q, axis=2).min(axis=1)


def test_plan_global_layers_gpkg_and_geofence(samples, tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["plan-global", str(samples / "dem.tif"), f"--start={SAMPLE_START}",
                                   f"--goal={SAMPLE_GOAL}", "-o", str(out / "route.geojson"), "--agl", "25",
                                   "--corridor", "4", "--gpkg", str(out / "route.gpkg"),
                                   "--qgc-plan", str(out / "route.plan")])
    assert res.exit_code == 0, res.output
    route = read_route(out / "route.geojson")
    types = _no_list_fields(out / "route.geojson")
    assert types["x"] == types["alt_amsl_m"] == "float64" and types["index"] == "int32"
    layers = dict(map(tuple, pyogrio.list_layers(out / "route.gpkg")))
    assert layers == {"path": "LineString", "waypoint": "Point", "path_vertex": "Point"}
    for name in layers:
        _no_list_fields(out / "route.gpkg", name)
    meta, _fids, _geoms, data = pyogrio.raw.read(out / "route.gpkg", layer="waypoint")
    vals = dict(zip(meta["fields"], data, strict=True))
    np.testing.assert_allclose(vals["x"], route.xy[:, 0], atol=1e-3)
    np.testing.assert_allclose(vals["alt_amsl_m"], route.alt_amsl, atol=1e-3)
    assert pyogrio.read_info(out / "route.gpkg", layer="path_vertex")["features"] == len(route.path_xy)
    assert pyogrio.read_info(out / "route.gpkg", layer="path")["crs"] == "EPSG:4326"
    # the geofence: the 4-cell (5 m cells) corridor around the refined path, containing the path
    plan = json.loads((out / "route.plan").read_text())
    (poly,) = plan["geoFence"]["polygons"]
    assert poly["inclusion"] is True and poly["version"] == 1
    lat, lon = np.array(poly["polygon"]).T
    fx, fy = lonlat_to_crs(route.crs, lon, lat)
    d = _segment_distance(np.column_stack([fx, fy]), route.path_xy)
    assert np.all(np.abs(d - 20.0) <= 20.0 * 0.05 + 0.01), (d.min(), d.max())
    fence = shapely.Polygon(np.column_stack([fx, fy]))
    assert fence.is_valid and fence.contains(shapely.MultiPoint(route.path_xy))


def test_corridor_fence_distance_and_orientation():
    path = np.array([[500000.0, 4100000.0], [500300.0, 4100000.0], [500300.0, 4100400.0]])
    fence = corridor_fence(path, 50.0, "EPSG:32610", tolerance=0.5)
    x, y = lonlat_to_crs("EPSG:32610", fence[:, 0], fence[:, 1])
    d = _segment_distance(np.column_stack([x, y]), path)
    assert np.all(np.abs(d - 50.0) <= 0.5 + 1e-6)
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area2 > 0  # counter-clockwise
    # the area of a 50 m buffer of a 700 m polyline with one right-angle corner: 2*50*700 + pi 50^2 - ...
    exact = 2 * 50 * 700 + np.pi * 50**2 - (50**2 - np.pi * 50**2 / 4)  # inner corner overlap removed
    assert abs(area2 / 2 - exact) / exact < 0.01


def _local_path(geoid):
    spec = GridSpec("EPSG:32610", 560000.0, 4130000.0, 90.0, 5.0, 60, 40, 16)
    t = np.arange(6) * 0.5
    xyz = np.column_stack([560010.0 + 2.5 * np.arange(6), np.full(6, 4129900.0), 140.0 + np.arange(6)])
    cells = np.array([[9, 20, 2], [9, 20, 3], [10, 20, 4]])
    cxyz = np.array([spec.index_to_world(c) for c in cells]).reshape(-1, 3)
    return LocalPath(spec=spec, t=t, xyz=xyz, speed=np.linspace(0, 5, 6), vertices=xyz[[0, -1]],
                     stops=[1], cells=cells, cells_xyz=cxyz, cells_risk=np.array([0.1, 0.25, 0.5]),
                     geoid_offset=geoid)


@pytest.mark.parametrize("geoid", [-32.0, None])
def test_local_geojson_and_gpkg_types_and_round_trip(tmp_path, geoid):
    lp = _local_path(geoid)
    write_local_geojson(tmp_path / "local.geojson", lp)
    write_local_gpkg(tmp_path / "local.gpkg", lp)
    types = _no_list_fields(tmp_path / "local.geojson")
    assert types["stop_and_turn"] == "bool" and types["k"] == "int32" and types["risk"] == "float64"
    layers = dict(map(tuple, pyogrio.list_layers(tmp_path / "local.gpkg")))
    z = " Z" if geoid is not None else ""
    assert layers == {"path": "LineString" + z, "waypoint": "Point", "path_vertex": "Point", "cell": "Point"}
    for name in layers:
        _no_list_fields(tmp_path / "local.gpkg", name)
    assert pyogrio.read_info(tmp_path / "local.gpkg", layer="cell")["features"] == 3
    back = read_local_geojson(tmp_path / "local.geojson")
    np.testing.assert_allclose(back.xyz, lp.xyz, atol=1e-3)
    np.testing.assert_allclose(back.t, lp.t, atol=1e-3)
    np.testing.assert_array_equal(back.cells, lp.cells)
    np.testing.assert_allclose(back.cells_risk, lp.cells_risk, atol=1e-4)
    assert back.stops == [1] and back.geoid_offset == geoid
    doc = json.loads((tmp_path / "local.geojson").read_text())
    line = next(f for f in doc["features"] if f["geometry"]["type"] == "LineString")
    dims = {len(c) for c in line["geometry"]["coordinates"]}
    assert dims == ({3} if geoid is not None else {2})
    assert doc["properties"]["coordinates_height"].startswith("ellipsoidal" if geoid is not None else "none")
