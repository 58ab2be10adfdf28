"""Reading DEMs: CRS handling, units, nodata, windows; the real rasters of ../shared/data."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from uavnav.errors import ConfigError, InputError
from uavnav.geo import as_crs
from uavnav.io.dem import FOOT, Dem, dem_on_grid, read_dem, utm_crs_for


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
    with pytest.raises(ConfigError, match="assume_crs") as err:
        Dem(p)
    assert err.value.field == "assume_crs" and "no CRS" in err.value.reason
    with Dem(p, assume_crs="EPSG:32610") as d:
        assert d.crs.to_epsg() == 32610
    with pytest.raises(ConfigError, match="band 2 does not exist") as err:
        Dem(write_tif(tmp_path / "b.tif", z), band=2)
    assert err.value.field == "band"
    bad = tmp_path / "bad.tif"
    bad.write_text("not a raster")
    with pytest.raises(InputError, match="cannot read"):
        Dem(bad)
    with pytest.raises(InputError, match="not found"):
        Dem(tmp_path / "missing.tif")
    with pytest.raises(ConfigError, match="not a CRS") as err:
        Dem(p, assume_crs="EPSG:999999")
    assert err.value.field == "assume_crs"
    with pytest.raises(ConfigError, match="unknown vertical unit") as err:
        Dem(p, assume_crs="EPSG:32610", z_units="furlong")
    assert err.value.field == "z_units"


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
    with pytest.raises(ConfigError, match="projected CRS in metres") as err:
        Dem(p, planning_crs="EPSG:4326")
    assert err.value.field == "planning_crs"


def ground_from_dem_reference(dem_path, crs, transform, shape):
    """The risk map's former ``ground_from_dem`` body (rasterio reproject, band 1)."""
    from rasterio.warp import Resampling, reproject

    out = np.full(shape, np.nan, np.float32)
    with rasterio.open(dem_path) as src:
        reproject(source=rasterio.band(src, 1), destination=out, src_nodata=src.nodata,
                  dst_transform=transform, dst_crs=as_crs(crs), dst_nodata=np.nan,
                  resampling=Resampling.average)
    return out


# The samples' risk-map grid (make pipeline: 2 m cells around the route), a coarser one
# that leaves the DEM, and one in another CRS.
SAMPLE_GRIDS = [
    ("EPSG:32610", from_origin(563570.0, 4130932.0, 2.0, 2.0), (178, 200)),
    ("EPSG:32610", from_origin(562900.0, 4131900.0, 7.0, 7.0), (420, 430)),
    ("EPSG:32611", from_origin(31800.0, 4144200.0, 5.0, 5.0), (120, 150)),
]


@pytest.mark.parametrize(("crs", "transform", "shape"), SAMPLE_GRIDS, ids=["riskmap", "beyond", "utm11"])
def test_dem_on_grid_is_the_former_ground_from_dem_bit_for_bit(samples, crs, transform, shape):
    ref = ground_from_dem_reference(samples / "dem.tif", crs, transform, shape)
    got = dem_on_grid(samples / "dem.tif", crs, transform, shape)
    assert got.dtype == np.float32 and got.shape == shape
    assert np.isfinite(ref).any()
    np.testing.assert_array_equal(got, ref)


def test_dem_on_grid_units_nodata_band_and_crs(tmp_path):
    z = np.full((40, 40), 1000.0)
    z[:10, :10] = -9999
    p = write_tif(tmp_path / "ft.tif", z, nodata=-9999, units="ft")
    grid = from_origin(560000.0, 4130000.0, 60.0, 60.0)  # 2 x 2 source cells per cell
    g = dem_on_grid(p, "EPSG:32610", grid, (25, 25))
    assert g[10, 10] == pytest.approx(304.8, rel=1e-6)  # feet to metres
    assert np.isnan(g[:5, :5]).all() and np.isfinite(g[5:20, 5:20]).all()  # nodata; inside
    assert np.isnan(g[20:, :]).all()  # beyond the raster
    assert dem_on_grid(p, "EPSG:32610", grid, (25, 25), z_units="m")[10, 10] == pytest.approx(1000.0)
    nocrs = write_tif(tmp_path / "nocrs.tif", z, crs=None, nodata=-9999)
    with pytest.raises(ConfigError, match="no CRS"):
        dem_on_grid(nocrs, "EPSG:32610", grid, (25, 25))
    g2 = dem_on_grid(nocrs, "EPSG:32610", grid, (25, 25), assume_crs="EPSG:32610", resampling="nearest")
    assert g2[10, 10] == pytest.approx(1000.0)
    with pytest.raises(ConfigError, match="resampling"):
        dem_on_grid(p, "EPSG:32610", grid, (25, 25), resampling="sideways")
    with pytest.raises(ConfigError, match="band"):
        dem_on_grid(p, "EPSG:32610", grid, (25, 25), band=2)


def test_read_dem_reads_through_dem(tmp_path, samples):
    """read_dem: the same heights, units and CRS as a Dem window over the whole raster."""
    hf = read_dem(samples / "dem.tif")
    with Dem(samples / "dem.tif") as d:
        np.testing.assert_array_equal(hf.z, d.read(0, d.height, 0, d.width))
        assert (hf.west, hf.north, hf.dx, hf.dy) == (d.transform.c, d.transform.f, d.dx, d.dy)
    assert hf.crs == "EPSG:32610" and hf.valid is None
    z = np.full((20, 30), 500.0)
    z[2, 3] = -1
    ft = read_dem(write_tif(tmp_path / "ft.tif", z, nodata=-1, units="ft"))
    assert ft.z[0, 0] == pytest.approx(500 * FOOT) and not ft.valid[2, 3] and ft.valid.sum() == 599
    assert ft.z[2, 3] == pytest.approx(500 * FOOT)  # filled from the nearest valid cell
    nocrs = write_tif(tmp_path / "nocrs.tif", z, crs=None)
    with pytest.raises(ConfigError, match="no CRS"):
        read_dem(nocrs)
    assert read_dem(nocrs, assume_crs="EPSG:32611").crs == "EPSG:32611"
    with pytest.raises(InputError, match="no valid cell"):
        read_dem(write_tif(tmp_path / "void.tif", np.full((4, 4), -1.0), nodata=-1))
    with pytest.raises(InputError, match="2x2"):
        read_dem(write_tif(tmp_path / "thin.tif", np.ones((1, 5))))


def test_read_dem_warps_a_geographic_dem_into_its_utm_zone(tmp_path):
    """A geographic DEM is read in the UTM zone of its centre (as plan-global plans it)."""
    z = np.add.outer(np.arange(60.0), np.arange(60.0))  # a tilted plane, 0-118 m
    p = write_tif(tmp_path / "g.tif", z, crs="EPSG:4326",
                  transform=from_origin(-122.35, 37.35, 1 / 1200, 1 / 1200))
    hf = read_dem(p)
    assert hf.crs == "EPSG:32610" and 60 < hf.dx < 100 and hf.dy == pytest.approx(hf.dx)
    assert hf.valid is not None and hf.valid.mean() > 0.8  # the warp's collar is filled
    assert np.isfinite(hf.z).all() and 0 <= hf.z.min() and hf.z.max() <= 118
    with Dem(p) as d:
        x, y = d.to_planning([-122.35 + 30.5 / 1200], [37.35 - 30.5 / 1200])
    assert hf.height(x, y)[0] == pytest.approx(61.0, abs=1.0)  # row 30 + col 30
