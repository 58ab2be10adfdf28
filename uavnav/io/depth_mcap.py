"""Depth outputs: ``depth.mcap`` (ROS 2, CDR) and the image | depth | sigma PNG panels.

``depth.mcap`` holds, per input image (same ``header.stamp`` and ``frame_id`` as the
camera image, so Foxglove shows them side by side):

=====================  ===========================  =========================================
topic                  type                         content
=====================  ===========================  =========================================
/depth/image           sensor_msgs/msg/Image        32FC1, depth Z in metres along the optical
                                                    axis; NaN where there is no estimate
/depth/std             sensor_msgs/msg/Image        32FC1, standard deviation of Z (m); NaN idem
/depth/camera_info     sensor_msgs/msg/CameraInfo   intrinsics of the depth images (undistorted)
/depth/camera_pose     geometry_msgs/msg/PoseStamped camera optical frame in ``map`` (the map
                                                    frame: x, y in the map CRS, z m AMSL)
/tf                    tf2_msgs/msg/TFMessage       ``map`` -> camera frame, same pose
=====================  ===========================  =========================================

The map CRS is stored in the MCAP metadata record ``uavnav`` (key ``map_crs``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.fileio import AtomicSink, atomic_path
from uavnav.io.ros2msgs import camera_info, msgdef

# depth.mcap's schema texts (main bodies package-qualified, see uavnav.io.ros2msgs)
IMAGE_MSGDEF = msgdef("sensor_msgs/msg/Image", qualified=True)
CAMERA_INFO_MSGDEF = msgdef("sensor_msgs/msg/CameraInfo", qualified=True)
POSE_STAMPED_MSGDEF = msgdef("geometry_msgs/msg/PoseStamped", qualified=True)
TF_MSGDEF = msgdef("tf2_msgs/msg/TFMessage", qualified=True, order=(
    "geometry_msgs/TransformStamped", "geometry_msgs/Transform", "geometry_msgs/Vector3",
    "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"))


def _stamp(t: float) -> dict:
    sec = int(np.floor(t))
    return {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000}


def _ns(t: float) -> int:
    return max(int(round(t * 1e9)), 0)


class DepthMcapSink(AtomicSink):
    """Sink writing ``depth.mcap`` (see module docstring). Atomic: complete or absent.

    Use as a context manager; call :meth:`update` per frame with
    (stamp s, depth (H, W) m, var (H, W) m^2, K (3, 3), T_map_cam (4, 4), pose_cov).
    """

    def __init__(self, path, *, frame_id: str = "camera_optical", map_frame: str = "map",
                 metadata: dict | None = None):
        super().__init__()
        self.path = Path(path)
        self.frame_id = frame_id
        self.map_frame = map_frame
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
        meta = {"content": "per-pixel depth Z (m, optical axis) and its standard deviation (m)",
                "estimator": "direct inverse depth with known motion + per-pixel Kalman filter "
                             "(Sinopoli et al. 2001; docs/method.md section 2)"}
        meta.update({k: str(v) for k, v in (metadata or {}).items()})
        self._w.add_metadata("uavnav", meta)

    def _image(self, header, a: np.ndarray) -> dict:
        a = np.ascontiguousarray(a, dtype="<f4")
        h, w = a.shape
        return {"header": header, "height": h, "width": w, "encoding": "32FC1", "is_bigendian": 0,
                "step": 4 * w, "data": a.tobytes()}

    def update(self, stamp: float, depth, var, K, T_map_cam, pose_cov=None, frame_id=None) -> None:
        fid = frame_id or self.frame_id
        header = {"stamp": _stamp(stamp), "frame_id": fid}
        ns = _ns(stamp)
        depth = np.asarray(depth, np.float32)
        std = np.sqrt(np.asarray(var, np.float32))
        h, w = depth.shape
        w_ = self._w
        w_.write_message("/depth/image", self._schemas["image"], self._image(header, depth), ns, ns)
        w_.write_message("/depth/std", self._schemas["image"], self._image(header, std), ns, ns)
        w_.write_message("/depth/camera_info", self._schemas["info"], camera_info(header, w, h, K), ns, ns)
        T = np.asarray(T_map_cam, float)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        qd = {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}
        mh = {"stamp": _stamp(stamp), "frame_id": self.map_frame}
        w_.write_message("/depth/camera_pose", self._schemas["pose"], {
            "header": mh, "pose": {"position": {"x": T[0, 3], "y": T[1, 3], "z": T[2, 3]},
                                   "orientation": qd}}, ns, ns)
        w_.write_message("/tf", self._schemas["tf"], {"transforms": [{
            "header": mh, "child_frame_id": fid,
            "transform": {"translation": {"x": T[0, 3], "y": T[1, 3], "z": T[2, 3]},
                          "rotation": qd}}]}, ns, ns)
        self.frames += 1

    __call__ = update

    def close(self) -> dict:
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._stack.close()
        return {"depth_frames": self.frames, "path": str(self.path)}


class PanelRecorder:
    """Keeps a few (image, depth, sigma) frames and writes them as a PNG of panels."""

    def __init__(self, path, n_total: int, n_panels: int = 4):
        self.path = Path(path)
        n_total = max(int(n_total), 1)
        self.want = set(np.unique(np.linspace(0, n_total - 1, n_panels + 1)[1:].round().astype(int)))
        self.rows: list[tuple] = []
        self.i = 0

    def offer(self, stamp, image, depth, var) -> None:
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
        axes[i, 0].set_title(f"image t={stamp:.2f} s")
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
