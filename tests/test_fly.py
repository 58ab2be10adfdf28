"""Closed loop (issue 17): vehicle model, scenarios, the one depth code path, ``uavnav fly``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from uavnav.loop.config import FlyConfig
from uavnav.loop.fly import fly
from uavnav.loop.score import cells_entered, densify, true_occupied
from uavnav.sim.obstacle_scenarios import SCENARIOS, build
from uavnav.sim.vehicle import PointMassVehicle, VehicleLimits, speed_profile


def test_vehicle_tracks_an_l_turn_within_its_limits():
    lim = VehicleLimits(cruise_speed=6.0, max_speed=8.0, max_accel=3.0, max_turn_rate=math.radians(45))
    path = densify(np.array([[0.0, 0, 50], [60, 0, 50], [60, 60, 50]]), 0.5)
    veh = PointMassVehicle(path[0], 0.0, lim, dt=0.01)
    veh.set_path(path)
    for _ in range(6000):
        veh.step()
        if np.linalg.norm(veh.p - path[-1]) < 0.5 and np.linalg.norm(veh.v) < 0.2:
            break
    h = np.array(veh.history)
    v, a = h[:, 4:7], h[:, 7:10]
    assert np.linalg.norm(veh.p - path[-1]) < 0.5  # it got there and stopped
    assert np.linalg.norm(v[:, :2], axis=1).max() <= lim.max_speed + 1e-9
    assert np.linalg.norm(a, axis=1).max() <= lim.max_accel + 1e-6
    # the heading rate is limited while moving (braking through zero speed may reverse it)
    moving = np.linalg.norm(v[:, :2], axis=1) > 0.5
    both = moving[1:] & moving[:-1]
    dh = np.angle(np.exp(1j * np.diff(np.arctan2(v[:, 1], v[:, 0]))))
    assert np.abs(dh[both]).max() <= lim.max_turn_rate * 0.01 + 1e-9
    # the corner is cut by less than a few metres (pure pursuit with a short lookahead)
    d = np.min(np.linalg.norm(h[:, None, 1:3] - path[None, :, :2], axis=2), axis=1)
    assert d.max() < 3.0


def test_speed_profile_stops_at_the_end_and_slows_for_corners():
    lim = VehicleLimits(cruise_speed=6.0, max_accel=2.0)
    path = densify(np.array([[0.0, 0, 0], [40, 0, 0], [40, 40, 0]]), 0.5)
    v = speed_profile(path, lim)
    assert v[-1] == 0 and v[0] == pytest.approx(6.0)  # no stop at the start of a new plan
    corner = int(np.argmin(np.linalg.norm(path - [40, 0, 0], axis=1)))
    assert v[corner] < 1.0
    ds = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.all(v[:-1] ** 2 <= v[1:] ** 2 + 2 * lim.max_accel * ds + 1e-9)  # braking feasible


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios_are_seeded_and_block_the_straight_route(name):
    a, b, c = build(name, 3), build(name, 3), build(name, 4)
    assert a.world.obstacle_records().tobytes() == b.world.obstacle_records().tobytes()
    assert a.world.obstacle_records().tobytes() != c.world.obstacle_records().tobytes()
    from uavnav.grid import GridSpec

    r = a.route.xyz
    spec = GridSpec(
        a.world.crs,
        r[:, 0].min() - 60,
        r[:, 1].max() + 60,
        r[:, 2].min() - 40,
        2.0,
        int((np.ptp(r[:, 0]) + 120) / 2),
        int((np.ptp(r[:, 1]) + 120) / 2),
        50,
    )
    occ, _ = true_occupied(a.world, spec)
    hits = occ[tuple(cells_entered(spec, densify(r, 0.5)).T)].sum()
    if name == "gap":  # the route runs through the gap
        assert hits == 0
    else:
        assert hits > 0


def test_the_loop_runs_the_depth_code_of_build_riskmap(tmp_path):
    """DepthPipeline.live().process on the log's posed frames gives build-riskmap's depth, bit for bit."""
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import DepthPipeline, prepare_vision

    with open_log("samples/flight.mcap") as log:
        setup = prepare_vision(log, geoid_offset=-32.0)
        ref = [df.depth for df in DepthPipeline(log, setup).frames(max_frames=6)]
        live = DepthPipeline.live(log.camera, setup.frame, setup.motion_sigma)
        got = [
            live.process(fr.index, fr.stamp, fr.image, fr.T_motion_cam, fr.T_enu_cam, fr.pose_cov).depth
            for fr in setup.odometry.frames(log, max_frames=6)
        ]
    assert np.isfinite(ref[-1]).any()
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def pole_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("fly_pole")
    fw = build("pole", 1, rate=10, width=160, height=120, length=160)
    return fly(fw, FlyConfig(seed=1), out, png=out / "fly.png"), out


def test_flying_the_pole_scenario_avoids_what_the_straight_route_hits(pole_flight):
    res, out = pole_flight
    s = res.score
    c = s["collisions"]
    assert s["outcome"] == "reached"
    assert c["straight_route_occupied_cells"] > 0
    assert c["occupied_cells_entered"] == 0
    assert c["min_clearance_cells"] >= 1.0
    # measured independently of the loop's bookkeeping: the true flown states vs the true occupancy
    spec = res.run.planner.spec
    occ, _ = true_occupied(res.run.world.world, spec)
    assert not occ[tuple(cells_entered(spec, res.run.flown.positions).T)].any()
    assert s["path"]["ratio"] < 1.3
    doc = json.loads((out / "fly.json").read_text())
    assert doc["replans"]["count"] == len(doc["replan_events"]) >= 2


def test_the_flight_log_is_readable_by_build_riskmap_with_the_plans(pole_flight):
    from mcap.reader import make_reader

    from uavnav.io.flightlog import open_log

    res, out = pole_flight
    with open_log(out / "flight.mcap") as log:
        assert log.count_images() == len(res.run.frames)
        _t, pos = log.trajectory()
        assert len(pos) > 10
    with open(out / "flight.mcap", "rb") as fh:
        topics = {ch.topic: n for ch, n in _counts(make_reader(fh))}
    assert topics["/plan/path"] == sum(p.path is not None for p in res.run.plans)
    assert (out / "riskmap.tif").exists() and (out / "fly.png").stat().st_size > 10_000


def _counts(reader):
    s = reader.get_summary()
    return [(s.channels[cid], n) for cid, n in s.statistics.channel_message_counts.items()]


def test_flying_the_wall_scenario_does_not_enter_the_wall():
    import tempfile

    fw = build("wall", 0, rate=10, width=160, height=120, length=160)
    with tempfile.TemporaryDirectory() as tmp:
        c = fly(fw, FlyConfig(seed=0), tmp).score["collisions"]
    assert c["straight_route_occupied_cells"] > 0
    assert c["occupied_cells_entered"] == 0


def _uavnav(*args):
    return subprocess.run([sys.executable, "-m", "uavnav.cli.main", *args], capture_output=True, text=True)


def test_fly_usage_errors_are_one_line():
    r = _uavnav("fly", "-o", "/tmp/never_written_fly")
    assert r.returncode == 1 and r.stderr.startswith("Error:") and len(r.stderr.strip().splitlines()) == 1
    r = _uavnav("fly", "--scenario", "wall", "--world", "samples/flight.truth.npz", "-o", "/tmp/never_fly")
    assert r.returncode == 1 and "not both" in r.stderr


@pytest.mark.slow
def test_fly_the_samples_world_and_route(tmp_path):
    r = _uavnav(
        "plan-global",
        "samples/dem.tif",
        "--start=-122.2808,37.3215",
        "--goal=-122.2797,37.3210",
        "--agl",
        "25",
        "-o",
        str(tmp_path / "route.geojson"),
    )
    assert r.returncode == 0, r.stderr
    r = _uavnav(
        "fly",
        "--world",
        "samples/flight.truth.npz",
        "--route",
        str(tmp_path / "route.geojson"),
        "-o",
        str(tmp_path / "out"),
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "out" / "fly.json").read_text())
    assert doc["outcome"] == "reached" and doc["collisions"]["occupied_cells_entered"] == 0


def test_escape_from_the_margin_opens_seen_cells_but_not_an_obstacles_occluded_inside():
    from uavnav.grid import GridSpec
    from uavnav.loop.planning import PlannerView
    from uavnav.riskmap.map import RiskMap
    from uavnav.riskmap.model import logit

    spec = GridSpec("EPSG:32610", 0.0, 40.0, 0.0, 2.0, 20, 20, 10)
    rm = RiskMap(spec, 0.2)
    # a wall face seen at j = 10 (R = 0.95), its inside at j = 11 never observed; the
    # vehicle at j = 9, inside the 2-cell margin; the rest of the space seen free
    rm.observations[:] = 1
    rm.logodds[:, :, 10] = logit(0.95)
    rm.observations[:, :, 11] = 0
    view = PlannerView(rm, margin=2, unknown=0.5)
    cell = (5, 10, 9)
    assert view.inflated[cell] > 0.7  # no path out on the inflated map
    esc = view.escape(cell, threshold=0.7)
    assert esc[cell] < 0.7
    assert np.all(esc[5, 10, 7:10] < 0.7)  # back out through the cells seen free
    assert np.all(esc[4:7, 9:12, 11] == 1.0)  # the unobserved inside next to the face is blocked
    assert np.all(esc[4:7, 9:12, 10] > 0.7)  # the face itself stays blocked
    far = (5, 10, 3)
    assert esc[far] == view.inflated[far]  # the margin holds outside the vehicle's cube
    # an unobserved cell away from any mapped obstacle is as passable as the planner's unknown
    rm.observations[5, 10, 7] = 0
    assert PlannerView(rm, 2, 0.5).escape(cell, threshold=0.7)[5, 10, 7] == 0.5


def test_what_stands_on_the_ground_goes_on_up_until_seen_to_end():
    from uavnav.grid import GridSpec
    from uavnav.loop.planning import PlannerView
    from uavnav.riskmap.map import RiskMap
    from uavnav.riskmap.model import logit

    spec = GridSpec("EPSG:32610", 0.0, 40.0, 0.0, 2.0, 20, 20, 20)
    ground = np.full((20, 20), 4.0)  # m AMSL: cells k = 0, 1 are terrain
    rm = RiskMap(spec, 0.2)
    rm.observations[:10] = 1  # seen up to the flight level, nothing above (the camera's view)
    rm.logodds[:2] = logit(0.95)  # the terrain, seen
    rm.logodds[4:10, 10, 10] = logit(0.9)  # the lower part of a wall column, seen
    rm.logodds[4:10, 5, 5] = logit(0.9)  # another one, seen to end at k = 12
    rm.observations[10:13, 5, 5] = 1
    rm.logodds[12, 5, 5] = logit(0.9)
    view = PlannerView(rm, margin=0, unknown=0.5, ground=ground, threshold=0.7)
    assert np.all(view.inflated[10:, 10, 10] > 0.85)  # unseen above the wall: the wall
    assert np.all(view.inflated[10:12, 5, 5] < 0.3)  # seen free above the lower part
    assert np.all(view.inflated[13:, 5, 5] > 0.85)  # and on up from the upper part
    assert np.all(view.inflated[10:, 3, 3] == 0.5)  # the terrain is not extruded
    # the refresh after an update gives the same as a view built from scratch
    rm.logodds[6:10, 15, 15] = logit(0.9)
    view.refresh((slice(6, 10), slice(15, 16), slice(15, 16)))
    fresh = PlannerView(rm, margin=0, unknown=0.5, ground=ground, threshold=0.7)
    np.testing.assert_allclose(view.inflated, fresh.inflated, rtol=1e-6)  # float32 R vs float64
    assert np.all(view.inflated[10:, 15, 15] > 0.85)
