"""Flyable missions for ground stations: QGroundControl ``.plan`` and ``QGC WPL 110``.

A mission is built once as a list of MAVLink mission items (:func:`mission_items`) and then
written in either format, so both files fly the same thing:

1. ``NAV_TAKEOFF`` (``NAV_VTOL_TAKEOFF`` for a VTOL) at home, climbing to the first
   waypoint's altitude — ArduCopter refuses AUTO from the ground without it;
2. ``DO_CHANGE_SPEED`` to the cruise speed (ground speed for a multirotor, airspeed otherwise);
3. one ``NAV_WAYPOINT`` per point;
4. the end: ``NAV_RETURN_TO_LAUNCH`` (default), ``NAV_LAND`` (``NAV_VTOL_LAND``) at the last
   point, or ``NAV_LOITER_UNLIM`` there.

Home is the ground under the start (m AMSL, from the DEM). Altitude frames:

* ``amsl`` — absolute: MAVLink ``MAV_FRAME_GLOBAL``, QGC ``AltitudeMode`` 2;
* ``relative`` — above home: ``MAV_FRAME_GLOBAL_RELATIVE_ALT``, QGC mode 1;
* ``terrain`` — above the terrain under each item as QGC writes it ("calculated above
  terrain", mode 3): ``Altitude`` is the height above the terrain, ``AMSLAltAboveTerrain`` and
  the MAVLink altitude the AMSL value (``MAV_FRAME_GLOBAL``), so any firmware flies it.

A ``.plan`` may carry a geofence: one inclusion polygon (:func:`corridor_fence`, e.g. the
strategic planner's corridor around its path), which QGC uploads with the mission.

All heights are metres; AMSL means the DEM's vertical datum (orthometric). MAVLink command,
frame, autopilot and vehicle numbers come from pymavlink's ``common`` dialect, and the
``.waypoints`` file is written by pymavlink's own ``MAVWPLoader``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from uavnav.errors import ConfigError
from uavnav.fileio import atomic_open, atomic_path

if TYPE_CHECKING:
    from pymavlink import mavwp

# names accepted; their MAVLink numbers come from the dialect (:func:`_mav`) when a file is written
FIRMWARE = ("px4", "ardupilot")
VEHICLE = ("multirotor", "fixedwing", "vtol")
# QGroundControl's AltitudeMode values (QGroundControlQmlGlobal::AltMode)
QGC_ALT_MODE = {"relative": 1, "amsl": 2, "terrain": 3}
ENDS = ("rtl", "land", "loiter")
TAKEOFF_PITCH_DEG = 15.0  # fixed-wing minimum takeoff pitch (param 1 of NAV_TAKEOFF)


def _mav():
    """pymavlink's ``common`` dialect, imported when a mission is built (a command that writes
    no mission file does not pay the ~0.1 s of its import)."""
    from pymavlink.dialects.v20 import common

    return common


def _firmware_id(name: str) -> int:
    mav = _mav()
    return {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}[name]


def _vehicle_id(name: str) -> int:
    mav = _mav()
    return {"multirotor": mav.MAV_TYPE_QUADROTOR, "fixedwing": mav.MAV_TYPE_FIXED_WING,
            "vtol": mav.MAV_TYPE_VTOL_QUADROTOR}[name]


def _frame_id(altitude_frame: str) -> int:
    mav = _mav()
    return {"amsl": mav.MAV_FRAME_GLOBAL, "relative": mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "terrain": mav.MAV_FRAME_GLOBAL}[altitude_frame]


@dataclass(frozen=True)
class MissionSettings:
    """How the mission is flown and for which autopilot.

    Attributes
    ----------
    firmware : {"px4", "ardupilot"}
    vehicle : {"multirotor", "fixedwing", "vtol"}
    altitude_frame : {"amsl", "relative", "terrain"}
        See the module docstring.
    cruise_speed : float
        m/s; written as ``DO_CHANGE_SPEED`` and as the plan's cruise / hover speed.
    end : {"rtl", "land", "loiter"}
    """

    firmware: str = "px4"
    vehicle: str = "multirotor"
    altitude_frame: str = "amsl"
    cruise_speed: float = 10.0
    end: str = "rtl"

    def __post_init__(self):
        for name, allowed in (("firmware", FIRMWARE), ("vehicle", VEHICLE),
                              ("altitude_frame", QGC_ALT_MODE), ("end", ENDS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(name, f"must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if not (math.isfinite(self.cruise_speed) and 0 < self.cruise_speed <= 100):
            raise ConfigError("cruise_speed", f"must be in (0, 100] m/s, got {self.cruise_speed}")


@dataclass(frozen=True)
class MissionPath:
    """The points a mission flies, WGS 84 degrees and metres AMSL.

    Attributes
    ----------
    lon, lat, alt_amsl : ndarray, shape (N,)
        Waypoints in order; ``alt_amsl`` the flight altitude.
    home_amsl : float
        Ground elevation under the first point (m AMSL): the vehicle's home / take-off.
    terrain_amsl : ndarray (N,), optional
        Ground elevation under each waypoint (needed for ``altitude_frame="terrain"``).
    """

    lon: np.ndarray
    lat: np.ndarray
    alt_amsl: np.ndarray
    home_amsl: float
    terrain_amsl: np.ndarray | None = None


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item (``MISSION_ITEM``), with the altitude as QGC shows it."""

    command: int
    frame: int
    params: tuple  # param1..4, latitude, longitude, altitude (MAVLink's x, y, z)
    coordinate: bool  # the item has a position (QGC writes its altitude fields)
    qgc_altitude: float | None = None
    qgc_amsl: float | None = None


def _alt(path: MissionPath, frame: str, i: int, amsl: float) -> tuple[float, float, float | None]:
    """(MAVLink altitude, QGC Altitude, QGC AMSLAltAboveTerrain) of an AMSL altitude at point i."""
    if frame == "amsl":
        return amsl, amsl, None
    if frame == "relative":
        return amsl - path.home_amsl, amsl - path.home_amsl, None
    if path.terrain_amsl is None:
        raise ConfigError("altitude_frame", "'terrain' needs the terrain under each waypoint")
    return amsl, amsl - float(path.terrain_amsl[i]), amsl


def mission_items(path: MissionPath, settings: MissionSettings) -> list[MissionItem]:
    """The mission as MAVLink items, take-off to end (home is not an item; see the writers)."""
    lon, lat, alt = (np.asarray(v, float) for v in (path.lon, path.lat, path.alt_amsl))
    if len(lon) < 1:
        raise ConfigError("waypoints", "a mission needs at least one waypoint")
    mav = _mav()
    f = settings.altitude_frame
    frame = _frame_id(f)
    vtol = settings.vehicle == "vtol"
    nan = float("nan")
    items = []
    z, qa, qm = _alt(path, f, 0, float(alt[0]))
    pitch = TAKEOFF_PITCH_DEG if settings.vehicle == "fixedwing" else 0.0
    items.append(MissionItem(mav.MAV_CMD_NAV_VTOL_TAKEOFF if vtol else mav.MAV_CMD_NAV_TAKEOFF, frame,
                             (pitch, 0.0, 0.0, nan, float(lat[0]), float(lon[0]), z), True, qa, qm))
    speed_type = 1 if settings.vehicle == "multirotor" else 0  # ground speed / airspeed
    items.append(MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION,
                             (float(speed_type), float(settings.cruise_speed), -1.0, 0.0, 0.0, 0.0, 0.0),
                             False))
    for i in range(len(lon)):
        z, qa, qm = _alt(path, f, i, float(alt[i]))
        items.append(MissionItem(mav.MAV_CMD_NAV_WAYPOINT, frame,
                                 (0.0, 0.0, 0.0, nan, float(lat[i]), float(lon[i]), z), True, qa, qm))
    k = len(lon) - 1
    if settings.end == "rtl":
        items.append(MissionItem(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_FRAME_MISSION, (0.0,) * 7, False))
    elif settings.end == "land":
        items.append(MissionItem(mav.MAV_CMD_NAV_VTOL_LAND if vtol else mav.MAV_CMD_NAV_LAND,
                                 mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 (0.0, 0.0, 0.0, nan, float(lat[k]), float(lon[k]), 0.0), True, 0.0, None))
    else:
        z, qa, qm = _alt(path, f, k, float(alt[k]))
        items.append(MissionItem(mav.MAV_CMD_NAV_LOITER_UNLIM, frame,
                                 (0.0, 0.0, 0.0, nan, float(lat[k]), float(lon[k]), z), True, qa, qm))
    return items


def _json_num(v: float, nd: int):
    return None if not math.isfinite(v) else round(float(v), nd)


def corridor_fence(path_xy: np.ndarray, half_width: float, crs: str, tolerance: float | None = None
                   ) -> np.ndarray:
    """The corridor of half-width ``half_width`` (m) around a path, as a geofence polygon.

    Parameters
    ----------
    path_xy : ndarray (M, 2)
        The path, metres in the projected ``crs``.
    half_width : float
        Distance from the path to the fence, metres (> 0).
    crs : str
        The path's CRS.
    tolerance : float, optional
        Simplification tolerance (m) of the buffer's outline; default 5 % of ``half_width``.

    Returns
    -------
    ndarray (K, 2)
        The outline's vertices, WGS 84 (lon, lat) degrees, counter-clockwise, not closed. The
        buffer is GEOS's (shapely), round caps and joins; simplified so that the fence stays
        within ``tolerance`` of the exact buffer.
    """
    import shapely

    from uavnav.geo import crs_to_lonlat

    if not (math.isfinite(half_width) and half_width > 0):
        raise ConfigError("fence_half_width", f"must be > 0 m, got {half_width}")
    xy = np.asarray(path_xy, float)
    geom = shapely.LineString(xy) if len(xy) > 1 else shapely.Point(xy[0])
    poly = geom.buffer(half_width, quad_segs=8)
    poly = shapely.simplify(poly, 0.05 * half_width if tolerance is None else tolerance)
    poly = shapely.geometry.polygon.orient(poly, 1.0)
    ring = np.asarray(poly.exterior.coords)[:-1]
    lon, lat = crs_to_lonlat(crs, ring[:, 0], ring[:, 1])
    return np.column_stack([lon, lat])


def qgc_fence(fence: np.ndarray | None) -> dict:
    """The ``geoFence`` object of a ``.plan``: ``fence`` (K, 2) lon/lat as one inclusion polygon."""
    polygons = []
    if fence is not None:
        polygons.append({"inclusion": True, "version": 1,
                         "polygon": [[round(float(la), 8), round(float(lo), 8)] for lo, la in fence]})
    return {"circles": [], "polygons": polygons, "version": 2}


def qgc_plan(path: MissionPath, settings: MissionSettings, fence: np.ndarray | None = None) -> dict:
    """The mission as a QGroundControl plan (the JSON object of a ``.plan`` file).

    ``fence`` (K, 2), WGS 84 lon/lat degrees (:func:`corridor_fence`): the plan's inclusion geofence.
    """
    mav = _mav()
    items = []
    for seq, it in enumerate(mission_items(path, settings), start=1):
        p = list(it.params)
        params = [_json_num(v, 7) for v in p[:4]] + [_json_num(p[4], 8), _json_num(p[5], 8),
                                                     _json_num(p[6], 2)]
        d = {}
        if it.coordinate:
            # the land item's altitude is relative to home whatever the mission's frame
            mode = QGC_ALT_MODE["relative"] if it.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT \
                else QGC_ALT_MODE[settings.altitude_frame]
            d["AMSLAltAboveTerrain"] = _json_num(it.qgc_amsl, 2) if it.qgc_amsl is not None else None
            d["Altitude"] = _json_num(it.qgc_altitude, 2)
            d["AltitudeMode"] = mode
        d.update({"autoContinue": True, "command": int(it.command), "doJumpId": seq, "frame": int(it.frame),
                  "params": params, "type": "SimpleItem"})
        items.append(d)
    hover = float(settings.cruise_speed)
    return {
        "fileType": "Plan",
        "geoFence": qgc_fence(fence),
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": float(settings.cruise_speed),
            "firmwareType": _firmware_id(settings.firmware),
            "globalPlanAltitudeMode": QGC_ALT_MODE[settings.altitude_frame],
            "hoverSpeed": hover,
            "items": items,
            "plannedHomePosition": [round(float(path.lat[0]), 8), round(float(path.lon[0]), 8),
                                    round(float(path.home_amsl), 2)],
            "vehicleType": _vehicle_id(settings.vehicle),
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def write_qgc_plan(dest: str | os.PathLike, path: MissionPath, settings: MissionSettings,
                   fence: np.ndarray | None = None) -> None:
    """Write :func:`qgc_plan` (with the geofence ``fence``, when given) to ``dest`` atomically."""
    plan = qgc_plan(path, settings, fence)
    with atomic_open(dest, "w") as fh:
        json.dump(plan, fh, indent=2)
        fh.write("\n")


def wpl_loader(path: MissionPath, settings: MissionSettings) -> mavwp.MAVWPLoader:
    """The mission in pymavlink's loader: item 0 is home (ground under the start, AMSL)."""
    from pymavlink import mavwp  # (pulls in mavutil and the v1.0 dialect: only when a .waypoints is written)

    mav = _mav()
    wp = mavwp.MAVWPLoader()
    home = mav.MAVLink_mission_item_message(0, 0, 0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 1, 1,
                                            0, 0, 0, 0, float(path.lat[0]), float(path.lon[0]),
                                            float(path.home_amsl))
    wp.add(home)
    for it in mission_items(path, settings):
        p = [0.0 if not math.isfinite(v) else v for v in it.params]
        wp.add(mav.MAVLink_mission_item_message(0, 0, 0, it.frame, it.command, 0, 1, *p))
    return wp


def write_wpl(dest: str | os.PathLike, path: MissionPath, settings: MissionSettings) -> None:
    """Write a ``QGC WPL 110`` file (Mission Planner, MAVProxy) atomically, with pymavlink."""
    wp = wpl_loader(path, settings)
    with atomic_path(dest) as tmp:
        wp.save(os.fspath(tmp))
