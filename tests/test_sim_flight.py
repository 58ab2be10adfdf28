"""Simulator terrain, trajectory and sensor models."""

import numpy as np
import pytest
import rasterio
from affine import Affine
from scipy.spatial.transform import Rotation

from uavnav.errors import InputError
from uavnav.geo import LocalFrame, crs_to_lonlat
from uavnav.io.dem import Heightfield, read_dem, write_dem
from uavnav.sim.camera import PinholeCamera, base_to_camera
from uavnav.sim.flight import FlightTrajectory, SensorNoise, simulate_sensors
from uavnav.sim.terrain import fractal_terrain

W0, N0 = 560000.0, 4130000.0


def test_fractal_terrain_relief_and_determinism():
    a = fractal_terrain(200, 150, 5.0, seed=4, relief=300.0, base=50.0)
    b = fractal_terrain(200, 150, 5.0, seed=4, relief=300.0, base=50.0)
    c = fractal_terrain(200, 150, 5.0, seed=5, relief=300.0, base=50.0)
    assert a.shape == (150, 200) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() == pytest.approx(50.0, abs=1e-3) and a.max() == pytest.approx(350.0, abs=1e-3)
    # Hills, not noise: neighbouring cells are strongly correlated, slopes mostly moderate.
    g = np.hypot(*np.gradient(a.astype(float), 5.0))
    assert np.median(g) < 1.0
    assert np.corrcoef(a[:, :-1].ravel(), a[:, 1:].ravel())[0, 1] > 0.99


def test_dem_roundtrip_nodata_and_errors(tmp_path):
    z = np.arange(30 * 40, dtype=np.float32).reshape(30, 40)
    valid = np.ones_like(z, bool)
    valid[3:5, 7:9] = False
    hf = Heightfield(z, W0, N0, 5.0, 5.0, "EPSG:32610", valid=valid)
    write_dem(tmp_path / "d.tif", hf)
    with rasterio.open(tmp_path / "d.tif") as src:
        assert src.crs.to_epsg() == 32610 and src.nodata == -9999.0
        assert src.transform == Affine(5.0, 0.0, W0, 0.0, -5.0, N0)
        assert np.all(src.read(1)[~valid] == -9999.0)
    back = read_dem(tmp_path / "d.tif")
    np.testing.assert_array_equal(back.valid, valid)
    np.testing.assert_array_equal(back.z[valid], z[valid])
    assert np.all(np.isfinite(back.z))  # nodata filled from neighbours
    # Bilinear height at a cell centre is the sample; between centres the mean.
    assert back.height(W0 + 2.5, N0 - 2.5) == pytest.approx(z[0, 0])
    assert back.height(W0 + 5.0, N0 - 2.5) == pytest.approx(0.5 * (z[0, 0] + z[0, 1]))
    with rasterio.open(tmp_path / "geo.tif", "w", driver="GTiff", width=4, height=4, count=1, dtype="float32",
                       crs="EPSG:4326", transform=Affine(0.001, 0, -122.3, 0, -0.001, 37.3)) as dst:
        dst.write(np.zeros((1, 4, 4), np.float32))
    geo = read_dem(tmp_path / "geo.tif")  # geographic: read in the UTM zone of its centre, as Dem plans it
    assert geo.crs == "EPSG:32610" and min(geo.z.shape) >= 2 and np.all(geo.z == 0.0)
    with pytest.raises(InputError):
        read_dem(tmp_path / "missing.tif")


def hills():
    z = fractal_terrain(160, 160, 5.0, seed=9, relief=80.0, base=100.0)
    return Heightfield(z, W0, N0, 5.0, 5.0, "EPSG:32610")


def test_trajectory_follows_terrain_and_line():
    hf = hills()
    line = np.array([[W0 + 100, N0 - 100], [W0 + 400, N0 - 150], [W0 + 500, N0 - 500]])
    tr = FlightTrajectory(hf, line, agl=20.0, speed=8.0, rng=np.random.default_rng(0))
    t = np.arange(0, tr.duration, 0.05)
    p = tr.pose(t)
    # Starts and ends at the polyline ends; never below agl over the terrain.
    np.testing.assert_allclose(p.position[0, :2], line[0], atol=1e-6)
    np.testing.assert_allclose(tr.position([tr.duration])[0, :2], line[-1], atol=1e-3)
    assert np.all(tr.height_above_ground(t) >= 20.0 - 1e-6)
    assert np.median(tr.height_above_ground(t)) < 35.0
    # Constant horizontal speed; velocity is the derivative of position.
    np.testing.assert_allclose(np.hypot(p.velocity[:, 0], p.velocity[:, 1]), 8.0, rtol=0.02)
    fd = np.gradient(p.position, t, axis=0)
    np.testing.assert_allclose(fd[2:-2], p.velocity[2:-2], atol=0.05)
    # Heading follows the velocity (FLU x axis forward) within the small disturbance.
    fwd = p.rotation.apply([1.0, 0.0, 0.0])
    cosang = ((fwd[:, :2] * p.velocity[:, :2]).sum(1) / np.linalg.norm(fwd[:, :2], axis=1)
              / np.linalg.norm(p.velocity[:, :2], axis=1))
    ang = np.arccos(np.clip(cosang, -1, 1))
    assert np.degrees(ang).max() < 4.0
    # The right turn (second corner) banks right: a positive roll about FLU +x.
    yaw_rate = np.gradient(np.unwrap(np.arctan2(p.velocity[:, 1], p.velocity[:, 0])), t)
    roll = p.rotation.as_euler("ZYX")[:, 2]
    turning = yaw_rate < -0.05
    assert turning.any() and np.mean(roll[turning]) > 0.02
    # Body angular velocity integrates to the attitude change.
    h = 0.004
    for tk in (0.5, 10.0, 20.0, 40.0):
        rel = (tr.rotation([tk]).inv() * tr.rotation([tk + h])).as_rotvec()[0]
        np.testing.assert_allclose(rel, tr.pose([tk + h / 2]).omega_body[0] * h, atol=2e-7)


def test_sensor_noise_statistics_match_the_stated_figures():
    # A long flight over a plane; short correlation times so the statistics converge.
    z = np.full((400, 400), 50.0, np.float32)
    hf = Heightfield(z, W0, N0, 5.0, 5.0, "EPSG:32610")
    line = np.array([[W0 + 100, N0 - 1000], [W0 + 1900, N0 - 1000]])
    tr = FlightTrajectory(hf, line, agl=30.0, speed=6.0, rng=np.random.default_rng(1))
    lon0, lat0 = crs_to_lonlat("EPSG:32610", line[0, 0], line[0, 1])
    origin = LocalFrame(float(lon0[0]), float(lat0[0]), 50.0 - 32.0, "EPSG:32610", -32.0)
    noise = SensorNoise(gps_tau=2.0, odom_drift_tau=3.0)
    s = simulate_sensors(tr, origin, noise, np.random.default_rng(2))
    # GPS error per axis: variance white^2 + markov^2 (the stated covariance).
    true = origin.map_to_enu(tr.position(s.gps_t))
    err = origin.geodetic_to_enu(s.gps_lon, s.gps_lat, s.gps_alt) - true
    np.testing.assert_allclose(err.var(axis=0), s.gps_cov, rtol=0.25)
    assert abs(err.mean(axis=0)).max() < 0.5
    # Odometry error is smooth: the step-to-step change is far below the total error.
    assert np.std(np.diff(s.odom_err_pos[:, 0])) < 0.1 * np.std(s.odom_err_pos[:, 0])
    # Gyro: error = bias + noise; the noise part has the stated sigma.
    omega = tr.pose(s.imu_t).omega_body
    ge = s.imu_gyro - omega
    white = np.std(np.diff(ge, axis=0), axis=0) / np.sqrt(2)
    assert white == pytest.approx(np.full(3, noise.gyro_noise), rel=0.1)
    # Accelerometer in level cruise measures +g on body z (FLU).
    assert np.median(s.imu_accel[:, 2]) == pytest.approx(9.80665 * np.cos(np.radians(3.0)), abs=0.1)


def test_odometry_drift_matches_its_stated_covariance():
    # The drift is a random walk: check the ensemble over independent flights, at several times.
    z = np.full((60, 60), 50.0, np.float32)
    hf = Heightfield(z, W0, N0, 5.0, 5.0, "EPSG:32610")
    line = np.array([[W0 + 20, N0 - 150], [W0 + 260, N0 - 150]])
    tr = FlightTrajectory(hf, line, agl=30.0, speed=8.0, rng=np.random.default_rng(1))
    lon0, lat0 = crs_to_lonlat("EPSG:32610", line[0, 0], line[0, 1])
    origin = LocalFrame(float(lon0[0]), float(lat0[0]), 18.0, "EPSG:32610", -32.0)
    noise = SensorNoise()
    from uavnav.sim.flight import EnuRotations

    er = EnuRotations(origin, tr)
    zs, yaw_z = [], []
    for seed in range(60):
        s = simulate_sensors(tr, origin, noise, np.random.default_rng(100 + seed), er)
        k = np.array([len(s.odom_t) // 3, len(s.odom_t) - 1])
        zs.append(s.odom_err_pos[k] / np.sqrt(s.odom_cov[k, :3]))
        q_true = Rotation.from_matrix(er(s.odom_t[k]).as_matrix() @ tr.rotation(s.odom_t[k]).as_matrix())
        d = (Rotation.from_quat(s.odom_quat[k]) * q_true.inv()).as_euler("ZYX")[:, 0]
        yaw_z.append(d / np.sqrt(s.odom_cov[k, 5]))
    zs = np.array(zs)
    # chi-square with 60 samples per cell: E = 1, sd ~ 0.18
    np.testing.assert_allclose((zs**2).mean(axis=0), 1.0, atol=0.5)
    assert (zs**2).mean() == pytest.approx(1.0, abs=0.2)
    assert (np.array(yaw_z) ** 2).mean() == pytest.approx(1.0, abs=0.3)


def test_extrinsic_and_projection():
    T = base_to_camera(30.0)
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Optical z is forward and 30 deg down; optical x points right (-y in FLU).
    np.testing.assert_allclose(R[:, 2], [np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)
    cam = PinholeCamera.from_hfov(320, 240, 70.0)
    assert np.degrees(cam.hfov) == pytest.approx(70.0)
    pts = np.array([[1.0, -2.0, 10.0], [0.0, 0.0, 5.0]])
    uv, d = cam.project(pts)
    np.testing.assert_allclose(cam.backproject(uv, d), pts)
    assert uv[1] == pytest.approx([cam.cx, cam.cy])
    q = Rotation.from_matrix(R).as_quat()
    assert np.linalg.norm(q) == pytest.approx(1.0)
