"""Missions a vehicle can fly: checked with the consumers' own rules and loaders.

The ``.waypoints`` file is read back with pymavlink's ``MAVWPLoader`` (what MAVProxy and
Mission Planner scripts use); the ``.plan`` file is checked against the keys and JSON types
QGroundControl's plan loader requires (``PlanMasterController`` / ``MissionController`` /
``SimpleMissionItem``: a missing key or a wrong type makes QGC refuse the file).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mav
from uavnav.cli.main import cli

from uavnav.errors import ConfigError
from uavnav.io.missions import MissionPath, MissionSettings, write_qgc_plan, write_wpl
from uavnav.io.route import read_route

NUM = (int, float)


def _check_qgc_types(plan: dict) -> None:
    """The keys and types QGroundControl's loader checks (JsonHelper::validateKeys)."""
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and isinstance(plan["groundStation"], str)
    m = plan["mission"]
    assert m["version"] == 2
    for key, typ in (("firmwareType", int), ("vehicleType", int), ("cruiseSpeed", NUM),
                     ("hoverSpeed", NUM), ("globalPlanAltitudeMode", int), ("items", list),
                     ("plannedHomePosition", list)):
        assert isinstance(m[key], typ), key
    assert len(m["plannedHomePosition"]) == 3 and all(isinstance(v, NUM) for v in m["plannedHomePosition"])
    for fence_key in ("circles", "polygons"):
        assert isinstance(plan["geoFence"][fence_key], list)
    assert plan["geoFence"]["version"] == 2 and plan["rallyPoints"]["version"] == 2
    for seq, it in enumerate(m["items"], start=1):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == seq
        assert isinstance(it["autoContinue"], bool) and isinstance(it["command"], int)
        assert isinstance(it["frame"], int)
        assert len(it["params"]) == 7 and all(v is None or isinstance(v, NUM) for v in it["params"])
        if "AltitudeMode" in it:
            assert isinstance(it["AltitudeMode"], int) and isinstance(it["Altitude"], NUM)
            assert it["AMSLAltAboveTerrain"] is None or isinstance(it["AMSLAltAboveTerrain"], NUM)


PATH = MissionPath(lon=np.array([-122.28, -122.275, -122.27]), lat=np.array([37.31, 37.315, 37.32]),
                   alt_amsl=np.array([300.0, 320.0, 310.0]), home_amsl=240.0,
                   terrain_amsl=np.array([240.0, 250.0, 245.0]))


@pytest.mark.parametrize("frame", ["amsl", "relative", "terrain"])
@pytest.mark.parametrize("end", ["rtl", "land", "loiter"])
def test_plan_and_waypoints_fly_the_same_mission(tmp_path, frame, end):
    s = MissionSettings(firmware="ardupilot", altitude_frame=frame, cruise_speed=7.5, end=end)
    write_qgc_plan(tmp_path / "m.plan", PATH, s)
    write_wpl(tmp_path / "m.waypoints", PATH, s)
    plan = json.loads((tmp_path / "m.plan").read_text())
    _check_qgc_types(plan)
    items = plan["mission"]["items"]
    wp = mavwp.MAVWPLoader()
    wp.load(str(tmp_path / "m.waypoints"))
    w = [wp.wp(i) for i in range(wp.count())]
    # home at the ground under the start, then the same items in both files
    assert plan["mission"]["plannedHomePosition"][2] == 240.0 and w[0].z == pytest.approx(240.0)
    assert [it["command"] for it in items] == [x.command for x in w[1:]]
    end_cmd = {"rtl": mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, "land": mav.MAV_CMD_NAV_LAND,
               "loiter": mav.MAV_CMD_NAV_LOITER_UNLIM}[end]
    assert [it["command"] for it in items] == [mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_CHANGE_SPEED,
                                               16, 16, 16, end_cmd]
    assert items[1]["params"][:2] == [1, 7.5] and w[2].param2 == pytest.approx(7.5)
    # every waypoint flies the requested AMSL altitude, whatever the frame it is written in
    for it, amsl, ground in zip(items[2:5], PATH.alt_amsl, PATH.terrain_amsl, strict=True):
        z = it["params"][6]
        flown = {"amsl": z, "relative": z + 240.0, "terrain": z}[frame]
        assert flown == pytest.approx(amsl)
        if frame == "terrain":
            assert it["Altitude"] == pytest.approx(amsl - ground) and it["AMSLAltAboveTerrain"] == amsl
    # the take-off climbs to the first waypoint's altitude
    assert items[0]["params"][6] == items[2]["params"][6]


def test_vehicle_and_firmware_numbers(tmp_path):
    for vehicle, takeoff, vt in (("multirotor", 22, 2), ("fixedwing", 22, 1), ("vtol", 84, 20)):
        s = MissionSettings(firmware="px4", vehicle=vehicle)
        write_qgc_plan(tmp_path / "v.plan", PATH, s)
        m = json.loads((tmp_path / "v.plan").read_text())["mission"]
        assert m["firmwareType"] == 12 and m["vehicleType"] == vt and m["items"][0]["command"] == takeoff
    with pytest.raises(ConfigError, match="firmware"):
        MissionSettings(firmware="inav")
    with pytest.raises(ConfigError, match="cruise_speed"):
        MissionSettings(cruise_speed=0)


def test_plan_global_mission_home_is_the_ground_at_the_start(tmp_path):
    from conftest import SAMPLES

    args = ["plan-global", str(SAMPLES / "dem.tif"), "--start=-122.2808,37.3215", "--goal=-122.2797,37.3210",
            "--agl", "25", "-o", str(tmp_path / "r.geojson"), "--qgc-plan", str(tmp_path / "r.plan"),
            "--wpl", str(tmp_path / "r.waypoints"), "--cruise-speed", "6", "--firmware", "ardupilot"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    route = read_route(tmp_path / "r.geojson")
    ground = route.waypoint_props[0]["terrain_m"]
    plan = json.loads((tmp_path / "r.plan").read_text())
    _check_qgc_types(plan)
    assert plan["mission"]["plannedHomePosition"][2] == pytest.approx(ground, abs=0.01)
    assert plan["mission"]["plannedHomePosition"][2] < route.alt_amsl[0] - 20
    assert plan["mission"]["firmwareType"] == 3
    assert plan["mission"]["items"][1]["params"][1] == 6.0
    wp = mavwp.MAVWPLoader()
    wp.load(str(tmp_path / "r.waypoints"))
    assert wp.wp(0).z == pytest.approx(ground, abs=0.01) and wp.wp(1).command == mav.MAV_CMD_NAV_TAKEOFF
