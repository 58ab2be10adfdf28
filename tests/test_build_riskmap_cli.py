"""``uavnav build-riskmap`` part 1: depth.mcap, listing, clear failures, map frame."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_flightlog import ORIGIN, write_flight
from uavnav.cli.main import cli

ROOT = Path(__file__).resolve().parents[1]


def run(*args):
    return CliRunner().invoke(cli, ["build-riskmap", *map(str, args)], catch_exceptions=False)


def read_depth_mcap(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _s, ch, msg, dec in r.iter_decoded_messages():
            out.setdefault(ch.topic, []).append((msg.log_time, dec))
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return out, meta


def map_origin(meta) -> np.ndarray:
    """The ``map`` frame's origin (map CRS, m) from depth.mcap's metadata."""
    import json

    return np.array(json.loads(meta["uavnav"]["map_origin"]))


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    truth = write_flight(d / "f.mcap", n_frames=14, width=200, height=150)
    return d, truth


def test_writes_depth_mcap_with_camera_stamps_and_accurate_depth(flight, tmp_path):
    d, truth = flight
    res = run(d / "f.mcap", "-o", tmp_path / "out", "--geoid-offset", "-32", "--png", tmp_path / "p.png")
    assert res.exit_code == 0, res.output
    assert "14 frames" in res.output
    topics, meta = read_depth_mcap(tmp_path / "out" / "depth.mcap")
    assert set(topics) == {"/depth/image", "/depth/std", "/depth/camera_info", "/depth/camera_pose", "/tf",
                           "/tf_static"}
    imgs = topics["/depth/image"]
    assert len(imgs) == len(topics["/depth/std"]) == 14
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in imgs]
    np.testing.assert_allclose(stamps, truth["stamps"], atol=1e-6)
    assert {m.header.frame_id for _, m in imgs} == {"camera_optical"}
    assert imgs[0][1].encoding == "32FC1"
    Z = np.frombuffer(imgs[-1][1].data, "<f4").reshape(150, 200)
    S = np.frombuffer(topics["/depth/std"][-1][1].data, "<f4").reshape(150, 200)
    Zt = truth["depth"][-1]
    ok = np.isfinite(Z)
    assert ok.mean() > 0.5
    assert np.median(np.abs(Z[ok] - Zt[ok]) / Zt[ok]) < 0.05
    # sigma is honest: not over-confident, and not more than ~3x the actual error spread
    err = np.abs(Z[ok] - Zt[ok])
    assert np.mean(err < 2 * S[ok]) > 0.85
    assert np.median(S[ok]) < 3 * 1.4826 * np.median(err)
    assert np.isnan(np.frombuffer(imgs[0][1].data, "<f4")).all()  # first image: no depth yet
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert "tmerc" in meta["uavnav"]["map_crs"]
    # camera pose in the local tmerc map CRS: origin at (0, 0), z = h - N; the map frame is it
    # translated by map_origin
    o = map_origin(meta)
    pose = topics["/depth/camera_pose"][0][1].pose.position
    T0 = truth["T_enu_cam"][0]
    assert pose.x + o[0] == pytest.approx(T0[0, 3], abs=0.05)
    assert pose.y + o[1] == pytest.approx(T0[1, 3], abs=0.05)
    assert pose.z + o[2] == pytest.approx(T0[2, 3] + ORIGIN[2] + 32.0, abs=0.05)


def test_dem_crs_poses_and_geoid_from_egm96(flight, tmp_path):
    import rasterio
    from affine import Affine

    from uavnav.geo import LocalFrame

    d, truth = flight
    dem = tmp_path / "dem.tif"
    x0, y0 = 560000.0, 4131000.0  # covers the flight (x 564241, y 4130064)
    with rasterio.open(dem, "w", driver="GTiff", width=50, height=50, count=1, dtype="float32",
                       crs="EPSG:32610", transform=Affine(100, 0, x0, 0, -100, y0)) as ds:
        ds.write(np.zeros((1, 50, 50), np.float32))
    res = run(d / "f.mcap", "-o", tmp_path / "o", "--dem", dem, "--max-frames", "3")
    assert res.exit_code == 0, res.output
    # no --geoid-offset: N comes from EGM96 at the log's origin
    from uavnav.geoid import geoid_undulation

    n96 = float(geoid_undulation(ORIGIN[0], ORIGIN[1]))
    assert f"geoid undulation N = {n96:.2f} m from EGM96" in res.output
    topics, meta = read_depth_mcap(tmp_path / "o" / "depth.mcap")
    assert meta["uavnav"]["map_crs"] == "EPSG:32610"
    assert len(topics["/depth/image"]) == 3
    lf = LocalFrame(*ORIGIN, "EPSG:32610", n96)
    want = lf.enu_to_map(truth["T_enu_cam"][2][:3, 3].reshape(1, 3))[0]
    p = topics["/depth/camera_pose"][2][1].pose.position
    np.testing.assert_allclose(np.array([p.x, p.y, p.z]) + map_origin(meta), want, atol=0.05)


def test_list_shows_topics_and_roles(flight):
    d, _ = flight
    res = run(d / "f.mcap", "--list")
    assert res.exit_code == 0
    assert "/camera/image_raw" in res.output and "image (selected)" in res.output
    assert "nav_msgs/msg/Odometry" in res.output


def test_log_without_images_fails_with_one_line(tmp_path):
    write_flight(tmp_path / "n.mcap", with_images=False)
    exe = Path(sys.executable).parent / "uavnav"
    p = subprocess.run([str(exe), "build-riskmap", str(tmp_path / "n.mcap"), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 1 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    res = run(tmp_path / "n.mcap", "-o", tmp_path / "o")
    assert res.exit_code == 1
    assert "no image topic found; the log holds: " in res.output and "/odom" in res.output
    assert "Traceback" not in res.output + p.stderr
    assert not (tmp_path / "o" / "depth.mcap").exists()


def test_real_rosbag2_log_is_refused_and_listed(shared_data, tmp_path):
    path = shared_data / "mcap" / "rosbag2" / "talker" / "talker.mcap"
    res = run(path, "--list")
    assert res.exit_code == 0 and "no image topic found" in res.output and "/rosout" in res.output
    res = run(path, "-o", tmp_path / "o")
    assert res.exit_code == 1 and "no image topic found" in res.output


def test_truncated_log_reports_the_break_and_still_writes(flight, tmp_path):
    d, _ = flight
    src = tmp_path / "full.mcap"
    write_flight(src, n_frames=10, width=160, height=120, chunk_size=30_000)
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    res = run(cut, "-o", tmp_path / "o")
    assert res.exit_code == 0, res.output
    assert "truncated after byte" in res.output and "complete messages" in res.output
    topics, _ = read_depth_mcap(tmp_path / "o" / "depth.mcap")
    assert 0 < len(topics["/depth/image"]) < 10


def test_motion_sigma_option_is_checked(flight, tmp_path):
    d, _ = flight
    res = run(d / "f.mcap", "-o", tmp_path / "o", "--motion-sigma", "0.01")
    assert res.exit_code == 1 and "M,RAD" in res.output and res.output.count("Error:") == 1
    res = run(d / "f.mcap", "-o", tmp_path / "o", "--motion-sigma", "-1,0")
    assert res.exit_code == 1 and "--motion-sigma: " in res.output and ">= 0" in res.output
    assert not (tmp_path / "o").exists()


def test_existing_output_is_not_half_overwritten(flight, tmp_path):
    d, _ = flight
    out = tmp_path / "o"
    out.mkdir()
    (out / "depth.mcap").write_bytes(b"old")
    res = run(d / "f.mcap", "-o", out, "--image-topic", "/odom")
    assert res.exit_code == 1 and "not a image type" in res.output
    assert (out / "depth.mcap").read_bytes() == b"old"


def test_outputs_appear_together_or_not_at_all(flight, tmp_path, monkeypatch):
    """A failure after every sink has closed (their files written, not yet renamed) leaves no
    new file, and the outputs of an earlier run byte-identical."""
    from uavnav.io.depth_mcap import PanelRecorder

    d, _ = flight
    out = tmp_path / "o"
    out.mkdir()
    old = {"depth.mcap": b"old depth", "riskmap.tif": b"old map", "riskmap.mcap": b"old replay"}
    for name, data in old.items():
        (out / name).write_bytes(data)
    (tmp_path / "p.png").write_bytes(b"old png")
    write = PanelRecorder.write

    def fail_after_writing(self):
        write(self)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(PanelRecorder, "write", fail_after_writing)
    res = run(d / "f.mcap", "-o", out, "--max-frames", "4", "--png", tmp_path / "p.png")
    assert res.exit_code == 1 and "No space left on device" in res.output
    assert sorted(p.name for p in out.iterdir()) == sorted(old)
    for name, data in old.items():
        assert (out / name).read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "p.png"]
    assert (tmp_path / "p.png").read_bytes() == b"old png"
    # a new output directory is not left behind either
    res = run(d / "f.mcap", "-o", tmp_path / "new" / "o", "--max-frames", "4", "--png", tmp_path / "q.png")
    assert res.exit_code == 1 and not (tmp_path / "new").exists() and not (tmp_path / "q.png").exists()
    monkeypatch.undo()
    # the same run without the failure writes them all
    res = run(d / "f.mcap", "-o", out, "--max-frames", "4", "--png", tmp_path / "p.png")
    assert res.exit_code == 0, res.output
    written = {p.name for p in out.iterdir()}
    assert {"depth.mcap", "riskmap.tif", "riskmap.mcap", "riskmap_prior.tif"} <= written
    assert (out / "depth.mcap").read_bytes() != old["depth.mcap"]
    assert (tmp_path / "p_depth.png").stat().st_size > 1000


def test_sample_flight_end_to_end(samples, tmp_path):
    from uavnav.sim.truth import Truth

    truth = Truth.load(samples / "flight.truth.npz")
    res = run(samples / "flight.mcap", "-o", tmp_path / "o", "--dem", samples / "dem.tif",
              "--geoid-offset", f"{truth.geoid_offset}", "--max-frames", "25")
    assert res.exit_code == 0, res.output
    topics, meta = read_depth_mcap(tmp_path / "o" / "depth.mcap")
    n = len(topics["/depth/image"])
    assert n == 25
    # map-frame camera positions agree with the truth within the odometry drift (metres)
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, m in topics["/depth/camera_pose"]]) + map_origin(meta)
    assert np.max(np.linalg.norm(pos - truth.T_map_cam[:n, :3, 3], axis=1)) < 3.0
    m = topics["/depth/image"][-1][1]
    Z = np.frombuffer(m.data, "<f4").reshape(m.height, m.width)
    Zt = truth.depth(n - 1)
    ok = np.isfinite(Z) & np.isfinite(Zt)
    assert ok.mean() > 0.5
    assert np.median(np.abs(Z[ok] - Zt[ok]) / Zt[ok]) < 0.05


def test_sample_flight_pose_corrections(samples, tmp_path):
    """With --dem the frames are registered to the DEM (terrain navigation, on by default)
    and the summary says so; the IMU heading fix is noted; the written camera orientations
    follow the truth's heading; --no-terrain-nav turns the registration off."""
    from scipy.spatial.transform import Rotation

    from uavnav.sim.truth import Truth

    truth = Truth.load(samples / "flight.truth.npz")
    res = run(samples / "flight.mcap", "-o", tmp_path / "o", "--dem", samples / "dem.tif",
              "--geoid-offset", f"{truth.geoid_offset}", "--max-frames", "30")
    assert res.exit_code == 0, res.output
    assert "heading drift removed with the IMU orientation" in res.output
    assert "angular rate averaged with the IMU gyro" in res.output
    m = re.search(r"terrain navigation: (\d+)/30 frames registered to the DEM", res.output)
    # none in the 1 s warm-up (10 frames); the first ones after it while the depth filter
    # converges may have too few ground-like points
    assert m and 5 <= int(m.group(1)) <= 20, res.output
    topics, meta = read_depth_mcap(tmp_path / "o" / "depth.mcap")
    q = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w]
                  for _, m in topics["/depth/camera_pose"]])
    dR = Rotation.from_quat(q).inv() * Rotation.from_matrix(truth.T_map_cam[:len(q), :3, :3])
    assert np.max(np.linalg.norm(dR.as_rotvec(), axis=1)) < 4e-3  # rad
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, m in topics["/depth/camera_pose"]]) + map_origin(meta)
    assert np.max(np.linalg.norm(pos - truth.T_map_cam[:len(q), :3, 3], axis=1)) < 1.0
    res = run(samples / "flight.mcap", "-o", tmp_path / "o2", "--dem", samples / "dem.tif",
              "--geoid-offset", f"{truth.geoid_offset}", "--max-frames", "5", "--no-terrain-nav",
              "--no-imu-gyro")
    assert res.exit_code == 0, res.output
    assert "terrain navigation" not in res.output
    assert "IMU gyro" not in res.output
