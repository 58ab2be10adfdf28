"""Motion field and direct inverse depth with known camera motion, and their variances.

The measurement half of the vision stage (docs/method.md §2):

* **Motion field** (:func:`motion_field_matrices`): the image velocity of a scene point
  at normalised image coordinates x, u = rho A(x) t + B(x) omega, for inverse depth
  rho = 1/Z and camera velocity (t, omega).
* **Direct inverse depth with known motion** (Horn & Weldon 1988,
  :func:`direct_inverse_depth`): with the motion known from odometry, brightness
  constancy constrains only rho per pixel, solved by weighted least squares over a
  binomial window with Simoncelli et al.'s (1991) noise model n = sigma1 |grad I|^2 +
  sigma2 (:func:`simoncelli_noise`). The finite-motion, coarse-to-fine form the
  estimator uses is :class:`uavnav.vision.direct.DirectSolver`.
* **Variances** beyond the image term: the relative-pose error propagated through A(x)
  and B(x) (:func:`pose_variance`) and the occlusion-edge term (:func:`edge_variance`).

Frames and units: camera optical frame (x right, y down, z forward); normalised image
coordinates x = X/Z, y = Y/Z; rho in 1/m, its variances in 1/m^2; images in grey levels.
"""

from __future__ import annotations

import cv2
import numpy as np

BINOMIAL5 = np.array([1, 4, 6, 4, 1], np.float32) / 16.0  # Simoncelli's binomial window
BINOMIAL5_SQ = BINOMIAL5 * BINOMIAL5


def binomial_blur(a: np.ndarray, kernel: np.ndarray = BINOMIAL5) -> np.ndarray:
    """Separable window sum of ``a`` (float32) with ``kernel`` (default 5-tap binomial), border replicated."""
    return cv2.sepFilter2D(a, cv2.CV_32F, kernel, kernel, borderType=cv2.BORDER_REPLICATE)


def motion_field_matrices(x, y) -> tuple[np.ndarray, np.ndarray]:
    """A(x) and B(x) of the motion field u = (1/Z) A t + B omega (docs/method.md §2).

    Parameters
    ----------
    x, y : array_like, same shape S
        Normalised image coordinates (x = X/Z, y = Y/Z, camera optical frame).

    Returns
    -------
    A, B : (*S, 2, 3) arrays. ``A = [[-1, 0, x], [0, -1, y]]``,
    ``B = [[xy, -(1+x^2), y], [1+y^2, -xy, -x]]``; t is the camera's linear velocity
    (m/s) and omega its angular velocity (rad/s), both in the camera frame, so that the
    scene moves by -t - omega x X relative to the camera.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    o, z = np.ones_like(x), np.zeros_like(x)
    A = np.stack([np.stack([-o, z, x], -1), np.stack([z, -o, y], -1)], -2)
    B = np.stack([np.stack([x * y, -(1 + x * x), y], -1), np.stack([1 + y * y, -x * y, -x], -1)], -2)
    return A, B


def motion_field(x, y, rho, t, omega) -> np.ndarray:
    """Image velocity (normalised units per second), shape (*S, 2): rho A t + B omega."""
    A, B = motion_field_matrices(x, y)
    return np.asarray(rho, float)[..., None] * (A @ np.asarray(t, float)) + B @ np.asarray(omega, float)


def simoncelli_noise(grad_sq, sigma1: float, sigma2: float):
    """Simoncelli, Adelson & Heeger (1991) noise variance n = sigma1 |grad E|^2 + sigma2."""
    return sigma1 * grad_sq + sigma2


def gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scharr derivatives in grey levels per pixel, float32."""
    im = np.asarray(image, np.float32)
    gx = cv2.Scharr(im, cv2.CV_32F, 1, 0, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Scharr(im, cv2.CV_32F, 0, 1, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


def direct_inverse_depth(Ex, Ey, Et, x, y, t, omega, *, sigma1: float = 0.08, sigma2: float = 1.0):
    """Differential direct inverse depth with known motion (Horn & Weldon; docs/method.md §2).

    ``E_t + v.omega + rho (s.t) = 0`` with s = A^T grad E = (-E_x, -E_y, x E_x + y E_y)
    and v = B^T grad E, solved by weighted least squares over a 5x5 binomial window W,
    each pixel weighted by 1/n (Simoncelli noise model). Gradients are per unit of the
    normalised coordinates (i.e. pixel gradients times the focal length).

    Parameters
    ----------
    Ex, Ey, Et : (H, W) image derivatives (grey levels per normalised unit, per second).
    x, y : (H, W) normalised coordinates; t, omega : (3,) camera velocity (m/s, rad/s).

    Returns
    -------
    rho_hat, var_rho : (H, W) float32 (1/m, 1/m^2); NaN where sum w (s.t)^2 == 0.
    The variance is the weighted-least-squares sandwich variance.
    """
    Ex, Ey, Et = (np.asarray(a, np.float32) for a in (Ex, Ey, Et))
    t = np.asarray(t, float)
    w = np.asarray(omega, float)
    st = -Ex * t[0] - Ey * t[1] + (x * Ex + y * Ey) * t[2]
    vw = (x * y * Ex + (1 + y * y) * Ey) * w[0] + (-(1 + x * x) * Ex - x * y * Ey) * w[1] \
        + (y * Ex - x * Ey) * w[2]
    n = simoncelli_noise(Ex * Ex + Ey * Ey, sigma1, sigma2).astype(np.float32)
    den = binomial_blur((st * st / n).astype(np.float32))
    num = binomial_blur((st * (Et + vw) / n).astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = -num / den
        var = binomial_blur((st * st / n).astype(np.float32), BINOMIAL5_SQ) / (den * den)
    bad = ~(den > 1e-12 * max(float(np.max(den)), 1e-30))
    rho[bad] = np.nan
    var[bad] = np.nan
    return rho, var


def pose_variance(x, y, gx, gy, rho, sigma_t: float, sigma_r: float,
                  rotation_cov: np.ndarray | None = None) -> np.ndarray:
    """Variance of rho caused by the error of the relative camera motion.

    An error dT of the translation moves the predicted image point by rho A(x) dT, an
    error dtheta of the rotation by B(x) dtheta (normalised units). Only the component
    along the depth-sensitive direction g = d x / d rho changes rho:
    d rho = -g.(flow error)/|g|^2, so
    var = (rho^2 sigma_t^2 |A^T g|^2 + sigma_r^2 |B^T g|^2) / |g|^4 (isotropic errors).

    Parameters
    ----------
    x, y : normalised coordinates; gx, gy : components of g (normalised units per 1/m);
    rho : inverse depth (1/m); sigma_t (m), sigma_r (rad): std of the frame-to-frame
    translation and rotation errors; rotation_cov : (3, 3) rad^2, optional, the rotation
    error's full covariance (e.g. after refinement from the images, where the axis the
    images cannot see keeps a larger error), used instead of sigma_r:
    var_r = (B^T g)^T C (B^T g) / |g|^4.
    """
    g2 = gx * gx + gy * gy
    at2 = gx * gx + gy * gy + (x * gx + y * gy) ** 2          # |A^T g|^2
    b0 = x * y * gx + (1 + y * y) * gy
    b1 = -(1 + x * x) * gx - x * y * gy
    b2 = y * gx - x * gy
    if rotation_cov is None:
        bt2 = (b0 * b0 + b1 * b1 + b2 * b2) * np.float32(sigma_r**2)    # sigma_r^2 |B^T g|^2
    else:
        C = np.asarray(rotation_cov, float).tolist()  # Python floats keep float32 arrays float32
        bt2 = (C[0][0] * b0 * b0 + C[1][1] * b1 * b1 + C[2][2] * b2 * b2
               + 2 * (C[0][1] * b0 * b1 + C[0][2] * b0 * b2 + C[1][2] * b1 * b2))
    # no parallax (g -> 0, e.g. hovering): the variance is infinite, not an error
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return (rho * rho * sigma_t**2 * at2 + bt2) / (g2 * g2)


def edge_variance(rho: np.ndarray, radius: int, scale: float, min_jump: float,
                  var: np.ndarray | None = None, noise_gate: float = 5.0,
                  near_radius: int = 0) -> np.ndarray:
    """Inverse-depth variance at occlusion edges, (scale * local range of rho)^2.

    Near a depth discontinuity the windowed, coarse-to-fine estimate mixes the two
    surfaces: the textured foreground bleeds several pixels onto the background as a
    ramp (measured on the simulator: background pixels within 2 px of an edge carry
    the foreground depth, 66 % of them more than 3 sigma off). The error is systematic,
    the same in every frame, so fusing frames does not reduce it and the least-squares
    variance does not see it. Such a pixel's depth is only known to lie within the range
    of its neighbourhood: where the range of rho over the (2 radius + 1)^2 window exceeds
    ``min_jump`` times its largest value (a depth jump of that fraction: a discontinuity,
    not the trend of a slanted surface) plus ``noise_gate`` times the pixel's own sigma
    (the range of the window's random errors alone, about +-2.5 sigma for 81 pixels),
    ``scale`` 0.5 puts the whole range within 2 sigma.

    The bleeding goes one way, from the near surface onto the far one: with shiftable
    windows (:func:`shiftable_windows`) a pixel on the near side of a jump is measured by
    a window on its own surface. With ``near_radius`` > 0, pixels on the near side (rho in
    the top quarter of the neighbourhood's range) take the range over the smaller
    (2 near_radius + 1)^2 window instead, so the obstacle's own rays at its silhouette keep
    a usable sigma while the background beside it stays vague.

    Parameters
    ----------
    rho : (H, W) inverse depth (1/m), NaN where unknown (ignored in the window).
    radius : int, pixels (0 disables the term). scale, min_jump, noise_gate : float.
    near_radius : int, pixels (0: the near side as the far side).
    var : (H, W) variance of rho (1/m^2), optional: the noise gate.

    Returns
    -------
    (H, W) float32 variance (1/m^2).
    """
    if radius <= 0 or scale <= 0:
        return np.zeros(rho.shape, np.float32)
    fin = np.isfinite(rho)
    r_hi = np.where(fin, rho, -np.inf).astype(np.float32)
    r_lo = np.where(fin, rho, np.inf).astype(np.float32)
    noise = None if var is None else np.float32(noise_gate) * np.sqrt(np.asarray(var, np.float32))

    def jumps(r):
        kern = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        hi, lo = cv2.dilate(r_hi, kern), cv2.erode(r_lo, kern)
        with np.errstate(invalid="ignore", over="ignore"):
            spread = np.where(fin, hi - lo, 0.0).astype(np.float32)
            gate = np.float32(min_jump) * hi if noise is None else np.float32(min_jump) * hi + noise
            jump = spread > gate
        spread[~jump] = 0.0
        return spread, jump, hi

    spread, jump, hi = jumps(radius)
    if 0 < near_radius < radius:
        with np.errstate(invalid="ignore"):
            near = jump & (hi - rho < np.float32(0.25) * spread)
        if near.any():
            small = jumps(near_radius)[0]
            spread[near] = small[near]
    return (np.float32(scale) * spread) ** 2


def pixel_grid(K: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Normalised coordinates (x, y), each (H, W) float32, of the pixel centres of an image ``shape``."""
    h, w = shape
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)
    x = (u - float(K[0, 2])) / float(K[0, 0])
    y = (v - float(K[1, 2])) / float(K[1, 1])
    return np.broadcast_to(x[None, :], shape).copy(), np.broadcast_to(y[:, None], shape).copy()

