"""Shared infrastructure: frames, atomic writes, grid and route files."""

import json
import re

import numpy as np
import pytest

from uavnav.errors import InputError
from uavnav.fileio import atomic_open
from uavnav.geo import LocalFrame, ecef_to_geodetic, geodetic_to_ecef
from uavnav.grid import GridSpec
from uavnav.io.riskmap_tif import read_riskmap, write_riskmap
from uavnav.io.route import Route, read_route, write_route

FRAME = LocalFrame(lon0=-122.274, lat0=37.319, h0=100.0, crs="EPSG:32610", geoid_offset=-32.0)


def test_ecef_round_trip():
    lon, lat = np.array([-122.3, 0.0, 179.9]), np.array([37.3, -89.0, 45.0])
    h = np.array([10.0, -50.0, 9000.0])
    lo, la, hh = ecef_to_geodetic(geodetic_to_ecef(lon, lat, h))
    np.testing.assert_allclose([lo, la], [lon, lat], atol=1e-10)
    np.testing.assert_allclose(hh, h, atol=1e-6)


def test_enu_origin_and_up():
    # The origin maps to itself; 100 m up is 100 m more ellipsoidal height.
    lon, lat, h = FRAME.enu_to_geodetic(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 100.0]]))
    np.testing.assert_allclose(lon, FRAME.lon0, atol=1e-12)
    np.testing.assert_allclose(lat, FRAME.lat0, atol=1e-12)
    np.testing.assert_allclose(h, [100.0, 200.0], atol=1e-6)


def test_enu_map_round_trip_and_geoid():
    enu = np.array([[0.0, 0.0, 0.0], [1500.0, -800.0, 250.0], [-2000.0, 2000.0, -30.0]])
    m = FRAME.enu_to_map(enu)
    assert m[0, 2] == pytest.approx(FRAME.h0 - FRAME.geoid_offset, abs=1e-6)  # orthometric
    np.testing.assert_allclose(FRAME.map_to_enu(m), enu, atol=1e-4)
    # Distances are kept to the UTM scale factor (< 0.1 % here).
    d_enu = np.linalg.norm(enu[1] - enu[0])
    d_map = np.linalg.norm(m[1] - m[0])
    assert abs(d_map / d_enu - 1) < 1e-3


def test_single_point_has_the_shape_of_a_point():
    p = np.array([120.0, -45.0, 30.0])
    m = FRAME.enu_to_map(p)
    assert m.shape == (3,)
    np.testing.assert_allclose(m, FRAME.enu_to_map(p[None])[0])
    np.testing.assert_allclose(FRAME.map_to_enu(m), p, atol=1e-4)


def test_grid_convergence_rotation():
    # UTM 10N near La Honda: meridian convergence ~ (lon - lon_c) * sin(lat) ~ 0.42 deg.
    r = FRAME.rotation_enu_to_map([0.0, 0.0, 0.0])
    ang = np.degrees(np.arctan2(r[1, 0], r[0, 0]))
    expected = (FRAME.lon0 - (-123.0)) * np.sin(np.radians(FRAME.lat0))
    assert ang == pytest.approx(expected, abs=0.02)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_atomic_open_keeps_old_file_on_error(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(p) as fh:
        fh.write("half")
        raise RuntimeError
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["out.txt"]


def test_riskmap_round_trip(tmp_path):
    spec = GridSpec("EPSG:32610", 550000.0, 4130000.0, 80.0, 2.0, 7, 5, 3)
    rng = np.random.default_rng(0)
    risk = rng.random(spec.shape).astype(np.float32)
    prior = rng.random(spec.shape).astype(np.float32)
    ground = rng.random((5, 7)).astype(np.float32) * 100
    write_riskmap(tmp_path / "riskmap.tif", risk, prior, ground, spec, {"UAVNAV_XI": 2.0})
    back = read_riskmap(tmp_path / "riskmap.tif")
    assert back.spec == spec
    np.testing.assert_array_equal(back.risk, risk)
    np.testing.assert_array_equal(back.prior, prior)
    np.testing.assert_array_equal(back.ground, ground)
    assert back.tags["UAVNAV_XI"] == "2.0"
    # centre of cell (k=2, i=0, j=0)
    np.testing.assert_allclose(spec.index_to_world([2, 0, 0]), [550001.0, 4129999.0, 85.0])
    np.testing.assert_array_equal(spec.world_to_index([550001.0, 4129999.0, 85.0]), [2, 0, 0])


def test_route_round_trip(tmp_path):
    r = Route("EPSG:32610", np.array([[550000.0, 4130000.0], [551000.0, 4131000.0]]),
              np.array([200.0, 250.0]), path_xy=np.array([[550000.0, 4130000.0], [551000.0, 4131000.0]]),
              waypoint_props=[{"leg_length_m": 1414.2}, {}])
    write_route(tmp_path / "r.geojson", r)
    doc = json.loads((tmp_path / "r.geojson").read_text())
    lon, lat = doc["features"][1]["geometry"]["coordinates"]
    assert -123 < lon < -122 and 37 < lat < 38
    back = read_route(tmp_path / "r.geojson")
    np.testing.assert_allclose(back.xy, r.xy, atol=1e-3)
    np.testing.assert_allclose(back.alt_amsl, r.alt_amsl)
    assert back.waypoint_props[0]["leg_length_m"] == 1414.2
    (tmp_path / "bad.geojson").write_text("{}")
    with pytest.raises(InputError):
        read_route(tmp_path / "bad.geojson")



def test_progress_lines_when_stderr_is_not_a_terminal_and_none_with_quiet(samples, tmp_path):
    """CliRunner's stderr is not a TTY: build-riskmap reports frames done, rate and the end on
    stderr; -v reports every second; -q prints no progress and no summary."""
    from click.testing import CliRunner
    from uavnav.cli.main import cli

    args = ["build-riskmap", str(samples / "flight.mcap"), "--dem", str(samples / "dem.tif"),
            "--geoid-offset", "-32", "--max-frames", "6"]
    res = CliRunner().invoke(cli, [*args, "-o", str(tmp_path / "a"), "-v"])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("depth: ")]
    assert lines and re.fullmatch(r"depth: 6/6 frames, [\d.]+ frames/s, done in [\d.]+ s", lines[-1]), lines
    assert "risk map:" in res.stderr
    res = CliRunner().invoke(cli, [*args, "-o", str(tmp_path / "b"), "-q"])
    assert res.exit_code == 0, res.output
    assert "depth:" not in res.stderr and "risk map:" not in res.stderr and "frames/s" not in res.stderr
    assert (tmp_path / "b" / "riskmap.tif").exists()
    res = CliRunner().invoke(cli, ["plan-local", "x.tif", "--route", "r.geojson", "-o", "l.geojson",
                                   "-q", "-v"])
    assert res.exit_code == 1 and "exclude each other" in res.stderr


def test_line_progress_reports_rate_and_eta_every_period():
    import io

    from uavnav.cli.options import LineProgress

    now = [0.0]
    out = io.StringIO()
    with LineProgress(length=100, label="depth", every=5.0, file=out, clock=lambda: now[0]) as bar:
        for _ in range(100):
            now[0] += 0.125  # 8 frames/s (exact in binary)
            bar.update(1)
    assert out.getvalue().splitlines() == [  # one every 5 s, one at the end
        "depth: 40/100 frames, 8.0 frames/s, ETA 8 s", "depth: 80/100 frames, 8.0 frames/s, ETA 2 s",
        "depth: 100/100 frames, 8.0 frames/s, done in 12.5 s"]
