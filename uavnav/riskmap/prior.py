"""The prior R_0 of the risk map from the terrain (the updating law (4) needs it per cell).

:func:`uavnav.io.dem.dem_on_grid` gives the terrain elevation of each grid column,
:func:`prior_from_dem` turns it into R_0 per cell with a :class:`HeightPrior`: likely
occupied near the ground, rarely high up, near certain under the terrain surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec

__all__ = ["HeightPrior", "prior_from_dem"]


@dataclass(frozen=True)
class HeightPrior:
    """Prior occupancy as a function of height above ground h (m).

    ``R_0(h) = p_high + (p_ground − p_high)·exp(−h / scale)`` for h ≥ 0: obstacles
    (trees, buildings, masts) are likely near the ground and rare high up. With the
    defaults: 0.40 at the ground, 0.23 at 10 m, 0.14 at 20 m, 0.07 at 50 m, → 0.05.
    Cells below the terrain surface get ``p_under``; a cell cut by the surface gets the
    volume-weighted mix of the two.
    """

    p_ground: float = 0.40
    p_high: float = 0.05
    scale: float = 15.0
    p_under: float = 0.98

    def __post_init__(self):
        for name in ("p_ground", "p_high", "p_under"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ConfigError(name, f"must be in (0, 1), got {v}")
        if self.scale <= 0:
            raise ConfigError("scale", f"must be > 0 m, got {self.scale}")

    def __call__(self, h):
        h = np.maximum(np.asarray(h, dtype=float), 0.0)
        return self.p_high + (self.p_ground - self.p_high) * np.exp(-h / self.scale)

    def describe(self) -> str:
        return (
            f"R0(h) = {self.p_high:g} + ({self.p_ground:g} - {self.p_high:g})*exp(-h/{self.scale:g} m) "
            f"above ground (h = height above the DEM), {self.p_under:g} below it, "
            "volume-weighted in cells cut by the surface"
        )


def prior_from_dem(
    spec: GridSpec, ground: np.ndarray, curve: HeightPrior | None = None, flat: float = 0.5
) -> np.ndarray:
    """Prior R_0 per cell from the terrain elevation of each grid column.

    Parameters
    ----------
    spec : GridSpec
        The risk-map grid.
    ground : ndarray, shape (ny, nx)
        Terrain elevation (m AMSL) per column (:func:`uavnav.io.dem.dem_on_grid`); NaN where
        unknown: those columns get the flat prior.
    curve : HeightPrior, optional
        Prior above ground (default :class:`HeightPrior`).
    flat : float
        Prior of columns with no terrain information (and of the whole grid when
        ``ground`` is all NaN).

    Returns
    -------
    ndarray, shape (nz, ny, nx), float32
        R_0 in (0, 1).
    """
    curve = curve or HeightPrior()
    ground = np.asarray(ground, dtype=float)
    if ground.shape != (spec.ny, spec.nx):
        raise InputError(f"ground shape {ground.shape} does not match grid {(spec.ny, spec.nx)}")
    if not 0.0 < flat < 1.0:
        raise ConfigError("flat", f"must be in (0, 1), got {flat}")
    z_lo = spec.z_bottom + np.arange(spec.nz) * spec.cell  # lower face of each layer
    zc = z_lo + 0.5 * spec.cell
    g = ground[None]
    frac_under = np.clip((g - z_lo[:, None, None]) / spec.cell, 0.0, 1.0)
    # height above ground of the free part of the cell: its middle
    z_free_mid = (
        np.maximum(zc[:, None, None] - 0.5 * spec.cell, g) / 2 + (zc[:, None, None] + 0.5 * spec.cell) / 2
    )
    above = curve(z_free_mid - g)
    r0 = frac_under * curve.p_under + (1.0 - frac_under) * above
    r0 = np.where(np.isfinite(g), r0, flat)
    return r0.astype(np.float32)
