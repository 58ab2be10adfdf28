"""uavnav.vision: the per-frame loop the CLI and the benchmarks share."""

from __future__ import annotations

import numpy as np
import pytest

from uavnav.io.flightlog import open_log
from uavnav.sim.truth import Truth
from uavnav.vision.depth_filter import DepthEstimator
from uavnav.vision.pipeline import DepthPipeline, camera_poses_map, parse_motion_sigma, prepare_vision


def test_parse_motion_sigma():
    assert parse_motion_sigma(None) is None
    assert parse_motion_sigma("0.01,0.002") == (0.01, 0.002)
    with pytest.raises(ValueError, match="M,RAD"):
        parse_motion_sigma("0.01")
    with pytest.raises(ValueError, match=">= 0"):
        parse_motion_sigma("-1,0")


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
        T_poses, _cov, ok = camera_poses_map(log, setup.frame, [f.stamp for f in frames])
        # the depth stage saw the dead-reckoned motion with the estimated sigma (a twin run)
        twin = DepthEstimator(log.camera.K, log.camera.width, log.camera.height,
                              motion_sigma=setup.motion_sigma)
        for fr in log.frames(max_frames=n):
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
