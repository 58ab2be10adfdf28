"""The strategic route file (``route.geojson``): schema, reader and writer; GeoPackage export.

Schema (RFC 7946, coordinates WGS 84 lon/lat in degrees)::

    FeatureCollection
      properties: crs            planning CRS ("EPSG:n" or WKT); x/y below are metres in it
                  vertical_datum e.g. "orthometric (DEM heights, AMSL)"
                  agl_m          clearance requested above the highest terrain per leg
      features:
        LineString, properties.kind = "path"         the refined path (2D lon/lat); properties
                    vertices (count), length_m (planar length in the planning CRS)
        Point,      properties.kind = "waypoint"     one per waypoint, in order, with
                    index, x, y, alt_amsl_m (flight altitude, metres AMSL),
                    terrain_m, leg_length_m, min_clearance_m (of the leg leaving it)
        Point,      properties.kind = "path_vertex"  one per vertex of the path, in order:
                    index, x, y (planning CRS, m)

Every property has one JSON type per geometry kind (numbers are numbers, never lists), so
GDAL/QGIS type each field once; the per-vertex values of the path are its ``path_vertex``
points. RFC 7946 positions may carry an altitude, which it defines as ellipsoidal; the route
keeps positions 2D and gives the AMSL altitude in ``alt_amsl_m`` instead.

:func:`write_gpkg` writes the same features as a GeoPackage with one named layer per
``kind`` (``path``, ``waypoint``, ``path_vertex``, ...), geometries in WGS 84 (EPSG:4326),
through GDAL (pyogrio): QGIS opens each as its own layer.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import atomic_open, atomic_path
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
    third coordinate); properties ``vertices``, ``length_m`` (planar, from the planning-CRS
    ``x``, ``y`` in metres), then ``props`` (scalars only)."""
    if height is None:
        coords = [[round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat, strict=True)]
    else:
        coords = [[round(float(a), 8), round(float(b), 8), round(float(h), 2)]
                  for a, b, h in zip(lon, lat, height, strict=True)]
    length = float(np.hypot(np.diff(np.asarray(x, float)), np.diff(np.asarray(y, float))).sum())
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {"kind": "path", "vertices": len(coords), "length_m": round(length, 3),
                       **(props or {})},
    }


def point_features(kind: str, lon, lat, columns: dict) -> list[dict]:
    """One ``kind`` Point per row: properties ``kind``, ``index`` (0, 1, ...), then one scalar per
    column of ``columns`` (name -> (n,) values; floats are rounded to 3 decimals, ints and bools kept)."""
    conv = {}  # name -> the column as Python values (one conversion per column, not per value)
    for name, vals in columns.items():
        a = np.asarray(vals)
        nd = 4 if name == "risk" else 3
        if a.dtype.kind == "b":
            conv[name] = [bool(v) for v in a.tolist()]
        elif a.dtype.kind in "iu":
            conv[name] = [int(v) for v in a.tolist()]
        elif a.dtype.kind == "f":
            conv[name] = [round(v, nd) for v in a.tolist()]
        else:
            conv[name] = [bool(v) if isinstance(v, (bool, np.bool_)) else int(v)
                          if isinstance(v, (int, np.integer)) else round(float(v), nd) for v in vals]
    lons = [round(v, 8) for v in np.asarray(lon, float).tolist()]
    lats = [round(v, 8) for v in np.asarray(lat, float).tolist()]
    feats = []
    for i in range(len(lons)):
        p = {"kind": kind, "index": i}
        for name, vals in conv.items():
            p[name] = vals[i]
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [lons[i], lats[i]]},
                      "properties": p})
    return feats


def features_of_kind(doc: dict, kind: str) -> list[dict]:
    """The features of ``doc`` of ``properties.kind`` ``kind``, sorted by ``index`` if they have one."""
    feats = [f for f in doc["features"] if f["properties"].get("kind") == kind]
    if feats and "index" in feats[0]["properties"]:
        feats.sort(key=lambda f: f["properties"]["index"])
    return feats


def vertex_columns(doc: dict, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """The path's per-vertex values ``names`` as (M,) float arrays (from the ``path_vertex`` points;
    files before them kept the values as lists on the path), or None when the file has no path."""
    verts = features_of_kind(doc, "path_vertex")
    if verts:
        return {n: np.array([f["properties"][n] for f in verts], float) for n in names}
    for f in doc["features"]:  # the earlier schema: per-vertex lists on the LineString
        if f["properties"].get("kind") == "path" and isinstance(f["properties"].get("x"), list):
            return {n: np.asarray(f["properties"][n], float) for n in names}
    return None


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


def geojson_text(doc: dict) -> str:
    """The JSON text of a GeoJSON dict: one top-level member per line, indent 1, and each
    feature of a ``features`` list on a line of its own (final newline).

    Members are encoded by the json module's C encoder (an indented dump goes through its
    pure-Python encoder: seconds for a route with thousands of path vertices).
    """
    lines = []
    for key, value in doc.items():
        if key == "features" and isinstance(value, list):
            body = ",\n".join("  " + json.dumps(f) for f in value)
            lines.append(f" {json.dumps(key)}: [\n{body}\n ]" if value else f" {json.dumps(key)}: []")
        else:
            lines.append(f" {json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def write_geojson(path: str | os.PathLike, doc: dict) -> None:
    """Write a GeoJSON dict atomically (:func:`geojson_text`)."""
    text = geojson_text(doc)
    with atomic_open(path, "w") as fh:
        fh.write(text)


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
    vertices = []
    if route.path_xy is not None and len(route.path_xy) >= 2:
        px, py = route.path_xy[:, 0], route.path_xy[:, 1]
        plon, plat = crs_to_lonlat(route.crs, px, py)
        feats.append(path_feature(plon, plat, px, py))
        vertices = point_features("path_vertex", plon, plat, {"x": px, "y": py})
    lon, lat = crs_to_lonlat(route.crs, route.xy[:, 0], route.xy[:, 1])
    feats += waypoint_features(lon, lat, route.xyz, route.waypoint_props) + vertices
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
        wps = features_of_kind(doc, "waypoint")
        xy = np.array([[f["properties"]["x"], f["properties"]["y"]] for f in wps], dtype=float)
        alt = np.array([f["properties"]["alt_amsl_m"] for f in wps], dtype=float)
        cols = vertex_columns(doc, ("x", "y"))
        path_xy = None if cols is None else np.column_stack([cols["x"], cols["y"]])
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


def write_gpkg(path: str | os.PathLike, doc: dict) -> None:
    """Write the features of a uavnav GeoJSON dict as a GeoPackage, atomically.

    One layer per feature ``kind`` (layer name = the kind), each of one geometry type, in
    WGS 84 (EPSG:4326; 3D where the GeoJSON positions are); the fields are the features'
    properties (one type each, null where a feature lacks one). The collection's scalar
    properties (``crs``, ``vertical_datum``, ...) go to the GeoPackage's metadata.
    """
    import pyogrio.raw
    import shapely

    kinds: dict[str, list[dict]] = {}
    for f in doc["features"]:
        kinds.setdefault(f["properties"]["kind"], []).append(f)
    meta = {k: str(v) for k, v in doc.get("properties", {}).items() if not isinstance(v, (dict, list))}
    with atomic_path(path) as tmp:
        Path(tmp).unlink(missing_ok=True)  # GDAL creates the GeoPackage itself
        for n, (kind, feats) in enumerate(kinds.items()):
            geoms = [shapely.geometry.shape(f["geometry"]) for f in feats]
            names = [k for k in dict.fromkeys(k for f in feats for k in f["properties"]) if k != "kind"]
            data, masks = [], []
            for name in names:
                vals = [f["properties"].get(name) for f in feats]
                present = [v for v in vals if v is not None]
                if present and all(isinstance(v, bool) for v in present):
                    arr = np.array([bool(v) for v in [False if v is None else v for v in vals]])
                elif present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
                    arr = np.array([0 if v is None else v for v in vals], np.int64)
                elif present and all(isinstance(v, (int, float)) for v in present):
                    arr = np.array([np.nan if v is None else v for v in vals], np.float64)
                else:
                    arr = np.array(["" if v is None else str(v) for v in vals], dtype=object)
                data.append(arr)
                masks.append(np.array([v is None for v in vals]))
            gtype = geoms[0].geom_type + (" Z" if any(g.has_z for g in geoms) else "")
            pyogrio.raw.write(os.fspath(tmp), shapely.to_wkb(geoms), data, names, field_mask=masks,
                              layer=kind, driver="GPKG", geometry_type=gtype, crs="EPSG:4326",
                              append=n > 0, dataset_metadata=meta if n == 0 else None)
