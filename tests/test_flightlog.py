"""Reading flight logs: ROS 2 and Foxglove encodings, topic discovery, damaged logs.

``write_flight`` writes a small synthetic flight over a textured ground plane (exact
depth known) in either encoding; the other test modules import it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uavnav.errors import ConfigError, InputError
from uavnav.io.flightlog import open_log
from uavnav.io.logmessages import decode_image
from uavnav.vision.odometry import Odometry

# --------------------------------------------------------------------------- synthetic flight

_HEADER_DEPS = """MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
"""

ODOM_MSGDEF = """std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
""" + _HEADER_DEPS + """MSG: geometry_msgs/PoseWithCovariance
Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
================================================================================
MSG: geometry_msgs/TwistWithCovariance
Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
Vector3 linear
Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""

GEOPOINT_MSGDEF = """std_msgs/Header header
geographic_msgs/GeoPoint position
================================================================================
""" + _HEADER_DEPS + """MSG: geographic_msgs/GeoPoint
float64 latitude
float64 longitude
float64 altitude
"""

ORIGIN = (-122.2750, 37.3150, 100.0)  # lon, lat, ellipsoidal h


def ground_texture(n: int = 1024, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.zeros((n, n), np.float32)
    for s in (4, 8, 16, 32, 64):  # band-limited (no aliasing at the rendered footprints)
        z = rng.normal(size=(n // s, n // s)).astype(np.float32)
        t += cv2.resize(z, (n, n), interpolation=cv2.INTER_CUBIC) * s**0.5
    t = (t - t.mean()) / t.std()
    return np.clip(128 + 40 * t, 0, 255).astype(np.float32)


def render_ground(tex, K, T_enu_cam, W, H, texel=0.25):
    """Image and true depth of the plane z = 0 (ENU) textured with ``tex`` (texel m)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, c = T_enu_cam[:3, :3], T_enu_cam[:3, 3]
    dw = d @ R.T
    with np.errstate(divide="ignore"):
        s = -c[2] / dw[..., 2]
    P = c + s[..., None] * dw
    n = tex.shape[0]
    mx = np.nan_to_num(P[..., 0] / texel + n / 2).astype(np.float32)
    my = np.nan_to_num(P[..., 1] / texel + n / 2).astype(np.float32)
    img = cv2.remap(tex, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    hit = s > 0
    img = np.where(hit, img, 200.0)
    return img, np.where(hit, s, np.inf).astype(np.float32)


def T_base_cam(pitch_down_deg: float = 30.0) -> np.ndarray:
    """Optical frame (x right, y down, z forward) in FLU base_link, pitched down."""
    p = np.radians(pitch_down_deg)
    z = np.array([np.cos(p), 0.0, -np.sin(p)])
    x = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = [0.1, 0.0, -0.05]
    return T


def base_pose(t: float, speed: float = 8.0, alt: float = 40.0, yaw_rate: float = 0.03) -> np.ndarray:
    T = np.eye(4)
    yaw = yaw_rate * t
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = [speed * t, 0.5 * speed * yaw_rate * t * t, alt + 0.3 * np.sin(t)]
    return T


def write_flight(path, *, encoding: str = "ros2", n_frames: int = 12, width: int = 160,
                 height: int = 120, hfov_deg: float = 60.0, compressed: bool = False,
                 image_encoding: str = "mono8", t0: float = 1000.0, shuffle: bool = False,
                 with_images: bool = True, with_tf: bool = True, chunk_size: int = 1 << 20,
                 odom_noise: float = 0.0,
                 seed: int = 0) -> dict:
    """Write a synthetic flight log; return its truth (K, stamps, T_enu_cam, depth)."""
    rng = np.random.default_rng(seed)
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    tex = ground_texture(seed=seed)
    Tbc = T_base_cam()
    dt_img, dt_odom = 0.1, 0.02
    t_end = (n_frames + 1) * dt_img
    msgs = []  # (t, kind, payload)
    for k in range(int(round(t_end / dt_odom)) + 1):
        t = k * dt_odom
        T = base_pose(t)
        p = T[:3, 3] + rng.normal(0, odom_noise, 3)
        msgs.append((t, "odom", (p, Rotation.from_matrix(T[:3, :3]).as_quat())))
    for k in range(int(t_end / 0.2) + 1):
        msgs.append((k * 0.2, "fix", None))
    truth = {"K": K, "stamps": [], "T_enu_cam": [], "depth": [], "width": width, "height": height}
    for k in range(n_frames):
        t = (k + 0.5) * dt_img + 0.013
        Tc = base_pose(t) @ Tbc
        img, Z = render_ground(tex, K, Tc, width, height)
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        truth["stamps"].append(t0 + t)
        truth["T_enu_cam"].append(Tc)
        truth["depth"].append(Z)
        if with_images:
            msgs.append((t, "image", img))
            msgs.append((t, "info", None))
    order = sorted(range(len(msgs)), key=lambda i: (msgs[i][0], i))
    if shuffle:  # swap neighbouring messages: out-of-order log
        order = list(order)
        for i in range(0, len(order) - 3, 3):
            order[i], order[i + 2] = order[i + 2], order[i]
    from uavnav.geo import LocalFrame

    lf = LocalFrame(*ORIGIN, "EPSG:4326")
    if encoding == "ros2":
        _write_ros2(path, msgs, order, K, Tbc, t0, width, height, compressed, image_encoding, lf, chunk_size,
                    with_tf)
    else:
        _write_pb(path, msgs, order, K, Tbc, t0, width, height, compressed, lf, chunk_size)
    return truth


def _stamp(t):
    s = int(np.floor(t))
    return {"sec": s, "nanosec": int(round((t - s) * 1e9))}


def _write_ros2(path, msgs, order, K, Tbc, t0, W, H, compressed, image_encoding, lf, chunk_size,
                with_tf=True):
    from mcap_ros2.writer import Writer

    from uavnav.io.depth_mcap import CAMERA_INFO_MSGDEF, IMAGE_MSGDEF, TF_MSGDEF

    cimg = IMAGE_MSGDEF.replace("uint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                                "uint32 step\nuint8[] data\n", "string format\nuint8[] data\n")
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        img_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        s_img = w.register_msgdef(img_type, cimg if compressed else IMAGE_MSGDEF)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_MSGDEF)
        s_odom = w.register_msgdef("nav_msgs/msg/Odometry", ODOM_MSGDEF)
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
        s_geo = w.register_msgdef("geographic_msgs/msg/GeoPointStamped", GEOPOINT_MSGDEF)
        ns0 = int(t0 * 1e9)
        hdr = {"stamp": _stamp(t0), "frame_id": "odom"}
        w.write_message("/odom/origin", s_geo, {"header": hdr, "position": {
            "latitude": ORIGIN[1], "longitude": ORIGIN[0], "altitude": ORIGIN[2]}}, ns0, ns0)
        q = Rotation.from_matrix(Tbc[:3, :3]).as_quat()
        w.write_message("/tf_static" if with_tf else "/unrelated_tf", s_tf, {"transforms": [{
            "header": {"stamp": _stamp(t0), "frame_id": "base_link" if with_tf else "mast"},
            "child_frame_id": "camera_optical" if with_tf else "antenna",
            "transform": {"translation": dict(zip("xyz", Tbc[:3, 3], strict=True)),
                          "rotation": dict(zip("xyzw", q, strict=True))}}]}, ns0, ns0)
        cov = np.diag([0.01, 0.01, 0.02, 1e-5, 1e-5, 1e-4]).ravel().tolist()
        for i in order:
            t, kind, pay = msgs[i]
            ns = int(round((t0 + t) * 1e9))
            st = _stamp(t0 + t)
            if kind == "odom":
                p, qq = pay
                w.write_message("/odom", s_odom, {
                    "header": {"stamp": st, "frame_id": "odom"}, "child_frame_id": "base_link",
                    "pose": {"pose": {"position": dict(zip("xyz", p, strict=True)),
                                      "orientation": dict(zip("xyzw", qq, strict=True))}, "covariance": cov},
                    "twist": {"twist": {"linear": {"x": 0, "y": 0, "z": 0},
                                        "angular": {"x": 0, "y": 0, "z": 0}}, "covariance": [0.0] * 36}},
                    ns, ns)
            elif kind == "image":
                hdr = {"stamp": st, "frame_id": "camera_optical"}
                if compressed:
                    ok, buf = cv2.imencode(".png", pay)
                    w.write_message("/camera/image_raw/compressed", s_img,
                                    {"header": hdr, "format": "png", "data": buf.tobytes()}, ns, ns)
                else:
                    data, step = pay, W
                    if image_encoding == "rgb8":
                        data = np.repeat(pay[..., None], 3, axis=2)
                        step = 3 * W
                    elif image_encoding == "mono16":
                        data = (pay.astype("<u2") * 257)
                        step = 2 * W
                    w.write_message("/camera/image_raw", s_img, {
                        "header": hdr, "height": H, "width": W, "encoding": image_encoding,
                        "is_bigendian": 0, "step": step,
                        "data": np.ascontiguousarray(data).tobytes()}, ns, ns)
            elif kind == "info":
                P = np.zeros((3, 4))
                P[:, :3] = K
                w.write_message("/camera/camera_info", s_info, {
                    "header": {"stamp": st, "frame_id": "camera_optical"}, "height": H, "width": W,
                    "distortion_model": "plumb_bob", "d": [0.0] * 5, "k": K.ravel().tolist(),
                    "r": np.eye(3).ravel().tolist(), "p": P.ravel().tolist(), "binning_x": 0,
                    "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                                            "do_rectify": False}}, ns, ns)
        w.finish()


def _write_pb(path, msgs, order, K, Tbc, t0, W, H, compressed, lf, chunk_size):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    def ts(t):
        s = int(np.floor(t))
        return Timestamp(seconds=s, nanos=int(round((t - s) * 1e9)))

    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        ns0 = int(t0 * 1e9)
        w.write_message("/odom/origin", LocationFix(timestamp=ts(t0), frame_id="odom", latitude=ORIGIN[1],
                                                    longitude=ORIGIN[0], altitude=ORIGIN[2]), ns0, ns0)
        q = Rotation.from_matrix(Tbc[:3, :3]).as_quat()
        ft = FrameTransform(timestamp=ts(t0), parent_frame_id="base_link", child_frame_id="camera_optical")
        ft.translation.x, ft.translation.y, ft.translation.z = Tbc[:3, 3]
        ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = q
        w.write_message("/tf_static", ft, ns0, ns0)
        for i in order:
            t, kind, pay = msgs[i]
            ns = int(round((t0 + t) * 1e9))
            if kind == "odom":
                p, qq = pay
                m = PoseInFrame(timestamp=ts(t0 + t), frame_id="odom")
                m.pose.position.x, m.pose.position.y, m.pose.position.z = p
                m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = qq
                w.write_message("/odom", m, ns, ns)
            elif kind == "image":
                if compressed:
                    ok, buf = cv2.imencode(".png", pay)
                    w.write_message("/camera/image", CompressedImage(
                        timestamp=ts(t0 + t), frame_id="camera_optical", data=buf.tobytes(),
                        format="png"), ns, ns)
                else:
                    w.write_message("/camera/image", RawImage(
                        timestamp=ts(t0 + t), frame_id="camera_optical", width=W, height=H, encoding="mono8",
                        step=W, data=pay.tobytes()), ns, ns)
            elif kind == "info":
                P = np.zeros((3, 4))
                P[:, :3] = K
                w.write_message("/camera/calibration", CameraCalibration(
                    timestamp=ts(t0 + t), frame_id="camera_optical", width=W, height=H,
                    distortion_model="plumb_bob", D=[0.0] * 5, K=K.ravel().tolist(),
                    R=np.eye(3).ravel().tolist(), P=P.ravel().tolist()), ns, ns)
        w.finish()


# --------------------------------------------------------------------------- tests


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    truth = write_flight(d / "ros2.mcap", encoding="ros2")
    write_flight(d / "pb.mcap", encoding="protobuf")
    return d, truth


def _poses(path, **kw):
    """Stamps, camera poses (the logged odometry interpolated) and images of a log's frames."""
    with open_log(path, **kw) as log:
        frames = list(Odometry.as_logged(log.odometry).frames(log))
        return (np.array([f.stamp for f in frames]), np.array([f.T_enu_cam for f in frames]),
                np.array([f.image for f in frames]), log)


def test_ros2_log_gives_true_camera_poses(flights):
    d, truth = flights
    st, T, imgs, log = _poses(d / "ros2.mcap")
    assert log.topics["image"] == "/camera/image_raw"
    assert log.topics["odom"] == "/odom"
    np.testing.assert_allclose(st, truth["stamps"], atol=1e-6)
    # odometry at 50 Hz on a smooth path: interpolation error well below 1 cm / 1 mrad
    np.testing.assert_allclose(T[:, :3, 3], np.array(truth["T_enu_cam"])[:, :3, 3], atol=5e-3)
    np.testing.assert_allclose(T[:, :3, :3], np.array(truth["T_enu_cam"])[:, :3, :3], atol=1e-3)
    cam = log.camera
    np.testing.assert_allclose(cam.K, truth["K"])
    assert cam.frame_id == "camera_optical"
    assert log.origin_geodetic == pytest.approx(ORIGIN)


def test_ros2_and_foxglove_logs_give_the_same_poses(flights):
    d, _ = flights
    st_r, T_r, im_r, log_r = _poses(d / "ros2.mcap")
    st_p, T_p, im_p, log_p = _poses(d / "pb.mcap")
    assert log_p.topics["image"] == "/camera/image" and log_p.topics["origin"] == "/odom/origin"
    assert log_p.topics["fix"] is None  # the origin LocationFix is not mistaken for GNSS
    np.testing.assert_allclose(st_r, st_p, atol=1e-9)
    np.testing.assert_allclose(T_r, T_p, atol=1e-9)
    np.testing.assert_array_equal(im_r, im_p)
    np.testing.assert_allclose(log_r.camera.K, log_p.camera.K)
    assert log_r.origin_geodetic == pytest.approx(log_p.origin_geodetic)


def test_image_encodings_decode_to_the_same_grey(tmp_path):
    ref = write_flight(tmp_path / "m8.mcap", n_frames=2)
    _, _, base, _ = _poses(tmp_path / "m8.mcap")
    for enc in ("rgb8", "mono16"):
        write_flight(tmp_path / f"{enc}.mcap", n_frames=2, image_encoding=enc)
        _, _, imgs, _ = _poses(tmp_path / f"{enc}.mcap")
        np.testing.assert_allclose(np.asarray(imgs, float), base, atol=0.51)
    write_flight(tmp_path / "png.mcap", n_frames=2, compressed=True)
    st, _, imgs, log = _poses(tmp_path / "png.mcap")
    assert log.topics["image"] == "/camera/image_raw/compressed"
    np.testing.assert_array_equal(imgs, base)
    assert len(st) == len(ref["stamps"])


def test_bgr8_decoding_channel_order():
    class Msg:
        encoding, height, width, step, is_bigendian = "bgr8", 1, 2, 6, 0
        data = bytes([255, 0, 0, 0, 0, 255])  # pure blue, pure red
    g = decode_image(Msg())
    assert g[0, 0] == 29 and g[0, 1] == 76  # BT.601 weights of blue and red


def test_out_of_order_log_is_sorted(tmp_path, flights):
    d, truth = flights
    write_flight(tmp_path / "shuffled.mcap", shuffle=True)
    st, T, _, log = _poses(tmp_path / "shuffled.mcap")
    st0, T0, _, _ = _poses(d / "ros2.mcap")
    np.testing.assert_allclose(st, st0)
    np.testing.assert_allclose(T, T0, atol=1e-12)
    assert any("out of order" in w for w in log.warnings)


def test_truncated_log_recovers_complete_messages(tmp_path):
    src = tmp_path / "full.mcap"
    write_flight(src, n_frames=12, chunk_size=20_000)  # small chunks: many recoverable
    data = src.read_bytes()
    with open_log(src) as log:
        full = log.inventory()
        n_full = full.messages
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    # the library's seeking reader returns nothing for this file
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with open(cut, "rb") as fh, pytest.raises((McapError, ValueError, OSError)):
        list(make_reader(fh).iter_messages())
    with open_log(cut) as log:
        inv = log.inventory()
        assert len(inv.damage) == 1
        dmg = inv.damage[0]
        assert 0 < dmg.messages == inv.messages < n_full
        assert 0 < dmg.offset <= len(data) * 0.6
        assert f"recovered {inv.messages} complete messages" in str(dmg)
        frames = list(log.images())
        assert 0 < len(frames) < 12
    # every recovered message is one of the originals (same order, same stamps)
    with open_log(src) as log:
        st_full = [f.stamp for f in log.images()]
    assert [f.stamp for f in frames] == st_full[: len(frames)]


def test_log_without_summary_or_index(tmp_path):
    from mcap.writer import IndexType, Writer

    from uavnav.io.depth_mcap import IMAGE_MSGDEF

    p = tmp_path / "noindex.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, index_types=IndexType.NONE, use_chunking=False, use_statistics=False,
                   use_summary_offsets=False, repeat_channels=False, repeat_schemas=False)
        w.start("ros2", "test")
        sid = w.register_schema("sensor_msgs/Image", "ros2msg", IMAGE_MSGDEF.encode())
        w.register_channel("/cam", "cdr", sid)
        w.finish()
    with open_log(p) as log:
        inv = log.inventory()
        assert [t.type for t in inv.topics] == ["sensor_msgs/msg/Image"]  # legacy name normalised
        assert inv.topics[0].role == "image"


def test_log_without_images_fails_clearly(tmp_path):
    p = tmp_path / "noimg.mcap"
    write_flight(p, with_images=False)
    with open_log(p) as log, pytest.raises(InputError, match="no image topic found; the log holds: .*/odom"):
        _ = log.camera


def test_missing_topic_override(flights):
    d, _ = flights
    with pytest.raises(ConfigError, match="/nope: no such topic; the log holds: ") as exc:
        open_log(d / "ros2.mcap", image_topic="/nope")
    assert exc.value.field == "image_topic"


def test_extrinsic_override_and_missing_tf(tmp_path, flights):
    d, truth = flights
    T = T_base_cam()
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    text = ",".join(str(v) for v in [*T[:3, 3], *q])
    st, Tc, _, _ = _poses(d / "ros2.mcap", camera_extrinsic=text)
    np.testing.assert_allclose(Tc[:, :3, 3], np.array(truth["T_enu_cam"])[:, :3, 3], atol=5e-3)
    with pytest.raises(ConfigError, match="not a tf type") as exc:
        _poses(d / "ros2.mcap", tf_topic="/odom/origin")
    assert exc.value.field == "tf_topic"
    write_flight(tmp_path / "notf.mcap", n_frames=2, with_tf=False)
    with pytest.raises(ConfigError, match="no transform from base_link to camera_optical") as exc:
        _poses(tmp_path / "notf.mcap")
    assert exc.value.field == "camera_extrinsic"


def test_intrinsics_override_with_distortion_undistorts(flights):
    d, truth = flights
    K = truth["K"]
    text = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]},-0.2,0.05,0,0"
    _, _, imgs, log = _poses(d / "ros2.mcap", intrinsics=text)
    _, _, raw, _ = _poses(d / "ros2.mcap")
    np.testing.assert_allclose(log.camera.dist[:2], [-0.2, 0.05])
    ref = cv2.undistort(raw[0], K, log.camera.dist, None, log.camera.K)  # to the valid-region pinhole
    assert np.mean(np.abs(imgs[0].astype(float) - ref)) < 1.0
    assert np.mean(np.abs(imgs[0].astype(float) - raw[0])) > 3.0


def test_raw_series_are_read_once_and_read_only(flights):
    """The reader only reads: its series are set when the log is opened and cannot be changed."""
    d, _ = flights
    with open_log(d / "ros2.mcap") as log:
        od = log.odometry
        assert od.t.size > 50 and od.p.shape == (od.t.size, 3) and od.q.shape == (od.t.size, 4)
        assert od.child_frame_id == "base_link" and od.cov is not None and od.twist is None
        for a in (od.t, od.p, od.q, od.cov, log.fixes, log.imu.t):
            assert not a.flags.writeable
        with pytest.raises(ValueError):
            od.p[0, 0] = 1.0
        assert log.imu.size == 0 and log.fixes.shape[1] == 4
        images = list(log.images(max_frames=3))
        assert [f.index for f in images] == [0, 1, 2] and images[0].frame_id == "camera_optical"


def test_trajectory_and_fix_anchoring(tmp_path, flights):
    d, _ = flights
    with open_log(d / "ros2.mcap") as log:
        t, p = log.trajectory()
        assert t.size > 50 and np.all(np.diff(t) > 0)
        assert p.shape == (t.size, 3)
        mf = log.map_frame("EPSG:32610", geoid_offset=-32.0)
        xyz = mf.enu_to_map(np.zeros((1, 3)))[0]
        assert xyz[2] == pytest.approx(ORIGIN[2] + 32.0, abs=1e-6)  # orthometric = h - N


@pytest.mark.parametrize("name", ["talker/talker.mcap", "only_topics.mcap", "wbag_0.mcap",
                                  "test_bag_for_seek_0.mcap", "cdr_test/cdr_test_0.mcap",
                                  "wrong_rmw_test/wrong_rmw_test_0.mcap", "multiple_files"])
def test_real_rosbag2_files_are_refused_clearly(shared_data, name):
    path = shared_data / "mcap" / "rosbag2" / name
    with open_log(path) as log:
        inv = log.inventory()
        assert inv.topics and not inv.damage
        with pytest.raises(InputError, match="no image topic found; the log holds: "):
            _ = log.camera
    if name == "multiple_files":
        assert inv.messages == sum(t.count for t in inv.topics) == 1324 + 1324 + 529
    if name.startswith("wrong"):
        assert not any(t.decodable for t in inv.topics)


def test_sample_log_truncated_copy(samples, tmp_path):
    src = samples / "flight.mcap"
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with open_log(src) as log:
        n_full = log.inventory().messages
    with open_log(cut) as log:
        inv = log.inventory()
        assert len(inv.damage) == 1 and 0 < inv.messages < n_full
        assert inv.damage[0].offset <= len(data) // 2


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_log(tmp_path / "absent.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no .mcap"):
        open_log(tmp_path / "empty")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="not an MCAP file"):
        open_log(junk)
    shutil.rmtree(tmp_path / "empty")
    assert Path(tmp_path).exists()


def test_simulator_ros2_and_foxglove_logs_give_the_same_poses(tmp_path):
    """The simulator's ROS 2 log and its Foxglove-protobuf twin: same stamps, poses, images."""
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "uavnav"
    sims = {}
    for enc in ("ros2", "protobuf"):
        out = tmp_path / enc
        p = subprocess.run([str(exe), "simulate", "-o", str(out), "--seed", "3", "--max-frames", "6",
                            "--encoding", enc], capture_output=True, text=True)
        if p.returncode != 0:
            pytest.skip(f"uavnav simulate unavailable: {p.stderr.strip()[-200:]}")
        sims[enc] = out / "flight.mcap"
    st_r, T_r, im_r, log_r = _poses(sims["ros2"])
    st_p, T_p, im_p, log_p = _poses(sims["protobuf"])
    assert len(st_r) == 6
    np.testing.assert_allclose(st_r, st_p, atol=1e-9)
    np.testing.assert_allclose(T_r, T_p, atol=1e-6)
    np.testing.assert_array_equal(im_r, im_p)
    np.testing.assert_allclose(log_r.camera.K, log_p.camera.K)
    assert log_r.origin_geodetic == pytest.approx(log_p.origin_geodetic, abs=1e-9)
    from uavnav.sim.truth import Truth

    truth = Truth.load(sims["ros2"].with_suffix(".truth.npz"))
    # the logged (noisy, drifting) camera poses are the true ones within the odometry error
    assert np.max(np.abs(T_r[:, :3, 3] - truth.T_enu_cam[:6, :3, 3])) < 0.5


def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path):
    from click.testing import CliRunner
    from uavnav.cli.main import cli

    bad = tmp_path / "notes.mcap"
    bad.write_text("garbage\n")
    res = CliRunner().invoke(cli, ["build-riskmap", str(bad), "-o", str(tmp_path / "out")])
    assert res.exit_code != 0
    assert "not an MCAP file" in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "out" / "depth.mcap").exists()
