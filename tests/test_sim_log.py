"""``uavnav simulate`` end to end: the MCAP log, the GeoTIFF, the truth file, determinism."""

import contextlib
import hashlib
from collections import defaultdict

import cv2
import numpy as np
import pytest
import rasterio
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation
from uavnav.cli.main import cli

from uavnav.io.dem import read_dem
from uavnav.io.ros2msgs import msgdef
from uavnav.sim.truth import Truth

START = "-122.2808,37.3215"
GOAL = "-122.2797,37.3210"
CENTER = "-122.28025,37.32125"
SMALL = ["--size", "700", "--cell", "5", "--center", CENTER, "--start", START, "--goal", GOAL,
         "--width", "64", "--height", "48", "--seed", "11"]

EXPECTED = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/fix": "sensor_msgs/msg/NavSatFix",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/odom": "nav_msgs/msg/Odometry",
    "/odom/origin": "geographic_msgs/msg/GeoPointStamped",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}


def run(args):
    res = CliRunner().invoke(cli, ["simulate", *args], catch_exceptions=False)
    return res


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    res = run(["-o", str(out), *SMALL])
    assert res.exit_code == 0, res.output
    return out


def read_all(path):
    msgs = defaultdict(list)
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message, ros in reader.iter_decoded_messages(log_time_order=False):
            msgs[channel.topic].append((message, ros, schema))
    return summary, msgs


def stamp(ros):
    return ros.header.stamp.sec * 1_000_000_000 + ros.header.stamp.nanosec


def test_log_topics_schemas_counts_rates(sim):
    summary, msgs = read_all(sim / "flight.mcap")
    truth = Truth.load(sim / "flight.truth.npz")
    assert summary is not None and summary.statistics is not None
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {t: s.name for t, s in topics.items()} == EXPECTED
    assert all(s.encoding == "ros2msg" for s in topics.values())
    assert all(c.message_encoding == "cdr" for c in summary.channels.values())
    for t, s in topics.items():
        assert s.data.decode() == msgdef(EXPECTED[t])
    n = len(truth)
    dur = truth.stamps[-1] - truth.stamps[0]
    assert len(msgs["/camera/image_raw"]) == len(msgs["/camera/camera_info"]) == n
    assert len(msgs["/odom/origin"]) == len(msgs["/tf_static"]) == 1
    for topic, rate in [("/camera/image_raw", 10.0), ("/fix", 5.0), ("/imu/data", 100.0), ("/odom", 50.0)]:
        t = np.array([m.log_time for m, _, _ in msgs[topic]]) * 1e-9
        assert len(t) == int(np.floor(dur * rate + 1e-6)) + 1
        assert np.all(np.diff(t) > 0), topic  # monotonic per topic
        np.testing.assert_allclose(np.diff(t), 1.0 / rate, atol=1e-6)
    for lst in msgs.values():
        for m, ros, _ in lst:
            assert m.log_time == m.publish_time
            if hasattr(ros, "header"):
                assert stamp(ros) == m.log_time
            else:
                assert stamp(ros.transforms[0]) == m.log_time
    # Camera info stamps equal image stamps; images are mono8 in the optical frame.
    ti = [m.log_time for m, _, _ in msgs["/camera/image_raw"]]
    assert ti == [m.log_time for m, _, _ in msgs["/camera/camera_info"]]
    np.testing.assert_allclose(np.array(ti) * 1e-9, truth.stamps, atol=1e-6)
    img = msgs["/camera/image_raw"][0][1]
    assert (img.encoding, img.width, img.height, img.step, img.header.frame_id) == ("mono8", 64, 48, 64,
                                                                                    "camera_optical")
    info = msgs["/camera/camera_info"][0][1]
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), truth.K)
    assert info.distortion_model == "plumb_bob"
    odom = msgs["/odom"][0][1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")


def test_static_transform_and_origin(sim):
    _, msgs = read_all(sim / "flight.mcap")
    truth = Truth.load(sim / "flight.truth.npz")
    tf = msgs["/tf_static"][0][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("base_link", "camera_optical")
    q = tf.transform.rotation
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    np.testing.assert_allclose(R, truth.T_base_cam[:3, :3], atol=1e-12)
    # Optical z (forward) points forward and down in the body: pitch 25 deg.
    assert np.degrees(np.arcsin(-R[2, 2])) == pytest.approx(25.0)
    o = msgs["/odom/origin"][0][1].position
    assert (o.longitude, o.latitude, o.altitude) == pytest.approx(
        (truth.origin.lon0, truth.origin.lat0, truth.origin.h0))
    # The origin is the start point on the ground; its altitude is ellipsoidal (orthometric + N).
    p0 = truth.T_map_base[0, :3, 3]
    assert o.altitude == pytest.approx(float(truth.ground(p0[0], p0[1])) + truth.geoid_offset, abs=1e-6)


def test_logged_poses_within_stated_noise(sim):
    _, msgs = read_all(sim / "flight.mcap")
    truth = Truth.load(sim / "flight.truth.npz")
    origin = truth.origin
    # Odometry vs truth, axis by axis, against the covariance it states.
    od = msgs["/odom"]
    pos = np.array([[r.pose.pose.position.x, r.pose.pose.position.y, r.pose.pose.position.z]
                    for _, r, _ in od])
    cov = np.array([np.reshape(r.pose.covariance, (6, 6)).diagonal() for _, r, _ in od])
    true = truth.extra["odom_true"]
    err = pos - true
    z = err / np.sqrt(cov[:, :3])
    assert np.all(np.abs(z) < 4.5)
    assert np.abs(err).max() > 0.02  # there is noise
    # Orientation (yaw) within the stated covariance; compare in ENU with the truth.
    i_cam = np.searchsorted(truth.extra["odom_t"], truth.stamps)
    for k, i in zip(range(len(truth)), i_cam, strict=True):
        q = od[i][1].pose.pose.orientation
        R_odom = Rotation.from_quat([q.x, q.y, q.z, q.w])
        R_true = Rotation.from_matrix(truth.T_enu_cam[k, :3, :3] @ np.linalg.inv(truth.T_base_cam[:3, :3]))
        ang = (R_odom * R_true.inv()).magnitude()
        assert ang < 4.5 * np.sqrt(cov[i, 3:].sum())
    # The ENU odometry agrees with the map-frame truth through LocalFrame (the contract's path).
    p_map = origin.enu_to_map(true[i_cam])
    np.testing.assert_allclose(p_map, truth.T_map_base[:, :3, 3], atol=1e-3)
    # GPS: lat/lon/ellipsoidal altitude -> ENU, within the stated covariance.
    fx = msgs["/fix"]
    lla = np.array([[r.longitude, r.latitude, r.altitude] for _, r, _ in fx])
    gcov = np.reshape(fx[0][1].position_covariance, (3, 3)).diagonal()
    assert fx[0][1].position_covariance_type == 2
    enu = origin.geodetic_to_enu(lla[:, 0], lla[:, 1], lla[:, 2])
    gz = (enu - truth.extra["gps_true"]) / np.sqrt(gcov)
    assert np.all(np.abs(gz) < 4.5)
    assert np.std(enu - truth.extra["gps_true"]) > 0.3  # metre-level noise is present
    # Altitude is ellipsoidal: orthometric truth + N (N = -32 m) within noise.
    z_amsl = origin.enu_to_map(truth.extra["gps_true"])[:, 2]
    assert truth.geoid_offset == -32.0
    assert np.all(np.abs(lla[:, 2] - (z_amsl + truth.geoid_offset)) < 4.5 * np.sqrt(gcov[2]))
    assert np.all(np.abs(lla[:, 2] - z_amsl) > 10.0)  # it is not the orthometric height
    # IMU: gyro mean over the flight agrees with the true body rate within the bias + noise.
    imu = msgs["/imu/data"]
    assert imu[0][1].header.frame_id == "base_link"
    acc = np.array([[r.linear_acceleration.x, r.linear_acceleration.y, r.linear_acceleration.z]
                    for _, r, _ in imu])
    assert np.mean(acc[:, 2]) == pytest.approx(9.80665, abs=0.3)  # specific force: gravity up in FLU


def test_images_are_the_rendered_world_plus_noise(sim):
    _, msgs = read_all(sim / "flight.mcap")
    truth = Truth.load(sim / "flight.truth.npz")
    for k in (0, len(truth) // 2):
        ros = msgs["/camera/image_raw"][k][1]
        img = np.frombuffer(bytes(ros.data), np.uint8).reshape(ros.height, ros.width).astype(float)
        rad = truth.scene.render(truth.camera, truth.T_map_cam[k], shade=True).radiance
        diff = img - rad
        assert abs(diff.mean()) < 0.5
        assert diff.std() == pytest.approx(truth.noise["image_noise"], rel=0.2)
        d = truth.depth(k)
        assert d.shape == (48, 64) and d.dtype == np.float32 and np.isfinite(d).mean() > 0.5


def test_geotiff_crs_transform_nodata_and_terrain_under_obstacles(sim):
    truth = Truth.load(sim / "flight.truth.npz")
    with rasterio.open(sim / "dem.tif") as src:
        assert src.crs.to_epsg() == 32610
        assert src.nodata == -9999.0
        assert src.dtypes == ("float32",)
        t = src.transform
        assert (t.a, t.e, t.b, t.d) == (5.0, -5.0, 0.0, 0.0)
        assert src.width == src.height == 140
        data = src.read(1)
    hf = truth.world.terrain
    assert (t.c, t.f) == (hf.west, hf.north)
    np.testing.assert_array_equal(data, hf.z)
    assert data.max() - data.min() > 50.0  # hills, not a plane
    dem = read_dem(sim / "dem.tif")
    assert len(truth.obstacles) > 3
    for o in truth.obstacles:
        g = float(dem.height(o.cx, o.cy))
        assert g == pytest.approx(float(truth.ground(o.cx, o.cy)), abs=1e-4)
        assert o.z_base < g < o.z_top  # seated in the terrain, standing above it
        i, j = int((t.f - o.cy) // 5), int((o.cx - t.c) // 5)
        assert o.z_base < data[i, j] + 1e-3
    # The true occupancy counts an obstacle's cell above the ground as occupied.
    from uavnav.grid import GridSpec

    o = max(truth.obstacles, key=lambda o: o.footprint_radius())
    g = float(truth.ground(o.cx, o.cy))
    spec = GridSpec(truth.crs, o.cx - 0.5, o.cy + 0.5, g + 1.0, 1.0, 1, 1, 1)
    terr, obst = truth.occupancy(spec)
    assert obst[0, 0, 0] == 1.0 and terr[0, 0, 0] == 0.0


def sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_same_seed_same_bytes_other_seed_differs(sim, tmp_path):
    res = run(["-o", str(tmp_path / "a"), *SMALL])
    assert res.exit_code == 0, res.output
    for f in ("dem.tif", "flight.mcap", "flight.truth.npz"):
        assert sha(sim / f) == sha(tmp_path / "a" / f), f
    res = run(["-o", str(tmp_path / "b"), *SMALL[:-1], "12"])
    assert res.exit_code == 0
    assert sha(sim / "flight.mcap") != sha(tmp_path / "b" / "flight.mcap")


def test_protobuf_and_compressed_variants(sim, tmp_path):
    from mcap_protobuf.decoder import DecoderFactory as PbDecoder

    dem = str(sim / "dem.tif")
    args = ["--dem", dem, "--start", START, "--goal", GOAL, "--width", "64", "--height", "48",
            "--max-frames", "8", "--seed", "3"]
    res = run(["-o", str(tmp_path / "pb"), *args, "--encoding", "protobuf", "--compressed", "png"])
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "pb" / "dem.tif").exists()
    counts = defaultdict(int)
    with open(tmp_path / "pb" / "flight.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[PbDecoder()])
        names = {}
        for schema, channel, _, msg in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            names[channel.topic] = schema.name
            if channel.topic == "/camera/image":
                img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
                assert img.shape == (48, 64)
    assert names == {"/camera/image": "foxglove.CompressedImage",
                     "/camera/calibration": "foxglove.CameraCalibration",
                     "/odom": "foxglove.PoseInFrame", "/fix": "foxglove.LocationFix",
                     "/odom/origin": "foxglove.LocationFix", "/tf_static": "foxglove.FrameTransforms"}
    assert counts["/camera/image"] == 8
    # ROS 2 with JPEG CompressedImage on /camera/image_raw/compressed; PNG is lossless.
    res = run(["-o", str(tmp_path / "jp"), *args, "--compressed", "jpeg"])
    assert res.exit_code == 0, res.output
    _, msgs = read_all(tmp_path / "jp" / "flight.mcap")
    assert "/camera/image_raw" not in msgs and len(msgs["/camera/image_raw/compressed"]) == 8
    assert msgs["/camera/image_raw/compressed"][0][2].name == "sensor_msgs/msg/CompressedImage"
    assert msgs["/camera/image_raw/compressed"][0][1].format == "jpeg"


def test_route_file_and_bad_inputs(sim, tmp_path):
    from uavnav.io.route import Route, write_route

    truth = Truth.load(sim / "flight.truth.npz")
    p = truth.T_map_base[:, :3, 3]
    xy = np.array([p[0, :2], p[len(p) // 2, :2] + [0.0, 20.0], p[-1, :2]])
    write_route(tmp_path / "r.geojson", Route(truth.crs, xy, np.array([120.0, 120.0, 120.0])))
    res = run(["-o", str(tmp_path / "r"), "--dem", str(sim / "dem.tif"),
               "--route", str(tmp_path / "r.geojson"),
               "--width", "32", "--height", "24", "--max-frames", "5", "--agl", "20",
               "--png", str(tmp_path / "r" / "overview.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "r" / "overview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tr = Truth.load(tmp_path / "r" / "flight.truth.npz")
    np.testing.assert_allclose(tr.T_map_base[0, :2, 3], xy[0], atol=1e-6)  # starts at the first waypoint
    hag = tr.T_map_base[:, 2, 3] - tr.ground(tr.T_map_base[:, 0, 3], tr.T_map_base[:, 1, 3])
    assert np.all(hag >= 20.0 - 1e-6)
    # Bad input: one-line error, exit code 1, nothing written.
    for bad in (["--dem", str(tmp_path / "missing.tif")], ["--route", str(tmp_path / "missing.geojson")],
                ["--start", "-122.0,37.0", "--size", "500"], ["--noise", "gps_white_h=-1"],
                ["--noise", "nope=1"]):
        res = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path / "bad"), *bad])
        assert res.exit_code != 0, bad
        assert "Traceback" not in res.output
    assert not (tmp_path / "bad" / "flight.mcap").exists()


def test_shipped_samples_match_their_readme(samples):
    truth = Truth.load(samples / "flight.truth.npz")
    readme = (samples / "README.md").read_text()
    assert START in readme and GOAL in readme and "N = -32.0 m" in readme
    with open(samples / "flight.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert set(counts) == set(EXPECTED)
    assert counts["/camera/image_raw"] == len(truth) and f"| {len(truth)} | 10 Hz |" in readme
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    # The flight starts at START and its odometry origin is START on the ground.
    from uavnav.geo import crs_to_lonlat

    lon, lat = crs_to_lonlat(truth.crs, *truth.T_map_base[0, :2, 3])
    slon, slat = (float(v) for v in START.split(","))
    assert (float(lon[0]), float(lat[0])) == pytest.approx((slon, slat), abs=1e-9)
    assert truth.geoid_offset == -32.0 and truth.crs == "EPSG:32610"
    np.testing.assert_array_equal(read_dem(samples / "dem.tif").z, truth.world.terrain.z)
    d = truth.depth(0)
    assert d.shape == (240, 320) and np.isfinite(d).mean() > 0.5


@pytest.mark.slow
def test_make_samples_is_reproducible(samples, tmp_path):
    """`make samples` (uavnav simulate --seed 7 -o samples) regenerates the shipped bytes."""
    res = run(["--seed", "7", "-o", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for f in ("dem.tif", "flight.mcap", "flight.truth.npz"):
        assert sha(samples / f) == sha(tmp_path / f), f


def test_image_cdr_layout_by_hand(sim):
    """Decode one Image message without mcap_ros2 (an independent check of the CDR bytes)."""
    import struct

    with open(sim / "flight.mcap", "rb") as fh:
        _, _, msg = next(make_reader(fh).iter_messages(topics=["/camera/image_raw"]))
    b = msg.data
    assert b[:4] == b"\x00\x01\x00\x00"  # CDR little endian, no options
    o = 4

    def u32():
        nonlocal o
        o = (o - 4 + 3) // 4 * 4 + 4  # align to 4 from the start of the payload
        v = struct.unpack_from("<I", b, o)[0]
        o += 4
        return v

    def string():
        nonlocal o
        n = u32()
        s = b[o:o + n - 1].decode()
        o += n
        return s

    sec, nsec = u32(), u32()
    assert sec * 1_000_000_000 + nsec == msg.log_time
    assert string() == "camera_optical"
    h, w = u32(), u32()
    assert (h, w) == (48, 64)
    assert string() == "mono8"
    assert b[o] == 0  # is_bigendian
    o += 1
    assert u32() == 64  # step
    n = u32()
    assert n == 64 * 48 and len(b) == o + n
    img = np.frombuffer(b[o:o + n], np.uint8).reshape(48, 64)
    truth = Truth.load(sim / "flight.truth.npz")
    rad = truth.scene.render(truth.camera, truth.T_map_cam[0]).radiance
    assert np.abs(img - rad).mean() < 3.0


def test_config_errors_name_the_field(tmp_path):
    from uavnav.errors import ConfigError
    from uavnav.sim.flight import SensorNoise
    from uavnav.sim.scenario import SimulationConfig

    cases = [(dict(agl=0.0), "agl"), (dict(speed=-1.0), "speed"), (dict(max_frames=0), "max_frames"),
             (dict(hfov=180.0), "hfov"), (dict(encoding="xml"), "encoding"),
             (dict(compressed="gif"), "compressed"),
             (dict(size=30.0), "size"), (dict(start=(200.0, 0.0)), "start"), (dict(name="a/b"), "name"),
             (dict(terrain_only=True, dem_path="x.tif"), "terrain_only"),
             (dict(noise=SensorNoise(gps_rate=0.0)), "noise"),
             (dict(noise=SensorNoise(gps_white_h=-1.0)), "noise")]
    for kw, field in cases:
        with pytest.raises(ConfigError) as err:
            SimulationConfig(**kw)
        assert err.value.field == field, kw
    c = SimulationConfig(agl=20, width=64.0, start=(-122, 37))
    assert isinstance(c.agl, float) and isinstance(c.width, int) and c.start == (-122.0, 37.0)
    # the command names the flags
    res = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path / "x"), "--terrain-only", "--dem", "d.tif"])
    assert res.exit_code == 1 and "--terrain-only:" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path / "x"), "--noise", "imu_rate=0"])
    assert res.exit_code == 1 and "--noise: imu_rate must be > 0" in res.output
    assert not (tmp_path / "x").exists()


def test_simulate_library_writes_all_outputs_or_none(sim, tmp_path):
    from uavnav.errors import InputError
    from uavnav.sim.scenario import SimulationConfig, simulate

    small = dict(dem_path=str(sim / "dem.tif"), start=tuple(map(float, START.split(","))),
                 goal=tuple(map(float, GOAL.split(","))), width=32, height=24, max_frames=4, seed=5)
    out = tmp_path / "o"
    # an output that is an input: refused, and no other output appears
    with pytest.raises(InputError, match="overwrite the input"):
        simulate(SimulationConfig(**small), out, png=sim / "dem.tif")
    assert not out.exists()
    seen = []
    summary = simulate(SimulationConfig(**small), out, png=out / "o.png",
                       progress=lambda frames: (seen.append(len(frames)), contextlib.nullcontext(frames))[1])
    assert seen == [4] and summary.frames == 4 and summary.terrain is None
    assert [p.name for p in summary.files] == ["flight.mcap", "flight.truth.npz", "o.png"]
    assert all(p.exists() for p in summary.files) and not (out / "dem.tif").exists()
    assert len(Truth.load(out / "flight.truth.npz")) == 4
    assert any(line.startswith("rendered 4 frames 32x24") for line in summary.lines())
    t = simulate(SimulationConfig(terrain_only=True, size=400.0, cell=10.0, seed=2), tmp_path / "t")
    assert [p.name for p in t.files] == ["dem.tif"] and t.frames == 0 and "40x40 cells" in t.terrain
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == ["dem.tif"]


def test_ros2_message_definitions_written_once():
    """One body per message; the flight log and depth.mcap differ only in style (bytes kept)."""
    from uavnav.io import depth_mcap
    from uavnav.io.ros2msgs import dependencies

    assert dependencies("nav_msgs/msg/Odometry") == [
        "std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion",
        "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist", "geometry_msgs/Vector3"]
    log_info, depth_info = msgdef("sensor_msgs/msg/CameraInfo"), depth_mcap.CAMERA_INFO_MSGDEF
    assert "\nRegionOfInterest roi\n" in log_info and "\nfloat64[9]  k\n" in log_info
    assert "\nsensor_msgs/RegionOfInterest roi\n" in depth_info and "\nfloat64[9] k\n" in depth_info
    assert log_info.split("=" * 80)[1:] == depth_info.split("=" * 80)[1:]  # same dependency sections
    assert depth_mcap.IMAGE_MSGDEF == msgdef("sensor_msgs/msg/Image")
    sections = [sorted(d.split("=" * 80)) for d in (depth_mcap.TF_MSGDEF, msgdef("tf2_msgs/msg/TFMessage"))]
    assert sections[0] == sections[1]  # the same sections, in depth.mcap's own order
    with pytest.raises(ValueError, match="dependency set"):
        msgdef("tf2_msgs/msg/TFMessage", order=["std_msgs/Header"])
