"""Clearance of straight flight legs over the *source* elevation raster, measured independently.

A safety claim ("every leg clears the terrain by ``agl``") is checked here against the DEM as
the user gave it — its own cells, CRS, band, vertical units and nodata — never against the
planner's resampled model, and with no code shared with the planners. A leg's terrain is the
maximum of every source cell the leg's ground track touches (a conservative supercover: the
track, densified to chords of a quarter pixel in the source raster, claims every cell it
enters), so a peak between two samples of the planner's grid still counts.

Frames: leg end points are metres in a projected ``crs`` (the route's planning CRS);
altitudes and the returned terrain heights are metres of the DEM's vertical datum (AMSL for
the usual orthometric DEMs). A leg over a nodata or non-finite cell has no measured
clearance: ``LegClearance.nodata`` counts those cells and ``clearance`` is NaN.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import rasterio
from rasterio.warp import transform as warp_transform

from uavnav.errors import InputError
from uavnav.geo import as_crs

#: Vertical-unit names (band ``units`` metadata) and their size in metres.
_UNIT_M = {"": 1.0, "m": 1.0, "metre": 1.0, "meter": 1.0, "metres": 1.0, "meters": 1.0,
           "ft": 0.3048, "foot": 0.3048, "feet": 0.3048, "international foot": 0.3048,
           "us-ft": 1200 / 3937, "ftus": 1200 / 3937, "us survey foot": 1200 / 3937,
           "us_survey_foot": 1200 / 3937, "foot_us": 1200 / 3937}
_STEP_PX = 0.25  # chord length of the densified track, source pixels


@dataclass(frozen=True)
class LegClearance:
    """One straight leg measured against the source raster.

    Attributes
    ----------
    max_terrain : float
        Highest source cell under the leg's ground track (m, the DEM's vertical datum); NaN
        when the leg leaves the raster or crosses only nodata.
    clearance : float
        Lowest altitude along the leg minus ``max_terrain`` (m); conservative: the lower end
        point's altitude is used for the whole leg. NaN when not measurable.
    cells : int
        Source cells the ground track touches.
    nodata : int
        Of those, cells that are nodata, masked or non-finite (impassable).
    outside : bool
        Part of the leg lies outside the raster.
    """

    max_terrain: float
    clearance: float
    cells: int
    nodata: int
    outside: bool

    @property
    def measured(self) -> bool:
        return bool(np.isfinite(self.clearance)) and self.nodata == 0 and not self.outside


def _to_metres(src, band: int, z_units: str | None):
    """``(unit, scale, offset)``: metres = (raw * scale + offset) * unit."""
    if z_units is not None and z_units != "auto":
        key = z_units.strip().lower()
    else:
        key = (src.units[band - 1] or "").strip().lower() if src.units else ""
    if key not in _UNIT_M:
        raise InputError(f"{src.name}: unknown vertical unit {key!r} of band {band}")
    scale = src.scales[band - 1] if src.scales else 1.0
    offset = src.offsets[band - 1] if src.offsets else 0.0
    return _UNIT_M[key], scale, offset


def _track_pixels(src, a_xy, b_xy, crs) -> np.ndarray:
    """Fractional (col, row) pixel coordinates of the leg's ground track, densely sampled."""
    dst = as_crs(src.crs)
    # a first, coarse pass fixes the sampling density in source pixels
    ex, ey = warp_transform(as_crs(crs), dst, [a_xy[0], b_xy[0]], [a_xy[1], b_xy[1]])
    inv = ~src.transform
    c0, r0 = inv @ (ex[0], ey[0])
    c1, r1 = inv @ (ex[1], ey[1])
    n = int(np.ceil(np.hypot(c1 - c0, r1 - r0) / _STEP_PX)) + 1
    # the track is straight in the planning CRS; its image in the source CRS may curve
    s = np.linspace(0.0, 1.0, max(n, 2))
    x = a_xy[0] + s * (b_xy[0] - a_xy[0])
    y = a_xy[1] + s * (b_xy[1] - a_xy[1])
    sx, sy = warp_transform(as_crs(crs), dst, x, y)
    a, b, c, d, e, f = inv.a, inv.b, inv.c, inv.d, inv.e, inv.f
    sx, sy = np.asarray(sx), np.asarray(sy)
    return np.column_stack([a * sx + b * sy + c, d * sx + e * sy + f])


def _crossed_cells(px: np.ndarray) -> np.ndarray:
    """(row, col) of every cell the polyline through ``px`` (fractional (col, row)) passes through.

    Exact for the polyline: each chord is cut where it crosses a grid line and the cell of
    every piece's midpoint is taken, so a cell the track enters by any amount counts, and
    one it only touches at a corner does not.
    """
    p, q = px[:-1], px[1:]
    d = q - p
    ts = [np.zeros(len(p)), np.ones(len(p))]
    for axis in (0, 1):
        lo, hi = np.minimum(p[:, axis], q[:, axis]), np.maximum(p[:, axis], q[:, axis])
        line = np.floor(hi)  # chords are < 1 px: at most one grid line strictly inside
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = (line - p[:, axis]) / d[:, axis]
        ts.append(np.where((line > lo) & (line < hi), tc, np.nan))
    ts = np.sort(np.column_stack(ts), axis=1)  # NaN last
    a, b = ts[:, :-1], ts[:, 1:]
    ok = np.isfinite(a) & np.isfinite(b) & (b - a > 1e-12)
    tm = 0.5 * (a + b)
    pts = p[:, None, :] + tm[..., None] * d[:, None, :]
    pts = pts[ok]
    return np.unique(np.column_stack([np.floor(pts[:, 1]), np.floor(pts[:, 0])]).astype(np.int64), axis=0)


def leg_clearances(dem_path: str | os.PathLike, xy: np.ndarray, alt: np.ndarray, crs, *,
                   band: int = 1, z_units: str | None = None, assume_crs=None) -> list[LegClearance]:
    """Measure every leg ``xy[i] -> xy[i+1]`` flown at ``alt`` against the source raster.

    Parameters
    ----------
    dem_path : path
        The elevation raster as the user gave it.
    xy : (N, 2) array
        Waypoints, metres in ``crs``.
    alt : (N,) array
        Flight altitude at each waypoint (m, the DEM's vertical datum).
    crs : CRS-like
        CRS of ``xy``.
    band, z_units, assume_crs
        How the raster's heights are read: band (1-based), vertical units (``None``/"auto":
        the band's metadata, else metres), CRS for a raster without one.

    Returns
    -------
    list of LegClearance, one per leg (N - 1).
    """
    xy = np.asarray(xy, float)
    alt = np.asarray(alt, float)
    out = []
    try:
        with rasterio.open(dem_path) as src:
            src_crs_holder = _geometry(src, assume_crs)
            if not 1 <= band <= src.count:
                raise InputError(f"{dem_path}: no band {band} (the raster has {src.count})")
            units = _to_metres(src, band, z_units)
            for i in range(len(xy) - 1):
                out.append(_one_leg(src, src_crs_holder, band, units, xy[i], xy[i + 1],
                                    min(alt[i], alt[i + 1]), crs))
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"cannot read DEM {dem_path}: {exc}") from None
    return out


def _geometry(src, assume_crs):
    """The raster's geometry; ``assume_crs`` (as the planner was told) replaces its CRS."""
    if assume_crs is not None:
        return _WithCrs(src, as_crs(assume_crs))
    if src.crs is None:
        raise InputError(f"{src.name}: the raster has no CRS")
    return src


class _WithCrs:
    """A dataset's geometry with an assumed CRS (for rasters that carry none)."""

    def __init__(self, src, crs):
        self.crs, self.transform, self.width, self.height = crs, src.transform, src.width, src.height


def _one_leg(src, geom, band, units, a, b, alt_low, crs) -> LegClearance:
    px = _track_pixels(geom, a, b, crs)
    cells = _crossed_cells(px)
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < src.height) & (cells[:, 1] >= 0) & (cells[:, 1] < src.width)
    outside = bool((~inside).any())
    cells = cells[inside]
    if len(cells) == 0:
        return LegClearance(np.nan, np.nan, 0, 0, True)
    r0, c0 = cells.min(axis=0)
    r1, c1 = cells.max(axis=0) + 1
    win = rasterio.windows.Window(int(c0), int(r0), int(c1 - c0), int(r1 - r0))
    z = src.read(band, window=win, masked=True)
    vals = z[cells[:, 0] - r0, cells[:, 1] - c0]
    bad = np.ma.getmaskarray(vals) | ~np.isfinite(np.ma.filled(vals.astype(float), np.nan))
    unit, scale, offset = units
    good = (np.ma.filled(vals.astype(float), np.nan)[~bad] * scale + offset) * unit
    zmax = float(good.max()) if good.size else np.nan
    clear = float(alt_low - zmax) if np.isfinite(zmax) else np.nan
    return LegClearance(zmax, clear, int(len(cells)), int(bad.sum()), outside)


def terrain_at(dem_path: str | os.PathLike, xy: np.ndarray, crs, *, band: int = 1,
               z_units: str | None = None, assume_crs=None) -> np.ndarray:
    """Height (m, the DEM's vertical datum) of the source cell containing each point; NaN on nodata."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    with rasterio.open(dem_path) as src:
        geom = _geometry(src, assume_crs)
        unit, scale, offset = _to_metres(src, band, z_units)
        sx, sy = warp_transform(as_crs(crs), as_crs(geom.crs), xy[:, 0], xy[:, 1])
        inv = ~src.transform
        col = np.floor(inv.a * np.asarray(sx) + inv.b * np.asarray(sy) + inv.c).astype(np.int64)
        row = np.floor(inv.d * np.asarray(sx) + inv.e * np.asarray(sy) + inv.f).astype(np.int64)
        out = np.full(len(xy), np.nan)
        ok = (row >= 0) & (row < src.height) & (col >= 0) & (col < src.width)
        for k in np.flatnonzero(ok):
            v = src.read(band, window=rasterio.windows.Window(int(col[k]), int(row[k]), 1, 1), masked=True)
            if not np.ma.getmaskarray(v)[0, 0] and np.isfinite(float(v.astype(float).filled(np.nan)[0, 0])):
                out[k] = (float(v[0, 0]) * scale + offset) * unit
    return out
