"""Depth outputs: ``depth.mcap`` (ROS 2, CDR), the Foxglove layout and the image | depth | sigma PNGs.

``depth.mcap`` holds, per input image (same ``header.stamp``, to the nanosecond, and
``frame_id`` as the camera image, so Foxglove shows and syncs them side by side):

=====================  ===========================  =========================================
topic                  type                         content
=====================  ===========================  =========================================
/depth/image           sensor_msgs/msg/Image        32FC1, depth Z in metres along the optical
                                                    axis; NaN where there is no estimate
/depth/std             sensor_msgs/msg/Image        32FC1, standard deviation of Z (m); NaN idem
/depth/camera_info     sensor_msgs/msg/CameraInfo   intrinsics of the depth images (undistorted)
/depth/camera_pose     geometry_msgs/msg/PoseStamped camera optical frame in ``map``
/tf                    tf2_msgs/msg/TFMessage       ``map`` -> ``base_link`` per frame
/tf_static             tf2_msgs/msg/TFMessage       ``base_link`` -> camera frame (the log's extrinsic)
=====================  ===========================  =========================================

Frames (one tree with the flight log's and ``riskmap.mcap``'s, each frame one parent):
``map`` is the map CRS (x easting, y northing, z m AMSL) translated by ``map_origin`` — the
first camera position rounded down to whole metres, in the metadata record ``uavnav``
(keys ``map_crs``, ``map_origin`` = JSON [E, N, Z]) — so Foxglove gets small coordinates;
``riskmap.mcap`` uses the same origin (same rule, same first pose). ``base_link`` is the
vehicle (its parent here, the log's odometry frame has no tf parent in the log), the
camera frame its child as in the log's ``/tf_static``. Without an extrinsic the camera
frame hangs directly from ``map``.

:func:`write_foxglove_layout` writes ``foxglove_layout.json`` beside it: a 3D panel (the
risk-map voxels, the camera frame, map as the display frame) and the camera and depth images.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.fileio import AtomicSink, atomic_open, atomic_path
from uavnav.io.logmessages import stamp_ns
from uavnav.io.ros2msgs import camera_info, msgdef

# depth.mcap's schema texts (main bodies package-qualified, see uavnav.io.ros2msgs)
IMAGE_MSGDEF = msgdef("sensor_msgs/msg/Image", qualified=True)
CAMERA_INFO_MSGDEF = msgdef("sensor_msgs/msg/CameraInfo", qualified=True)
POSE_STAMPED_MSGDEF = msgdef("geometry_msgs/msg/PoseStamped", qualified=True)
TF_MSGDEF = msgdef("tf2_msgs/msg/TFMessage", qualified=True, order=(
    "geometry_msgs/TransformStamped", "geometry_msgs/Transform", "geometry_msgs/Vector3",
    "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"))

MAP_FRAME = "map"
LAYOUT_NAME = "foxglove_layout.json"


def map_origin(position) -> np.ndarray:
    """The ``map`` frame's origin in the map CRS for a first camera position (m): rounded down to metres."""
    return np.floor(np.asarray(position, float)[:3])


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _transform(parent: str, child: str, ns: int, T: np.ndarray) -> dict:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"header": {"stamp": _stamp(ns), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": {"x": T[0, 3], "y": T[1, 3], "z": T[2, 3]},
                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}


class DepthMcapSink(AtomicSink):
    """Sink writing ``depth.mcap`` and ``foxglove_layout.json`` (see module docstring). Atomic.

    Use as a context manager; call :meth:`update` per frame with
    (stamp s, depth (H, W) m, var (H, W) m^2, K (3, 3), T_map_cam (4, 4), pose_cov).
    A :class:`~uavnav.io.logmessages.Stamp` keeps the camera's stamp to the nanosecond.

    Parameters
    ----------
    path : path
        ``depth.mcap``; the layout goes beside it.
    frame_id : str
        The camera's optical frame (the images' ``frame_id``).
    T_base_cam : ndarray (4, 4), optional
        Camera optical frame -> ``base_frame`` (the log's extrinsic).
    base_frame : str
    metadata : dict, optional
        Extra entries of the ``uavnav`` metadata record (``image_topic`` names the camera
        topic in the layout).
    """

    def __init__(self, path, *, frame_id: str = "camera_optical", T_base_cam=None,
                 base_frame: str = "base_link", metadata: dict | None = None):
        super().__init__()
        self.path = Path(path)
        self.frame_id = frame_id
        self.base_frame = base_frame
        self.T_base_cam = None if T_base_cam is None else np.asarray(T_base_cam, float)
        self.origin: np.ndarray | None = None
        self.frames = 0
        from mcap_ros2.writer import Writer

        self._fh = self._open_output(self.path)
        self._w = Writer(self._fh)
        self._schemas = {
            "image": self._w.register_msgdef("sensor_msgs/msg/Image", IMAGE_MSGDEF),
            "info": self._w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_MSGDEF),
            "pose": self._w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED_MSGDEF),
            "tf": self._w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF),
        }
        self.meta = {"content": "per-pixel depth Z (m, optical axis) and its standard deviation (m)",
                     "estimator": "direct inverse depth with known motion + per-pixel Kalman filter "
                                  "(Sinopoli et al. 2001; docs/method.md section 2)",
                     "map_frame": "map: the map CRS translated by map_origin [E, N, Z] (m; z AMSL)"}
        self.meta.update({k: str(v) for k, v in (metadata or {}).items()})

    @classmethod
    def for_log(cls, path, log, metadata: dict | None = None) -> DepthMcapSink:
        """The sink for a :class:`~uavnav.io.flightlog.FlightLog`: its camera frame, extrinsic, base frame."""
        return cls(path, frame_id=log.camera.frame_id, T_base_cam=log.camera.T_base_cam,
                   base_frame=log.odometry.base_frame or "base_link", metadata=metadata)

    def _image(self, header, a: np.ndarray) -> dict:
        a = np.ascontiguousarray(a, dtype="<f4")
        h, w = a.shape
        return {"header": header, "height": h, "width": w, "encoding": "32FC1", "is_bigendian": 0,
                "step": 4 * w, "data": a.tobytes()}

    def update(self, stamp: float, depth, var, K, T_map_cam, pose_cov=None, frame_id=None) -> None:
        fid = frame_id or self.frame_id
        ns = max(stamp_ns(stamp), 0)
        header = {"stamp": _stamp(ns), "frame_id": fid}
        depth = np.asarray(depth, np.float32)
        std = np.sqrt(np.asarray(var, np.float32))
        h, w = depth.shape
        w_ = self._w
        T = np.array(T_map_cam, float)
        if self.origin is None:
            self.origin = map_origin(T[:3, 3])
            if self.T_base_cam is not None:
                w_.write_message("/tf_static", self._schemas["tf"], {"transforms": [
                    _transform(self.base_frame, fid, ns, self.T_base_cam)]}, ns, ns)
        T[:3, 3] -= self.origin
        w_.write_message("/depth/image", self._schemas["image"], self._image(header, depth), ns, ns)
        w_.write_message("/depth/std", self._schemas["image"], self._image(header, std), ns, ns)
        w_.write_message("/depth/camera_info", self._schemas["info"], camera_info(header, w, h, K), ns, ns)
        cam = _transform(MAP_FRAME, fid, ns, T)
        w_.write_message("/depth/camera_pose", self._schemas["pose"], {
            "header": cam["header"], "pose": {"position": cam["transform"]["translation"],
                                              "orientation": cam["transform"]["rotation"]}}, ns, ns)
        if self.T_base_cam is not None:
            tf = _transform(MAP_FRAME, self.base_frame, ns, T @ np.linalg.inv(self.T_base_cam))
        else:
            tf = cam
        w_.write_message("/tf", self._schemas["tf"], {"transforms": [tf]}, ns, ns)
        self.frames += 1

    __call__ = update

    def close(self) -> dict:
        if not self._closed:
            self._closed = True
            meta = dict(self.meta)
            if self.origin is not None:
                meta["map_origin"] = json.dumps(self.origin.tolist())
            self._w.add_metadata("uavnav", meta)
            self._w.finish()
            write_foxglove_layout(self.path.with_name(LAYOUT_NAME),
                                  meta.get("image_topic", "/camera/image_raw"), self.frame_id)
            self._stack.close()
        return {"depth_frames": self.frames, "path": str(self.path)}


def foxglove_layout(image_topic: str, camera_frame: str) -> dict:
    """A Foxglove layout: 3D panel (display frame ``map``; the risk-map voxels coloured by R, the
    camera's frame and track), the camera image and the depth image (turbo, 0-150 m)."""
    three_d = {
        "followMode": "follow-position", "followTf": camera_frame,
        "scene": {"transforms": {"showLabel": True}},
        "transforms": {f"frame:{f}": {"visible": True} for f in (MAP_FRAME, "base_link", camera_frame)},
        "topics": {
            "/riskmap/voxels": {"visible": True, "colorField": "risk", "colorMode": "colormap",
                                "colorMap": "turbo", "minValue": 0, "maxValue": 255},
            "/riskmap/trajectory": {"visible": True},
            "/depth/camera_pose": {"visible": True},
        },
        "cameraState": {"distance": 120, "perspective": True, "phi": 55, "thetaOffset": 45,
                        "target": [0, 0, 0], "targetOffset": [0, 0, 0], "fovy": 45, "near": 0.5, "far": 5000},
    }
    camera = {"imageMode": {"imageTopic": image_topic, "calibrationTopic": "/depth/camera_info"}}
    depth = {"imageMode": {"imageTopic": "/depth/image", "colorMode": "colormap", "colorMap": "turbo",
                           "minValue": 0, "maxValue": 150}}
    return {
        "configById": {"3D!uavnav": three_d, "Image!camera": camera, "Image!depth": depth},
        "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
        "layout": {"direction": "row", "splitPercentage": 60, "first": "3D!uavnav",
                   "second": {"direction": "column", "first": "Image!camera", "second": "Image!depth"}},
    }


def write_foxglove_layout(path, image_topic: str, camera_frame: str = "camera_optical") -> None:
    """Write :func:`foxglove_layout` as JSON (Foxglove: Layouts > Import from file), atomically."""
    with atomic_open(path, "w") as fh:
        json.dump(foxglove_layout(image_topic, camera_frame), fh, indent=1)
        fh.write("\n")


class PanelRecorder:
    """Keeps a few (image, depth, sigma) frames and writes them as a PNG of panels."""

    def __init__(self, path, n_total: int, n_panels: int = 4):
        self.path = Path(path)
        n_total = max(int(n_total), 1)
        self.want = set(np.unique(np.linspace(0, n_total - 1, n_panels + 1)[1:].round().astype(int)))
        self.rows: list[tuple] = []
        self.i = 0
        self.t0: float | None = None  # the first frame's stamp: the panels show times from it

    def offer(self, stamp, image, depth, var) -> None:
        if self.t0 is None:
            self.t0 = float(stamp)
        stamp = float(stamp) - self.t0
        if self.i in self.want or (self.i == max(self.want) and not self.rows):
            self.rows.append((stamp, np.asarray(image).copy(), np.asarray(depth).copy(),
                              np.sqrt(np.asarray(var))))
        self.i += 1

    def write(self) -> None:
        if not self.rows:
            return
        write_panels(self.path, self.rows)


def write_panels(path, rows) -> None:
    """PNG with one row per frame: image | depth (m) | sigma_Z (m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fin = np.concatenate([r[2][np.isfinite(r[2])] for r in rows] + [np.array([1.0])])
    dmax = float(np.percentile(fin, 98)) if fin.size > 1 else 1.0
    n = len(rows)
    fig, axes = plt.subplots(n, 3, figsize=(12, 3.2 * n), squeeze=False)
    for i, (stamp, img, depth, sig) in enumerate(rows):
        axes[i, 0].imshow(img, cmap="gray", vmin=0, vmax=255)
        axes[i, 0].set_title(f"image t = {stamp:.2f} s from the first frame")
        im = axes[i, 1].imshow(np.ma.masked_invalid(depth), cmap="turbo", vmin=0, vmax=dmax)
        cov = np.isfinite(depth).mean()
        axes[i, 1].set_title(f"depth Z (m), {100 * cov:.0f}% of pixels")
        fig.colorbar(im, ax=axes[i, 1], fraction=0.046)
        rel = sig / depth
        im = axes[i, 2].imshow(np.ma.masked_invalid(sig), cmap="magma",
                               vmin=0, vmax=max(float(np.nanpercentile(sig, 95)) if np.isfinite(sig).any()
                                                else 1.0, 1e-3))
        good = np.isfinite(rel) & (rel < 0.1)
        axes[i, 2].set_title(f"sigma_Z (m); sigma_Z/Z<10% on {100 * good.mean():.0f}%")
        fig.colorbar(im, ax=axes[i, 2], fraction=0.046)
        for a in axes[i]:
            a.set_axis_off()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
