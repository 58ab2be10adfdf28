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


def route_to_geojson(route: Route) -> dict:
    """Build the GeoJSON dict for ``route`` (see module docstring for the schema)."""
    feats = []
    if route.path_xy is not None and len(route.path_xy) >= 2:
        lon, lat = crs_to_lonlat(route.crs, route.path_xy[:, 0], route.path_xy[:, 1])
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [
                        [round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat, strict=True)
                    ],
                },
                "properties": {
                    "kind": "path",
                    "x": [round(float(v), 3) for v in route.path_xy[:, 0]],
                    "y": [round(float(v), 3) for v in route.path_xy[:, 1]],
                },
            }
        )
    lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
    for i in range(len(route.xy)):
        props = {
            "kind": "waypoint",
            "index": i,
            "x": round(float(route.xy[i, 0]), 3),
            "y": round(float(route.xy[i, 1]), 3),
            "alt_amsl_m": round(float(route.alt_amsl[i]), 3),
        }
        if i < len(route.waypoint_props):
            props.update(route.waypoint_props[i])
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "Point",
                    "coordinates": [round(float(lon[i]), 8), round(float(lat[i]), 8)],
                },
                "properties": props,
            }
        )
    props = {"crs": route.crs, "vertical_datum": "orthometric (DEM heights, metres AMSL)"}
    props.update(route.props)
    return {"type": "FeatureCollection", "properties": props, "features": feats}


def write_route(path: str | os.PathLike, route: Route) -> None:
    """Write ``route`` as GeoJSON, atomically."""
    with atomic_open(path, "w") as fh:
        json.dump(route_to_geojson(route), fh, indent=1)
        fh.write("\n")


def read_route(path: str | os.PathLike) -> Route:
    """Read a ``route.geojson`` written by ``uavnav plan-global`` (or the same schema).

    Raises
    ------
    InputError
        If the file is missing, not JSON, or lacks the waypoint features / CRS.
    """
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except FileNotFoundError as exc:
        raise InputError(f"route file not found: {path}") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read route {path}: {exc}") from exc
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
