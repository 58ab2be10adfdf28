"""Camera: pinhole intrinsics with plumb_bob lens distortion, the body-to-camera extrinsic.

The lens model is ROS's ``plumb_bob`` (OpenCV's 5-coefficient Brown-Conrady model): a ray
with normalised coordinates (x, y) = (X/Z, Y/Z), r^2 = x^2 + y^2, is imaged at

    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx,  v = fy y_d + cy

(Brown 1966; OpenCV ``projectPoints``). The renderer casts each pixel's ray through the
inverse of this map (:meth:`PinholeCamera.pixel_rays`, Newton iterations), so a distorted
image is rendered as the lens would image the scene.

Frames:

* camera optical frame: x right, y down, z forward (along the optical axis), metres;
* body frame ``base_link``: FLU (x forward, y left, z up, REP 103);
* pixel coordinates (u, v): u to the right, v down, origin at the centre of the
  top-left pixel (so the principal point of a centred camera is ((W-1)/2, (H-1)/2)).

Transforms ``T_a_b`` (4x4) map points in frame b to frame a: ``p_a = T_a_b @ p_b``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole camera with ``plumb_bob`` distortion (module docstring; zeros = ideal pinhole).

    Attributes
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float
        Principal point, pixels.
    dist : (5,) float
        Distortion coefficients k1, k2, p1, p2, k3 (OpenCV / ROS ``D`` order).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        d = tuple(float(x) for x in self.dist) + (0.0,) * (5 - len(self.dist))
        if len(d) != 5:
            raise ValueError("dist holds 5 coefficients k1, k2, p1, p2, k3")
        object.__setattr__(self, "dist", d)

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float, dist=(0.0,) * 5) -> PinholeCamera:
        """Square pixels, centred principal point, horizontal field of view in degrees.

        The focal length is that of the ideal pinhole with this field of view; with
        distortion the true field of view differs by the lens's radial scaling at the edge.
        """
        if not (1.0 < hfov_deg < 179.0):
            raise ValueError("horizontal field of view must be in (1, 179) degrees")
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(int(width), int(height), float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0,
                   tuple(dist))

    @property
    def distorted(self) -> bool:
        return any(self.dist)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised ideal coordinates (..., 2) -> normalised distorted coordinates (..., 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = np.asarray(xy, float)[..., 0], np.asarray(xy, float)[..., 1]
        r2 = x * x + y * y
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return np.stack([x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                         y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)

    def undistort(self, xy_d: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Inverse of :meth:`distort` by Newton's method on the 2x2 Jacobian, (..., 2).

        Converges to < 1e-12 in a few iterations wherever the model is monotonic (the
        image of any real lens); starts from the distorted point.
        """
        xd = np.asarray(xy_d, float)
        if not self.distorted:
            return xd.copy()
        k1, k2, p1, p2, k3 = self.dist
        p = xd.copy()
        for _ in range(iterations):
            x, y = p[..., 0], p[..., 1]
            r2 = x * x + y * y
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d rad / d r2
            f = self.distort(p) - xd
            jxx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
            jyy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
            jxy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y  # = d x_d / dy = d y_d / dx
            det = jxx * jyy - jxy * jxy
            step = np.stack([(jyy * f[..., 0] - jxy * f[..., 1]) / det,
                             (jxx * f[..., 1] - jxy * f[..., 0]) / det], axis=-1)
            p = p - step
            if np.nanmax(np.abs(step)) < 1e-13:
                break
        return p

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov(self) -> float:
        """Horizontal field of view, radians."""
        return 2.0 * np.arctan(self.width / (2.0 * self.fx))

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) ray directions in the optical frame with z = 1 (not unit length).

        The ray each pixel centre images: its distorted normalised coordinates mapped
        through the inverse lens model (:meth:`undistort`).
        """
        u = np.arange(self.width, dtype=np.float64)
        v = np.arange(self.height, dtype=np.float64)
        uu, vv = np.meshgrid(u, v)
        xy = self.undistort(np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy], axis=-1))
        return np.concatenate([xy, np.ones_like(uu)[..., None]], axis=-1)

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (..., 3) optical-frame points through the lens; (..., 2) pixels and (...,) depth z."""
        p = np.asarray(p_cam, dtype=float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = self.distort(np.stack([p[..., 0] / z, p[..., 1] / z], axis=-1))
        return np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], axis=-1), z

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(..., 2) pixels and (...,) depth along the optical axis to (..., 3) optical-frame points."""
        uv = np.asarray(uv, dtype=float)
        d = np.asarray(depth, dtype=float)
        xy = self.undistort(np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy],
                                     axis=-1))
        return np.stack([xy[..., 0] * d, xy[..., 1] * d, d], axis=-1)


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
