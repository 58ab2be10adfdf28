"""Digital elevation models (DEMs): the one reader every stage and the simulator use.

A :class:`Dem` is an open raster seen in its *planning CRS*: the raster's own CRS when it
is projected and north-up, otherwise a projected CRS chosen for it (the UTM zone of the
raster's centre for geographic rasters, e.g. SRTM in EPSG:4326) through a GDAL
``WarpedVRT``, so nothing is resampled into memory until a window is read. Built on it:

* :meth:`Dem.read` / :meth:`Dem.read_decimated`: windows for the strategic planner;
* :func:`read_dem`: the whole DEM in memory as a :class:`Heightfield` (the simulator's
  world, terrain registration), written back by :func:`write_dem`;
* :func:`dem_on_grid` / :meth:`Dem.on_grid`: the DEM resampled onto another grid (the
  terrain under each risk-map column).

Conventions
-----------
* Arrays are (rows, cols), row 0 northernmost; ``float32`` heights in **metres** of the
  DEM's vertical datum (normally orthometric, AMSL); ``NaN`` where the raster has nodata,
  a mask, or non-finite values. Vertical units come from the band's unit metadata
  (``m``, ``ft``, ``US survey foot``) or ``z_units``; scale/offset metadata is applied.
* Pixel sizes ``dx`` (east) and ``dy`` (north) are metres and may differ (non-square).
* Windows are read on demand (:meth:`Dem.read`), so large rasters are never held whole:
  the planner reads strips for the coarse level and tiles along the corridor.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import rasterio
from affine import Affine
from rasterio._err import CPLE_BaseError
from rasterio.crs import CRS
from rasterio.enums import ColorInterp, MaskFlags, Resampling
from rasterio.errors import CRSError, RasterioError
from rasterio.vrt import WarpedVRT
from rasterio.warp import reproject
from rasterio.warp import transform as rio_transform
from rasterio.windows import Window

from uavnav.errors import ConfigError, InputError
from uavnav.fileio import atomic_path
from uavnav.geo import as_crs, crs_to_string

FOOT = 0.3048
US_SURVEY_FOOT = 1200.0 / 3937.0
_Z_UNITS = {
    "m": 1.0, "metre": 1.0, "metres": 1.0, "meter": 1.0, "meters": 1.0,
    "ft": FOOT, "foot": FOOT, "feet": FOOT, "international foot": FOOT,
    "us-ft": US_SURVEY_FOOT, "ftus": US_SURVEY_FOOT, "us survey foot": US_SURVEY_FOOT,
    "us_survey_foot": US_SURVEY_FOOT, "foot_us": US_SURVEY_FOOT,
}


def z_unit_factor(name: str) -> float:
    """Metres per vertical unit for ``name`` (``m``, ``ft``, ``us-ft`` and spellings).

    Raises :class:`~uavnav.errors.ConfigError` (field ``z_units``) for an unknown unit.
    """
    key = name.strip().lower()
    if key not in _Z_UNITS:
        raise ConfigError("z_units", f"unknown vertical unit {name!r} (use m, ft or us-ft)")
    return _Z_UNITS[key]


def utm_crs_for(lon: float, lat: float) -> CRS:
    """The WGS 84 / UTM zone CRS containing (lon, lat) degrees (EPSG:326zz north, 327zz south)."""
    zone = int(math.floor((lon + 180.0) / 6.0)) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def _metres_per_unit(crs: CRS) -> float:
    """Metres per horizontal unit of a projected CRS (NaN if it has no linear unit)."""
    try:
        return float(crs.linear_units_factor[1])
    except (CRSError, ValueError, TypeError):
        return float("nan")


def _usable_crs(crs: CRS | None) -> bool:
    if crs is None or not crs.to_wkt():
        return False
    return bool(crs.is_projected or crs.is_geographic)


#: The lowest and highest terrain on Earth with margin (m): Dead Sea shore -430, Everest 8849.
MIN_ELEVATION_M = -500.0
MAX_ELEVATION_M = 9000.0
_IMAGE_INTERP = {ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha,
                 ColorInterp.palette}


def _elevation_band(src, path: str, band: int | None) -> int:
    """The band holding the elevations: ``band`` if given (the user's override), else the only one.

    Refuses, when no band is given, a raster of several bands or one that is an image (RGB(A)
    photometric interpretation, a palette).
    """
    if band is not None:
        if not 1 <= band <= src.count:
            raise ConfigError("band", f"{path} has {src.count} band(s); band {band} does not exist")
        return int(band)
    interp = [ci.name for ci in src.colorinterp]
    if any(ci in _IMAGE_INTERP for ci in src.colorinterp) or src.dtypes[0] == "uint8" and src.count >= 3:
        kind = "a palette image" if ColorInterp.palette in src.colorinterp else "an image"
        raise ConfigError("band", f"{path} looks like {kind} ({src.count} band(s): {', '.join(interp)}; "
                                  f"{src.dtypes[0]}), not elevations; give the band that holds elevations "
                                  "if one does")
    if src.count > 1:
        raise ConfigError("band", f"{path} has {src.count} bands ({', '.join(interp)}); give the band that "
                                  "holds the elevations")
    return 1


@dataclass(frozen=True)
class DemInfo:
    """What the planner needs to know about the raster (all in the planning CRS)."""

    path: str
    band: int
    src_crs: CRS
    crs: CRS
    reprojected: bool
    height: int
    width: int
    transform: object  # affine.Affine, north-up
    dx: float
    dy: float
    z_scale: float
    z_units: str


class Dem:
    """An open DEM, read by windows in its planning CRS.

    Parameters
    ----------
    path : str or PathLike
        Any raster GDAL reads (GeoTIFF, SRTM ``.hgt``, USGS ``.dem``, ESRI ``.asc``...).
    band : int
        1-based band holding the elevations.
    assume_crs : str, optional
        CRS to use when the raster has none (or only a local, unusable one), e.g. ``EPSG:32610``.
    z_units : str
        ``auto`` (from the band metadata, metres if absent), ``m``, ``ft`` or ``us-ft``.
    planning_crs : str, optional
        Force the projected CRS used for planning (default: the raster's, or the UTM zone
        of its centre for geographic / rotated rasters).
    check_heights : bool
        With ``z_units="auto"``, refuse heights no terrain has (a wrong unit, or not
        elevations) on opening, from a decimated read. False: the caller reads every cell
        anyway and calls :meth:`check_heights` with their range (an exact check, and no
        extra pass over the raster).

    Raises
    ------
    InputError
        Unreadable file or no georeferencing (naming the path).
    ConfigError
        A setting the raster does not allow (its ``field``: ``band`` missing,
        ``assume_crs`` needed or not a CRS, ``z_units`` unknown or needed because the
        band's unit is not a length, ``planning_crs`` not a projected CRS in metres).
    """

    def __init__(self, path, band: int | None = None, assume_crs: str | None = None, z_units: str = "auto",
                 planning_crs: str | None = None, check_heights: bool = True):
        self.path = os.fspath(path)
        self._check_on_open = check_heights
        if not os.path.exists(self.path):
            raise InputError(f"DEM not found: {self.path}")
        try:
            self._src = rasterio.open(self.path)
        except RasterioError as exc:
            raise InputError(f"cannot read DEM {self.path}: {str(exc).splitlines()[0]}") from None
        try:
            self._setup(band, assume_crs, z_units, planning_crs)
        except BaseException:
            self._src.close()
            raise

    def _setup(self, band, assume_crs, z_units, planning_crs) -> None:
        src = self._src
        band = _elevation_band(src, self.path, band)
        self.band = band
        src_crs = src.crs
        if assume_crs is not None:
            try:
                src_crs = CRS.from_user_input(assume_crs)
            except CRSError as exc:
                raise ConfigError("assume_crs", f"{assume_crs!r} is not a CRS: {exc}") from None
        if not _usable_crs(src_crs):
            what = "no CRS" if src.crs is None else f"an unusable CRS ({src.crs.to_wkt()[:60]}...)"
            b = src.bounds
            if -180 <= b.left < b.right <= 360 and -90 <= b.bottom < b.top <= 90 and abs(src.transform.a) < 1:
                hint = (f"its bounds ({b.left:.4f}..{b.right:.4f}, {b.bottom:.4f}..{b.top:.4f}) look like "
                        "WGS 84 lon/lat degrees: EPSG:4326")
            else:
                hint = "give its CRS (e.g. EPSG:32610) if you know it"
            raise ConfigError("assume_crs", f"{self.path} has {what}; {hint}")
        if src.transform.is_identity:
            raise InputError(f"{self.path} has no georeferencing (identity geotransform)")
        # Vertical units.
        if z_units == "auto":
            unit = (src.units[band - 1] or "").strip()
            if not unit:
                unit = "m"
            try:
                scale = z_unit_factor(unit)
            except ConfigError:
                raise ConfigError("z_units", f"{self.path}: band unit {unit!r} is not a length; give the "
                                             "vertical unit (m, ft or us-ft)") from None
        else:
            unit = z_units
            scale = z_unit_factor(z_units)
        self._z_scale = scale * float(src.scales[band - 1] or 1.0)
        self._z_offset = scale * float(src.offsets[band - 1] or 0.0)
        # an explicit unit is the user's override of the plausibility check
        self.heights_unchecked = z_units == "auto" and not self._check_on_open
        if z_units == "auto" and self._check_on_open:
            self._check_plausible(unit)
        t = src.transform
        rotated = t.b != 0 or t.d != 0 or t.a <= 0 or t.e >= 0
        if planning_crs is not None:
            try:
                crs = CRS.from_user_input(planning_crs)
            except CRSError as exc:
                raise ConfigError("planning_crs", f"{planning_crs!r} is not a CRS: {exc}") from None
            if not crs.is_projected or _metres_per_unit(crs) != 1.0:
                raise ConfigError("planning_crs", f"must be a projected CRS in metres, got {planning_crs}")
        elif src_crs.is_geographic or _metres_per_unit(src_crs) != 1.0:
            # geographic, or projected in feet etc.: plan in the UTM zone (metre cells)
            b = src.bounds
            lon, lat = rio_transform(src_crs, CRS.from_epsg(4326), [(b.left + b.right) / 2],
                                     [(b.top + b.bottom) / 2])
            crs = utm_crs_for(lon[0], lat[0])
        else:
            crs = src_crs
        self.reprojected = crs != src_crs or rotated
        if self.reprojected:
            self._ds = WarpedVRT(src, src_crs=src_crs, crs=crs, dtype="float32", nodata=np.nan,
                                 resampling=Resampling.bilinear)
        else:
            self._ds = src
        self.src_crs = src_crs
        self.crs = crs
        self.z_units = unit
        flags = self._ds.mask_flag_enums[band - 1]
        self._nodata_only = all(f in (MaskFlags.nodata, MaskFlags.all_valid) for f in flags)
        tt = self._ds.transform
        self.transform = tt
        self.height, self.width = self._ds.height, self._ds.width
        self.dx, self.dy = abs(tt.a), abs(tt.e)

    def _check_plausible(self, unit: str) -> None:
        """Refuse heights no terrain has (a wrong unit, or not elevations at all), on a decimated read."""
        src = self._src
        f = max(1, int(math.ceil(max(src.width, src.height) / 512)))
        a = src.read(self.band, masked=True, out_shape=(max(1, src.height // f), max(1, src.width // f)))
        z = np.ma.filled(a.astype(float), np.nan) * self._z_scale + self._z_offset
        z = z[np.isfinite(z)]
        if z.size:
            self._refuse_implausible(float(z.min()), float(z.max()), unit)

    def _refuse_implausible(self, zmin: float, zmax: float, unit: str) -> None:
        if zmin < MIN_ELEVATION_M or zmax > MAX_ELEVATION_M:
            raise ConfigError("z_units", f"{self.path}: heights {zmin:.0f}..{zmax:.0f} m (band "
                                         f"{self.band}, unit {unit!r}) are not terrain elevations on Earth; "
                                         "give the vertical unit, or the band that holds elevations")

    def check_heights(self, zmin: float, zmax: float) -> None:
        """The plausibility check of a DEM opened with ``check_heights=False``, on the range
        (m) of all its valid heights, which the caller has read anyway (no-op otherwise).

        Raises :class:`~uavnav.errors.ConfigError` (field ``z_units``) as the check on open does.
        """
        if self.heights_unchecked:
            self._refuse_implausible(float(zmin), float(zmax), self.z_units)
            self.heights_unchecked = False

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> Dem:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if getattr(self, "_ds", None) is not None and self._ds is not self._src:
            self._ds.close()
        self._src.close()

    @property
    def info(self) -> DemInfo:
        return DemInfo(self.path, self.band, self.src_crs, self.crs, self.reprojected, self.height,
                       self.width, self.transform, self.dx, self.dy, self._z_scale, self.z_units)

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    # -- reading ---------------------------------------------------------------------------
    def read(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Heights (metres, float32, NaN = no data) of rows r0:r1, cols c0:c1 (clipped)."""
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, self.height), min(c1, self.width)
        if r1 <= r0 or c1 <= c0:
            return np.empty((max(r1 - r0, 0), max(c1 - c0, 0)), np.float32)
        win = Window(c0, r0, c1 - c0, r1 - r0)
        if self._nodata_only:  # plain read + nodata compare: cheaper than a masked read
            a = self._ds.read(self.band, window=win, out_dtype="float32")
            if self._ds.nodata is not None and not np.isnan(self._ds.nodata):
                a[a == np.float32(self._ds.nodata)] = np.nan
            return self._scaled(a)
        a = self._ds.read(self.band, window=win, masked=True)
        return self._to_metres(a)

    def read_decimated(self, max_size: int = 1024) -> tuple[np.ndarray, float]:
        """The whole raster averaged down so its larger side is <= ``max_size`` cells.

        Returns the heights (metres, NaN = nodata) and the decimation factor (>= 1).
        Uses GDAL's overviews when the file has them.
        """
        f = max(1.0, max(self.height, self.width) / max_size)
        shape = (max(1, int(round(self.height / f))), max(1, int(round(self.width / f))))
        a = self._ds.read(self.band, out_shape=shape, masked=True, resampling=Resampling.average)
        return self._to_metres(a), f

    def on_grid(self, crs, transform, shape: tuple[int, int], resampling: str = "average") -> np.ndarray:
        """Heights (metres, float32, NaN = no data or outside the raster) on another grid.

        The source raster itself (not its planning-CRS view) is resampled once onto the
        grid of CRS ``crs``, geotransform ``transform`` and ``shape`` (ny, nx) with the
        GDAL warper's ``resampling`` (a :class:`~rasterio.enums.Resampling` name:
        ``average`` = the mean of the raster over each cell); nodata is ignored.
        """
        try:
            method = Resampling[resampling]
        except KeyError:
            raise ConfigError("resampling", f"unknown resampling {resampling!r} (e.g. average, "
                                            "bilinear, nearest)") from None
        out = np.full(tuple(shape), np.nan, np.float32)
        try:
            reproject(source=rasterio.band(self._src, self.band), destination=out,
                      src_crs=self.src_crs, src_nodata=self._src.nodatavals[self.band - 1],
                      dst_transform=transform, dst_crs=as_crs(crs), dst_nodata=np.nan, resampling=method)
        except (RasterioError, CPLE_BaseError) as exc:
            raise InputError(f"cannot read DEM {self.path}: {str(exc).splitlines()[0]}") from None
        return self._to_metres(np.ma.MaskedArray(out, mask=False))

    def _to_metres(self, a: np.ma.MaskedArray) -> np.ndarray:
        return self._scaled(np.ma.filled(a.astype(np.float32, copy=False), np.nan))

    def _scaled(self, z: np.ndarray) -> np.ndarray:
        """float32 heights (NaN = nodata) in metres, in place."""
        if self._z_scale != 1.0 or self._z_offset != 0.0:
            z *= np.float32(self._z_scale)
            z += np.float32(self._z_offset)
        z[np.isinf(z)] = np.nan  # NaN stays NaN
        return z

    # -- coordinates -----------------------------------------------------------------------
    def xy_to_rowcol(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Planning-CRS x, y (metres) to fractional row, col (cell centres at integer+0.5)."""
        t = self.transform  # north-up (rotated rasters are warped)
        return (np.asarray(y, float) - t.f) / t.e, (np.asarray(x, float) - t.c) / t.a

    def rowcol_to_xy(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """Fractional row, col to planning-CRS x, y (pass i + 0.5 for the centre of cell i)."""
        t = self.transform
        return t.c + t.a * np.asarray(col, float), t.f + t.e * np.asarray(row, float)

    def to_planning(self, x, y, coords_crs: str = "EPSG:4326") -> tuple[np.ndarray, np.ndarray]:
        """Points given in ``coords_crs`` (``EPSG:4326`` lon/lat, ``dem`` = the raster's own
        CRS, or any CRS string) to planning-CRS x, y."""
        x = np.atleast_1d(np.asarray(x, float))
        y = np.atleast_1d(np.asarray(y, float))
        if coords_crs.strip().lower() in ("dem", "raster", "native"):
            src = self.src_crs
        else:
            try:
                src = CRS.from_user_input(coords_crs)
            except CRSError as exc:
                raise ConfigError("coords_crs", f"{coords_crs!r} is not a CRS: {exc}") from None
        if src == self.crs:
            return x, y
        try:
            xs, ys = rio_transform(src, self.crs, x.tolist(), y.tolist())
        except (RasterioError, CPLE_BaseError) as exc:
            raise InputError(f"cannot transform {list(zip(x, y, strict=True))} from {coords_crs} to the "
                             f"planning CRS: {exc}") from None
        xs, ys = np.asarray(xs, float), np.asarray(ys, float)
        if not np.all(np.isfinite(xs) & np.isfinite(ys)):
            raise InputError(f"points {list(zip(x, y, strict=True))} ({coords_crs}) have no position in the "
                             "planning CRS (check the LON,LAT order and coords_crs)")
        return xs, ys


# ---------------------------------------------------------------------------------------
# A whole DEM in memory (the simulator's world, terrain navigation); a DEM on a grid
# ---------------------------------------------------------------------------------------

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


def read_dem(path, band: int | None = None, assume_crs: str | None = None, z_units: str = "auto",
             planning_crs: str | None = None) -> Heightfield:
    """Read a whole DEM into memory, in its planning CRS (through :class:`Dem`).

    Band, vertical units (scale/offset metadata applied), nodata and masks, and the CRS
    are handled as by :class:`Dem` (same parameters). A raster that is not projected in
    metres and north-up (geographic, e.g. SRTM in EPSG:4326; projected in feet; rotated)
    is warped (bilinear) into its planning CRS, the UTM zone of its centre unless
    ``planning_crs`` is given. Nodata cells, and cells outside the raster after a warp,
    are filled from the nearest valid cell and flagged in ``valid``.

    Returns
    -------
    Heightfield
        ``z`` (ny, nx) float32 m, ``crs`` the planning CRS.

    Raises
    ------
    InputError
        Unreadable file, no georeferencing, no valid cell, fewer than 2x2 cells.
    ConfigError
        As :class:`Dem` (e.g. ``assume_crs`` for a raster without a CRS).
    """
    with Dem(path, band=band, assume_crs=assume_crs, z_units=z_units, planning_crs=planning_crs) as dem:
        z = dem.read(0, dem.height, 0, dem.width)
        t = dem.transform
        crs = crs_to_string(dem.crs)
    valid = np.isfinite(z)
    if not valid.any():
        raise InputError(f"{path}: the DEM has no valid cell")
    if min(z.shape) < 2:
        raise InputError(f"{path}: the DEM must be at least 2x2 cells")
    if not valid.all():
        from scipy import ndimage  # only for DEMs with holes: keeps scipy out of plan-global's start-up

        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        z = z[tuple(idx)]
    return Heightfield(z=z, west=t.c, north=t.f, dx=t.a, dy=-t.e, crs=crs,
                       valid=valid if not valid.all() else None)


def dem_on_grid(dem_path, crs, transform, shape: tuple[int, int], resampling: str = "average", *,
                band: int | None = None, assume_crs: str | None = None, z_units: str = "auto") -> np.ndarray:
    """Terrain heights of a DEM on another grid (e.g. the risk map's columns).

    Opens the DEM as a :class:`Dem` (same ``band``, ``assume_crs``, ``z_units``) and
    resamples it onto the grid with :meth:`Dem.on_grid`.

    Parameters
    ----------
    dem_path : str or PathLike
        The DEM.
    crs : str or CRS
        The grid's CRS.
    transform : affine.Affine
        The grid's geotransform (cell corners, CRS units).
    shape : (ny, nx)
        The grid's size, cells.
    resampling : str
        A :class:`rasterio.enums.Resampling` name; ``average`` gives each cell the mean of
        the DEM over it.

    Returns
    -------
    ndarray, shape (ny, nx), float32
        Heights (m of the DEM's vertical datum); NaN where the DEM has no data or does
        not reach.
    """
    with Dem(dem_path, band=band, assume_crs=assume_crs, z_units=z_units) as dem:
        return dem.on_grid(crs, transform, shape, resampling)
