"""The tactical planner's outputs: ``local.geojson`` and ``local.csv`` (schema, writers, readers).

``local.geojson`` (RFC 7946, positions WGS 84 lon/lat in degrees) follows the route schema of
:mod:`uavnav.io.route`, so it reads back as a route (:func:`uavnav.io.route.read_route`)::

    FeatureCollection
      properties: crs, vertical_datum      as in route.geojson
                  coordinates_height       "ellipsoidal = AMSL + geoid_offset_m" or "none (2D)"
                  geoid_offset_m           geoid undulation N (m) or null
                  grid                     the risk map's grid (west, north, z_bottom, cell, nx, ny, nz)
                  summary, parameters      figures and settings of the run
                  notes                    clipping notes of the legs
                  generator                "uavnav plan-local"
                  replans                  one entry per replanned snapshot (only with a replay)
      features:
        LineString, kind = "path"         the timed trajectory; positions 3D (lon, lat,
                    ellipsoidal height in m) when the geoid offset is known, else 2D;
                    properties vertices, length_m (scalars, as in the route schema)
        Point,      kind = "waypoint"     the trajectory's vertices (route schema: index, x, y,
                    alt_amsl_m) with stop_and_turn (bool)
        Point,      kind = "path_vertex"  one per trajectory sample, in order: index, x, y (m,
                    planning CRS), alt_amsl_m (m AMSL), t_s (s), speed_mps (m/s)
        Point,      kind = "cell"         one per DP cell, in order: index, k, i, j (risk-map
                    indices), x, y, alt_amsl_m (its centre), risk (R)

Points are 2D (lon, lat) with the altitude in ``alt_amsl_m``; each property has one type per
geometry kind (GIS-ready; :func:`uavnav.io.route.write_gpkg` writes the same layers).

``local.csv``: one row per trajectory sample, columns ``t`` (s), ``x``, ``y`` (m, planning
CRS), ``z`` (m AMSL), ``lat``, ``lon`` (degrees WGS 84), ``alt`` (m AMSL), ``speed`` (m/s).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import atomic_open
from uavnav.geo import crs_to_lonlat
from uavnav.grid import GridSpec
from uavnav.io.route import (
    feature_collection,
    features_of_kind,
    load_geojson,
    path_feature,
    point_features,
    route_from_geojson,
    vertex_columns,
    waypoint_features,
    write_geojson,
    write_gpkg,
)

GENERATOR = "uavnav plan-local"
CSV_COLUMNS = ["t", "x", "y", "z", "lat", "lon", "alt", "speed"]


@dataclass
class LocalPath:
    """A local path as stored in ``local.geojson``.

    Attributes
    ----------
    spec : GridSpec
        The risk map's grid; ``spec.crs`` is the planning CRS of every x, y below.
    t : ndarray (n,)
        Trajectory sample times, s from the start.
    xyz : ndarray (n, 3)
        Trajectory samples, map frame (x easting, y northing in m, z m AMSL).
    speed : ndarray (n,)
        Speed at each sample, m/s.
    vertices : ndarray (m, 3)
        The trajectory's vertices (mission waypoints), map frame.
    stops : list of int
        Indices of the vertices flown as stop-and-turn corners.
    cells : ndarray (c, 3) int
        The DP's cells (k, i, j) of the risk map.
    cells_xyz : ndarray (c, 3)
        Their centres, map frame.
    cells_risk : ndarray (c,)
        Their occupancy probability R.
    geoid_offset : float or None
        Geoid undulation N (m; ellipsoidal = AMSL + N); None: positions stay 2D.
    summary, parameters : dict
        Figures and settings of the run.
    notes : list of str
        Clipping notes of the legs.
    replans : list of dict
        One entry per replanned risk-map snapshot (empty without a replay).
    """

    spec: GridSpec
    t: np.ndarray
    xyz: np.ndarray
    speed: np.ndarray
    vertices: np.ndarray
    stops: list[int]
    cells: np.ndarray
    cells_xyz: np.ndarray
    cells_risk: np.ndarray
    geoid_offset: float | None = None
    summary: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    replans: list[dict] = field(default_factory=list)

    def lonlat(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """WGS 84 (lon, lat) degrees of map-frame points (k, 3)."""
        return crs_to_lonlat(self.spec.crs, xyz[:, 0], xyz[:, 1])


def local_path_to_geojson(lp: LocalPath) -> dict:
    """Build the ``local.geojson`` dict of ``lp`` (schema in the module docstring)."""
    spec, geoid = lp.spec, lp.geoid_offset
    lon, lat = lp.lonlat(lp.xyz)
    vlon, vlat = lp.lonlat(lp.vertices)
    clon, clat = lp.lonlat(lp.cells_xyz)
    height = None if geoid is None else lp.xyz[:, 2] + geoid
    feats = [path_feature(lon, lat, lp.xyz[:, 0], lp.xyz[:, 1], height)]
    stops = set(lp.stops)
    feats += waypoint_features(vlon, vlat, lp.vertices,
                               [{"stop_and_turn": n in stops} for n in range(len(lp.vertices))])
    feats += point_features("path_vertex", lon, lat, {
        "x": lp.xyz[:, 0], "y": lp.xyz[:, 1], "alt_amsl_m": lp.xyz[:, 2], "t_s": lp.t, "speed_mps": lp.speed})
    cells = np.asarray(lp.cells, np.int64).reshape(-1, 3)
    feats += point_features("cell", clon, clat, {
        "k": cells[:, 0], "i": cells[:, 1], "j": cells[:, 2],
        "x": lp.cells_xyz[:, 0], "y": lp.cells_xyz[:, 1], "alt_amsl_m": lp.cells_xyz[:, 2],
        "risk": lp.cells_risk})
    props = {
        "coordinates_height": ("ellipsoidal = AMSL + geoid_offset_m" if geoid is not None else "none (2D)"),
        "geoid_offset_m": geoid,
        "grid": {"west": spec.west, "north": spec.north, "z_bottom": spec.z_bottom, "cell": spec.cell,
                 "nx": spec.nx, "ny": spec.ny, "nz": spec.nz},
        "summary": lp.summary,
        "parameters": lp.parameters,
        "notes": list(lp.notes),
        "generator": GENERATOR,
    }
    if lp.replans:
        props["replans"] = lp.replans
    return feature_collection(spec.crs, feats, props)


def write_local_geojson(path: str | os.PathLike, lp: LocalPath) -> None:
    """Write ``local.geojson`` atomically."""
    write_geojson(path, local_path_to_geojson(lp))


def write_local_gpkg(path: str | os.PathLike, lp: LocalPath) -> None:
    """Write ``local.gpkg``: the layers ``path``, ``waypoint``, ``path_vertex``, ``cell`` of
    ``local.geojson`` (:func:`uavnav.io.route.write_gpkg`), atomically."""
    write_gpkg(path, local_path_to_geojson(lp))


def write_local_csv(path: str | os.PathLike, lp: LocalPath) -> None:
    """Write ``local.csv`` (columns :data:`CSV_COLUMNS`) atomically."""
    lon, lat = lp.lonlat(lp.xyz)
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for n in range(len(lp.t)):
            w.writerow([f"{lp.t[n]:.3f}", f"{lp.xyz[n, 0]:.3f}", f"{lp.xyz[n, 1]:.3f}",
                        f"{lp.xyz[n, 2]:.3f}", f"{lat[n]:.8f}", f"{lon[n]:.8f}",
                        f"{lp.xyz[n, 2]:.3f}", f"{lp.speed[n]:.3f}"])


def read_local_geojson(path: str | os.PathLike) -> LocalPath:
    """Read a ``local.geojson`` written by :func:`write_local_geojson` (values as rounded there).

    Raises
    ------
    InputError
        If the file is missing, not JSON, or lacks the path, waypoint or cells features.
    """
    doc = load_geojson(path, "local path")
    route = route_from_geojson(doc, path)
    try:
        props = doc["properties"]
        g = props["grid"]
        spec = GridSpec(props["crs"], g["west"], g["north"], g["z_bottom"], g["cell"],
                        g["nx"], g["ny"], g["nz"])
        p = vertex_columns(doc, ("x", "y", "alt_amsl_m", "t_s", "speed_mps"))
        if p is None:
            raise KeyError("path")
        c = _cell_columns(doc)
        return LocalPath(
            spec=spec, t=p["t_s"], xyz=np.column_stack([p["x"], p["y"], p["alt_amsl_m"]]),
            speed=p["speed_mps"], vertices=route.xyz,
            stops=[n for n, w in enumerate(route.waypoint_props) if w.get("stop_and_turn")],
            cells=np.column_stack([c["k"], c["i"], c["j"]]).astype(np.int64).reshape(-1, 3),
            cells_xyz=np.column_stack([c["x"], c["y"], c["alt_amsl_m"]]).astype(float).reshape(-1, 3),
            cells_risk=np.asarray(c["risk"], float), geoid_offset=props.get("geoid_offset_m"),
            summary=props.get("summary", {}), parameters=props.get("parameters", {}),
            notes=props.get("notes", []), replans=props.get("replans", []))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path} is not a uavnav local path (missing {exc})") from exc


def _cell_columns(doc: dict) -> dict[str, list]:
    """The DP cells' columns (k, i, j, x, y, alt_amsl_m, risk) from the ``cell`` points (or the
    earlier schema's ``cells`` MultiPoint with lists)."""
    names = ("k", "i", "j", "x", "y", "alt_amsl_m", "risk")
    for f in doc["features"]:
        if f["properties"].get("kind") == "cells":
            return {n: f["properties"][n] for n in names}
    cells = features_of_kind(doc, "cell")
    return {n: [f["properties"][n] for f in cells] for n in names}


def read_local_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read ``local.csv``: column name (:data:`CSV_COLUMNS`) -> (n,) float array.

    Raises
    ------
    InputError
        If the file is missing or its header is not :data:`CSV_COLUMNS`.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"cannot read local path {path}: {exc}") from exc
    if not rows or rows[0] != CSV_COLUMNS:
        raise InputError(f"{path} is not a uavnav local.csv (header {rows[0] if rows else None})")
    try:
        data = np.array(rows[1:], dtype=float).reshape(-1, len(CSV_COLUMNS))
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from exc
    return {name: data[:, n] for n, name in enumerate(CSV_COLUMNS)}
