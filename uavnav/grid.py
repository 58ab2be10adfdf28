"""Axis-aligned 3D voxel grids in a projected map CRS: the grid spec every stage shares.

Array layout: ``(nz, ny, nx)``; layer ``k`` = 0 is the lowest; row ``i`` = 0 is the
northernmost (as in a north-up GeoTIFF); column ``j`` = 0 the westernmost. Cell
``(k, i, j)`` has its centre at::

    x = west + (j + 0.5) * cell          (metres, easting in the CRS)
    y = north - (i + 0.5) * cell         (metres, northing)
    z = z_bottom + (k + 0.5) * cell      (metres, orthometric / AMSL)

On disk a grid is a multi-band GeoTIFF (:mod:`uavnav.io.riskmap_tif`) and, over time,
the voxel snapshots of an MCAP file (:mod:`uavnav.io.riskmap_mcap`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from affine import Affine


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a voxel grid (see module docstring for the index convention)."""

    crs: str
    west: float
    north: float
    z_bottom: float
    cell: float
    nx: int
    ny: int
    nz: int

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.nz, self.ny, self.nx)

    @property
    def transform(self) -> Affine:
        return Affine(self.cell, 0.0, self.west, 0.0, -self.cell, self.north)

    @property
    def south(self) -> float:
        return self.north - self.ny * self.cell

    @property
    def east(self) -> float:
        return self.west + self.nx * self.cell

    @property
    def z_top(self) -> float:
        return self.z_bottom + self.nz * self.cell

    def x_centers(self) -> np.ndarray:
        return self.west + (np.arange(self.nx) + 0.5) * self.cell

    def y_centers(self) -> np.ndarray:
        return self.north - (np.arange(self.ny) + 0.5) * self.cell

    def z_centers(self) -> np.ndarray:
        return self.z_bottom + (np.arange(self.nz) + 0.5) * self.cell

    def index_to_world(self, kij) -> np.ndarray:
        """(..., 3) indices (k, i, j), integer or fractional, to (..., 3) map x, y, z (m)."""
        kij = np.asarray(kij, dtype=float)
        x = self.west + (kij[..., 2] + 0.5) * self.cell
        y = self.north - (kij[..., 1] + 0.5) * self.cell
        z = self.z_bottom + (kij[..., 0] + 0.5) * self.cell
        return np.stack([x, y, z], axis=-1)

    def world_to_index(self, xyz) -> np.ndarray:
        """(..., 3) map x, y, z (m) to integer (k, i, j) of the containing cell (may be outside)."""
        xyz = np.asarray(xyz, dtype=float)
        j = np.floor((xyz[..., 0] - self.west) / self.cell)
        i = np.floor((self.north - xyz[..., 1]) / self.cell)
        k = np.floor((xyz[..., 2] - self.z_bottom) / self.cell)
        return np.stack([k, i, j], axis=-1).astype(np.int64)

    def contains_index(self, kij) -> np.ndarray:
        kij = np.asarray(kij)
        return (
            (kij[..., 0] >= 0) & (kij[..., 0] < self.nz)
            & (kij[..., 1] >= 0) & (kij[..., 1] < self.ny)
            & (kij[..., 2] >= 0) & (kij[..., 2] < self.nx)
        )
