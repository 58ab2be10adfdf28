"""The risk map's GeoTIFF files: voxel layers as multi-band GeoTIFFs (read and write).

A voxel grid (:class:`~uavnav.grid.GridSpec`, layout ``(nz, ny, nx)``, row 0
northernmost) is a GeoTIFF with one float32 band per altitude layer, bottom first, each
band's description giving its centre altitude, and tags ``UAVNAV_Z_BOTTOM`` (lower face
of layer 0), ``UAVNAV_CELL``, ``UAVNAV_Z_LAYER0`` (centre of layer 0) and
``UAVNAV_VERTICAL_DATUM`` (:func:`write_layers`, :func:`read_layers`).

The risk map is three files written together by :func:`write_riskmap`:

* ``riskmap.tif`` — posterior occupancy probability R (updating law (4)), nz bands;
* ``riskmap_prior.tif`` — the prior R_0 per cell, nz bands (law (4) needs it);
* ``riskmap_ground.tif`` — one band: terrain elevation (m AMSL) per column, NaN where
  no DEM was given (the tactical planner's height-above-ground term needs it).

:func:`read_riskmap` reads them back as a :class:`RiskMapData`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio

from uavnav.errors import InputError
from uavnav.fileio import atomic_path
from uavnav.geo import as_crs, crs_to_string
from uavnav.grid import GridSpec

__all__ = ["VERTICAL_DATUM", "RiskMapData", "read_layers", "read_riskmap", "riskmap_paths", "write_layers",
           "write_riskmap"]

VERTICAL_DATUM = "orthometric (metres AMSL, the DEM's vertical datum)"


@dataclass
class RiskMapData:
    """A risk map read back from disk."""

    risk: np.ndarray  # (nz, ny, nx) float32, posterior R
    prior: np.ndarray  # (nz, ny, nx) float32, R_0
    ground: np.ndarray  # (ny, nx) float32, terrain m AMSL or NaN
    spec: GridSpec
    tags: dict = field(default_factory=dict)


def write_layers(path, data: np.ndarray, spec: GridSpec, tags: dict | None = None,
                 name: str = "value") -> None:
    """Write a (nz, ny, nx) array as a multi-band GeoTIFF (one band per layer), atomically."""
    data = np.asarray(data, dtype=np.float32)
    if data.shape != spec.shape:
        raise ValueError(f"array shape {data.shape} does not match grid {spec.shape}")
    all_tags = {
        "UAVNAV_Z_BOTTOM": f"{spec.z_bottom:.6f}",
        "UAVNAV_Z_LAYER0": f"{spec.z_bottom + 0.5 * spec.cell:.6f}",
        "UAVNAV_CELL": f"{spec.cell:.6f}",
        "UAVNAV_VERTICAL_DATUM": VERTICAL_DATUM,
        "UAVNAV_LAYOUT": "band k+1 = layer k, bottom first; cell centre z = z_bottom + (k+0.5)*cell",
    }
    all_tags.update({k: str(v) for k, v in (tags or {}).items()})
    profile = dict(
        driver="GTiff", width=spec.nx, height=spec.ny, count=spec.nz, dtype="float32",
        crs=as_crs(spec.crs), transform=spec.transform, nodata=np.nan,
        compress="deflate", predictor=3, tiled=spec.nx >= 256 and spec.ny >= 256,
        interleave="band",
    )
    with atomic_path(path) as tmp, rasterio.open(tmp, "w", **profile) as dst:
        dst.write(data)
        dst.update_tags(**all_tags)
        for k, zc in enumerate(spec.z_centers()):
            dst.set_band_description(k + 1, f"{name} at z={zc:.2f} m AMSL")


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
                z_bottom=float(tags["UAVNAV_Z_BOTTOM"]), cell=cell,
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


def write_riskmap(path, risk: np.ndarray, prior: np.ndarray, ground: np.ndarray,
                  spec: GridSpec, tags: dict | None = None) -> None:
    """Write ``riskmap.tif``, ``riskmap_prior.tif`` and ``riskmap_ground.tif`` (each atomic)."""
    rp, pp, gp = riskmap_paths(path)
    write_layers(pp, prior, spec, tags, name="prior R0")
    gspec = GridSpec(spec.crs, spec.west, spec.north, spec.z_bottom, spec.cell, spec.nx, spec.ny, 1)
    write_layers(gp, np.asarray(ground, np.float32)[None], gspec,
                 {"UAVNAV_CONTENT": "terrain elevation per column, metres AMSL"}, name="ground")
    write_layers(rp, risk, spec, tags, name="risk R")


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
        g, _, _ = read_layers(gp)
        ground = g[0]
    else:
        ground = np.full((spec.ny, spec.nx), np.nan, np.float32)
    return RiskMapData(risk=risk, prior=prior, ground=ground, spec=spec, tags=tags)
