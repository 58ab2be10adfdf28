"""Reading DEMs: CRS handling, units, nodata, windows; the real rasters of ../shared/data."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from uavnav.errors import InputError
from uavnav.io.dem import FOOT, Dem, utm_crs_for


def write_tif(path, z, crs="EPSG:32610", transform=None, nodata=None, units=None, dtype="float32"):
    transform = transform or from_origin(560000.0, 4130000.0, 30.0, 30.0)
    with rasterio.open(path, "w", driver="GTiff", width=z.shape[1], height=z.shape[0], count=1,
                       dtype=dtype, crs=crs, transform=transform, nodata=nodata) as ds:
        ds.write(z.astype(dtype), 1)
        if units:
            ds.set_band_unit(1, units)
    return path


def test_projected_window_and_decimated(tmp_path):
    z = np.random.default_rng(0).uniform(0, 500, (120, 90))
    p = write_tif(tmp_path / "d.tif", z, transform=from_origin(560000, 4130000, 20.0, 30.0))
    with Dem(p) as d:
        assert not d.reprojected and d.crs.to_epsg() == 32610
        assert (d.dx, d.dy) == (20.0, 30.0)  # non-square pixels kept
        np.testing.assert_allclose(d.read(10, 40, 5, 60), z[10:40, 5:60], rtol=1e-6)
        assert d.read(-5, 3, 85, 200).shape == (3, 5)  # clipped to the raster
        dec, f = d.read_decimated(30)
        assert max(dec.shape) <= 30 and f == pytest.approx(4.0)
        x, y = d.rowcol_to_xy(10.5, 5.5)
        assert (x, y) == (560000 + 5.5 * 20, 4130000 - 10.5 * 30)
        r, c = d.xy_to_rowcol(x, y)
        assert (r, c) == pytest.approx((10.5, 5.5))


def test_nodata_and_nan_become_nan(tmp_path):
    z = np.full((20, 20), 100.0)
    z[3, 4] = -9999
    z[5, 6] = np.nan
    with Dem(write_tif(tmp_path / "n.tif", z, nodata=-9999)) as d:
        a = d.read(0, 20, 0, 20)
    assert np.isnan(a[3, 4]) and np.isnan(a[5, 6]) and np.isfinite(a).sum() == 398


@pytest.mark.parametrize(("unit", "factor"), [("ft", FOOT), ("US survey foot", 1200 / 3937), ("m", 1.0),
                                              (None, 1.0)])
def test_vertical_units_from_metadata(tmp_path, unit, factor):
    z = np.full((16, 16), 1000.0)
    with Dem(write_tif(tmp_path / "u.tif", z, units=unit)) as d:
        assert d.read(0, 16, 0, 16)[0, 0] == pytest.approx(1000.0 * factor, rel=1e-6)
    with Dem(write_tif(tmp_path / "u.tif", z, units=unit), z_units="ft") as d:
        assert d.read(0, 16, 0, 16)[0, 0] == pytest.approx(304.8, rel=1e-6)


def test_geographic_raster_is_planned_in_utm(tmp_path):
    z = np.random.default_rng(1).uniform(0, 100, (60, 60))
    p = write_tif(tmp_path / "g.tif", z, crs="EPSG:4326",
                  transform=from_origin(-122.35, 37.35, 1 / 1200, 1 / 1200), dtype="int16")
    with Dem(p) as d:
        assert d.reprojected and d.crs.to_epsg() == 32610
        assert 60 < d.dx < 100 and d.dx == pytest.approx(d.dy)
        x, y = d.to_planning([-122.33], [37.33])
        r, c = d.xy_to_rowcol(x, y)
        assert 0 < r[0] < d.height and 0 < c[0] < d.width
        a = d.read(0, d.height, 0, d.width)
        assert np.nanmax(a) <= 100 and np.isfinite(a).mean() > 0.8


def test_utm_zone():
    assert utm_crs_for(-122.3, 37.3).to_epsg() == 32610
    assert utm_crs_for(9.8, 46.8).to_epsg() == 32632
    assert utm_crs_for(151.2, -33.9).to_epsg() == 32756


def test_refusals(tmp_path):
    z = np.full((16, 16), 1.0)
    p = write_tif(tmp_path / "nocrs.tif", z, crs=None)
    with pytest.raises(InputError, match="assume-crs"):
        Dem(p)
    with Dem(p, assume_crs="EPSG:32610") as d:
        assert d.crs.to_epsg() == 32610
    with pytest.raises(InputError, match="band"):
        Dem(write_tif(tmp_path / "b.tif", z), band=2)
    bad = tmp_path / "bad.tif"
    bad.write_text("not a raster")
    with pytest.raises(InputError, match="cannot read"):
        Dem(bad)
    with pytest.raises(InputError, match="not found"):
        Dem(tmp_path / "missing.tif")
    with pytest.raises(InputError, match="not a CRS"):
        Dem(p, assume_crs="EPSG:999999")


def test_real_dems(shared_data):
    dem = shared_data / "dem"
    with Dem(dem / "edge/sanfranciscos.dem") as d:  # USGS ASCII DEM, NAD27 UTM 10, feet
        assert d.z_units == "ft" and d.crs.to_epsg() == 26710
        a = d.read(0, d.height, 0, d.width)
        assert np.nanmax(a) == pytest.approx(1314 * FOOT, abs=0.01)
        assert np.isnan(a).sum() > 1000  # the skewed quadrangle's collar is nodata
    with Dem(dem / "lahonda/N37W123.hgt") as d:
        assert d.reprojected and d.crs.to_epsg() == 32610
    with pytest.raises(InputError, match="no CRS"):
        Dem(dem / "edge/hugo_site.asc")
    with pytest.raises(InputError, match="unusable CRS"):
        Dem(dem / "edge/whitebox_DEM.tif")
    with Dem(dem / "edge/whitebox_DEM.tif", assume_crs="EPSG:32617") as d:
        assert d.dx != d.dy  # 89.98 x 90.02 m pixels
    with Dem(dem / "swiss/davosdorf.tif") as d:
        assert d.crs.to_epsg() == 21781 and not d.reprojected


def test_feet_projected_crs_is_planned_in_metres(tmp_path):
    # NAD83 / California zone 3 (ftUS): horizontal feet -> warped to UTM so cells are metres
    z = np.full((40, 40), 100.0)
    p = write_tif(tmp_path / "spft.tif", z, crs="EPSG:2227",
                  transform=from_origin(6000000, 2000000, 100, 100))
    with Dem(p) as d:
        assert d.reprojected and d.crs.to_epsg() == 32610
        assert d.dx == pytest.approx(100 * 1200 / 3937, rel=0.05)
    with pytest.raises(InputError, match="projected CRS in metres"):
        Dem(p, planning_crs="EPSG:4326")
