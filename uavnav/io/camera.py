"""The camera of a flight log: intrinsics of the undistorted images and the extrinsic ``T_base_cam``.

Intrinsics come from the first ``CameraInfo`` / ``foxglove.CameraCalibration`` message
or from the setting ``intrinsics`` (``"fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]"``, pixels); the
extrinsic from the tf tree (``base_link`` -> the image's ``frame_id``, an optical
frame: x right, y down, z forward) or from the setting ``camera_extrinsic``
(``"x,y,z,qx,qy,qz,qw"`` or ``"x,y,z,roll,pitch,yaw"``, m and rad, like
``static_transform_publisher``). A bad or missing one raises
:class:`~uavnav.errors.ConfigError` naming that setting.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.errors import ConfigError, InputError
from uavnav.io.logmessages import frame_id_of

#: tf frames taken as the world (ENU) root: a camera chain stops below them.
ENU_ROOTS = {"odom", "map", "world", "earth", "enu"}


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera of the (undistorted) images.

    K : (3, 3) intrinsics in pixels of the undistorted images; dist : plumb_bob distortion
    coefficients of the raw images (OpenCV order k1, k2, p1, p2, k3); width, height :
    pixels; T_base_cam : (4, 4) camera optical frame -> base_link (m); K_raw : (3, 3) the
    raw images' intrinsics (the log's K; equal to K without distortion).
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_base_cam: np.ndarray
    frame_id: str = "camera_optical"
    K_raw: np.ndarray | None = None

    @property
    def distorted(self) -> bool:
        return bool(self.dist.size and np.any(self.dist))

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray] | None:
        """OpenCV remap tables raw -> undistorted images (``cv2.remap``), None without distortion."""
        if not self.distorted:
            return None
        import cv2

        return cv2.initUndistortRectifyMap(self.K_raw, self.dist, None, self.K, (self.width, self.height),
                                           cv2.CV_16SC2)


def undistorted_matrix(K: np.ndarray, dist: np.ndarray, width: int, height: int) -> np.ndarray:
    """Intrinsics (3, 3) of the undistorted images of a plumb_bob camera, same size.

    The largest field of view whose every pixel images inside the raw frame
    (``cv2.getOptimalNewCameraMatrix`` with alpha 0): no invalid border, and with barrel
    distortion (k1 < 0) a wider view than the raw ``K`` would keep.
    """
    import cv2

    if not np.any(dist):
        return np.asarray(K, float).copy()
    Kn, _roi = cv2.getOptimalNewCameraMatrix(np.asarray(K, float), np.asarray(dist, float), (width, height),
                                             0.0, (width, height), centerPrincipalPoint=False)
    return np.asarray(Kn, float)


def parse_intrinsics(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]`` (pixels) -> K (3,3), dist (5,)."""
    try:
        v = [float(s) for s in text.replace(" ", "").split(",") if s]
    except ValueError:
        raise ConfigError("intrinsics", f"{text!r}: expected fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]") from None
    if len(v) not in (4, 8, 9):
        raise ConfigError("intrinsics", f"{text!r}: expected 4, 8 or 9 numbers")
    K = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
    dist = np.zeros(5)
    dist[: len(v) - 4] = v[4:]
    return K, dist


def parse_extrinsic(text: str) -> np.ndarray:
    """``x,y,z,qx,qy,qz,qw`` or ``x,y,z,roll,pitch,yaw`` (m, rad; camera optical frame in
    base_link, like ``static_transform_publisher``) -> T_base_cam (4,4)."""
    try:
        v = [float(s) for s in text.replace(" ", "").split(",") if s]
    except ValueError:
        raise ConfigError("camera_extrinsic", f"{text!r}: not numbers") from None
    T = np.eye(4)
    if len(v) == 7:
        q = np.array(v[3:])
        if np.linalg.norm(q) < 1e-9:
            raise ConfigError("camera_extrinsic", "zero quaternion")
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
    elif len(v) == 6:
        T[:3, :3] = Rotation.from_euler("xyz", v[3:]).as_matrix()
    else:
        raise ConfigError("camera_extrinsic", f"{text!r}: expected 6 or 7 numbers")
    T[:3, 3] = v[:3]
    return T


def extrinsic_from_tf(tfs: Mapping[tuple[str, str], np.ndarray], base: str, cam_frame: str) -> np.ndarray:
    """T_base_cam (4, 4) from the tf tree ``tfs`` ((parent, child) -> T_parent_child).

    ``base`` is the odometry's child frame ('' when the odometry does not name it: the
    root of the camera's chain). Raises :class:`ConfigError` (``camera_extrinsic``) when
    the tree does not link the two.
    """
    parents = {c: (p, T) for (p, c), T in tfs.items()}

    def chain(frame):  # T_root_frame and the root
        T = np.eye(4)
        seen = set()
        while frame in parents and frame not in seen:
            seen.add(frame)
            p, Tpc = parents[frame]
            if p in ENU_ROOTS:
                break
            T = Tpc @ T
            frame = p
        return frame, T

    root, T_root_cam = chain(cam_frame)
    if cam_frame == base:
        return np.eye(4)
    if not base:
        base = root
    if base == root and (cam_frame in parents):
        return T_root_cam
    if base in parents or base == root:
        rb, T_rb = chain(base)
        if rb == root:
            return np.linalg.inv(T_rb) @ T_root_cam
    raise ConfigError("camera_extrinsic", f"no transform from {base or 'base_link'} to {cam_frame} in "
                      "the tf topics; give x,y,z,qx,qy,qz,qw")


#: Focal lengths (pixels) outside (MIN_FOCAL_PX, MAX_FOCAL_FACTOR x image width) are not a pinhole
#: camera: > 1000 x width is a field of view under 0.06 deg, a telescope.
MIN_FOCAL_PX = 1.0
MAX_FOCAL_FACTOR = 1000.0


def check_intrinsics(K: np.ndarray, width: int, height: int, what: str) -> None:
    """Refuse intrinsics no camera has: non-finite, focal lengths <= 0 or absurd, principal point off-image.

    Raises :class:`~uavnav.errors.ConfigError` (``intrinsics``).
    """
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    vals = f"fx={fx:g}, fy={fy:g}, cx={cx:g}, cy={cy:g} px"
    if not np.all(np.isfinite([fx, fy, cx, cy])):
        raise ConfigError("intrinsics", f"{what}: not finite ({vals})")
    top = MAX_FOCAL_FACTOR * max(width, height)
    if not (MIN_FOCAL_PX <= fx <= top and MIN_FOCAL_PX <= fy <= top):
        raise ConfigError("intrinsics", f"{what}: focal lengths must be positive pixels up to {top:g} "
                                        f"({MAX_FOCAL_FACTOR:g} x the image size), got {vals}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise ConfigError("intrinsics", f"{what}: the principal point must lie inside the {width}x{height} "
                                        f"image, got {vals}")


def camera_model(*, info, intrinsics: tuple[np.ndarray, np.ndarray] | None, first_image,
                 T_base_cam: np.ndarray | None, tfs: Mapping[tuple[str, str], np.ndarray], base: str,
                 source: str, image_topic: str) -> CameraModel:
    """The camera of the log's image topic.

    Parameters
    ----------
    info : CameraInfo / CameraCalibration message or None
    intrinsics : (K (3, 3), dist (5,)) overriding ``info``, or None
    first_image : ((H, W) image, frame id) of the topic's first decodable image, or None
    T_base_cam : (4, 4) extrinsic overriding the tf tree, or None
    tfs, base : the tf tree and the odometry's child frame (:func:`extrinsic_from_tf`)
    source, image_topic : the log's path and image topic, for the messages

    Raises
    ------
    ConfigError
        ``intrinsics``: no usable camera info; ``camera_extrinsic``: no tf link.
    InputError
        No decodable image.
    """
    width = height = 0
    frame_id = ""
    if intrinsics is not None:
        K, dist = intrinsics
    elif info is not None:
        if hasattr(info, "k"):
            K = np.asarray(info.k, float).reshape(3, 3)
            dist = np.asarray(info.d, float)
        else:
            K = np.asarray(info.K, float).reshape(3, 3)
            dist = np.asarray(info.D, float)
        model = getattr(info, "distortion_model", "")
        if dist.size and np.any(dist) and model not in ("plumb_bob", "rational_polynomial", ""):
            raise ConfigError("intrinsics", f"camera distortion model {model!r} not supported "
                              "(plumb_bob or rational_polynomial); give fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]")
        if K[0, 0] <= 0:
            raise ConfigError("intrinsics", "the camera info has no intrinsics (K is zero); "
                              "give fx,fy,cx,cy")
        width, height = int(info.width), int(info.height)
        frame_id = frame_id_of(info)
    else:
        raise ConfigError("intrinsics", f"{source}: no camera info topic found for {image_topic}; "
                          "give fx,fy,cx,cy")
    if first_image is not None:
        img, fid = first_image
        height, width = img.shape
        frame_id = fid or frame_id
    if width <= 0 or height <= 0:
        raise InputError(f"{image_topic}: no decodable image")
    check_intrinsics(K, width, height, "given" if intrinsics is not None else f"{source} camera info")
    frame_id = (frame_id or "camera_optical").lstrip("/")
    if T_base_cam is None:
        T_base_cam = extrinsic_from_tf(tfs, base, frame_id)
    dist = np.zeros(5) if dist.size == 0 else np.asarray(dist, float)
    K_und = undistorted_matrix(K, dist, width, height)
    return CameraModel(K_und, dist, width, height, np.asarray(T_base_cam, float), frame_id, K_raw=K)
