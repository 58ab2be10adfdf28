"""uavnav.vision: the per-frame loop the CLI and the benchmarks share."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uavnav.errors import ConfigError
from uavnav.io.flightlog import open_log
from uavnav.sim.truth import Truth
from uavnav.vision.depth_filter import DepthEstimator
from uavnav.vision.odometry import Odometry
from uavnav.vision.pipeline import DepthPipeline, camera_poses_map, prepare_vision


def test_motion_sigma_is_checked(samples):
    with open_log(samples / "flight.mcap") as log:
        setup = prepare_vision(log, geoid_offset=0.0, motion_sigma=(0.01, 0.002), heading_window=0.0)
        assert setup.motion_sigma == (0.01, 0.002) and setup.motion_sigma_auto != setup.motion_sigma
        with pytest.raises(ConfigError, match=">= 0") as exc:
            prepare_vision(log, geoid_offset=0.0, motion_sigma=(-1.0, 0.0))
    assert exc.value.field == "motion_sigma"


class _Recorder:
    def __init__(self):
        self.calls = []

    def update(self, stamp, depth, var, K, T_map_cam, pose_cov):
        self.calls.append((stamp, depth, T_map_cam))


def test_pipeline_uses_twist_motion_and_map_poses(samples):
    truth = Truth.load(samples / "flight.truth.npz")
    n = 6
    with open_log(samples / "flight.mcap") as log:
        setup = prepare_vision(log, crs=truth.crs, geoid_offset=truth.geoid_offset)
        assert setup.warnings == [] and "twist" in setup.notes[0]
        pipe = DepthPipeline(log, setup)
        rec = _Recorder()
        frames = list(pipe.frames(max_frames=n, sinks=[rec]))
        T_poses, _cov, ok = camera_poses_map(log, setup, [f.stamp for f in frames])
        # the depth stage saw the dead-reckoned motion with the estimated sigma (a twin run)
        twin = DepthEstimator(log.camera.K, log.camera.width, log.camera.height,
                              motion_sigma=setup.motion_sigma)
        for fr in setup.odometry.frames(log, max_frames=n):
            res = twin.update(fr.image, fr.T_motion_cam)
        np.testing.assert_array_equal(res.depth, frames[-1].depth)
    assert len(frames) == len(rec.calls) == n and ok.all()
    for f, (stamp, depth, T) in zip(frames, rec.calls, strict=True):
        assert f.stamp == stamp and depth is f.depth and T is f.T_map_cam
    np.testing.assert_allclose(np.stack([f.T_map_cam for f in frames]), T_poses, atol=1e-9)
    # map-frame poses: within the odometry's noise of the truth (metres in the CRS, m AMSL)
    idx = [int(np.argmin(np.abs(truth.stamps - f.stamp))) for f in frames]
    err = np.linalg.norm(T_poses[:, :3, 3] - truth.T_map_cam[idx, :3, 3], axis=1)
    assert err.max() < 2.0
    assert len(pipe.coverage) == n and pipe.coverage[-1] > 0.3


def test_odometry_conditioning_leaves_the_log_as_read(samples):
    """Odometry.condition builds a new read-only object in one call; the reader's series stay as read."""
    with open_log(samples / "flight.mcap") as log:
        p_raw, q_raw = log.odometry.p.copy(), log.odometry.q.copy()
        odo = Odometry.condition(log.odometry, log.imu, tau=2.0, image_dt=0.1, heading_window=4.0)
        raw = Odometry.as_logged(log.odometry)
        np.testing.assert_array_equal(log.odometry.p, p_raw)
        np.testing.assert_array_equal(log.odometry.q, q_raw)
        assert odo.fusion is not None and odo.heading is not None and odo.p_motion is not None
        assert len(odo.notes) == 2 and "twist" in odo.notes[0] and "heading" in odo.notes[1]
        assert all(not a.flags.writeable for a in (odo.p, odo.q, odo.q_map, odo.p_motion, odo.q_motion,
                                                   odo.cov))
        stamps = log.odometry.t[10:-10:25]
        T_map, _cov, ok = odo.pose_at(stamps)
        T_mot = odo.motion_pose_at(stamps)
        T_raw, _, _ = raw.pose_at(stamps)
        assert ok.all()
        # the map pose carries the heading correction; the motion pose is the twist's dead
        # reckoning (no heading correction, no pull towards the logged attitude): over
        # 0.5 s its rotation agrees with the fused pose's within the attitude noise
        T_nohead, _, _ = odo.pose_at(stamps, map_heading=False)
        assert np.abs(T_map[:, :3, :3] - T_nohead[:, :3, :3]).max() > 1e-6
        r_mot = np.linalg.inv(T_mot[:-1, :3, :3]) @ T_mot[1:, :3, :3]
        r_fus = np.linalg.inv(T_nohead[:-1, :3, :3]) @ T_nohead[1:, :3, :3]
        d_rel = Rotation.from_matrix(np.einsum("nji,njk->nik", r_mot, r_fus)).magnitude()
        assert d_rel.max() < 2e-3 and np.abs(T_mot[:, :3, :3] - T_nohead[:, :3, :3]).max() > 1e-6
        # fused poses stay within the odometry's noise of the logged ones
        assert np.abs(T_map[:, :3, 3] - T_raw[:, :3, 3]).max() < 0.5
        assert raw.motion_sigma is None and odo.motion_sigma[0] > 0
