"""The scenario suite and the simulator capabilities it varies (issue 14, part 1).

Distorted rendering against OpenCV's projection, tree-like crowns (spheres) in the image and
in the true occupancy, textures and exposure, JPEG quality, IMU without orientation, ENU
odometry at a geodetic origin anywhere on Earth, the suite's ranges, the CLI's refusals, and
one cheap scenario end to end through build-riskmap.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from uavnav.cli.main import cli

from uavnav.geo import LocalFrame, crs_to_lonlat, lonlat_to_crs
from uavnav.geoid import geoid_undulation
from uavnav.grid import GridSpec
from uavnav.io.dem import Heightfield
from uavnav.sim import suite
from uavnav.sim.camera import PinholeCamera, look_at
from uavnav.sim.render import TEXTURES, Scene
from uavnav.sim.world import SPHERE, Sphere, World

DIST = (-0.2, 0.05, 8e-4, -6e-4, 0.01)
CAM = PinholeCamera.from_hfov(320, 240, 75.0, DIST)


def flat(z=100.0, n=200, cell=2.0):
    return Heightfield(np.full((n, n), z, np.float32), 0.0, n * cell, cell, cell, "EPSG:32610")


def test_distortion_model_matches_opencv_and_inverts():
    rng = np.random.default_rng(0)
    z = rng.uniform(5, 50, 200)  # normalised coordinates over the whole image
    pts = np.column_stack([rng.uniform(-0.7, 0.7, 200) * z, rng.uniform(-0.5, 0.5, 200) * z, z])
    uv, z = CAM.project(pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.asarray(CAM.K), np.array(DIST))
    np.testing.assert_allclose(uv, ref[:, 0, :], atol=1e-6)
    np.testing.assert_allclose(CAM.backproject(uv, z), pts, atol=1e-8)
    # the distortion is not negligible where the test looks
    plain = PinholeCamera(CAM.width, CAM.height, CAM.fx, CAM.fy, CAM.cx, CAM.cy)
    assert np.max(np.linalg.norm(plain.project(pts)[0] - uv, axis=1)) > 10


def test_distorted_render_images_a_point_where_the_lens_model_puts_it():
    """A small ball off-axis appears centred on the pixel cv2.projectPoints predicts."""
    T = look_at([200.0, 200.0, 160.0], [200.0, 260.0, 100.0])  # looking north and down
    centre_cam = np.array([-36.0, -22.0, 60.0])  # towards the upper-left corner
    centre = T[:3, :3] @ centre_cam + T[:3, 3]
    world = World(flat(), [Sphere(*centre, r=0.8)])
    res = Scene(world, shadows=False).render(CAM, T, shade=False)
    vv, uu = np.nonzero(res.kind == SPHERE)
    assert 20 < len(uu) < 400
    ref, _ = cv2.projectPoints(centre_cam[None], np.zeros(3), np.zeros(3), np.asarray(CAM.K), np.array(DIST))
    assert np.hypot(uu.mean() - ref[0, 0, 0], vv.mean() - ref[0, 0, 1]) < 0.5
    pin = CAM.K @ (centre_cam / centre_cam[2])
    assert np.hypot(uu.mean() - pin[0], vv.mean() - pin[1]) > 8  # the lens moved it
    # true depth on the ball: z along the optical axis of its front surface
    assert np.all(np.abs(res.depth[vv, uu] - centre_cam[2]) < 0.8 + 1e-3)


def test_sphere_occupancy_is_its_volume():
    s = Sphere(101.0, 203.0, 110.0, 3.0)
    world = World(flat(z=100.0), [s])
    spec = GridSpec(west=90.0, north=214.0, cell=1.0, nx=22, ny=22, nz=24, z_bottom=98.0, crs="EPSG:32610")
    _terr, obst = world.occupancy(spec, supersample=8)
    assert obst.sum() == pytest.approx(4 / 3 * np.pi * 27.0, rel=0.02)
    assert obst.max() == 1.0


def test_textures_and_exposure_change_the_image_as_stated():
    T = look_at([200.0, 200.0, 160.0], [200.0, 260.0, 100.0])
    cam = PinholeCamera.from_hfov(160, 120, 60.0)
    world = World(flat(), [])
    rng = np.random.default_rng(1)

    def img(texture, exposure=1.0):
        return Scene(world, texture=texture, exposure=exposure, shadows=False).render(
            cam, T, noise_sigma=0.0, rng=rng).radiance

    grass, snow = img("grass"), img("snow")
    assert snow.mean() > 1.5 * grass.mean()          # bright
    assert snow.std() / snow.mean() < 0.5 * grass.std() / grass.mean()  # little texture
    bright = img("grass", exposure=3.0)
    assert bright.max() == 255.0 and np.mean(bright == 255.0) > 0.05  # saturates
    np.testing.assert_allclose(img("grass", exposure=0.5), 0.5 * grass, rtol=1e-5, atol=1e-3)
    assert set(TEXTURES) == {"grass", "rock", "snow", "urban"}


def test_enu_frame_at_a_geodetic_origin_round_trips_anywhere():
    for name, lon, lat in suite.SITES:
        crs = suite.utm_crs(lon, lat)
        x, y = lonlat_to_crs(crs, lon, lat)
        n = float(geoid_undulation(lon, lat))
        f = LocalFrame(lon, lat, 250.0 + n, crs, n)
        enu = np.array([[120.0, -80.0, 35.0], [-300.0, 410.0, -20.0]])
        np.testing.assert_allclose(f.geodetic_to_enu(*f.enu_to_geodetic(enu)), enu, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(f.map_to_enu(f.enu_to_map(enu)), enu, atol=1e-4, err_msg=name)
        lo, la, h = f.enu_to_geodetic(np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0]]))
        assert lo[1] > lon and abs(la[1] - lat) < 1e-5 and la[2] > lat  # east is east, north is north
        # the origin at (x, y) on the map, 250 m orthometric
        np.testing.assert_allclose(f.enu_to_map(np.zeros(3)), [x[0], y[0], 250.0], atol=1e-4)
        lo2, la2 = crs_to_lonlat(crs, x, y)
        assert lo2[0] == pytest.approx(lon) and la2[0] == pytest.approx(lat)


def test_suite_spans_the_stated_ranges_and_halves():
    s = suite.SUITE
    assert len(s) >= 12 and len({x.name for x in s}) == len(s)
    c = [x.config for x in s]
    assert all(0 <= x.pitch <= 35 and 15 <= x.agl <= 80 and 3 <= x.speed <= 15 and 10 <= x.rate <= 30
               for x in c)
    assert {(x.width, x.height) for x in c} >= {(320, 240), (1280, 720)}
    assert all(-0.2 <= x.dist[0] <= 0.1 for x in c) and sum(any(x.dist) for x in c) >= 6
    assert {x.compressed for x in c} == {"none", "jpeg"} and all(50 <= x.jpeg_quality <= 95 for x in c)
    assert {x.imu_orientation for x in c} == {True, False} and {x.shadows for x in c} == {True, False}
    assert all(x.crowns > 0 and x.poles > 0 and x.pole_radius[0] >= 0.15 for x in c)
    for x in s:  # EGM96 at the site plus a local deviation of at most 1 m
        assert abs(x.config.geoid_offset - float(geoid_undulation(*x.config.center))) <= 1.0
    assert max(abs(x.config.geoid_offset) for x in s) > 30
    for half in (suite.FIT, suite.CHECK):
        assert len(half) == len(s) // 2
        assert {suite.scenario(n).config.texture for n in half} == set(TEXTURES)
    assert suite.scenario("3") is s[2] and suite.scenario(s[2].name) is s[2]


def simulate(*args):
    return CliRunner().invoke(cli, ["simulate", *map(str, args)])


def test_cli_refuses_geographic_crs_and_names_outside_outdir(tmp_path):
    for args, flag in ((["--crs", "EPSG:4326"], "--crs"), (["--name", "../up"], "--name"),
                       (["--name", "a/b"], "--name"), (["--scenario", "99"], "--scenario")):
        res = simulate("-o", tmp_path / "o", "--terrain-only", *args)
        assert res.exit_code == 1, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"Error: {flag}:"), res.output
    assert not (tmp_path / "o").exists() and not (tmp_path / "up.mcap").exists()
    res = simulate("--list-scenarios")
    assert res.exit_code == 0 and len(res.output.strip().splitlines()) == len(suite.SUITE)


@pytest.fixture(scope="module")
def cheap(tmp_path_factory):
    """Scenario 02 (distorted lens k1 -0.17, JPEG, IMU without orientation), made cheap."""
    d = tmp_path_factory.mktemp("suite")
    res = simulate("-o", d, "--scenario", "02", "--max-frames", "10", "--width", "200", "--height", "150",
                   "--size", "800", "--jpeg-quality", "60")
    assert res.exit_code == 0, res.output
    return d


def test_cheap_scenario_log_holds_what_the_scenario_says(cheap):
    from uavnav.io.flightlog import open_log
    from uavnav.sim.truth import Truth

    sc = suite.scenario("02").config
    truth = Truth.load(cheap / "flight.truth.npz")
    assert truth.dist == pytest.approx(sc.dist) and truth.geoid_offset == sc.geoid_offset
    assert truth.scene_params["texture"] == sc.texture
    with open_log(cheap / "flight.mcap") as log:
        assert log.topics["image"] == "/camera/image_raw/compressed"
        np.testing.assert_allclose(log.camera.dist, sc.dist)
        assert log.imu.size > 0 and np.all(np.isnan(log.imu.q))  # no orientation (REP 145)
        frames = list(log.images())
        cam = log.camera
    assert len(frames) == 10
    # the undistorted images are the pinhole cam.K's: compare with the scene rendered for it
    pin = PinholeCamera(200, 150, cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2])
    ref = truth.scene.render(pin, truth.T_map_cam[3], noise_sigma=0.0, rng=np.random.default_rng(0)).radiance
    img = frames[3].image.astype(float)
    inner = (slice(10, -10), slice(10, -10))
    assert np.corrcoef(img[inner].ravel(), ref[inner].ravel())[0, 1] > 0.9
    # valid-region pinhole: barrel distortion (k1 < 0) keeps a wider view than the raw K
    assert cam.K[0, 0] < truth.K[0, 0]
    assert np.mean(frames[3].image == 0) < 0.001  # no invalid border


def test_jpeg_quality_sets_the_compressed_size(tmp_path):
    from uavnav.sim.logwriter import encode_image

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (120, 160), dtype=np.uint8), (3, 3), 0)
    lo, hi = encode_image(img, "jpeg", 50), encode_image(img, "jpeg", 95)
    assert len(lo) < 0.7 * len(hi)
    dec = cv2.imdecode(np.frombuffer(hi, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.mean(np.abs(dec.astype(float) - img)) < 3.0


def test_cheap_scenario_through_build_riskmap(cheap, tmp_path):
    res = CliRunner().invoke(cli, ["build-riskmap", str(cheap / "flight.mcap"), "--dem",
                                   str(cheap / "dem.tif"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "out" / "riskmap.tif").exists() and (tmp_path / "out" / "depth.mcap").exists()
    assert "10 frames" in res.output
