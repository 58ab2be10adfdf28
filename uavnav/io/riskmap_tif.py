"""The risk map's GeoTIFF files: voxel layers as multi-band Cloud-Optimized GeoTIFFs (read and write).

A voxel grid (:class:`~uavnav.grid.GridSpec`, layout ``(nz, ny, nx)``, row 0
northernmost) is a GeoTIFF with one float32 band per altitude layer, bottom first, each
band's description giving its centre altitude and its unit (``1`` for probabilities, ``m``
for heights), and tags ``UAVNAV_Z_BOTTOM`` (lower face of layer 0), ``UAVNAV_CELL``,
``UAVNAV_Z_LAYER0`` (centre of layer 0) and ``UAVNAV_VERTICAL_DATUM``
(:func:`write_layers`, :func:`read_layers`). Every file is a Cloud-Optimized GeoTIFF (GDAL's
COG driver: 128-pixel tiles, deflate with the floating-point predictor, overviews by averaging), which
QGIS and GDAL stream and zoom without reading the full file.

Vertical reference: the horizontal CRS is the map CRS; heights (band altitudes, the ground)
are orthometric metres in the DEM's vertical datum, which a DEM GeoTIFF rarely names, so it
is documented in the tag ``UAVNAV_VERTICAL_DATUM`` rather than as a compound CRS that
would claim a datum uavnav does not know.

The risk map is written by :func:`write_riskmap` as:

* ``riskmap.tif`` — posterior occupancy probability R (updating law (4)), nz bands;
* ``riskmap_prior.tif`` — the prior R_0 per cell, nz bands (law (4) needs it);
* ``riskmap_ground.tif`` — one band: terrain elevation (m AMSL) per column, NaN where
  no DEM was given (the tactical planner's height-above-ground term needs it);
* ``riskmap_max.tif`` — one band: per column, the largest R between the terrain and the
  flight level (the layer a pilot looks at first); with
* ``riskmap.qml`` and ``riskmap_max.qml`` — QGIS styles (loaded when the raster is opened):
  the flight-level band, resp. the single band, coloured with :data:`RISK_COLORS`.

:func:`read_riskmap` reads the first three back as a :class:`RiskMapData`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio

from uavnav.errors import InputError
from uavnav.fileio import atomic_open, atomic_path
from uavnav.geo import as_crs, crs_to_string
from uavnav.grid import GridSpec

__all__ = ["RISK_COLORS", "VERTICAL_DATUM", "RiskMapData", "column_max", "qgis_style", "read_layers",
           "read_riskmap", "risk_colormap", "riskmap_paths", "write_layers", "write_riskmap"]

VERTICAL_DATUM = "orthometric (metres AMSL, the DEM's vertical datum)"

#: The one colour map of risk R in [0, 1] (the figures' and the QGIS styles'): (R, "#rrggbb")
#: stops of ColorBrewer's sequential YlOrRd (colour-blind safe), light = free, dark red = occupied.
RISK_COLORS = ((0.0, "#ffffcc"), (0.125, "#ffeda0"), (0.25, "#fed976"), (0.375, "#feb24c"),
               (0.5, "#fd8d3c"), (0.625, "#fc4e2a"), (0.75, "#e31a1c"), (0.875, "#bd0026"),
               (1.0, "#800026"))



def risk_colormap():
    """:data:`RISK_COLORS` as a matplotlib colour map (``vmin=0, vmax=1``), NaN transparent."""
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("uavnav_risk", list(RISK_COLORS)).with_extremes(bad=(0, 0, 0, 0))


@dataclass
class RiskMapData:
    """A risk map read back from disk."""

    risk: np.ndarray  # (nz, ny, nx) float32, posterior R
    prior: np.ndarray  # (nz, ny, nx) float32, R_0
    ground: np.ndarray  # (ny, nx) float32, terrain m AMSL or NaN
    spec: GridSpec
    tags: dict = field(default_factory=dict)


def _write_cog(path, data: np.ndarray, spec: GridSpec, tags: dict, descriptions: list[str], unit: str,
               resampling: str = "average") -> None:
    """Write (bands, ny, nx) float32 as a Cloud-Optimized GeoTIFF with tags, descriptions, units."""
    profile = dict(
        driver="COG", width=spec.nx, height=spec.ny, count=len(data), dtype="float32",
        crs=as_crs(spec.crs), transform=spec.transform, nodata=np.nan,
        compress="deflate", predictor=3, blocksize=128, overview_resampling=resampling,
    )
    with atomic_path(path) as tmp, rasterio.open(tmp, "w", **profile) as dst:
        dst.write(data)
        dst.update_tags(**tags)
        for b, text in enumerate(descriptions, start=1):
            dst.set_band_description(b, text)
        dst.units = (unit,) * len(data)


def _grid_tags(spec: GridSpec, layers: bool) -> dict:
    tags = {"UAVNAV_CELL": f"{spec.cell:.6f}", "UAVNAV_VERTICAL_DATUM": VERTICAL_DATUM}
    if layers:
        tags.update({
            "UAVNAV_Z_BOTTOM": f"{spec.z_bottom:.6f}",
            "UAVNAV_Z_LAYER0": f"{spec.z_bottom + 0.5 * spec.cell:.6f}",
            "UAVNAV_LAYOUT": "band k+1 = layer k, bottom first; cell centre z = z_bottom + (k+0.5)*cell",
        })
    return tags


def write_layers(path, data: np.ndarray, spec: GridSpec, tags: dict | None = None,
                 name: str = "value", unit: str = "1") -> None:
    """Write a (nz, ny, nx) array as a multi-band COG (one band per layer, ``unit`` each), atomically."""
    data = np.asarray(data, dtype=np.float32)
    if data.shape != spec.shape:
        raise ValueError(f"array shape {data.shape} does not match grid {spec.shape}")
    all_tags = _grid_tags(spec, layers=True)
    all_tags.update({k: str(v) for k, v in (tags or {}).items()})
    _write_cog(path, data, spec, all_tags, [f"{name} at z={zc:.2f} m AMSL" for zc in spec.z_centers()], unit)


def write_column_band(path, band: np.ndarray, spec: GridSpec, tags: dict, description: str, unit: str,
                      resampling: str = "average") -> None:
    """Write one (ny, nx) value per column of ``spec`` as a single-band COG (no layer tags), atomically."""
    band = np.asarray(band, np.float32)
    if band.shape != (spec.ny, spec.nx):
        raise ValueError(f"band shape {band.shape} does not match the grid's columns {(spec.ny, spec.nx)}")
    all_tags = _grid_tags(spec, layers=False)
    all_tags.update({k: str(v) for k, v in tags.items()})
    _write_cog(path, band[None], spec, all_tags, [description], unit, resampling)


def column_max(risk: np.ndarray, spec: GridSpec, ground: np.ndarray, flight_level: float) -> np.ndarray:
    """Per column, the largest R of the cells between the terrain and the flight level.

    Parameters
    ----------
    risk : ndarray (nz, ny, nx)
    spec : GridSpec
    ground : ndarray (ny, nx)
        Terrain, m AMSL (NaN: unknown, every layer counts).
    flight_level : float
        m AMSL; layers whose centre is above it are left out.

    Returns
    -------
    ndarray (ny, nx) float32
        Max R over the cells lying entirely above the terrain (a cell cut by the surface
        carries the terrain's prior) with their centre at or below ``flight_level``; NaN
        where a column has no such cell.
    """
    zc = spec.z_centers()
    g = np.where(np.isfinite(ground), ground, -np.inf)
    keep = ((zc - 0.5 * spec.cell)[:, None, None] >= g[None]) & (zc <= flight_level)[:, None, None]
    vals = np.where(keep, risk, -1.0)
    out = vals.max(axis=0).astype(np.float32)
    out[out < 0] = np.nan
    return out


def qgis_style(band: int, description: str) -> str:
    """A QGIS raster style (``.qml``): ``band`` as single-band pseudocolour over R in [0, 1]
    with :data:`RISK_COLORS`, NaN transparent. QGIS loads ``X.qml`` with ``X.tif``."""
    items = "\n".join(
        f'            <item alpha="255" value="{v:g}" label="R {v:g}" color="{c}"/>' for v, c in RISK_COLORS)
    return f"""<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>
<qgis version="3.22.0" styleCategories="Symbology">
  <!-- uavnav: {description} -->
  <pipe>
    <rasterrenderer type="singlebandpseudocolor" band="{band}" opacity="1" alphaBand="-1"
                    classificationMin="0" classificationMax="1" nodataColor="">
      <rastershader>
        <colorrampshader colorRampType="INTERPOLATED" classificationMode="1" clip="0"
                         minimumValue="0" maximumValue="1">
{items}
        </colorrampshader>
      </rastershader>
    </rasterrenderer>
  </pipe>
</qgis>
"""


def read_layers(path) -> tuple[np.ndarray, GridSpec, dict]:
    """Read a GeoTIFF written by :func:`write_layers`; returns (array, spec, tags)."""
    try:
        with rasterio.open(path) as src:
            tags = src.tags()
            if "UAVNAV_CELL" not in tags:
                raise InputError(f"{path} is not a uavnav voxel grid (no UAVNAV_CELL tag)")
            t = src.transform
            cell = float(tags["UAVNAV_CELL"])
            if not (np.isclose(t.a, cell) and np.isclose(-t.e, cell) and t.b == 0 and t.d == 0):
                raise InputError(f"{path}: transform is not a north-up grid of {cell} m cells")
            spec = GridSpec(
                crs=crs_to_string(src.crs), west=t.c, north=t.f,
                z_bottom=float(tags.get("UAVNAV_Z_BOTTOM", "nan")), cell=cell,
                nx=src.width, ny=src.height, nz=src.count,
            )
            data = src.read().astype(np.float32)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"cannot read {path}: {exc}") from exc
    return data, spec, tags


def riskmap_paths(path) -> tuple[Path, Path, Path]:
    """The (risk, prior, ground) file paths for a risk map stored at ``path``."""
    p = Path(path)
    return p, p.with_name(p.stem + "_prior.tif"), p.with_name(p.stem + "_ground.tif")


def companion_paths(path) -> tuple[Path, Path, Path]:
    """The (max, risk style, max style) companions of a risk map at ``path``: ``riskmap_max.tif``,
    ``riskmap.qml``, ``riskmap_max.qml``."""
    p = Path(path)
    mx = p.with_name(p.stem + "_max.tif")
    return mx, p.with_suffix(".qml"), mx.with_suffix(".qml")


# tags that describe riskmap.tif itself, not given to its companions
_OWN_TAGS = ("UAVNAV_CONTENT", "UAVNAV_PRIOR_FILE", "UAVNAV_GROUND_FILE", "UAVNAV_MAX_FILE")
PRIOR_CONTENT = "prior occupancy probability R0 per cell (the updating law's R_0)"
GROUND_CONTENT = "terrain elevation per column, metres AMSL (NaN: no DEM)"


def write_riskmap(path, risk: np.ndarray, prior: np.ndarray, ground: np.ndarray,
                  spec: GridSpec, tags: dict | None = None, flight_level: float | None = None) -> None:
    """Write the risk map's files (see the module docstring), each atomically.

    ``tags`` go to ``riskmap.tif`` (the run's settings); the prior, ground and max files get
    their own ``UAVNAV_CONTENT`` and the run's settings other than it. ``flight_level`` (m AMSL,
    default the grid's top) bounds ``riskmap_max.tif`` and picks the band the style shows.
    """
    rp, pp, gp = riskmap_paths(path)
    mp, rq, mq = companion_paths(path)
    tags = {k: str(v) for k, v in (tags or {}).items()}
    shared = {k: v for k, v in tags.items() if k not in _OWN_TAGS}
    level = spec.z_top if flight_level is None else float(flight_level)
    write_layers(pp, prior, spec, {**shared, "UAVNAV_CONTENT": PRIOR_CONTENT}, name="prior R0")
    write_column_band(gp, ground, spec, {"UAVNAV_CONTENT": GROUND_CONTENT}, "terrain elevation (m AMSL)",
                      "m")
    write_column_band(mp, column_max(risk, spec, ground, level), spec, {
        **shared, "UAVNAV_CONTENT": "per column, max posterior R over the cells entirely above the terrain "
                                    f"with centre at or below the flight level {level:.2f} m AMSL",
        "UAVNAV_FLIGHT_LEVEL": f"{level:.2f}"}, f"max R below the flight level {level:.1f} m AMSL", "1")
    write_layers(rp, risk, spec, {**tags, "UAVNAV_FLIGHT_LEVEL": f"{level:.2f}"}, name="risk R")
    k = int(np.clip(np.floor((level - spec.z_bottom) / spec.cell), 0, spec.nz - 1))
    with atomic_open(rq, "w") as fh:
        fh.write(qgis_style(k + 1, f"risk R at the flight level: band {k + 1}, "
                                   f"z={spec.z_centers()[k]:.2f} m AMSL"))
    with atomic_open(mq, "w") as fh:
        fh.write(qgis_style(1, "max R between the terrain and the flight level"))


def read_riskmap(path) -> RiskMapData:
    """Read the three risk-map files written by :func:`write_riskmap`."""
    rp, pp, gp = riskmap_paths(path)
    if not os.path.exists(rp):
        raise InputError(f"risk map not found: {rp}")
    risk, spec, tags = read_layers(rp)
    if os.path.exists(pp):
        prior, pspec, _ = read_layers(pp)
        if pspec.shape != spec.shape:
            raise InputError(f"{pp} does not match {rp} (shape {pspec.shape} vs {spec.shape})")
    else:
        raise InputError(f"prior file missing beside the risk map: {pp}")
    if os.path.exists(gp):
        g, gspec, _ = read_layers(gp)
        if (gspec.ny, gspec.nx) != (spec.ny, spec.nx):
            raise InputError(f"{gp} does not match {rp} (columns {(gspec.ny, gspec.nx)} vs "
                             f"{(spec.ny, spec.nx)})")
        ground = g[0]
    else:
        ground = np.full((spec.ny, spec.nx), np.nan, np.float32)
    return RiskMapData(risk=risk, prior=prior, ground=ground, spec=spec, tags=tags)
