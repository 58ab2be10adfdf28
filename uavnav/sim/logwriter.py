"""MCAP flight-log writers: ROS 2 (CDR, ``ros2msg`` schemas) and Foxglove protobuf.

ROS 2 topics (the flight-log contract; stamps = log_time = publish_time):

==========================  ====================================  =======
topic                       type                                   rate
==========================  ====================================  =======
/camera/image_raw           sensor_msgs/msg/Image (mono8)          camera
/camera/image_raw/compressed sensor_msgs/msg/CompressedImage       camera (instead, if asked)
/camera/camera_info         sensor_msgs/msg/CameraInfo             camera
/fix                        sensor_msgs/msg/NavSatFix              GPS
/imu/data                   sensor_msgs/msg/Imu                    IMU
/odom                       nav_msgs/msg/Odometry                  odometry
/odom/origin                geographic_msgs/msg/GeoPointStamped    once
/tf_static                  tf2_msgs/msg/TFMessage                 once
==========================  ====================================  =======

The message definitions are the ROS 2 (Humble/Jazzy) ones with their dependencies
(:func:`uavnav.io.ros2msgs.msgdef`), so Foxglove and ``mcap_ros2.decoder`` decode them.
Chunks are zstd-compressed, with a summary.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from mcap.writer import CompressionType
from scipy.spatial.transform import Rotation

from uavnav.errors import InputError
from uavnav.fileio import atomic_path
from uavnav.geo import LocalFrame
from uavnav.io.ros2msgs import camera_info, msgdef
from uavnav.sim.camera import PinholeCamera
from uavnav.sim.flight import SensorData

TOPIC_IMAGE = "/camera/image_raw"
TOPIC_IMAGE_COMPRESSED = "/camera/image_raw/compressed"
TOPIC_INFO = "/camera/camera_info"
TOPIC_FIX = "/fix"
TOPIC_IMU = "/imu/data"
TOPIC_ODOM = "/odom"
TOPIC_ORIGIN = "/odom/origin"
TOPIC_TF_STATIC = "/tf_static"

FRAME_CAMERA = "camera_optical"
FRAME_BASE = "base_link"
FRAME_ODOM = "odom"


@dataclass
class LogInputs:
    """Everything one flight log holds.

    epoch_ns : int  — log time of t = 0 (ns); camera_t (N,) s; images (N, H, W) uint8;
    camera (its plumb_bob coefficients go into the CameraInfo), T_base_cam (4x4, camera
    optical -> base_link); sensors; origin (LocalFrame); imu_orientation: False writes the
    IMU without orientation (zero quaternion, ``orientation_covariance[0] = -1``, REP 145);
    jpeg_quality: 1-100 for JPEG images.
    """

    epoch_ns: int
    camera_t: np.ndarray
    images: np.ndarray
    camera: PinholeCamera
    T_base_cam: np.ndarray
    sensors: SensorData
    origin: LocalFrame
    imu_orientation: bool = True
    jpeg_quality: int = 90


def _ns(epoch_ns: int, t: float) -> int:
    return int(epoch_ns + int(round(t * 1e9)))


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _q(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _v(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _diag9(d) -> list[float]:
    m = np.zeros((3, 3))
    m[np.diag_indices(3)] = d
    return [float(x) for x in m.ravel()]


def _diag36(d) -> list[float]:
    m = np.zeros((6, 6))
    m[np.diag_indices(6)] = d
    return [float(x) for x in m.ravel()]


def encode_image(image: np.ndarray, fmt: str, quality: int = 90) -> bytes:
    """JPEG (``quality`` 1-100) or PNG bytes of a mono8 image."""
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    else:
        raise InputError(f"unknown image compression {fmt!r} (use jpeg or png)")
    if not ok:  # pragma: no cover
        raise InputError(f"image encoding to {fmt} failed")
    return buf.tobytes()


def _events(inp: LogInputs, compressed: str | None):
    """(log_time_ns, order, topic, kind, payload) for every message, sorted by time."""
    ev = []
    s = inp.sensors
    t0 = _ns(inp.epoch_ns, 0.0)
    ev.append((t0, 0, TOPIC_TF_STATIC, "tf", None))
    ev.append((t0, 1, TOPIC_ORIGIN, "origin", None))
    for k, t in enumerate(inp.camera_t):
        ns = _ns(inp.epoch_ns, t)
        ev.append((ns, 2, TOPIC_INFO, "info", k))
        ev.append((ns, 3, TOPIC_IMAGE_COMPRESSED if compressed else TOPIC_IMAGE, "image", k))
    for k, t in enumerate(s.gps_t):
        ev.append((_ns(inp.epoch_ns, t), 4, TOPIC_FIX, "fix", k))
    for k, t in enumerate(s.imu_t):
        ev.append((_ns(inp.epoch_ns, t), 5, TOPIC_IMU, "imu", k))
    for k, t in enumerate(s.odom_t):
        ev.append((_ns(inp.epoch_ns, t), 6, TOPIC_ODOM, "odom", k))
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def _ros2_message(inp: LogInputs, kind: str, k, ns: int, compressed: str | None):
    s = inp.sensors
    cam = inp.camera
    if kind == "image":
        hdr = {"stamp": _stamp(ns), "frame_id": FRAME_CAMERA}
        img = inp.images[k]
        if compressed:
            return "sensor_msgs/msg/CompressedImage", {"header": hdr, "format": compressed,
                                                       "data": encode_image(img, compressed,
                                                                            inp.jpeg_quality)}
        return "sensor_msgs/msg/Image", {"header": hdr, "height": cam.height, "width": cam.width,
                                         "encoding": "mono8", "is_bigendian": 0, "step": cam.width,
                                         "data": img.tobytes()}
    if kind == "info":
        return "sensor_msgs/msg/CameraInfo", camera_info({"stamp": _stamp(ns), "frame_id": FRAME_CAMERA},
                                                         cam.width, cam.height, cam.K, dist=cam.dist)
    if kind == "fix":
        return "sensor_msgs/msg/NavSatFix", {
            "header": {"stamp": _stamp(ns), "frame_id": FRAME_BASE},
            "status": {"status": 0, "service": 1},
            "latitude": float(s.gps_lat[k]), "longitude": float(s.gps_lon[k]),
            "altitude": float(s.gps_alt[k]),
            "position_covariance": _diag9(s.gps_cov), "position_covariance_type": 2,
        }
    if kind == "imu":
        q, qcov = s.imu_quat[k], _diag9(s.imu_orient_cov)
        if not inp.imu_orientation:  # REP 145: no orientation estimate
            q, qcov = np.zeros(4), [-1.0] + [0.0] * 8
        return "sensor_msgs/msg/Imu", {
            "header": {"stamp": _stamp(ns), "frame_id": FRAME_BASE},
            "orientation": _q(q), "orientation_covariance": qcov,
            "angular_velocity": _v(s.imu_gyro[k]), "angular_velocity_covariance": _diag9(s.imu_gyro_cov),
            "linear_acceleration": _v(s.imu_accel[k]),
            "linear_acceleration_covariance": _diag9(s.imu_accel_cov),
        }
    if kind == "odom":
        return "nav_msgs/msg/Odometry", {
            "header": {"stamp": _stamp(ns), "frame_id": FRAME_ODOM},
            "child_frame_id": FRAME_BASE,
            "pose": {"pose": {"position": _v(s.odom_pos[k]), "orientation": _q(s.odom_quat[k])},
                     "covariance": _diag36(s.odom_cov[k])},
            "twist": {"twist": {"linear": _v(s.odom_lin[k]), "angular": _v(s.odom_ang[k])},
                      "covariance": _diag36(s.odom_twist_cov)},
        }
    if kind == "origin":
        o = inp.origin
        return "geographic_msgs/msg/GeoPointStamped", {
            "header": {"stamp": _stamp(ns), "frame_id": "earth"},
            "position": {"latitude": float(o.lat0), "longitude": float(o.lon0), "altitude": float(o.h0)},
        }
    if kind == "tf":
        T = inp.T_base_cam
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        return "tf2_msgs/msg/TFMessage", {"transforms": [{
            "header": {"stamp": _stamp(ns), "frame_id": FRAME_BASE},
            "child_frame_id": FRAME_CAMERA,
            "transform": {"translation": _v(T[:3, 3]), "rotation": _q(q)},
        }]}
    raise ValueError(kind)  # pragma: no cover


def write_ros2_log(path, inp: LogInputs, compressed: str | None = None, metadata: dict | None = None,
                   chunk_size: int = 4 * 1024 * 1024, extra=()) -> None:
    """Write the flight as a ROS 2 MCAP (CDR, ros2msg schemas, zstd chunks, summary), atomically.

    ``extra``: more messages, ``(log_time_ns, topic, datatype, message dict)`` each (e.g. the
    closed loop's planned paths), merged in time order after the sensors' of the same time.
    """
    from mcap_ros2.writer import Writer

    events = _events(inp, compressed)
    events += [(int(ns), 7, topic, "extra", (dtype, msg)) for ns, topic, dtype, msg in extra]
    events.sort(key=lambda e: (e[0], e[1]))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        schemas = {}
        for ns, _, topic, kind, k in events:
            dtype, msg = k if kind == "extra" else _ros2_message(inp, kind, k, ns, compressed)
            if dtype not in schemas:
                schemas[dtype] = w.register_msgdef(dtype, msgdef(dtype))
            w.write_message(topic, schemas[dtype], msg, log_time=ns, publish_time=ns)
        if metadata:
            w.add_metadata("uavnav.simulate", {k: str(v) for k, v in metadata.items()})
        w.finish()


# --------------------------------------------------------------------------------------------
# Foxglove protobuf variant
TOPIC_PB_IMAGE = "/camera/image"
TOPIC_PB_CALIB = "/camera/calibration"


def _pb_time(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def write_protobuf_log(path, inp: LogInputs, compressed: str | None = None, metadata: dict | None = None,
                       chunk_size: int = 4 * 1024 * 1024) -> None:
    """Write the flight with Foxglove protobuf schemas (foxglove.RawImage / CompressedImage on
    /camera/image, CameraCalibration on /camera/calibration, PoseInFrame on /odom (frame
    ``odom``, ENU), LocationFix on /fix and /odom/origin, FrameTransforms on /tf_static)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from mcap_protobuf.writer import Writer

    s = inp.sensors
    cam = inp.camera

    def q(v):
        return Quaternion(x=float(v[0]), y=float(v[1]), z=float(v[2]), w=float(v[3]))

    def v3(v):
        return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        for ns, _, _topic, kind, k in _events(inp, compressed):
            ts = _pb_time(ns)
            if kind == "image":
                img = inp.images[k]
                if compressed:
                    msg = CompressedImage(timestamp=ts, frame_id=FRAME_CAMERA, format=compressed,
                                          data=encode_image(img, compressed, inp.jpeg_quality))
                else:
                    msg = RawImage(timestamp=ts, frame_id=FRAME_CAMERA, width=cam.width, height=cam.height,
                                   encoding="mono8", step=cam.width, data=img.tobytes())
                w.write_message(TOPIC_PB_IMAGE, msg, log_time=ns, publish_time=ns)
            elif kind == "info":
                K = cam.K
                P = np.hstack([K, np.zeros((3, 1))])
                msg = CameraCalibration(timestamp=ts, frame_id=FRAME_CAMERA, width=cam.width,
                                        height=cam.height, distortion_model="plumb_bob", D=list(cam.dist),
                                        K=[float(x) for x in K.ravel()],
                                        R=[float(x) for x in np.eye(3).ravel()],
                                        P=[float(x) for x in P.ravel()])
                w.write_message(TOPIC_PB_CALIB, msg, log_time=ns, publish_time=ns)
            elif kind == "fix":
                msg = LocationFix(timestamp=ts, frame_id=FRAME_BASE, latitude=float(s.gps_lat[k]),
                                  longitude=float(s.gps_lon[k]), altitude=float(s.gps_alt[k]),
                                  position_covariance=_diag9(s.gps_cov),
                                  position_covariance_type=LocationFix.PositionCovarianceType.DIAGONAL_KNOWN)
                w.write_message(TOPIC_FIX, msg, log_time=ns, publish_time=ns)
            elif kind == "odom":
                msg = PoseInFrame(timestamp=ts, frame_id=FRAME_ODOM,
                                  pose=Pose(position=v3(s.odom_pos[k]), orientation=q(s.odom_quat[k])))
                w.write_message(TOPIC_ODOM, msg, log_time=ns, publish_time=ns)
            elif kind == "origin":
                o = inp.origin
                msg = LocationFix(timestamp=ts, frame_id="earth", latitude=float(o.lat0),
                                  longitude=float(o.lon0), altitude=float(o.h0))
                w.write_message(TOPIC_ORIGIN, msg, log_time=ns, publish_time=ns)
            elif kind == "tf":
                T = inp.T_base_cam
                msg = FrameTransforms(transforms=[FrameTransform(
                    timestamp=ts, parent_frame_id=FRAME_BASE, child_frame_id=FRAME_CAMERA,
                    translation=v3(T[:3, 3]), rotation=q(Rotation.from_matrix(T[:3, :3]).as_quat()))])
                w.write_message(TOPIC_TF_STATIC, msg, log_time=ns, publish_time=ns)
            # The IMU has no Foxglove schema; the protobuf variant carries no /imu/data.
        if metadata:
            w._writer.add_metadata("uavnav.simulate", {k: str(v) for k, v in metadata.items()})
        w.finish()
