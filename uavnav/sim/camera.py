"""Pinhole camera: intrinsics, the body-to-camera extrinsic, projections.

Frames:

* camera optical frame: x right, y down, z forward (along the optical axis), metres;
* body frame ``base_link``: FLU (x forward, y left, z up, REP 103);
* pixel coordinates (u, v): u to the right, v down, origin at the centre of the
  top-left pixel (so the principal point of a centred camera is ((W-1)/2, (H-1)/2)).

Transforms ``T_a_b`` (4x4) map points in frame b to frame a: ``p_a = T_a_b @ p_b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Ideal pinhole camera (no distortion; ``plumb_bob`` with zero coefficients).

    Attributes
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float
        Principal point, pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point, horizontal field of view in degrees."""
        if not (1.0 < hfov_deg < 179.0):
            raise ValueError("horizontal field of view must be in (1, 179) degrees")
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(int(width), int(height), float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov(self) -> float:
        """Horizontal field of view, radians."""
        return 2.0 * np.arctan(self.width / (2.0 * self.fx))

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) ray directions in the optical frame with z = 1 (not unit length)."""
        u = np.arange(self.width, dtype=np.float64)
        v = np.arange(self.height, dtype=np.float64)
        uu, vv = np.meshgrid(u, v)
        return np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy, np.ones_like(uu)], axis=-1)

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (..., 3) optical-frame points; returns (..., 2) pixels and (...,) depth z."""
        p = np.asarray(p_cam, dtype=float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)
        return uv, z

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(..., 2) pixels and (...,) depth along the optical axis to (..., 3) optical-frame points."""
        uv = np.asarray(uv, dtype=float)
        d = np.asarray(depth, dtype=float)
        x = (uv[..., 0] - self.cx) / self.fx * d
        y = (uv[..., 1] - self.cy) / self.fy * d
        return np.stack([x, y, d], axis=-1)


# Optical frame axes expressed in FLU body axes for a camera looking straight forward:
# optical x (right) = -body y, optical y (down) = -body z, optical z (forward) = body x.
R_FLU_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def base_to_camera(pitch_down_deg: float, offset_flu=(0.15, 0.0, -0.05)) -> np.ndarray:
    """Extrinsic ``T_base_cam`` (4x4): camera optical frame -> body frame (FLU).

    Parameters
    ----------
    pitch_down_deg : float
        Depression of the optical axis below the body's x axis, degrees (positive
        looks down).
    offset_flu : (3,) float
        Position of the optical centre in the body frame, metres.
    """
    a = np.radians(pitch_down_deg)
    # A positive rotation about body +y (left) turns +x (forward) towards -z (down).
    ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    t = np.eye(4)
    t[:3, :3] = ry @ R_FLU_OPTICAL
    t[:3, 3] = offset_flu
    return t


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_cam`` (4x4) for a camera at ``eye`` whose optical axis points at ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t
