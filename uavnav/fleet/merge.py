"""Merge risk maps built separately, exactly, from their stored log-odds increments.

Each ``build-riskmap`` output directory holds ``riskmap.tif`` (+ ``_prior``, ``_ground``) and
the increment files (:mod:`uavnav.io.riskmap_increment`). Maps on the same lattice (same CRS,
cell, and origins a whole number of cells apart) merge into one on the union of their grids:
``l = l0 + Σ increments``, clamped once (:func:`uavnav.fleet.increment.clamped_logodds`).
Where a map was clamped while it was built (single-flight maps clamp after every update,
as OctoMap does) its increment is that of the clamped map: the merge is exact where no clamp
was active, and never further from the sequential map than the clamp itself.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.fleet.increment import Increment, clamped_logodds, tree_sum
from uavnav.geo import as_crs
from uavnav.grid import GridSpec
from uavnav.io.riskmap_increment import read_increment
from uavnav.io.riskmap_tif import read_riskmap

DEFAULT_R_CLAMP = (0.1192, 0.971)


@dataclass
class MergedMap:
    spec: GridSpec
    risk: np.ndarray
    prior: np.ndarray
    ground: np.ndarray
    dl: np.ndarray
    obs: np.ndarray
    tags: dict


def _offset(base: GridSpec, s: GridSpec, where: str) -> tuple[int, int, int]:
    """(k, i, j) of ``s``'s first cell in ``base``'s lattice; refuses another lattice."""
    if as_crs(base.crs) != as_crs(s.crs):
        raise InputError(f"{where}: CRS {s.crs} differs from {base.crs}; maps must share a CRS to merge")
    if abs(s.cell - base.cell) > 1e-6 * base.cell:
        raise InputError(f"{where}: cell {s.cell:g} m differs from {base.cell:g} m")
    out = []
    for name, d in (("z_bottom", s.z_bottom - base.z_bottom), ("north", base.north - s.north),
                    ("west", s.west - base.west)):
        n = d / base.cell
        if abs(n - round(n)) > 1e-3:
            raise InputError(f"{where}: {name} is {d:g} m from the first map's, not a whole number of "
                             f"{base.cell:g} m cells: the grids are not on one lattice")
        out.append(int(round(n)))
    return tuple(out)


def _r_clamp(tags: dict) -> tuple[float, float]:
    text = tags.get("UAVNAV_R_CLAMP")
    if not text:
        return DEFAULT_R_CLAMP
    a, b = (float(v) for v in text.split(","))
    return a, b


def merge_riskmaps(dirs: Sequence[str | os.PathLike]) -> MergedMap:
    """Merge the risk maps of several output directories (see the module docstring)."""
    if len(dirs) < 2:
        raise InputError("give at least two risk-map directories to merge")
    maps, incs = [], []
    for d in dirs:
        data = read_riskmap(Path(d) / "riskmap.tif")
        inc = read_increment(d)
        if inc.spec.shape != data.spec.shape:
            raise InputError(f"{d}: the increment files do not match riskmap.tif")
        maps.append(data)
        incs.append(inc)
    base = maps[0].spec
    offs = [_offset(base, m.spec, str(d)) for m, d in zip(maps, dirs, strict=True)]
    k0 = min(o[0] for o in offs)
    i0 = min(o[1] for o in offs)
    j0 = min(o[2] for o in offs)
    k1 = max(o[0] + m.spec.nz for o, m in zip(offs, maps, strict=True))
    i1 = max(o[1] + m.spec.ny for o, m in zip(offs, maps, strict=True))
    j1 = max(o[2] + m.spec.nx for o, m in zip(offs, maps, strict=True))
    spec = GridSpec(base.crs, base.west + j0 * base.cell, base.north - i0 * base.cell,
                    base.z_bottom + k0 * base.cell, base.cell, j1 - j0, i1 - i0, k1 - k0)
    prior = np.full(spec.shape, np.nan, np.float32)
    ground = np.full((spec.ny, spec.nx), np.nan, np.float32)
    parts = []
    for (k, i, j), m, inc, d in zip(offs, maps, incs, dirs, strict=True):
        sl = (slice(k - k0, k - k0 + m.spec.nz), slice(i - i0, i - i0 + m.spec.ny),
              slice(j - j0, j - j0 + m.spec.nx))
        have = np.isfinite(prior[sl])
        if np.any(have & (np.abs(prior[sl] - m.prior) > 1e-6)):
            raise InputError(f"{d}: its prior differs from another map's where they overlap (built with "
                             "another DEM or prior curve)")
        prior[sl] = m.prior
        g = ground[sl[1:]]
        ground[sl[1:]] = np.where(np.isfinite(g), g, m.ground)
        dl = np.zeros((spec.nz, m.spec.ny, m.spec.nx))
        obs = np.zeros((spec.nz, m.spec.ny, m.spec.nx), np.uint32)
        dl[sl[0]] = inc.dl
        obs[sl[0]] = inc.obs.astype(np.uint32)
        parts.append(Increment(i - i0, j - j0, dl, obs))
    total = tree_sum(parts, Increment.__add__)
    dl, obs = total.on_grid(spec.shape)
    # cells no map covers keep an uninformative prior
    prior = np.where(np.isfinite(prior), prior, 0.5).astype(np.float32)
    l0 = np.log(prior.astype(np.float64) / (1.0 - prior.astype(np.float64)))
    r_clamp = _r_clamp(maps[0].tags)
    logodds = clamped_logodds(l0, dl, r_clamp)
    risk = (1.0 / (1.0 + np.exp(-logodds.astype(np.float64)))).astype(np.float32)
    tags = {k: v for k, v in maps[0].tags.items() if k.startswith("UAVNAV_") and not k.startswith("UAVNAV_Z")}
    tags.update({"UAVNAV_MERGED_FROM": ";".join(str(d) for d in dirs), "UAVNAV_FLIGHTS": str(len(dirs))})
    return MergedMap(spec, risk, prior, ground, dl, obs, tags)


def write_merged(m: MergedMap, outdir, *, inputs: Sequence = ()) -> None:
    """Write the merged map like a ``build-riskmap`` output directory (one all-or-nothing set)."""
    from uavnav.fileio import OutputSet
    from uavnav.io.riskmap_increment import write_increment
    from uavnav.io.riskmap_tif import write_riskmap

    outdir = Path(outdir)
    with OutputSet(inputs=inputs):
        write_riskmap(outdir / "riskmap.tif", m.risk, m.prior, m.ground, m.spec, m.tags)
        write_increment(outdir, m.dl, m.obs, m.spec, m.tags)
