"""The independent clearance checker: legs measured against the source raster's own cells."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from uavnav.clearance import leg_clearances
from uavnav.geo import lonlat_to_crs


def _write(path, z, transform, crs, nodata=None, units=None):
    with rasterio.open(path, "w", driver="GTiff", width=z.shape[1], height=z.shape[0], count=1,
                       dtype=z.dtype, crs=crs, transform=transform, nodata=nodata) as dst:
        dst.write(z, 1)
        if units:
            dst.units = (units,)
    return path


def _brute_force_max(z, transform, crs_src, xy, crs_xy, n=20000):
    """Highest cell under a leg by very dense sampling (an independent reference)."""
    from rasterio.warp import transform as warp

    s = np.linspace(0, 1, n)
    x = xy[0, 0] + s * (xy[1, 0] - xy[0, 0])
    y = xy[0, 1] + s * (xy[1, 1] - xy[0, 1])
    sx, sy = warp(crs_xy, crs_src, x, y)
    col = (~transform).a * np.asarray(sx) + (~transform).b * np.asarray(sy) + (~transform).c
    row = (~transform).d * np.asarray(sx) + (~transform).e * np.asarray(sy) + (~transform).f
    return float(z[np.floor(row).astype(int), np.floor(col).astype(int)].max())


def test_a_narrow_peak_on_a_geographic_raster_is_seen(tmp_path):
    # 3 arc-second cells, one 300 m spike just beside the leg's track
    z = np.full((200, 200), 100.0, np.float32)
    z[101, 97] = 400.0
    t = from_origin(-122.40, 37.45, 3 / 3600, 3 / 3600)
    dem = _write(tmp_path / "geo.tif", z, t, "EPSG:4326")
    lon0, lat0 = t @ (20.5, 101.5)
    lon1, lat1 = t @ (180.5, 101.5)
    x, y = lonlat_to_crs("EPSG:32610", [lon0, lon1], [lat0, lat1])
    xy = np.column_stack([x, y])
    (leg,) = leg_clearances(dem, xy, np.array([460.0, 470.0]), "EPSG:32610")
    ref = _brute_force_max(z, t, "EPSG:4326", xy, "EPSG:32610")
    assert ref == 400.0
    assert leg.max_terrain == 400.0 and leg.clearance == pytest.approx(60.0)
    assert leg.measured and leg.cells > 160


def test_the_measure_is_never_below_dense_sampling(tmp_path):
    rng = np.random.default_rng(3)
    z = (rng.random((120, 150)) * 300).astype(np.float32)
    t = from_origin(500000.0, 4100000.0, 30.0, 30.0)
    dem = _write(tmp_path / "utm.tif", z, t, "EPSG:32610")
    for _ in range(20):
        a = np.array([500000 + rng.uniform(100, 4400), 4100000 - rng.uniform(100, 3500)])
        b = np.array([500000 + rng.uniform(100, 4400), 4100000 - rng.uniform(100, 3500)])
        xy = np.vstack([a, b])
        (leg,) = leg_clearances(dem, xy, np.array([1000.0, 1000.0]), "EPSG:32610")
        assert leg.max_terrain >= _brute_force_max(z, t, "EPSG:32610", xy, "EPSG:32610")


def test_nodata_outside_and_units(tmp_path):
    z = np.full((50, 50), 10.0, np.float32)
    z[:, 25] = -9999.0
    t = from_origin(0.0, 500.0, 10.0, 10.0)
    dem = _write(tmp_path / "wall.tif", z, t, "EPSG:32610", nodata=-9999.0)
    xy = np.array([[55.0, 250.0], [445.0, 250.0], [445.0, 900.0]])
    a, b = leg_clearances(dem, xy, np.array([100.0, 100.0, 100.0]), "EPSG:32610")
    assert a.nodata > 0 and not a.measured
    assert b.outside and not b.measured
    feet = _write(tmp_path / "ft.tif", np.full((50, 50), 100.0, np.float32), t, "EPSG:32610", units="ft")
    (c,) = leg_clearances(feet, xy[:2], np.array([100.0, 100.0]), "EPSG:32610")
    assert c.max_terrain == pytest.approx(30.48) and c.clearance == pytest.approx(69.52)
