"""The strategic route file (``route.geojson``): schema, reader and writer.

Schema (RFC 7946, coordinates WGS 84 lon/lat in degrees)::

    FeatureCollection
      properties: crs            planning CRS ("EPSG:n" or WKT); x/y below are metres in it
                  vertical_datum e.g. "orthometric (DEM heights, AMSL)"
                  agl_m          clearance requested above the highest terrain per leg
      features:
        LineString, properties.kind = "path"      the refined path (2D lon/lat) with
                    properties.x, properties.y    lists of planning-CRS coordinates
        Point,      properties.kind = "waypoint"  one per waypoint, in order, with
                    index, x, y, alt_amsl_m (flight altitude, metres AMSL),
                    terrain_m, leg_length_m, min_clearance_m (of the leg leaving it)

RFC 7946 positions may carry an altitude, which it defines as ellipsoidal; uavnav keeps
positions 2D and gives the AMSL altitude in ``alt_amsl_m`` instead.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import atomic_open
from uavnav.geo import crs_to_lonlat


@dataclass
class Route:
    """Waypoints in the planning CRS.

    Attributes
    ----------
    crs : str
        Planning CRS ("EPSG:n" or WKT).
    xy : ndarray, shape (N, 2)
        Waypoint easting/northing, metres in ``crs``.
    alt_amsl : ndarray, shape (N,)
        Flight altitude at each waypoint, metres AMSL (orthometric).
    path_xy : ndarray, shape (M, 2) or None
        The refined (dense) path, metres in ``crs``.
    waypoint_props : list of dict
        Extra per-waypoint properties (leg length, clearance, ...).
    props : dict
        Extra collection-level properties.
    """

    crs: str
    xy: np.ndarray
    alt_amsl: np.ndarray
    path_xy: np.ndarray | None = None
    waypoint_props: list[dict] = field(default_factory=list)
    props: dict = field(default_factory=dict)

    @property
    def xyz(self) -> np.ndarray:
        """Waypoints as (N, 3): x, y in ``crs``, z = flight altitude AMSL (metres)."""
        return np.column_stack([self.xy, self.alt_amsl])


#: ``vertical_datum`` of every uavnav GeoJSON: altitudes are heights of the DEM's datum.
VERTICAL_DATUM = "orthometric (DEM heights, metres AMSL)"


def rounded(values, n: int = 3) -> list[float]:
    """``values`` as a list of floats rounded to ``n`` decimals (GeoJSON properties)."""
    return [round(float(v), n) for v in values]


def path_feature(lon, lat, x, y, height=None, props: dict | None = None) -> dict:
    """The ``kind = "path"`` LineString: WGS 84 positions (with ``height`` m, when given, as the
    third coordinate) and the planning-CRS ``x``, ``y`` (metres) as properties, then ``props``."""
    if height is None:
        coords = [[round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat, strict=True)]
    else:
        coords = [[round(float(a), 8), round(float(b), 8), round(float(h), 2)]
                  for a, b, h in zip(lon, lat, height, strict=True)]
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {"kind": "path", "x": rounded(x), "y": rounded(y), **(props or {})},
    }


def waypoint_features(lon, lat, xyz, props: list[dict] | None = None) -> list[dict]:
    """The ``kind = "waypoint"`` Points, in order: index, x, y (planning CRS, m), alt_amsl_m
    (m AMSL), then ``props[i]`` (the extra properties of waypoint i, when given)."""
    feats = []
    for i in range(len(xyz)):
        p = {"kind": "waypoint", "index": i, "x": round(float(xyz[i][0]), 3), "y": round(float(xyz[i][1]), 3),
             "alt_amsl_m": round(float(xyz[i][2]), 3)}
        if props is not None and i < len(props):
            p.update(props[i])
        feats.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [round(float(lon[i]), 8), round(float(lat[i]), 8)]},
            "properties": p,
        })
    return feats


def feature_collection(crs: str, features: list[dict], props: dict) -> dict:
    """A FeatureCollection whose properties start with ``crs`` and ``vertical_datum``."""
    return {"type": "FeatureCollection",
            "properties": {"crs": crs, "vertical_datum": VERTICAL_DATUM, **props},
            "features": features}


def write_geojson(path: str | os.PathLike, doc: dict) -> None:
    """Write a GeoJSON dict atomically (indent 1, final newline)."""
    with atomic_open(path, "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")


def load_geojson(path: str | os.PathLike, what: str) -> dict:
    """Read a JSON file; ``what`` names it in the :class:`InputError` when it is missing or bad."""
    try:
        with open(path) as fh:
            return json.load(fh)
    except FileNotFoundError as exc:
        raise InputError(f"{what} file not found: {path}") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {what} {path}: {exc}") from exc


def route_to_geojson(route: Route) -> dict:
    """Build the GeoJSON dict for ``route`` (see module docstring for the schema)."""
    feats = []
    if route.path_xy is not None and len(route.path_xy) >= 2:
        lon, lat = crs_to_lonlat(route.crs, route.path_xy[:, 0], route.path_xy[:, 1])
        feats.append(path_feature(lon, lat, route.path_xy[:, 0], route.path_xy[:, 1]))
    lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
    feats += waypoint_features(lon, lat, route.xyz, route.waypoint_props)
    return feature_collection(route.crs, feats, route.props)


def write_route(path: str | os.PathLike, route: Route) -> None:
    """Write ``route`` as GeoJSON, atomically."""
    write_geojson(path, route_to_geojson(route))


def read_route(path: str | os.PathLike) -> Route:
    """Read a ``route.geojson`` written by ``uavnav plan-global`` (or the same schema).

    Raises
    ------
    InputError
        If the file is missing, not JSON, or lacks the waypoint features / CRS.
    """
    return route_from_geojson(load_geojson(path, "route"), path)


def route_from_geojson(doc: dict, path: str | os.PathLike = "<route>") -> Route:
    """The :class:`Route` of a GeoJSON dict of the route schema (``path`` names it in errors).

    Raises
    ------
    InputError
        If the waypoint features or the CRS are missing, or there are fewer than two waypoints.
    """
    try:
        crs = doc["properties"]["crs"]
        wps = [f for f in doc["features"] if f["properties"].get("kind") == "waypoint"]
        wps.sort(key=lambda f: f["properties"]["index"])
        xy = np.array([[f["properties"]["x"], f["properties"]["y"]] for f in wps], dtype=float)
        alt = np.array([f["properties"]["alt_amsl_m"] for f in wps], dtype=float)
        path_xy = None
        for f in doc["features"]:
            if f["properties"].get("kind") == "path":
                path_xy = np.column_stack([f["properties"]["x"], f["properties"]["y"]]).astype(float)
        extra = [
            {k: v for k, v in f["properties"].items() if k not in ("kind", "index", "x", "y", "alt_amsl_m")}
            for f in wps
        ]
        props = {k: v for k, v in doc["properties"].items() if k != "crs"}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path} is not a uavnav route (missing {exc})") from exc
    if len(xy) < 2:
        raise InputError(f"{path}: a route needs at least two waypoints, found {len(xy)}")
    return Route(crs=crs, xy=xy, alt_amsl=alt, path_xy=path_xy, waypoint_props=extra, props=props)
