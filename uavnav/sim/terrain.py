"""Terrain: a procedural digital elevation model (DEM) (stored by :mod:`uavnav.io.dem`), cropping.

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

import numpy as np
from scipy import ndimage

from uavnav.errors import InputError
from uavnav.geo import crs_to_string, lonlat_to_crs
from uavnav.io.dem import Heightfield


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


def crop_heightfield(hf: Heightfield, xmin: float, xmax: float, ymin: float, ymax: float) -> Heightfield:
    """The cells of ``hf`` that cover the box [xmin, xmax] x [ymin, ymax] (map metres).

    Returns ``hf`` itself when the box covers it whole; ``valid`` is cropped alike.
    """
    j0 = max(int(np.floor((xmin - hf.west) / hf.dx)), 0)
    j1 = min(int(np.ceil((xmax - hf.west) / hf.dx)), hf.nx)
    i0 = max(int(np.floor((hf.north - ymax) / hf.dy)), 0)
    i1 = min(int(np.ceil((hf.north - ymin) / hf.dy)), hf.ny)
    if j1 - j0 >= hf.nx and i1 - i0 >= hf.ny:
        return hf
    return Heightfield(hf.z[i0:i1, j0:j1].copy(), hf.west + j0 * hf.dx, hf.north - i0 * hf.dy, hf.dx, hf.dy,
                       hf.crs, None if hf.valid is None else hf.valid[i0:i1, j0:j1].copy())
