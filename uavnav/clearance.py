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


def _track_pixels(src, p: np.ndarray, q: np.ndarray, crs) -> list[np.ndarray]:
    """Per leg ``p[i] -> q[i]`` ((m, 2) metres in ``crs``), fractional (col, row) pixel coordinates
    of its ground track, densely sampled (two coordinate transforms for all the legs)."""
    dst = as_crs(src.crs)
    inv = ~src.transform
    a, b, c, d, e, f = inv.a, inv.b, inv.c, inv.d, inv.e, inv.f
    # a first, coarse pass (the end points) fixes each leg's sampling density in source pixels
    ends = np.concatenate([p, q])
    ex, ey = warp_transform(as_crs(crs), dst, ends[:, 0], ends[:, 1])
    ex, ey = np.asarray(ex), np.asarray(ey)
    col, row = a * ex + b * ey + c, d * ex + e * ey + f
    m = len(p)
    n = np.ceil(np.hypot(col[m:] - col[:m], row[m:] - row[:m]) / _STEP_PX).astype(np.int64) + 1
    n = np.maximum(n, 2)
    # the track is straight in the planning CRS; its image in the source CRS may curve
    s = np.concatenate([np.linspace(0.0, 1.0, k) for k in n])
    leg = np.repeat(np.arange(m), n)
    x = p[leg, 0] + s * (q[leg, 0] - p[leg, 0])
    y = p[leg, 1] + s * (q[leg, 1] - p[leg, 1])
    sx, sy = warp_transform(as_crs(crs), dst, x, y)
    sx, sy = np.asarray(sx), np.asarray(sy)
    px = np.column_stack([a * sx + b * sy + c, d * sx + e * sy + f])
    return np.split(px, np.cumsum(n)[:-1])


def _crossed_cells(pxs: list[np.ndarray]) -> list[np.ndarray]:
    """Per polyline in ``pxs`` (fractional (col, row)), (row, col) of every cell it passes through,
    sorted by (row, col).

    Exact for the polyline: each chord is cut where it crosses a grid line and the cell of
    every piece's midpoint is taken, so a cell the track enters by any amount counts, and
    one it only touches at a corner does not. All polylines are cut in one pass.
    """
    leg = np.concatenate([np.full(len(px) - 1, i) for i, px in enumerate(pxs)])
    p = np.concatenate([px[:-1] for px in pxs])
    q = np.concatenate([px[1:] for px in pxs])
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
    owner = np.broadcast_to(leg[:, None], ok.shape)[ok]
    row, col = np.floor(pts[:, 1]).astype(np.int64), np.floor(pts[:, 0]).astype(np.int64)
    if not len(row):
        return [np.zeros((0, 2), np.int64) for _ in pxs]
    # one int64 key per (leg, row, col), sorted and deduplicated in one pass
    r0, c0 = row.min(), col.min()
    nr, nc = row.max() - r0 + 1, col.max() - c0 + 1
    key = np.unique((owner * nr + (row - r0)) * nc + (col - c0))
    cells = np.column_stack([key // (nr * nc), (key // nc) % nr + r0, key % nc + c0])
    cuts = np.searchsorted(cells[:, 0], np.arange(1, len(pxs)))
    return [c[:, 1:] for c in np.split(cells, cuts)]


class SourceRaster:
    """The elevation raster as the user gave it, opened once for many measurements.

    Cells are read through a cache of 512 x 512 windows, so a route's legs and points cost one
    read per window they touch (the values are those of a per-leg read: same cells, same mask).
    Use as a context manager; :func:`leg_clearances` and :func:`terrain_at` open one per call.

    Parameters
    ----------
    dem_path : path
    band, z_units, assume_crs
        How the raster's heights are read: band (1-based), vertical units (``None``/"auto":
        the band's metadata, else metres), CRS for a raster without one.
    """

    TILE = 512

    def __init__(self, dem_path: str | os.PathLike, *, band: int = 1, z_units: str | None = None,
                 assume_crs=None):
        self.path = dem_path
        try:
            self.src = rasterio.open(dem_path)
        except rasterio.errors.RasterioIOError as exc:
            raise InputError(f"cannot read DEM {dem_path}: {exc}") from None
        try:
            self.geom = _geometry(self.src, assume_crs)
            if not 1 <= band <= self.src.count:
                raise InputError(f"{dem_path}: no band {band} (the raster has {self.src.count})")
            self.band = band
            self.units = _to_metres(self.src, band, z_units)
        except BaseException:
            self.src.close()
            raise
        self._tiles: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._tracks: dict[tuple, list[np.ndarray]] = {}  # cells under legs already measured

    def __enter__(self) -> SourceRaster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.src.close()
        self._tiles.clear()
        self._tracks.clear()

    def _tile(self, ti: int, tj: int) -> tuple[np.ndarray, np.ndarray]:
        """(heights in metres, bad = nodata / masked / non-finite) of one cached window."""
        key = (ti, tj)
        if key not in self._tiles:
            t = self.TILE
            r0, c0 = ti * t, tj * t
            win = rasterio.windows.Window(c0, r0, min(t, self.src.width - c0), min(t, self.src.height - r0))
            try:
                z = self.src.read(self.band, window=win, masked=True)
            except rasterio.errors.RasterioIOError as exc:
                raise InputError(f"cannot read DEM {self.path}: {exc}") from None
            raw = np.ma.filled(z.astype(float), np.nan)
            bad = np.ma.getmaskarray(z) | ~np.isfinite(raw)
            unit, scale, offset = self.units
            self._tiles[key] = ((raw * scale + offset) * unit, bad)
        return self._tiles[key]

    def cells(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(heights m, bad) of source cells (rows, cols), all inside the raster."""
        t = self.TILE
        z = np.empty(len(rows))
        bad = np.empty(len(rows), bool)
        key = (rows // t) * (self.src.width // t + 1) + cols // t
        order = np.argsort(key, kind="stable")
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, np.int64)
        for a, b in zip(starts, np.r_[starts[1:], len(ks)], strict=True):
            idx = order[a:b]
            ti, tj = int(rows[idx[0]] // t), int(cols[idx[0]] // t)
            zt, bt = self._tile(ti, tj)
            lr, lc = rows[idx] - ti * t, cols[idx] - tj * t
            z[idx], bad[idx] = zt[lr, lc], bt[lr, lc]
        return z, bad

    def legs(self, xy: np.ndarray, alt: np.ndarray, crs) -> list[LegClearance]:
        """Every leg ``xy[i] -> xy[i+1]`` flown at ``alt`` (see :func:`leg_clearances`)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        alt = np.asarray(alt, float)
        return self.segments(xy[:-1], xy[1:], np.minimum(alt[:-1], alt[1:]), crs)

    def segments(self, p: np.ndarray, q: np.ndarray, alt_low: np.ndarray, crs) -> list[LegClearance]:
        """Legs ``p[i] -> q[i]`` ((m, 2) metres in ``crs``) whose lower end flies at ``alt_low[i]`` m."""
        p = np.asarray(p, float).reshape(-1, 2)
        q = np.asarray(q, float).reshape(-1, 2)
        if len(p) == 0:
            return []
        h, w = self.src.height, self.src.width
        key = (p.tobytes(), q.tobytes(), str(crs))  # the same legs at other altitudes: same cells
        if key not in self._tracks:
            self._tracks[key] = _crossed_cells(_track_pixels(self.geom, p, q, crs))
        per_leg = self._tracks[key]
        inside = [(c[:, 0] >= 0) & (c[:, 0] < h) & (c[:, 1] >= 0) & (c[:, 1] < w) for c in per_leg]
        cells = np.concatenate([c[m] for c, m in zip(per_leg, inside, strict=True)])
        z, bad = self.cells(cells[:, 0], cells[:, 1])
        out = []
        k = 0
        for i, m in enumerate(inside):
            n = int(m.sum())
            outside = bool((~m).any())
            if n == 0:
                out.append(LegClearance(np.nan, np.nan, 0, 0, True))
                continue
            zi, bi = z[k:k + n], bad[k:k + n]
            k += n
            good = zi[~bi]
            zmax = float(good.max()) if good.size else np.nan
            clear = float(alt_low[i] - zmax) if np.isfinite(zmax) else np.nan
            out.append(LegClearance(zmax, clear, n, int(bi.sum()), outside))
        return out

    def terrain(self, xy: np.ndarray, crs) -> np.ndarray:
        """Height (m) of the source cell containing each point; NaN on nodata or outside."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        sx, sy = warp_transform(as_crs(crs), as_crs(self.geom.crs), xy[:, 0], xy[:, 1])
        inv = ~self.src.transform
        col = np.floor(inv.a * np.asarray(sx) + inv.b * np.asarray(sy) + inv.c).astype(np.int64)
        row = np.floor(inv.d * np.asarray(sx) + inv.e * np.asarray(sy) + inv.f).astype(np.int64)
        out = np.full(len(xy), np.nan)
        ok = (row >= 0) & (row < self.src.height) & (col >= 0) & (col < self.src.width)
        z, bad = self.cells(row[ok], col[ok])
        out[ok] = np.where(bad, np.nan, z)
        return out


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
    with SourceRaster(dem_path, band=band, z_units=z_units, assume_crs=assume_crs) as src:
        return src.legs(xy, alt, crs)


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


def terrain_at(dem_path: str | os.PathLike, xy: np.ndarray, crs, *, band: int = 1,
               z_units: str | None = None, assume_crs=None) -> np.ndarray:
    """Height (m, the DEM's vertical datum) of the source cell containing each point; NaN on nodata."""
    with SourceRaster(dem_path, band=band, z_units=z_units, assume_crs=assume_crs) as src:
        return src.terrain(xy, crs)
