"""Pose corrections for the map: heading drift from the IMU (heading.py) and position drift
from terrain registration to the DEM (terrainnav.py)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uavnav.sim.truth import Truth
from uavnav.vision.heading import apply_heading_offset, heading_offset
from uavnav.vision.terrainnav import TerrainNavigator

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


def _yaw(q):
    return Rotation.from_quat(q).as_euler("ZYX")[:, 0]


def test_heading_offset_recovers_a_slow_drift_under_white_ahrs_noise():
    rng = np.random.default_rng(3)
    t_imu = np.arange(0.0, 40.0, 0.01)  # 100 Hz AHRS
    t_od = np.arange(0.0, 40.0, 0.02)  # 50 Hz odometry
    # true attitude: a turning flight with some roll and pitch
    true = lambda t: Rotation.from_euler("ZYX", np.column_stack([0.3 * np.sin(0.1 * t), 0.05 + 0 * t,  # noqa: E731
                                                                 0.1 * np.cos(0.2 * t)]))
    drift = 0.02 * np.sin(2 * np.pi * t_od / 60.0) + 0.0005 * t_od  # up to ~30 mrad
    e_od = Rotation.from_euler("ZYX", np.column_stack([drift + rng.normal(0, 0.002, t_od.size),
                                                       rng.normal(0, 0.002, (t_od.size, 2))]))
    e_imu = Rotation.from_euler("ZYX", np.column_stack([rng.normal(0, 0.01, t_imu.size),
                                                        rng.normal(0, 0.003, (t_imu.size, 2))]))
    q_od = (e_od * true(t_od)).as_quat()
    q_imu = (e_imu * true(t_imu)).as_quat()
    off, sigma = heading_offset(t_od, q_od, t_imu, q_imu, window=4.0)
    err = off - drift
    inner = (t_od > 3) & (t_od < 37)
    # the white part of the odometry's yaw (2 mrad) stays; the drift (up to 40 mrad) goes
    assert np.sqrt(np.mean(err[inner] ** 2)) < 1.0e-3
    assert np.max(np.abs(drift)) > 0.02
    # the stated sigma is the fit's, for the 10 mrad white AHRS error (about 0.4 mrad)
    assert 2e-4 < sigma < 1e-3
    # correcting removes the drift from the heading, leaves roll and pitch alone
    q_c = apply_heading_offset(q_od, off)
    dy = np.angle(np.exp(1j * (_yaw(q_c) - _yaw(true(t_od).as_quat()))))
    assert np.sqrt(np.mean(dy[inner] ** 2)) < 3e-3
    rp_c = Rotation.from_quat(q_c).as_euler("ZYX")[:, 1:]
    rp_o = Rotation.from_quat(q_od).as_euler("ZYX")[:, 1:]
    assert np.max(np.abs(rp_c - rp_o)) < 2e-3


def test_heading_correction_on_the_sample_log_brings_the_map_yaw_to_the_truth():
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import camera_poses_map, prepare_vision

    truth = Truth.load(SAMPLES / "flight.truth.npz")
    errs = {}
    for hw in (0.0, 4.0):
        with open_log(SAMPLES / "flight.mcap") as log:
            setup = prepare_vision(log, crs=truth.crs, geoid_offset=truth.geoid_offset, heading_window=hw)
            T, cov, ok = camera_poses_map(log, setup, truth.stamps)
            Tm = setup.odometry.motion_pose_at(truth.stamps)
        dR = Rotation.from_matrix(np.einsum("nji,njk->nik", truth.T_map_cam[:, :3, :3], T[:, :3, :3]))
        errs[hw] = (np.sqrt(np.mean(np.sum(dR.as_rotvec() ** 2, axis=1))), cov[-1][5, 5], Tm)
    assert errs[4.0][0] < 0.5 * errs[0.0][0]  # measured 1.3 vs 4.3 mrad rms
    assert errs[4.0][0] < 2.5e-3
    assert errs[4.0][1] < errs[0.0][1]  # the stated yaw variance follows
    # the depth stage's frame-to-frame motion is not touched
    np.testing.assert_array_equal(errs[4.0][2], errs[0.0][2])


@pytest.fixture(scope="module")
def sample_truth():
    return Truth.load(SAMPLES / "flight.truth.npz")


def test_terrain_navigator_recovers_an_injected_position_offset(sample_truth):
    """True depth (+ 2 % noise) from the sample flight's poses shifted by a known offset: the
    registration to the DEM finds it, despite the trees and buildings in view."""
    t = sample_truth
    rng = np.random.default_rng(0)
    shift = np.array([1.2, -0.8, 0.6])  # odometry error, m (map frame)
    # unbiased depth: the offset alone (the depth scale's nuisance only slows this down)
    nav = TerrainNavigator(t.world.terrain, walk=0.05, initial_sigma=2.0, warmup=0.0, scale_sigma=0.0)
    for i in range(10, 70, 3):
        d = t.depth(i).astype(np.float32)
        d = d * (1 + rng.normal(0, 0.02, d.shape)).astype(np.float32)
        var = (0.02 * d) ** 2
        T_odom = t.T_map_cam[i].copy()
        T_odom[:3, 3] += shift
        fix = nav.update(t.stamps[i], d, var, t.K, T_odom)
        # white 2 % noise per pixel makes the normals of far points noisy: the ground-like
        # test keeps fewer of them than of the estimator's (spatially smooth) depth errors
        assert fix.updated and fix.n_points > 500
    err = nav.offset + shift
    assert np.all(np.abs(err) < 0.25), err
    T_c, cov = nav.correct(T_odom, np.eye(6))
    np.testing.assert_allclose(T_c[:3, 3], t.T_map_cam[i][:3, 3] + err)
    assert np.all(np.diag(cov)[:3] >= nav.floor**2) and np.all(np.diag(cov)[3:] == 1)


def test_a_common_depth_scale_error_is_not_taken_for_a_height_offset(sample_truth):
    """Depth 2 % short in every pixel (a scale error, as a residual rotation or lens error
    leaves) and no position error: points appear k·AGL too high. With the scale as a
    nuisance (prior 1 %) the vertical offset found is smaller than without."""
    t = sample_truth
    found = {}
    for s in (0.0, 0.01):
        nav = TerrainNavigator(t.world.terrain, walk=0.05, initial_sigma=2.0, warmup=0.0, scale_sigma=s)
        for i in range(10, 70, 3):
            d = (t.depth(i) * 0.98).astype(np.float32)
            nav.update(t.stamps[i], d, (0.01 * d) ** 2, t.K, t.T_map_cam[i])
        found[s] = nav.offset.copy()
    # without: a spurious offset of about 2 m (0.4 m of it down); with: about half
    assert found[0.0][2] < -0.3 and np.linalg.norm(found[0.0]) > 1.0
    assert np.linalg.norm(found[0.01]) < 0.6 * np.linalg.norm(found[0.0]), found
    assert abs(found[0.01][2]) < 0.7 * abs(found[0.0][2]), found


def test_terrain_navigator_keeps_ground_points_and_drops_walls(sample_truth):
    """The ground-like test (normal within max_tilt of the vertical) on true depth: points
    on obstacle sides below the obstacle margin (0.3-1.5 m above the terrain, which the
    margin alone keeps) are dropped, points on the terrain kept."""
    t = sample_truth
    nav = TerrainNavigator(t.world.terrain, warmup=0.0)
    low_kept, terr_kept = [], []
    for i in (20, 40):
        d = t.depth(i).astype(np.float32)
        vi, ui, rays = nav._grid(t.K, d.shape)
        T = t.T_map_cam[i]
        X = (rays * d[vi, ui, None]) @ T[:3, :3].T + T[:3, 3]
        fin = np.isfinite(X).all(axis=1)
        hag = np.full(len(X), np.nan)
        hag[fin] = X[fin, 2] - t.ground(X[fin, 0], X[fin, 1])
        keep = nav._ground_like(d, t.K, T[:3, :3], vi, ui)
        low = fin & (hag > 0.3) & (hag < 1.5)
        terr = fin & (np.abs(hag) < 0.05)
        low_kept.append(keep[low])
        terr_kept.append(keep[terr])
    low_kept, terr_kept = np.concatenate(low_kept), np.concatenate(terr_kept)
    assert low_kept.size > 30 and terr_kept.size > 3000
    assert low_kept.mean() < 0.2
    assert terr_kept.mean() > 0.8


def test_terrain_navigator_predicts_only_without_usable_depth(sample_truth):
    t = sample_truth
    nav = TerrainNavigator(t.world.terrain, warmup=0.0)
    d = np.full((t.height, t.width), np.nan, np.float32)
    fix = nav.update(0.0, d, d, t.K, t.T_map_cam[0])
    fix2 = nav.update(2.0, d, d, t.K, t.T_map_cam[0])
    assert not fix.updated and not fix2.updated
    np.testing.assert_array_equal(fix2.offset, 0.0)
    assert fix2.sigma[0] > fix.sigma[0]  # the random walk grows


def test_imu_gyro_fusion_reduces_the_frame_to_frame_rotation_error_on_the_sample_log(sample_truth):
    """The twist's angular rate averaged with the (de-biased) gyro: the depth stage's
    two-frame rotation error drops (measured 0.56 -> 0.38 mrad median)."""
    from uavnav.io.flightlog import open_log
    from uavnav.vision.odometry import Odometry

    t = sample_truth
    med = {}
    for use in (False, True):
        with open_log(SAMPLES / "flight.mcap") as log:
            odo = Odometry.condition(log.odometry, log.imu, tau=2.0, imu_gyro=use, heading_window=0.0)
            info = odo.fusion
            Tm = odo.motion_pose_at(t.stamps) @ log.camera.T_base_cam
        a = np.linalg.inv(Tm[:-2]) @ Tm[2:]
        b = np.linalg.inv(t.T_map_cam[:-2]) @ t.T_map_cam[2:]
        err = Rotation.from_matrix(np.einsum("nji,njk->nik", a[:, :3, :3], b[:, :3, :3])).magnitude()
        med[use] = (float(np.median(err)), info)
    assert med[True][0] < 0.8 * med[False][0]
    assert med[True][1]["gyro_weight"] > 0.3 and med[False][1]["gyro_weight"] is None
    # the stated rate noise (used for the depth variance) falls with it
    assert med[True][1]["ang"] < med[False][1]["ang"]


def test_an_imu_without_orientation_still_gives_its_gyro_and_no_heading_fix():
    """REP 145: orientation_covariance[0] = -1 means no orientation; the rates are still used."""
    import dataclasses

    from uavnav.io.flightlog import open_log
    from uavnav.vision.odometry import Odometry

    with open_log(SAMPLES / "flight.mcap") as log:
        # as read from an IMU that reports no orientation
        imu = dataclasses.replace(log.imu, q=np.full_like(log.imu.q, np.nan))
        odo = Odometry.condition(log.odometry, imu, tau=2.0, heading_window=4.0)
        assert odo.heading is None and odo.q_map is None
        info = odo.fusion
    assert info["gyro_weight"] is not None and info["gyro_weight"] > 0.3


def _short_flight(seed: int, duration: float):
    """A straight, gently rocking flight: odometry (50 Hz, white attitude error 2 mrad, twist
    with white noise) and an IMU gyro (100 Hz) with a constant bias of several mrad/s."""
    from uavnav.io.logseries import ImuSeries, OdometrySeries

    rng = np.random.default_rng(seed)
    to = np.arange(0.0, duration, 0.02)
    ti = np.arange(-0.05, duration + 0.05, 0.01)

    def euler(t):
        return np.column_stack([0.2 + 0.05 * t, 0.02 * np.sin(1.3 * t), 0.03 * np.cos(0.9 * t)])

    def rate(t, h=1e-4):  # body rates of the true attitude (numerical derivative)
        r0, r1 = Rotation.from_euler("ZYX", euler(t - h)), Rotation.from_euler("ZYX", euler(t + h))
        return (r0.inv() * r1).as_rotvec() / (2 * h)

    true_o = Rotation.from_euler("ZYX", euler(to))
    q_o = (Rotation.from_rotvec(rng.normal(0, 0.002, (to.size, 3))) * true_o).as_quat()
    v = np.tile([7.0, 0.0, 0.0], (to.size, 1))
    p = np.cumsum(true_o.apply(v) * 0.02, axis=0)
    twist = np.column_stack([v + rng.normal(0, 0.05, v.shape), rate(to) + rng.normal(0, 0.006, v.shape)])
    bias = np.array([0.005, -0.004, 0.003])
    w_imu = rate(ti) + bias + rng.normal(0, 0.006, (ti.size, 3))
    odom = OdometrySeries(to, p, q_o, twist=twist)
    imu = ImuSeries(ti, np.full((ti.size, 4), np.nan), np.full(ti.size, np.nan), w_imu)
    return odom, imu, true_o


@pytest.mark.parametrize("duration, bound", [(2.0, 0.05e-3), (8.0, 0.014e-3)])
def test_twist_fusion_has_no_rotation_bias_on_short_flights(duration, bound):
    """The frame-to-frame rotation the depth stage uses carries no systematic error:
    neither the gyro bias (estimated over the samples the flight has, not padded by its
    first and last interval) nor the first logged attitude's white error (pulled out over
    the filter's first tau seconds). Before the fix, a 2 s flight had a mean error of
    0.05-0.15 mrad per 56 ms (depth -25 % at 300-500 m on the suite's world 05).

    Measured over 12 flights, RMS of the per-flight mean error: 2 s 0.077 -> 0.033 mrad,
    8 s 0.020 -> 0.008 mrad; what is left is the attitude's random walk over the flight
    (the mean of the increments telescopes to (e(T) - e(0)) / N) and the bias estimate's
    own noise."""
    from uavnav.vision.odometry_filters import fuse_twist

    biases = []
    for seed in range(12):
        odom, imu, true_o = _short_flight(seed, duration)
        fused = fuse_twist(odom, imu, tau=2.0)
        q = Rotation.from_quat(fused.q)
        k = 3  # about one camera frame at 18 Hz
        est = (q[:-k].inv() * q[k:]).as_rotvec()
        ref = (true_o[:-k].inv() * true_o[k:]).as_rotvec()
        biases.append(np.mean(est - ref, axis=0))
    assert np.sqrt(np.mean(np.square(biases))) < bound
