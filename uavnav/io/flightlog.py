"""Read camera images, the camera model and the raw time series of ROS 2 / Foxglove MCAP flight logs.

Supported encodings: ROS 2 (CDR messages, ``ros2msg`` schemas, via ``mcap_ros2``) and
Foxglove protobuf (via ``mcap_protobuf``). Topics are found by message type and can be
overridden by name (:mod:`uavnav.io.logtopics`); messages are turned into numbers by
:mod:`uavnav.io.logmessages`; the camera by :mod:`uavnav.io.camera`.

The reader only reads. Opening a log (:func:`open_log`) makes one pass over it and sets
everything it knows: the inventory and damage, the topic of each role, the raw
odometry, IMU and GNSS series (:mod:`uavnav.io.logseries`, read-only arrays), the tf
tree, the geodetic origin and the camera. :meth:`FlightLog.images` then streams the
images one at a time. Conditioning the odometry (smoothing, twist and gyro fusion,
heading correction) and the camera poses of the frames are the vision stage's
(``uavnav.vision.odometry``).

Frames: the odometry pose is ``T_enu_base`` (parent frame = ENU at the geodetic origin,
REP 105 ``odom``; child = ``base_link``, FLU); the camera extrinsic ``T_base_cam`` maps
the image's optical frame (x right, y down, z forward) to ``base_link``.

Robustness: logs without a summary or index, and truncated logs, are read up to the last
complete record; the break is reported in :attr:`FlightLog.damage`. Out-of-order messages
are handled by sorting the odometry and by a small reorder buffer for images. A rosbag2
directory (split bag) is read as the concatenation of its ``*.mcap`` files.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uavnav.errors import InputError
from uavnav.geo import LocalFrame
from uavnav.io._logscan import scan_log
from uavnav.io._mcapstream import Decoders, StreamState, iter_records, log_files
from uavnav.io.camera import CameraModel, camera_model, parse_extrinsic, parse_intrinsics
from uavnav.io.logmessages import decode_image, frame_id_of, stamp_of
from uavnav.io.logseries import ImuSeries, OdometrySeries, anchor_origin
from uavnav.io.logtopics import Damage, Inventory, listing

_REORDER = 16  # images held back to undo small out-of-order runs


@dataclass(frozen=True)
class ImageFrame:
    """One undistorted camera image of the log.

    index : running number of the frame (0 first, images inside the odometry span);
    stamp : s; image : (H, W) uint8 (or float32 0..255 for 16-bit sources);
    frame_id : the image's optical frame.
    """

    index: int
    stamp: float
    image: np.ndarray
    frame_id: str


def local_tmerc(lon0: float, lat0: float) -> str:
    """PROJ string of a transverse Mercator CRS centred on (lon0, lat0), metres."""
    return (f"+proj=tmerc +lat_0={lat0:.9f} +lon_0={lon0:.9f} +k=1 +x_0=0 +y_0=0 "
            "+datum=WGS84 +units=m +no_defs")


class FlightLog:
    """A flight log opened for reading (use :func:`open_log`); see the module docstring.

    Attributes
    ----------
    path : Path
    files : list of Path
        The MCAP files read (one, or a rosbag2 directory's).
    damage : list of Damage
        Where files stopped being readable.
    warnings : list of str
        What was skipped or assumed while reading (grows while images are iterated).
    odometry : OdometrySeries
    imu : ImuSeries
    fixes : (K, 4) float
        GNSS fixes: t s, lon deg, lat deg, ellipsoidal altitude m.
    origin_geodetic : (lon deg, lat deg, ellipsoidal h m) or None
        Origin of the odometry frame: from the origin topic, else anchored on the fixes
        (:func:`~uavnav.io.logseries.anchor_origin`).
    """

    def __init__(self, path, *, image_topic=None, camera_info_topic=None, odom_topic=None,
                 fix_topic=None, imu_topic=None, tf_topic=None, origin_topic=None,
                 intrinsics=None, camera_extrinsic=None):
        self.path = Path(path)
        self.files = log_files(self.path)
        overrides = {"image": image_topic, "camera_info": camera_info_topic, "odom": odom_topic,
                     "fix": fix_topic, "imu": imu_topic, "tf": tf_topic, "origin": origin_topic}
        intrinsics = parse_intrinsics(intrinsics) if isinstance(intrinsics, str) else intrinsics
        extrinsic = (parse_extrinsic(camera_extrinsic) if isinstance(camera_extrinsic, str)
                     else camera_extrinsic)
        scan = scan_log(self.files, overrides)
        self.damage: list[Damage] = scan.damage
        self.warnings: list[str] = scan.warnings
        self._inventory = Inventory(scan.topics, scan.selected, scan.damage, scan.has_summary, scan.messages)
        self.odometry: OdometrySeries = scan.odometry
        self.imu: ImuSeries = scan.imu
        self.fixes: np.ndarray = scan.fixes
        self.origin_geodetic = scan.origin
        if self.origin_geodetic is None:
            self.origin_geodetic = anchor_origin(self.fixes, self.odometry)
            if self.origin_geodetic is not None:
                self.warnings.append("no odometry origin topic: origin anchored on the GNSS fixes")
        # the camera, or why the log has none (raised when it is asked for)
        self._camera: CameraModel | None = None
        self._camera_error: InputError | None = None
        try:
            self._camera = camera_model(
                info=scan.camera_info, intrinsics=intrinsics, first_image=self._first_image(),
                T_base_cam=extrinsic, tfs=scan.tfs, base=self.odometry.base_frame,
                source=str(self.path), image_topic=self._need("image", "image"))
        except InputError as exc:
            self._camera_error = exc

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        return None

    # ------------------------------------------------------------------ what the log holds

    def inventory(self) -> Inventory:
        """Channels, types, counts, the topic selected for each role, and damage found."""
        return self._inventory

    @property
    def topics(self) -> dict[str, str | None]:
        """Topic selected for each role (``image``, ``camera_info``, ``odom``, ...)."""
        return dict(self._inventory.selected)

    def _need(self, role: str, what: str) -> str:
        topic = self._inventory.selected[role]
        if topic is None:
            raise InputError(f"{self.path}: no {what} topic found; {listing(self._inventory.topics)}")
        return topic

    @property
    def camera(self) -> CameraModel:
        """Intrinsics (of the undistorted frames) and extrinsic of the selected camera.

        Raises the reason when the log has none usable (no image topic, no camera info,
        no extrinsic: :func:`uavnav.io.camera.camera_model`).
        """
        if self._camera_error is not None:
            raise self._camera_error
        return self._camera

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Odometry stamps (M,) s and base_link positions (M, 3) ENU m (copies).

        Raises :class:`~uavnav.errors.InputError` when the log has no usable odometry.
        """
        self._need("odom", "odometry")
        od = self.odometry
        if od.t.size == 0:
            raise InputError(f"{self.path}: odometry topic {self.topics['odom']} has no usable messages")
        return od.t.copy(), od.p.copy()

    def map_frame(self, crs: str | None = None, geoid_offset: float = 0.0) -> LocalFrame | None:
        """LocalFrame of the odometry origin in ``crs`` (default: local tmerc at the origin)."""
        g = self.origin_geodetic
        if g is None:
            return None
        return LocalFrame(g[0], g[1], g[2], crs or local_tmerc(g[0], g[1]), geoid_offset)

    def count_images(self) -> int:
        """Messages on the image topic (0 without one)."""
        topic = self._inventory.selected.get("image")
        return next((t.count for t in self._inventory.topics if t.topic == topic), 0)

    # ------------------------------------------------------------------ images

    def _first_image(self):
        if self._inventory.selected.get("image") is None:
            return None
        for img, _t, fid in self._raw_images(limit=1):
            return img, fid
        return None

    def _raw_images(self, limit: int | None = None):
        """Raw images (decoded, not undistorted) in file order: (image, stamp, frame_id)."""
        topic = self._inventory.selected["image"]
        dec = Decoders()
        n = 0
        for ch, schema, msg in iter_records(self.files, [], StreamState()):
            if ch.topic != topic:
                continue
            d = dec.get(ch, schema)
            if d is None:
                raise InputError(f"{topic}: cannot decode messages (encoding {ch.message_encoding!r})")
            try:
                m = d(msg.data)
                img = decode_image(m)
            except InputError:
                raise
            except Exception as exc:
                self.warnings.append(f"{topic}: bad image skipped ({type(exc).__name__})")
                continue
            yield img, stamp_of(m, msg.log_time), frame_id_of(m).lstrip("/")
            n += 1
            if limit is not None and n >= limit:
                return

    def images(self, max_frames: int | None = None) -> Iterator[ImageFrame]:
        """Undistorted images in stamp order, those inside the odometry's time span.

        Images outside the span, of another size, or too far out of order are skipped
        (counted in :attr:`warnings` when the iteration ends). ``max_frames`` stops after
        that many images.
        """
        self._need("image", "image")
        self._need("odom", "odometry")
        t_odom = self.odometry.t
        if t_odom.size < 2:
            raise InputError(f"{self.path}: odometry topic {self.topics['odom']} has fewer than "
                             "2 usable messages")
        cam = self.camera
        maps = cam.undistort_maps()  # to the pinhole cam.K that keeps the valid region
        heap: list = []
        last = -np.inf
        n_out = n_late = n_nopose = n_size = 0
        seq = 0

        def emit(item):
            nonlocal n_out, n_nopose, last
            stamp, _s, img, fid = item
            if not t_odom[0] <= stamp <= t_odom[-1]:
                n_nopose += 1
                return None
            last = stamp
            if maps is not None:
                img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR)
            fr = ImageFrame(n_out, stamp, img, fid or cam.frame_id)
            n_out += 1
            return fr

        try:
            for img, stamp, fid in self._raw_images():
                if img.shape != (cam.height, cam.width):
                    n_size += 1
                    continue
                if stamp <= last:
                    n_late += 1
                    continue
                heapq.heappush(heap, (stamp, seq, img, fid))
                seq += 1
                if len(heap) > _REORDER:
                    fr = emit(heapq.heappop(heap))
                    if fr is not None:
                        yield fr
                        if max_frames is not None and n_out >= max_frames:
                            return
            while heap:
                fr = emit(heapq.heappop(heap))
                if fr is not None:
                    yield fr
                    if max_frames is not None and n_out >= max_frames:
                        return
        finally:
            if n_late:
                self.warnings.append(f"{n_late} images arrived too far out of order (or duplicated) "
                                     "and were skipped")
            if n_nopose:
                self.warnings.append(f"{n_nopose} images outside the odometry time span were skipped")
            if n_size:
                self.warnings.append(f"{n_size} images with a different size were skipped")


def open_log(path: str | os.PathLike, **overrides) -> FlightLog:
    """Open a flight log (MCAP file or rosbag2 directory of MCAP files) and read it once.

    Keyword overrides: ``image_topic``, ``camera_info_topic``, ``odom_topic``, ``fix_topic``,
    ``imu_topic``, ``tf_topic``, ``origin_topic`` (topic names); ``intrinsics``
    (``"fx,fy,cx,cy[,k1,k2,p1,p2,k3]"`` or (K, dist)); ``camera_extrinsic``
    (``"x,y,z,qx,qy,qz,qw"`` or a (4,4) T_base_cam). Use as a context manager.

    Raises
    ------
    InputError
        No such file, not an MCAP file.
    ConfigError
        A bad override (its field: ``image_topic``, ``intrinsics``, ...).
    """
    return FlightLog(path, **overrides)
