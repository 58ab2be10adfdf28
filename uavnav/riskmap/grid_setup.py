"""Sizing the risk-map grid: its horizontal extent, its altitude axis, the cell lattice.

The grid covers a box in the planning CRS (:func:`extent_around_route`,
:func:`extent_around_trajectory`, :func:`intersect_bounds`) times an altitude span
(:func:`altitude_span`), with cubic cells snapped to a lattice of the cell size
(:func:`make_grid`). Units: metres; x easting, y northing, z m AMSL.
"""

from __future__ import annotations

import math

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec

__all__ = ["Bounds", "altitude_span", "extent_around_route", "extent_around_trajectory", "intersect_bounds",
           "make_grid"]

Bounds = tuple[float, float, float, float]  # west, south, east, north (m, planning CRS)


def extent_around_route(route, corridor: float) -> Bounds:
    """Bounding box (west, south, east, north) of the route's path widened by ``corridor`` m.

    Uses the refined path if the route has one, else the waypoints.
    """
    if corridor < 0:
        raise ConfigError("corridor", f"must be >= 0 m, got {corridor}")
    xy = route.path_xy if route.path_xy is not None and len(route.path_xy) >= 2 else route.xy
    xy = np.asarray(xy, dtype=float)
    return (
        float(xy[:, 0].min() - corridor),
        float(xy[:, 1].min() - corridor),
        float(xy[:, 0].max() + corridor),
        float(xy[:, 1].max() + corridor),
    )


def extent_around_trajectory(positions, reach: float) -> Bounds:
    """Bounding box of the flown positions ((M, 3) or (M, 2), map frame m) plus ``reach`` m.

    ``reach`` is the camera's useful range: nothing farther can be observed.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or len(p) == 0:
        raise InputError("the trajectory is empty: cannot size the risk-map grid")
    return (
        float(p[:, 0].min() - reach),
        float(p[:, 1].min() - reach),
        float(p[:, 0].max() + reach),
        float(p[:, 1].max() + reach),
    )


def intersect_bounds(a: Bounds, b: Bounds) -> Bounds:
    """Intersection of two (west, south, east, north) boxes (raises if empty)."""
    w, s, e, n = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    if not (e > w and n > s):
        raise InputError("the route corridor and the flown trajectory do not overlap")
    return (w, s, e, n)


def altitude_span(ground, flight_z, margin: float = 20.0, reach: float = 150.0) -> tuple[float, float]:
    """Altitude axis (z_min, z_max) in m AMSL: from the terrain to the flight height + margin.

    Terrain higher than the top (a ridge beside the corridor) simply fills its columns.

    The bottom is the lowest terrain in the box, but not lower than the lowest flight
    altitude minus the camera's reach (the camera cannot see deeper), minus one margin
    of safety below the terrain so cells under the surface are in the grid. Without
    terrain information (``ground`` all NaN) the bottom is the lowest flight altitude
    minus ``reach``.
    """
    fz = np.asarray(flight_z, dtype=float)
    if fz.size == 0 or not np.all(np.isfinite(fz)):
        raise InputError("flight altitudes are missing or not finite")
    g = np.asarray(ground, dtype=float) if ground is not None else np.array([np.nan])
    top = float(fz.max() + margin)
    deepest = float(fz.min() - reach)
    if np.isfinite(g).any():
        bottom = max(float(np.nanmin(g)), deepest) - min(margin, 10.0)
    else:
        bottom = deepest
    return bottom, top


def make_grid(
    crs: str, bounds: Bounds, z_span: tuple[float, float], cell: float, max_cells: float = 40e6
) -> GridSpec:
    """A :class:`GridSpec` covering ``bounds`` × ``z_span`` with cubic ``cell`` m cells.

    The corners are snapped outwards to multiples of the cell size (so grids of the same
    cell size built from different inputs align). Raises :class:`InputError` if the grid
    would exceed ``max_cells`` cells (the map holds several arrays of that size).
    """
    if not cell > 0:
        raise ConfigError("cell", f"must be > 0 m, got {cell}")
    w, s, e, n = bounds
    z0, z1 = z_span
    if not (e > w and n > s and z1 > z0):
        raise InputError(f"empty risk-map extent: bounds {bounds}, altitudes {z_span}")
    west = math.floor(w / cell) * cell
    north = math.ceil(n / cell) * cell
    z_bottom = math.floor(z0 / cell) * cell
    nx = max(1, math.ceil((e - west) / cell))
    ny = max(1, math.ceil((north - s) / cell))
    nz = max(1, math.ceil((z1 - z_bottom) / cell))
    if nx * ny * nz > max_cells:
        raise InputError(
            f"risk-map grid of {nx}x{ny}x{nz} = {nx * ny * nz / 1e6:.0f} M cells of {cell:g} m is too large "
            f"(limit {max_cells / 1e6:.0f} M): use a larger cell, a narrower corridor or smaller bounds"
        )
    return GridSpec(
        crs=crs,
        west=float(west),
        north=float(north),
        z_bottom=float(z_bottom),
        cell=float(cell),
        nx=int(nx),
        ny=int(ny),
        nz=int(nz),
    )
