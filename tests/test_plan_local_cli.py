"""End-to-end specifications of ``uavnav plan-local`` on synthetic risk maps and routes."""

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner
from uavnav.cli.main import cli

from uavnav.grid import GridSpec
from uavnav.io.localpath import read_local_geojson
from uavnav.io.riskmap_tif import write_riskmap
from uavnav.io.route import Route, read_route, write_route

CRS = "EPSG:32610"


def make_world(tmp_path, building=True, wall=False):
    """Flat ground at 100 m AMSL, 5 m cells, a building across the straight route."""
    spec = GridSpec(CRS, 560000.0, 4130000.0, 90.0, 5.0, 60, 40, 16)  # 300 x 200 x 80 m
    zc = spec.z_centers()
    ground = np.full((spec.ny, spec.nx), 100.0, np.float32)
    prior = np.where(zc[:, None, None] < 100.0, 0.97, 0.3) * np.ones(spec.shape)
    risk = prior.copy()
    risk[(zc > 100.0)[:, None, None] & np.ones(spec.shape, bool)] = 0.1
    if building:
        risk[: np.searchsorted(zc, 175.0), 12:28, 28:34] = 0.95  # 30 x 80 m, 75 m tall
    if wall:
        risk[:, :, 40] = 0.99
    write_riskmap(tmp_path / "riskmap.tif", risk.astype(np.float32), prior.astype(np.float32), ground, spec)
    return spec, risk


def write_test_route(tmp_path, spec, pts_ij, alt=140.0, name="route.geojson"):
    xy = np.array([[spec.west + (j + 0.5) * spec.cell, spec.north - (i + 0.5) * spec.cell]
                   for i, j in pts_ij])
    r = Route(crs=CRS, xy=xy, alt_amsl=np.full(len(xy), alt), props={"agl_m": 40.0})
    write_route(tmp_path / name, r)
    return tmp_path / name


def run(args):
    return CliRunner().invoke(cli, ["plan-local", *map(str, args)], catch_exceptions=False)


def test_plan_local_end_to_end(tmp_path):
    spec, risk = make_world(tmp_path)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55), (5, 55)])
    out = tmp_path / "out"
    res = run([tmp_path / "riskmap.tif", "--route", route, "-o", out / "local.geojson",
               "--csv", out / "local.csv", "--qgc-plan", out / "local.plan", "--png", out / "local.png",
               "--min-turn-radius", "8"])
    assert res.exit_code == 0, res.output
    assert "max risk crossed" in res.output and "min clearance" in res.output and "sweeps" in res.output
    doc = json.loads((out / "local.geojson").read_text())
    path = next(f for f in doc["features"] if f["properties"]["kind"] == "path")
    lon, lat = np.array(path["geometry"]["coordinates"]).T
    assert np.all((-123.0 < lon) & (lon < -122.0)) and np.all((37.0 < lat) & (lat < 37.5))
    xyz = read_local_geojson(out / "local.geojson").xyz
    kij = spec.world_to_index(xyz)
    assert spec.contains_index(kij).all()
    assert (risk[tuple(kij.T)] <= 0.8).all()  # never through the building or the ground
    # starts at the first waypoint, ends at the last
    assert np.allclose(xyz[0], [spec.west + 22.5, spec.north - 102.5, 140.0], atol=3.0)
    assert np.allclose(xyz[-1], [spec.west + 277.5, spec.north - 27.5, 140.0], atol=3.0)
    # the altitude term brings the path down towards 40 m above the flat ground between waypoints
    assert abs(np.median(xyz[:, 2]) - 140.0) <= 5.0
    assert max(f["properties"]["risk"] for f in doc["features"] if f["properties"]["kind"] == "cell") <= 0.8
    s = doc["properties"]["summary"]
    assert s["max_risk_crossed"] <= 0.8 and s["min_clearance_m"] > 0
    # local.geojson reads back as a route (same schema)
    back = read_route(out / "local.geojson")
    assert len(back.xy) >= 3 and back.crs == CRS
    rows = list(csv.DictReader(open(out / "local.csv")))
    assert list(rows[0]) == ["t", "x", "y", "z", "lat", "lon", "alt", "speed"]
    t = np.array([float(r["t"]) for r in rows])
    assert np.all(np.diff(t) > 0) and float(rows[-1]["speed"]) == pytest.approx(0.0, abs=1e-6)
    plan = json.loads((out / "local.plan").read_text())
    items = plan["mission"]["items"]
    # take-off, cruise speed, one waypoint per trajectory vertex, return to launch
    assert plan["fileType"] == "Plan"
    assert [i["command"] for i in items] == [22, 178] + [16] * len(back.xy) + [20]
    assert items[1]["params"][1] == 5.0  # --cruise-speed default of plan-local
    # home at the ground under the start, below the flight
    assert plan["mission"]["plannedHomePosition"][2] < back.alt_amsl[0]
    assert (out / "local.png").stat().st_size > 10000


def test_plan_local_clips_legs_and_says_so(tmp_path):
    spec, _ = make_world(tmp_path, building=False)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 90)])  # second waypoint 150 m east of the map
    res = run([tmp_path / "riskmap.tif", "--route", route, "-o", tmp_path / "local.geojson"])
    assert res.exit_code == 0, res.output
    assert "end clipped to the map edge" in res.output
    doc = json.loads((tmp_path / "local.geojson").read_text())
    assert any("clipped" in n for n in doc["properties"]["notes"])


@pytest.mark.parametrize("case,msg", [
    ("goal_in_obstacle", "inside an obstacle"),
    ("no_path", "no safe path"),
    ("outside", "outside the risk map"),
    ("bad_slip", "--slip"),
])
def test_plan_local_errors_are_one_line_and_leave_no_files(tmp_path, case, msg):
    spec, _ = make_world(tmp_path, wall=(case == "no_path"))
    pts = {"goal_in_obstacle": [(20, 4), (20, 30)], "no_path": [(20, 4), (20, 55)],
           "outside": [(200, 4), (300, 55)], "bad_slip": [(20, 4), (20, 55)]}[case]
    alt = 110.0 if case == "goal_in_obstacle" else 140.0
    route = write_test_route(tmp_path, spec, pts, alt=alt)
    out = tmp_path / "o"
    extra = ["--slip", "1.5"] if case == "bad_slip" else []
    res = run([tmp_path / "riskmap.tif", "--route", route, "-o", out / "local.geojson", "--csv",
               out / "local.csv", "--png", out / "local.png", *extra])
    assert res.exit_code != 0
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("Error")]
    assert len(lines) == 1 and msg in lines[0], res.output
    assert "Traceback" not in res.output
    assert not out.exists() or not any(out.iterdir())


def test_plan_local_replay_reports_changes(tmp_path, monkeypatch):
    """--replay wiring, with the snapshot reader replaced by in-memory snapshots."""
    import uavnav.io.riskmap_mcap as rio
    import uavnav.tactical.local_plan as local_plan

    spec, risk = make_world(tmp_path, building=False)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55)])

    def fake_snapshots(path):
        a = spec.index_to_world((9, 20, 4))
        for n in range(3):
            r = risk.astype(np.float32).copy()
            if n >= 1:
                r[:12, 14:26, 30:33] = 0.96  # a new obstacle across the path
            yield rio.Snapshot(t=float(n), risk=r, spec=spec, position=a + [5.0 * n, 0, 0])

    monkeypatch.setattr(local_plan, "iter_snapshots", fake_snapshots)
    (tmp_path / "riskmap.mcap").write_bytes(b"")
    res = run([tmp_path / "riskmap.tif", "--route", route, "-o", tmp_path / "local.geojson",
               "--replay", tmp_path / "riskmap.mcap"])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if "replay t=" in ln]
    assert len(lines) == 3
    assert "cold" in lines[0] and "warm" in lines[1] and "plan changed at" in lines[1]
    assert "plan unchanged" in lines[2]
    ev = json.loads((tmp_path / "local.geojson").read_text())["properties"]["replans"]
    assert [e["changed"] for e in ev] == [False, True, False]
    assert all(e["latency_s"] > 0 for e in ev)


def test_help_names_units_and_frames():
    res = CliRunner().invoke(cli, ["plan-local", "--help"])
    assert res.exit_code == 0
    for word in ("m AMSL", "m/s", "planning CRS", "--replay", "--slip", "--risk-threshold"):
        assert word in res.output


def test_plan_local_on_the_samples_with_a_real_riskmap_mcap(tmp_path, samples):
    """Risk map fused from the simulator's true depth through RiskMapSink, then plan + --replay;
    the local path must cross no truly occupied cell."""
    from uavnav.riskmap.map import RiskMap
    from uavnav.riskmap.prior import prior_from_dem
    from uavnav.riskmap.sink import RiskMapSink
    from uavnav.sim.truth import Truth

    tr = Truth.load(samples / "flight.truth.npz")
    pos = tr.T_map_base[:, :3, 3]
    wps = pos[[0, len(pos) // 2, -1]]
    lo, hi = pos[:, :2].min(axis=0) - 40, pos[:, :2].max(axis=0) + 40
    cell = 2.5
    zb = float(np.floor(pos[:, 2].min() - 45))
    spec = GridSpec(tr.crs, float(lo[0]), float(hi[1]), zb, cell, int((hi[0] - lo[0]) // cell),
                    int((hi[1] - lo[1]) // cell), 32)
    X, Y = np.meshgrid(spec.x_centers(), spec.y_centers())
    ground = tr.ground(X, Y).astype(np.float32)
    with RiskMapSink(RiskMap(spec, prior_from_dem(spec, ground)), tmp_path, ground=ground,
                     snapshot_every=3.0) as sink:
        for i in range(0, len(tr), 3):
            d = tr.depth(i).astype(np.float32)
            d[~np.isfinite(d)] = np.nan
            sink.update(float(tr.stamps[i]), d, (0.03 * d) ** 2, tr.K, tr.T_map_cam[i])
    write_route(tmp_path / "route.geojson", Route(crs=tr.crs, xy=wps[:, :2], alt_amsl=wps[:, 2]))
    res = run([tmp_path / "riskmap.tif", "--route", tmp_path / "route.geojson",
               "-o", tmp_path / "local.geojson", "--csv", tmp_path / "local.csv",
               "--png", tmp_path / "local.png", "--agl", "25",
               "--replay", tmp_path / "riskmap.mcap"])
    assert res.exit_code == 0, res.output
    assert res.output.count("replay t=") >= 3
    xyz = read_local_geojson(tmp_path / "local.geojson").xyz
    terrain, obstacle = tr.occupancy(spec, supersample=4)
    kij = spec.world_to_index(xyz)
    assert spec.contains_index(kij).all()
    assert not ((terrain + obstacle)[tuple(kij.T)] > 0).any()


def test_outputs_are_all_or_nothing(tmp_path):
    spec, _ = make_world(tmp_path)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55)])
    (tmp_path / "local.csv").write_text("OLD")
    (tmp_path / "blocker").write_text("a file where a directory should be")
    res = run([tmp_path / "riskmap.tif", "--route", route, "-o", tmp_path / "blocker" / "local.geojson",
               "--csv", tmp_path / "local.csv", "--png", tmp_path / "local.png"])
    assert res.exit_code != 0 and "Traceback" not in res.output
    assert (tmp_path / "local.csv").read_text() == "OLD"  # the old output is untouched
    assert not (tmp_path / "local.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


# --- the library function, called directly ----------------------------------------------------


def test_plan_local_library_result_and_outputs_read_back(tmp_path):
    from uavnav.io.localpath import read_local_csv, read_local_geojson
    from uavnav.tactical.local_plan import LocalPlanConfig, plan_local

    spec, risk = make_world(tmp_path)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55), (5, 55)])
    notes = []
    config = LocalPlanConfig(min_turn_radius=8.0, geoid_offset=-32.0)
    res = plan_local(tmp_path / "riskmap.tif", route, config, output=tmp_path / "local.geojson",
                     csv_path=tmp_path / "local.csv", log=notes.append)
    assert notes == []  # nothing clipped, nothing transformed
    assert res.summary["legs_planned"] == [0, 1] and len(res.plans) == 2 and not res.replans
    assert res.max_risk <= 0.8 and res.min_clearance > 0 and res.agl == 40.0
    assert (risk[tuple(res.cells.T)] <= 0.8).all()
    back = read_local_geojson(tmp_path / "local.geojson")
    assert back.spec == spec and back.geoid_offset == -32.0 and back.summary == res.summary
    np.testing.assert_allclose(back.xyz, res.trajectory.xyz, atol=1e-3)
    np.testing.assert_allclose(back.vertices, res.trajectory.vertices, atol=1e-3)
    np.testing.assert_array_equal(back.cells, res.cells)
    assert back.stops == list(res.trajectory.stops)
    doc = json.loads((tmp_path / "local.geojson").read_text())
    path = next(f for f in doc["features"] if f["properties"]["kind"] == "path")
    heights = np.array(path["geometry"]["coordinates"])[:, 2]  # ellipsoidal = AMSL + N
    np.testing.assert_allclose(heights, res.trajectory.xyz[:, 2] - 32.0, atol=0.01)
    table = read_local_csv(tmp_path / "local.csv")
    np.testing.assert_allclose(table["t"], res.trajectory.t, atol=1e-3)
    np.testing.assert_allclose(table["speed"], res.trajectory.speed, atol=1e-3)
    np.testing.assert_array_equal(table["z"], table["alt"])


def test_plan_local_library_failures_leave_existing_outputs_byte_identical(tmp_path, monkeypatch):
    from uavnav.errors import InputError, NoPathError
    from uavnav.tactical.local_plan import plan_local

    spec, _ = make_world(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    old = {"local.geojson": b'{"old": 1}\n', "local.csv": b"t,x\n0,1\n", "local.plan": b"{}",
           "local.png": b"PNG"}
    for name, data in old.items():
        (out / name).write_bytes(data)
    targets = dict(output=out / "local.geojson", csv_path=out / "local.csv", qgc_plan=out / "local.plan",
                   png=out / "local.png")

    def unchanged():
        return sorted(p.name for p in out.iterdir()) == sorted(old) and all(
            (out / name).read_bytes() == data for name, data in old.items())

    # planning fails: the goal lies inside the building
    inside = write_test_route(tmp_path, spec, [(20, 4), (20, 30)], alt=110.0, name="inside.geojson")
    with pytest.raises(NoPathError, match="inside an obstacle"):
        plan_local(tmp_path / "riskmap.tif", inside, **targets)
    assert unchanged()
    # a file where a directory should be: refused before any work
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55)])
    (tmp_path / "blocker").write_text("a file where a directory should be")
    with pytest.raises(InputError, match="not a directory"):
        plan_local(tmp_path / "riskmap.tif", route, **{**targets, "png": tmp_path / "blocker" / "local.png"})
    assert unchanged()
    # writing fails after the first outputs were written to temporaries (the figure, last)
    import uavnav.tactical.figure as figure

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(figure, "plot_local", broken)
    with pytest.raises(OSError, match="No space"):
        plan_local(tmp_path / "riskmap.tif", route, **targets)
    assert unchanged()


def test_plan_local_library_refuses_an_output_equal_to_an_input(tmp_path):
    from uavnav.errors import InputError
    from uavnav.tactical.local_plan import plan_local

    spec, _ = make_world(tmp_path)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55)])
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    for target in (dict(output=route), dict(csv_path=tmp_path / "riskmap_prior.tif"),
                   dict(output=tmp_path / "local.geojson", png=tmp_path / "riskmap.tif")):
        with pytest.raises(InputError, match="would overwrite the input"):
            plan_local(tmp_path / "riskmap.tif", route, **target)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("settings,field", [
    (dict(slip=1.5), "slip"), (dict(k_r=-1.0), "k_r"), (dict(cruise_speed=0.0), "cruise_speed"),
    (dict(discount=0.0), "discount"), (dict(risk_threshold=1.2), "risk_threshold"), (dict(agl=-3.0), "agl"),
    (dict(cost_form="edge"), "cost_form"), (dict(dt=float("nan")), "dt"),
])
def test_local_plan_config_errors_name_the_field(settings, field):
    from uavnav.errors import ConfigError
    from uavnav.tactical.local_plan import LocalPlanConfig

    with pytest.raises(ConfigError) as info:
        LocalPlanConfig(**settings)
    assert info.value.field == field


def test_plan_local_library_bad_start_names_the_field(tmp_path):
    from uavnav.errors import ConfigError
    from uavnav.tactical.local_plan import plan_local

    spec, _ = make_world(tmp_path, building=False)
    route = write_test_route(tmp_path, spec, [(20, 4), (20, 55)])
    with pytest.raises(ConfigError) as info:
        plan_local(tmp_path / "riskmap.tif", route, start=(1.0, 2.0, 3.0, 4.0))
    assert info.value.field == "start"
