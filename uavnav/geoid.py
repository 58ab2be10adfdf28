"""EGM96 geoid undulation N: the vertical datum of a log found without help.

GNSS (``NavSatFix``) heights are ellipsoidal (WGS 84), DEMs orthometric (≈ AMSL); they differ
by the geoid undulation, h = H + N, which reaches −107 … +85 m over the globe (≈ −32.6 m at
La Honda, CA). :func:`geoid_undulation` interpolates the EGM96 model bilinearly on its
15′ × 15′ grid.

Source: ``uavnav/data/egm96_15.npz`` holds the NGA/NASA EGM96 15-minute geoid-height grid
(WW15MGH, public domain) as distributed by the PROJ project (``egm96_15.gtx``, 1440 × 721
cells, Debian package ``proj-data`` 9.1.1, sha256 c02a6eb7…f5326a0), stored as centimetres
(delta-coded int16; rounding ≤ 5 mm). Accuracy: bilinear interpolation of the grid
reproduces NGA's spherical-harmonic test values to ≤ 0.06 m (tests); EGM96 itself represents
the true geoid to about ±0.5–1 m (1σ, NGA), so a local geoid model (e.g. GEOID18 in the USA)
can differ by up to a metre — pass ``--geoid-offset`` when a better value is known.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

_GRID = Path(__file__).with_name("data") / "egm96_15.npz"
MODEL = "EGM96 (15' grid, bilinear)"


@functools.lru_cache(maxsize=1)
def _grid() -> tuple[np.ndarray, float, float, float]:
    with np.load(_GRID) as d:
        n = np.cumsum(d["delta_cm"].astype(np.int32), axis=1).astype(np.float32) / 100.0
        return n, float(d["west_centre"]), float(d["north_centre"]), float(d["step"])


def geoid_undulation(lon, lat) -> np.ndarray:
    """EGM96 geoid undulation N (m) at WGS 84 ``lon``, ``lat`` (degrees): ellipsoidal = orthometric + N.

    Parameters
    ----------
    lon, lat : float or array
        Degrees; any longitude (wrapped), latitude in [−90, 90].

    Returns
    -------
    ndarray (float64), the shape of the broadcast inputs.
    """
    n, west, north, step = _grid()
    lon = np.asarray(lon, float)
    lat = np.asarray(lat, float)
    if np.any(np.abs(lat) > 90) or not np.all(np.isfinite(lon) & np.isfinite(lat)):
        raise ValueError("lat must be within [-90, 90] degrees and lon, lat finite")
    ny, nx = n.shape
    c = ((lon - west) % 360.0) / step
    r = np.clip((north - lat) / step, 0, ny - 1)
    c0 = np.floor(c).astype(np.int64)
    r0 = np.minimum(np.floor(r).astype(np.int64), ny - 2)
    fc, fr = c - c0, r - r0
    c1 = (c0 + 1) % nx  # the grid wraps in longitude
    c0 = c0 % nx
    top = (1 - fc) * n[r0, c0] + fc * n[r0, c1]
    bot = (1 - fc) * n[r0 + 1, c0] + fc * n[r0 + 1, c1]
    return (1 - fr) * top + fr * bot
