"""Mission files for ground stations: QGroundControl ``.plan`` and ``QGC WPL 110``.

Altitudes are absolute (metres AMSL): QGC ``AltitudeMode`` 2 ("Absolute"), MAVLink
frame 0 (``MAV_FRAME_GLOBAL``). Waypoints are ``MAV_CMD_NAV_WAYPOINT`` (16).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np

from uavnav.fileio import atomic_open

MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL = 0
QGC_ALT_MODE_ABSOLUTE = 2
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2


def qgc_plan(lon: Sequence[float], lat: Sequence[float], alt_amsl: Sequence[float],
             home: tuple[float, float, float] | None = None, cruise_speed: float = 10.0,
             hover_speed: float = 5.0) -> dict:
    """Build a QGroundControl plan (JSON dict) flying the given points in order.

    Parameters
    ----------
    lon, lat : sequence of float, shape (N,)
        WGS 84 degrees.
    alt_amsl : sequence of float, shape (N,)
        Metres above mean sea level.
    home : (lon, lat, alt_amsl), optional
        Planned home position; defaults to the first point.
    cruise_speed, hover_speed : float
        m/s, stored in the plan for QGC's time estimates.
    """
    lon, lat, alt = (np.asarray(v, dtype=float) for v in (lon, lat, alt_amsl))
    if home is None:
        home = (float(lon[0]), float(lat[0]), float(alt[0]))
    items = []
    for i in range(len(lon)):
        items.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": round(float(alt[i]), 2),
                "AltitudeMode": QGC_ALT_MODE_ABSOLUTE,
                "autoContinue": True,
                "command": MAV_CMD_NAV_WAYPOINT,
                "doJumpId": i + 1,
                "frame": MAV_FRAME_GLOBAL,
                "params": [0, 0, 0, None, round(float(lat[i]), 8), round(float(lon[i]), 8),
                           round(float(alt[i]), 2)],
                "type": "SimpleItem",
            }
        )
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": cruise_speed,
            "firmwareType": MAV_AUTOPILOT_PX4,
            "globalPlanAltitudeMode": QGC_ALT_MODE_ABSOLUTE,
            "hoverSpeed": hover_speed,
            "items": items,
            "plannedHomePosition": [round(home[1], 8), round(home[0], 8), round(home[2], 2)],
            "vehicleType": MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def write_qgc_plan(path: str | os.PathLike, lon, lat, alt_amsl, home=None, **kwargs) -> None:
    """Write :func:`qgc_plan` to ``path`` atomically."""
    with atomic_open(path, "w") as fh:
        json.dump(qgc_plan(lon, lat, alt_amsl, home=home, **kwargs), fh, indent=2)
        fh.write("\n")


def write_wpl(path: str | os.PathLike, lon, lat, alt_amsl, home=None) -> None:
    """Write a ``QGC WPL 110`` waypoint file (tab-separated, 12 fields, home as item 0)."""
    lon, lat, alt = (np.asarray(v, dtype=float) for v in (lon, lat, alt_amsl))
    if home is None:
        home = (float(lon[0]), float(lat[0]), float(alt[0]))
    rows = [(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, home[1], home[0], home[2])]
    rows += [(i + 1, 0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, lat[i], lon[i], alt[i])
             for i in range(len(lon))]
    with atomic_open(path, "w") as fh:
        fh.write("QGC WPL 110\n")
        for idx, cur, frame, cmd, la, lo, al in rows:
            fields = [str(idx), str(cur), str(frame), str(cmd), "0", "0", "0", "0",
                      f"{la:.8f}", f"{lo:.8f}", f"{al:.3f}", "1"]
            fh.write("\t".join(fields) + "\n")
