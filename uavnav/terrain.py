"""Terrain: a procedural digital elevation model (DEM) and its GeoTIFF storage.

A :class:`Heightfield` is a north-up grid of terrain heights in a projected CRS:
``z[i, j]`` is the orthometric height (metres AMSL) at the cell centre::

    x = west + (j + 0.5) * dx        (easting, metres in ``crs``)
    y = north - (i + 0.5) * dy       (northing)

Between centres the surface is the bilinear interpolant of the samples (clamped at
the border); the renderer, the occupancy of the ground truth and the DEM file all use
this one definition, so "terrain under an obstacle" means the same thing everywhere.

:func:`fractal_terrain` synthesises realistic relief by spectral synthesis
(fractional Brownian motion with a power-law spectrum) mixed with a ridged
component (``1 - |fBm|``, sharp crests and rounded valleys) and a valley-flattening
power curve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rasterio
from affine import Affine
from scipy import ndimage

from .errors import InputError
from .fileio import atomic_path
from .geo import as_crs, crs_to_string, lonlat_to_crs

DEM_NODATA = -9999.0


@dataclass
class Heightfield:
    """Terrain heights on a north-up grid (see module docstring for conventions).

    Attributes
    ----------
    z : ndarray, shape (ny, nx), float32
        Orthometric height (m AMSL) at cell centres; no NaN (nodata is filled).
    west, north : float
        Outer edges of the grid, metres in ``crs``.
    dx, dy : float
        Cell size east and south, metres (both positive).
    crs : str
        Projected CRS (``EPSG:n`` or WKT).
    valid : ndarray (ny, nx) bool or None
        False where the source DEM had nodata (filled from the nearest valid cell).
    """

    z: np.ndarray
    west: float
    north: float
    dx: float
    dy: float
    crs: str
    valid: np.ndarray | None = None

    @property
    def ny(self) -> int:
        return self.z.shape[0]

    @property
    def nx(self) -> int:
        return self.z.shape[1]

    @property
    def east(self) -> float:
        return self.west + self.nx * self.dx

    @property
    def south(self) -> float:
        return self.north - self.ny * self.dy

    @property
    def transform(self) -> Affine:
        return Affine(self.dx, 0.0, self.west, 0.0, -self.dy, self.north)

    def height(self, x, y) -> np.ndarray:
        """Bilinear terrain height (m AMSL) at map coordinates ``x, y`` (any shape)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        u = np.clip((x - self.west) / self.dx - 0.5, 0.0, self.nx - 1.0)
        v = np.clip((self.north - y) / self.dy - 0.5, 0.0, self.ny - 1.0)
        j0 = np.minimum(np.floor(u).astype(np.int64), self.nx - 2)
        i0 = np.minimum(np.floor(v).astype(np.int64), self.ny - 2)
        fu, fv = u - j0, v - i0
        z = self.z
        return ((z[i0, j0] * (1 - fu) + z[i0, j0 + 1] * fu) * (1 - fv)
                + (z[i0 + 1, j0] * (1 - fu) + z[i0 + 1, j0 + 1] * fu) * fv)

    def max_slope(self) -> float:
        """Lipschitz bound of the bilinear surface (|grad h| <= this everywhere), m/m."""
        gx = np.abs(np.diff(self.z.astype(np.float64), axis=1)).max() / self.dx
        gy = np.abs(np.diff(self.z.astype(np.float64), axis=0)).max() / self.dy
        return float(np.hypot(gx, gy))

    def contains(self, x, y) -> np.ndarray:
        x = np.asarray(x)
        y = np.asarray(y)
        return (x >= self.west) & (x <= self.east) & (y >= self.south) & (y <= self.north)


def _fbm_spectral(rng: np.random.Generator, ny: int, nx: int, cell: float,
                  hurst: float, lmax: float, lmin: float) -> np.ndarray:
    """Zero-mean unit-variance fBm by spectral synthesis: amplitude ~ k^-(H+1)."""
    ky = np.fft.fftfreq(ny, d=cell)[:, None]
    kx = np.fft.rfftfreq(nx, d=cell)[None, :]
    k = np.hypot(kx, ky)
    amp = np.zeros_like(k)
    band = k > 0
    amp[band] = k[band] ** (-(hurst + 1.0))
    # Roll off wavelengths above lmax (no single tilt dominating) and below lmin.
    amp *= 1.0 - np.exp(-((k * lmax) ** 4))
    amp *= np.exp(-((k * lmin) ** 2))
    spec = (rng.standard_normal(k.shape) + 1j * rng.standard_normal(k.shape)) * amp
    f = np.fft.irfft2(spec, s=(ny, nx))
    f -= f.mean()
    return f / (f.std() + 1e-12)


def fractal_terrain(nx: int, ny: int, cell: float, seed: int, relief: float = 380.0,
                    base: float = 60.0, hurst: float = 1.35, ridge_weight: float = 0.55,
                    valley_power: float = 1.6) -> np.ndarray:
    """Procedural terrain heights (m AMSL), shape (ny, nx), float32.

    Parameters
    ----------
    nx, ny : int
        Grid size (cells).
    cell : float
        Cell size, metres.
    seed : int
        Random seed (same seed, same terrain).
    relief : float
        Height difference between the lowest valley floor and the highest crest, m.
    base : float
        Height of the lowest point, m AMSL.
    hurst : float
        Hurst exponent of the fBm (0.7-0.9 looks like eroded hills).
    ridge_weight : float
        Weight of the ridged component (0: rounded hills, 1: sharp ridges).
    valley_power : float
        Exponent of the height curve; > 1 widens and flattens valley floors.
    """
    if nx < 8 or ny < 8 or cell <= 0:
        raise InputError("terrain needs at least 8x8 cells and a positive cell size")
    rng = np.random.default_rng(seed)
    # Synthesise on a grid 1.5x larger and crop, so the FFT's periodicity does not show.
    py, px = int(ny * 1.5) + 8, int(nx * 1.5) + 8
    lmax = 0.8 * max(nx, ny) * cell
    f1 = _fbm_spectral(rng, py, px, cell, hurst, lmax, 3.0 * cell)
    f2 = _fbm_spectral(rng, py, px, cell, hurst, lmax * 0.6, 3.0 * cell)
    # Soft absolute value: crests sharp at the 20-m scale, not cusps at the cell scale.
    ridged = 1.0 - np.sqrt(f2**2 + 0.05**2) / 2.5
    h = (1.0 - ridge_weight) * f1 + ridge_weight * 2.0 * ridged
    oy, ox = (py - ny) // 2, (px - nx) // 2
    # A light smoothing (0.7 cell) removes cell-scale cusps that real DEMs average out.
    h = ndimage.gaussian_filter(h, 0.7, mode="nearest")[oy:oy + ny, ox:ox + nx]
    h = (h - h.min()) / (h.max() - h.min())
    h = h ** valley_power
    return (base + relief * h).astype(np.float32)


def sample_heightfield(center_lon: float, center_lat: float, size_m: float, cell: float,
                       seed: int, crs: str = "EPSG:32610", **kwargs) -> Heightfield:
    """A square procedural DEM of side ``size_m`` centred on a WGS 84 lon/lat."""
    n = int(round(size_m / cell))
    cx, cy = lonlat_to_crs(crs, center_lon, center_lat)
    # Snap the grid to whole cells so the GeoTIFF's origin is a round number.
    west = float(np.round((float(cx[0]) - n * cell / 2) / cell) * cell)
    north = float(np.round((float(cy[0]) + n * cell / 2) / cell) * cell)
    z = fractal_terrain(n, n, cell, seed, **kwargs)
    return Heightfield(z=z, west=west, north=north, dx=cell, dy=cell, crs=crs_to_string(crs))


def write_dem(path, hf: Heightfield, nodata: float = DEM_NODATA, tags: dict | None = None) -> None:
    """Write a heightfield as a float32 GeoTIFF (deflate, predictor 3), atomically.

    Cells that were nodata in the source (``hf.valid == False``) are written as ``nodata``.
    """
    data = hf.z.astype(np.float32).copy()
    if hf.valid is not None:
        data[~hf.valid] = nodata
    profile = dict(
        driver="GTiff", width=hf.nx, height=hf.ny, count=1, dtype="float32",
        crs=as_crs(hf.crs), transform=hf.transform, nodata=nodata,
        compress="deflate", predictor=3, tiled=True, blockxsize=256, blockysize=256,
    )
    all_tags = {"UNITS": "metres", "VERTICAL_DATUM": "orthometric (metres AMSL)"}
    all_tags.update({k: str(v) for k, v in (tags or {}).items()})
    with atomic_path(path) as tmp, rasterio.open(tmp, "w", **profile) as dst:
        dst.write(data, 1)
        dst.update_tags(**all_tags)
        dst.set_band_description(1, "terrain height (m AMSL)")
        dst.update_tags(1, units="m")


def read_dem(path) -> Heightfield:
    """Read a DEM GeoTIFF (any GDAL raster) in a projected CRS with metre units.

    Nodata cells are filled from the nearest valid cell (and flagged in ``valid``).

    Raises
    ------
    InputError
        Unreadable file, no CRS, a geographic CRS (reproject first, e.g.
        ``gdalwarp -t_srs EPSG:32610``), a rotated grid, or no valid cell.
    """
    try:
        with rasterio.open(path) as src:
            if src.crs is None:
                raise InputError(f"{path}: the DEM has no CRS")
            if not src.crs.is_projected:
                raise InputError(f"{path}: the DEM's CRS is not projected ({crs_to_string(src.crs)}); "
                                 "reproject it to a metric CRS first, e.g. gdalwarp -t_srs EPSG:32610")
            t = src.transform
            if t.b != 0 or t.d != 0 or t.a <= 0 or t.e >= 0:
                raise InputError(f"{path}: only north-up, unrotated DEM grids are supported")
            z = src.read(1, masked=True).astype(np.float64)
            crs = crs_to_string(src.crs)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"cannot read DEM {path}: {exc}") from exc
    valid = ~np.ma.getmaskarray(z) & np.isfinite(z.filled(np.nan))
    if not valid.any():
        raise InputError(f"{path}: the DEM has no valid cell")
    if min(z.shape) < 2:
        raise InputError(f"{path}: the DEM must be at least 2x2 cells")
    zf = z.filled(np.nan)
    if not valid.all():
        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        zf = zf[tuple(idx)]
    return Heightfield(z=zf.astype(np.float32), west=t.c, north=t.f, dx=t.a, dy=-t.e, crs=crs,
                       valid=valid if not valid.all() else None)
