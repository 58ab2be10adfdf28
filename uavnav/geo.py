"""Geodetic frames: WGS 84 geodetic, ECEF, local ENU, and the map frame of a projected CRS.

Frames and units used throughout uavnav:

* **geodetic**: longitude, latitude in degrees (WGS 84), height in metres above the
  WGS 84 ellipsoid (what a GNSS receiver / ``sensor_msgs/NavSatFix`` reports).
* **ENU**: local east-north-up tangent frame at a geodetic origin, metres (the frame of
  the autopilot's odometry, REP 105 ``odom``/``map``).
* **map**: x = easting, y = northing in a projected CRS (the DEM's, e.g. EPSG:32610),
  z = orthometric height in metres (AMSL, the DEM's vertical datum). The planners and
  the risk map work in this frame. ``ellipsoidal height = orthometric height + N``,
  with N the geoid undulation (``geoid_offset``), assumed constant over the area.

Horizontal transforms between the CRS and WGS 84 go through GDAL/PROJ via
``rasterio.warp.transform``; the ENU <-> ECEF <-> geodetic algebra is closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rasterio.crs import CRS
from rasterio.warp import transform as _rio_transform

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_EP2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2


def as_crs(crs) -> CRS:
    """Return a :class:`rasterio.crs.CRS` from a CRS, an ``EPSG:n`` string, WKT or an int."""
    if isinstance(crs, CRS):
        return crs
    if isinstance(crs, int):
        return CRS.from_epsg(crs)
    return CRS.from_user_input(crs)


def crs_to_string(crs) -> str:
    """``EPSG:n`` when the CRS has an EPSG code, else its WKT."""
    crs = as_crs(crs)
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg is not None else crs.to_wkt()


def lonlat_to_crs(crs, lon, lat) -> tuple[np.ndarray, np.ndarray]:
    """WGS 84 lon/lat (degrees) to x, y in ``crs``."""
    lon = np.atleast_1d(np.asarray(lon, dtype=float))
    lat = np.atleast_1d(np.asarray(lat, dtype=float))
    x, y = _rio_transform(CRS.from_epsg(4326), as_crs(crs), lon.ravel(), lat.ravel())
    return np.asarray(x).reshape(lon.shape), np.asarray(y).reshape(lat.shape)


def crs_to_lonlat(crs, x, y) -> tuple[np.ndarray, np.ndarray]:
    """x, y in ``crs`` to WGS 84 lon/lat (degrees)."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    lon, lat = _rio_transform(as_crs(crs), CRS.from_epsg(4326), x.ravel(), y.ravel())
    return np.asarray(lon).reshape(x.shape), np.asarray(lat).reshape(y.shape)


def geodetic_to_ecef(lon, lat, h) -> np.ndarray:
    """Geodetic (degrees, metres above ellipsoid) to ECEF (metres); returns shape (..., 3)."""
    lon = np.radians(np.asarray(lon, dtype=float))
    lat = np.radians(np.asarray(lat, dtype=float))
    h = np.asarray(h, dtype=float)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF (metres, shape (..., 3)) to lon, lat (degrees), h (metres above ellipsoid).

    Bowring's closed form followed by two Newton refinements (sub-millimetre).
    """
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    theta = np.arctan2(z * WGS84_A, p * WGS84_B)
    lat = np.arctan2(
        z + WGS84_EP2 * WGS84_B * np.sin(theta) ** 3,
        p - WGS84_E2 * WGS84_A * np.cos(theta) ** 3,
    )
    for _ in range(2):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.degrees(lon), np.degrees(lat), h


def ecef_to_enu_rotation(lon0: float, lat0: float) -> np.ndarray:
    """3x3 rotation taking ECEF vectors to ENU vectors at (lon0, lat0) degrees."""
    lo, la = np.radians(lon0), np.radians(lat0)
    sl, cl, sp, cp = np.sin(lo), np.cos(lo), np.sin(la), np.cos(la)
    return np.array(
        [
            [-sl, cl, 0.0],
            [-sp * cl, -sp * sl, cp],
            [cp * cl, cp * sl, sp],
        ]
    )


@dataclass(frozen=True)
class LocalFrame:
    """A local ENU frame anchored at a geodetic origin, tied to a projected map CRS.

    Parameters
    ----------
    lon0, lat0 : float
        Origin of the ENU frame, degrees WGS 84.
    h0 : float
        Origin height, metres above the WGS 84 ellipsoid.
    crs : str
        Projected map CRS (``EPSG:n`` or WKT); map x/y are metres in it.
    geoid_offset : float
        Geoid undulation N in metres (ellipsoidal = orthometric + N), used to express
        map z as orthometric height (AMSL).
    """

    lon0: float
    lat0: float
    h0: float
    crs: str
    geoid_offset: float = 0.0

    @property
    def _r(self) -> np.ndarray:
        return ecef_to_enu_rotation(self.lon0, self.lat0)

    @property
    def _o(self) -> np.ndarray:
        return geodetic_to_ecef(self.lon0, self.lat0, self.h0)

    def enu_to_geodetic(self, enu) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU (metres, (..., 3)) to lon, lat (deg), ellipsoidal h (m)."""
        enu = np.asarray(enu, dtype=float)
        ecef = enu @ self._r + self._o
        return ecef_to_geodetic(ecef)

    def geodetic_to_enu(self, lon, lat, h) -> np.ndarray:
        """lon, lat (deg), ellipsoidal h (m) to ENU (metres, (..., 3))."""
        ecef = geodetic_to_ecef(lon, lat, h)
        return (ecef - self._o) @ self._r.T

    def enu_to_map(self, enu) -> np.ndarray:
        """ENU (m) to map frame: x, y in ``crs``, z orthometric (m). Shape (..., 3)."""
        enu = np.asarray(enu, dtype=float)
        lon, lat, h = self.enu_to_geodetic(enu)
        x, y = lonlat_to_crs(self.crs, lon, lat)
        z = np.reshape(h - self.geoid_offset, np.shape(x))
        return np.stack([x, y, z], axis=-1).reshape(enu.shape)

    def map_to_enu(self, xyz) -> np.ndarray:
        """Map frame (x, y in ``crs``, z orthometric, metres) to ENU (m). Shape (..., 3)."""
        xyz = np.asarray(xyz, dtype=float)
        lon, lat = crs_to_lonlat(self.crs, xyz[..., 0], xyz[..., 1])
        h = np.reshape(xyz[..., 2] + self.geoid_offset, np.shape(lon))
        return self.geodetic_to_enu(lon, lat, h).reshape(xyz.shape)

    def rotation_enu_to_map(self, enu_point, step: float = 10.0) -> np.ndarray:
        """Rotation taking ENU direction vectors to map-frame directions near ``enu_point``.

        Differs from identity by the grid convergence of the projection (about 0.4 deg
        near La Honda in UTM 10N) and the tilt of the tangent plane away from the
        origin. Computed from the Jacobian of :meth:`enu_to_map` by central
        differences and made orthonormal (polar decomposition), so scale error of the
        projection is discarded.
        """
        p = np.asarray(enu_point, dtype=float).reshape(3)
        pts = np.array([p + d * step * e for e in np.eye(3) for d in (1.0, -1.0)])
        m = self.enu_to_map(pts)
        jac = np.stack([(m[2 * i] - m[2 * i + 1]) / (2 * step) for i in range(3)], axis=1)
        u, _, vt = np.linalg.svd(jac)
        r = u @ vt
        if np.linalg.det(r) < 0:  # pragma: no cover - projections preserve handedness
            u[:, -1] *= -1
            r = u @ vt
        return r
