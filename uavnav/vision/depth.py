"""Per-pixel depth with an error variance from an image sequence with known camera motion.

The paper's vision stage (Sinopoli et al. 2001, sec. 3): "multi-scale probabilistic
optical flow modified to recover depth", Kalman-filtered over frames. Implemented as
(REFERENCE.md section 2):

1. **Motion field** (:func:`motion_field_matrices`): u = rho A(x) t + B(x) omega.
2. **Direct inverse depth with known motion** (Horn & Weldon 1988): with the camera
   motion known from odometry, brightness constancy constrains only the scalar rho per
   pixel. :func:`direct_inverse_depth` is the differential form of REFERENCE 2
   (rho_hat = -sum w (s.t)(E_t + v.omega) / sum w (s.t)^2). :func:`solve_level` is its
   finite-motion form used by the estimator: the reference image is warped with the full
   rigid motion and the current rho (Lanczos resampling at the finest level), and the
   correction is solved by windowed weighted least squares on the linearised residual
   r + J (rho - rho_c), with
   J = grad I . d x/d rho (which tends to (A t) . grad I for small motion).
   Noise per pixel: Simoncelli et al. (1991) n = sigma1 |grad I|^2 + sigma2.
   **Shiftable windows** (:func:`shiftable_windows`): each pixel then takes the estimate
   of the best-fitting of its own window and the 4 windows ``shift_window`` px away, so a
   pixel beside an occlusion edge, or beside a patch where brightness constancy fails,
   is measured by a window that does not straddle it.
3. **Coarse to fine** (:mod:`uavnav.pyramid`): Gaussian pyramid, warp by the current
   estimate, solve for the correction at each level; the coarsest level is initialised by
   the Kalman prediction or, where there is none, by a short plane sweep.
4. **Kalman filter over frames** (Matthies, Kanade, Szeliski 1989) on rho per pixel:
   predict by forward-warping the previous map with the known motion
   (rho' = rho / (r3.x + rho T_z); z-buffered splat and exact resampling, compiled with
   numba), variance through d rho'/d rho, inflated; update with
   the new measurement (:func:`kalman_update`). The measurement compares the current
   image with the one ``reference_lag`` frames back (default 2), not the previous one:
   far pixels, with a fraction of a pixel of parallax per frame in forward flight, get
   twice the parallax per measurement (median depth error at 40-80 m -20 %).
5. **Honest variance**: the image term is the weighted-least-squares sandwich variance,
   scaled up by the window's reduced chi-square (Birge ratio) where the fit is poor,
   plus the relative-pose noise propagated through A(x) and B(x) (:func:`pose_variance`),
   plus, in the reported variance, the occlusion-edge term (:func:`edge_variance`): near
   a depth discontinuity the estimate mixes the two surfaces, a systematic error that
   fusion does not reduce, so the pixel gets the neighbourhood's range of rho.
6. **Outliers**: a REMODE-style inlier model (Vogiatzis & Hernandez 2011, Pizzoli et al.
   2014): each measurement is an inlier N(rho, p + s^2) with probability pi = a/(a+b) or
   an outlier uniform on [0, rho_max]; measurements more likely outliers are not fused,
   Beta counts (a, b) track the inlier ratio and a pixel is re-initialised when b > a.

Frames and units: camera optical frame (x right, y down, z forward); depth Z in metres
along the optical axis, rho = 1/Z in 1/m, variances in m^2 and 1/m^2; images in grey
levels (0..255). ``T_world_cam`` (4, 4) maps camera points into any fixed world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from uavnav.vision.pyramid import Level, build_pyramid, coarse_to_fine

_K5 = np.array([1, 4, 6, 4, 1], np.float32) / 16.0  # Simoncelli's binomial window
_K5SQ = _K5 * _K5
_INTERPOLATION = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "lanczos": cv2.INTER_LANCZOS4}


# --------------------------------------------------------------------------- motion field


def motion_field_matrices(x, y) -> tuple[np.ndarray, np.ndarray]:
    """A(x) and B(x) of the motion field u = (1/Z) A t + B omega (REFERENCE 2).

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


def _blur(a: np.ndarray, kernel: np.ndarray = _K5) -> np.ndarray:
    return cv2.sepFilter2D(a, cv2.CV_32F, kernel, kernel, borderType=cv2.BORDER_REPLICATE)


def _blur64(a: np.ndarray) -> np.ndarray:
    return cv2.sepFilter2D(a, cv2.CV_64F, _K5.astype(np.float64), _K5.astype(np.float64),
                           borderType=cv2.BORDER_REPLICATE)


def gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scharr derivatives in grey levels per pixel, float32."""
    im = np.asarray(image, np.float32)
    gx = cv2.Scharr(im, cv2.CV_32F, 1, 0, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Scharr(im, cv2.CV_32F, 0, 1, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


def direct_inverse_depth(Ex, Ey, Et, x, y, t, omega, *, sigma1: float = 0.08, sigma2: float = 1.0):
    """Differential direct inverse depth with known motion (Horn & Weldon; REFERENCE 2).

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
    den = _blur((st * st / n).astype(np.float32))
    num = _blur((st * (Et + vw) / n).astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = -num / den
        var = _blur((st * st / n).astype(np.float32), _K5SQ) / (den * den)
    bad = ~(den > 1e-12 * max(float(np.max(den)), 1e-30))
    rho[bad] = np.nan
    var[bad] = np.nan
    return rho, var


def pose_variance(x, y, gx, gy, rho, sigma_t: float, sigma_r: float) -> np.ndarray:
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
    translation and rotation errors.
    """
    g2 = gx * gx + gy * gy
    at2 = gx * gx + gy * gy + (x * gx + y * gy) ** 2          # |A^T g|^2
    b0 = x * y * gx + (1 + y * y) * gy
    b1 = -(1 + x * x) * gx - x * y * gy
    b2 = y * gx - x * gy
    bt2 = b0 * b0 + b1 * b1 + b2 * b2                          # |B^T g|^2
    with np.errstate(divide="ignore", invalid="ignore"):
        return (rho * rho * sigma_t**2 * at2 + sigma_r**2 * bt2) / (g2 * g2)


# --------------------------------------------------------------------------- Kalman filter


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


def kalman_update(rho_prior, p_prior, rho_meas, var_meas):
    """Scalar Kalman update per pixel (Matthies-Kanade-Szeliski; REFERENCE 2).

    K = p/(p + s^2); rho+ = rho + K (rho_m - rho); p+ = p s^2 / (p + s^2).
    """
    k = p_prior / (p_prior + var_meas)
    return rho_prior + k * (rho_meas - rho_prior), p_prior * var_meas / (p_prior + var_meas)


def predict_inverse_depth(rho, R, T, x, y):
    """Inverse depth after the motion X' = R X + T (MKS predict), and its derivative.

    Returns rho' = rho / (r3.x~ + rho T_z) and d rho'/d rho = r3.x~ / (r3.x~ + rho T_z)^2.
    """
    r3x = R[2][0] * x + R[2][1] * y + R[2][2]
    den = r3x + rho * T[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return rho / den, r3x / (den * den)


def _centroid_corrected(rho: np.ndarray, info: np.ndarray, den: np.ndarray,
                        max_rel: float = 0.1) -> np.ndarray:
    """Windowed estimate moved from its information centroid back to the window's centre.

    The windowed least squares returns the information-weighted mean of the inverse depth
    over the window, i.e. (for rho locally linear) rho at the window's information
    centroid, offset from the centre by delta = sum w I x / sum w I - x_centre (pixels)
    wherever the texture is uneven. On a slanted surface (terrain seen obliquely) that
    is a bias grad(rho)·delta tied to the surface's texture, hence the same in every
    frame: fusion does not average it out. First-order correction with the gradient of
    the estimate itself; not applied where it exceeds ``max_rel`` of rho (occlusion
    edges, where rho is not linear).
    """
    h, w = rho.shape
    u = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :], (h, w))
    v = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    with np.errstate(divide="ignore", invalid="ignore"):
        du = _blur(np.ascontiguousarray(info * u)) / den - u
        dv = _blur(np.ascontiguousarray(info * v)) / den - v
    rs = _blur(_blur(np.nan_to_num(rho, nan=0.0)))
    gu = np.zeros_like(rho)
    gv = np.zeros_like(rho)
    gu[:, 1:-1] = 0.5 * (rs[:, 2:] - rs[:, :-2])
    gv[1:-1, :] = 0.5 * (rs[2:, :] - rs[:-2, :])
    corr = gu * du + gv * dv
    ok = np.isfinite(corr) & (np.abs(corr) < max_rel * np.abs(rho))
    return np.where(ok, rho - corr, rho).astype(np.float32)


def _window_chi2(r, J, Jn, n, ok, rho):
    """Reduced chi-square of each window's fit (the Birge ratio), (H, W) float32.

    The windowed residual of the centre's hypothesis rho_i (not of each pixel's own
    estimate): sum w (q_j + J_j rho_i)^2 / n_j at the optimum, with q = r - J rho_c, is
    S_qq - num^2 / den; it is large where the window straddles two surfaces (occlusion
    boundaries) or brightness constancy fails.
    """
    q = (r - J * rho).astype(np.float64)
    d64 = _blur64(J.astype(np.float64) * Jn)
    n64 = _blur64(-q * Jn)
    s_qq = _blur64(q * q / n)
    chi2 = (np.maximum(s_qq - n64 * n64 / d64, 0.0) /
            np.maximum(_blur(ok.astype(np.float32)), 1e-3)).astype(np.float32)
    return chi2 / np.float32(1.0 - float(_K5SQ.sum()) ** 2)


@nb.njit(cache=True)
def _shiftable_kernel(rho, var, chi2, k, r_out, v_out, c_out):
    h, w = rho.shape
    for i in range(h):
        for j in range(w):
            best = chi2[i, j]
            if not (best == best and rho[i, j] == rho[i, j]):  # NaN
                best = np.inf
            bi, bj = i, j
            if i >= k:
                c = chi2[i - k, j]
                if c < best and rho[i - k, j] == rho[i - k, j]:
                    best, bi, bj = c, i - k, j
            if i + k < h:
                c = chi2[i + k, j]
                if c < best and rho[i + k, j] == rho[i + k, j]:
                    best, bi, bj = c, i + k, j
            if j >= k:
                c = chi2[i, j - k]
                if c < best and rho[i, j - k] == rho[i, j - k]:
                    best, bi, bj = c, i, j - k
            if j + k < w:
                c = chi2[i, j + k]
                if c < best and rho[i, j + k] == rho[i, j + k]:
                    best, bi, bj = c, i, j + k
            r_out[i, j] = rho[bi, bj]
            v_out[i, j] = var[bi, bj]
            c_out[i, j] = chi2[bi, bj]


def shiftable_windows(rho: np.ndarray, var: np.ndarray, chi2: np.ndarray, shift: int):
    """Shiftable windows: each pixel takes the estimate of the best-fitting of 5 windows.

    The windowed solve assumes one inverse depth over the window; where the window
    straddles an occlusion edge, or brightness constancy fails in part of it, its fit is
    poor (large reduced chi-square) and its estimate mixes the two. Each pixel therefore
    takes, of its own window and the 4 windows centred ``shift`` px away along the image
    axes, the estimate (rho, variance, chi-square) of the one with the least reduced
    chi-square (Kanade & Okutomi's adaptive windows in their simplest form; the shifted
    estimates are the neighbours' own, so this costs one pass over the image).

    Parameters
    ----------
    rho, var, chi2 : (H, W) float32
        Windowed estimate (1/m), its variance (1/m^2) and the window's reduced chi-square;
        NaN where there is no estimate.
    shift : int
        Offset of the shifted windows, pixels (0: no change).

    Returns
    -------
    rho, var, chi2 : (H, W) float32 arrays, the selected window's values.
    """
    if shift <= 0:
        return rho, var, chi2
    rho = np.ascontiguousarray(rho, np.float32)
    var = np.ascontiguousarray(var, np.float32)
    chi2 = np.ascontiguousarray(chi2, np.float32)
    out = [np.empty_like(rho) for _ in range(3)]
    _shiftable_kernel(rho, var, chi2, int(shift), *out)
    return tuple(out)


def _pixel_grid(K: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)
    x = (u - float(K[0, 2])) / float(K[0, 0])
    y = (v - float(K[1, 2])) / float(K[1, 1])
    return np.broadcast_to(x[None, :], shape).copy(), np.broadcast_to(y[:, None], shape).copy()


# --------------------------------------------------------------------------- per-level solver


@dataclass
class LevelResult:
    rho: np.ndarray     # (h, w) estimate
    var: np.ndarray     # (h, w) image-term variance (Birge-scaled)
    gx: np.ndarray      # depth-sensitive direction d x / d rho (normalised units)
    gy: np.ndarray
    x: np.ndarray
    y: np.ndarray


class DirectSolver:
    """Per-level solver: windowed direct inverse depth with warping (finite-motion form).

    Called by :func:`uavnav.pyramid.coarse_to_fine` once per level. The motion is
    ``X1 = R X0 + T`` (reference camera 0 -> current camera 1); the estimate lives on
    the current image's pixel grid.
    """

    def __init__(self, R, T, params: dict, grad0: list, cache: dict):
        self.R = np.asarray(R, float)
        self.T = np.asarray(T, float)
        self.b = self.R.T @ self.T
        self.p = params
        self.grad0 = grad0
        self.cache = cache
        self.last: LevelResult | None = None

    def _geometry(self, lev: Level):
        key = (lev.index, lev.image1.shape)
        if key not in self.cache:
            self.cache[key] = _pixel_grid(lev.K, lev.image1.shape)
        x, y = self.cache[key]
        Rt = self.R.T.tolist()
        ax = Rt[0][0] * x + Rt[0][1] * y + Rt[0][2]
        ay = Rt[1][0] * x + Rt[1][1] * y + Rt[1][2]
        az = Rt[2][0] * x + Rt[2][1] * y + Rt[2][2]
        return x, y, ax, ay, az

    def _warp(self, lev, geo, rho):
        x, y, ax, ay, az = geo
        bx, by, bz = (float(v) for v in self.b)
        K = lev.K.tolist()
        d = az - rho * bz
        inv = np.float32(1.0) / np.where(d > 1e-6, d, np.float32(np.nan))
        x0 = (ax - rho * bx) * inv
        y0 = (ay - rho * by) * inv
        u0 = K[0][0] * x0 + K[0][2]
        v0 = K[1][1] * y0 + K[1][2]
        # d x0 / d rho in normalised units of image 0
        gx = (x0 * bz - bx) * inv
        gy = (y0 * bz - by) * inv
        return u0, v0, gx, gy

    def _scale(self, geo, rho):
        """Local magnification of the warp 0 -> 1, m = Z0 / Z1."""
        return geo[4] - rho * np.float32(self.b[2])

    def _sweep(self, lev, geo, stack0, rho_max):
        """Plane-sweep initialisation: per pixel, the candidate rho of least windowed SSD."""
        n_cand = self.p["sweep_candidates"]
        u0, v0, gx, gy = self._warp(lev, geo, np.zeros_like(geo[0]))
        sens = np.hypot(gx * lev.K[0, 0], gy * lev.K[1, 1])
        med = float(np.nanmedian(sens)) if np.isfinite(sens).any() else 0.0
        hi = rho_max if med <= 0 else min(rho_max, self.p["sweep_pixels"] / med)
        cands = np.linspace(0.0, hi, n_cand, dtype=np.float32)
        best = np.full(geo[0].shape, np.inf, np.float32)
        arg = np.zeros(geo[0].shape, np.float32)
        I1 = lev.image1
        for c in cands:
            u0, v0, _gx, _gy = self._warp(lev, geo, np.full_like(geo[0], c))
            w = cv2.remap(stack0[..., 0], u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=np.nan)
            r = w - I1
            cost = _blur(np.where(np.isfinite(r), r * r, np.float32(1e4)).astype(np.float32))
            better = cost < best
            best = np.where(better, cost, best)
            arg = np.where(better, c, arg)
        return arg, best

    def __call__(self, lev: Level, rho: np.ndarray | None) -> np.ndarray:
        p = self.p
        geo = self._geometry(lev)
        x, y = geo[0], geo[1]
        gx0, gy0 = self.grad0[lev.index]
        stack0 = cv2.merge([lev.image0, gx0, gy0])
        I1 = lev.image1
        rho_max = p["rho_max"]
        coarsest = rho is None or lev.index == p["n_levels_used"] - 1
        if coarsest:
            sweep, sweep_cost = self._sweep(lev, geo, stack0, rho_max)
            if rho is None:
                rho = sweep
            else:
                # keep the prediction unless the sweep explains the images much better
                u0, v0, _, _ = self._warp(lev, geo, np.nan_to_num(rho, nan=0.0))
                w = cv2.remap(lev.image0, u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=np.nan)
                r = w - I1
                cost = _blur(np.where(np.isfinite(r), r * r, np.float32(1e4)).astype(np.float32))
                use_sweep = ~np.isfinite(rho) | (sweep_cost < 0.5 * cost)
                rho = np.where(use_sweep, sweep, rho).astype(np.float32)
        rho = np.ascontiguousarray(rho, np.float32)
        n_iter = p["iterations"][min(lev.index, len(p["iterations"]) - 1)]
        final = lev.index == 0
        s1, s2 = np.float32(p["sigma1"]), np.float32(p["sigma2"])
        # the finest level makes the measurement; coarser levels only initialise it
        # (bilinear there: same error on both benchmark flights, a fifth of the cost)
        interp = _INTERPOLATION[p["warp_interpolation"]] if final else cv2.INTER_LINEAR
        grads0 = cv2.merge([gx0, gy0]) if interp != cv2.INTER_LINEAR else None
        for it in range(n_iter):
            u0, v0, gx, gy = self._warp(lev, geo, rho)
            # border replicated and out-of-image samples masked: with NaN border values a
            # wide kernel (cubic 4x4, Lanczos 8x8) would widen the invalid border (bicubic:
            # coverage -25 % near the image bottom on the long benchmark flight)
            inside = (u0 >= 0) & (u0 <= I1.shape[1] - 1) & (v0 >= 0) & (v0 <= I1.shape[0] - 1)
            if interp == cv2.INTER_LINEAR:
                W = cv2.remap(stack0, u0, v0, interp, borderMode=cv2.BORDER_REPLICATE)
                w0, wgx, wgy = W[..., 0], W[..., 1], W[..., 2]
            else:  # the wide kernel on the intensity (the residual), bilinear gradients (J):
                # same accuracy on the benchmark flights at 40 % of the cost
                w0 = cv2.remap(lev.image0, u0, v0, interp, borderMode=cv2.BORDER_REPLICATE)
                G = cv2.remap(grads0, u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                wgx, wgy = G[..., 0], G[..., 1]
            I1m = I1
            if final and p["blur_match"] > 0:
                # the warp magnifies the reference's blur by m = Z0/Z1 (= d of _warp):
                # blur the current image by sigma_psf^2 (m^2 - 1) to match (heat equation)
                m = self._scale(geo, rho)
                s2c = np.clip(np.float32(p["blur_match"]) * (m * m - 1), 0, 1.0)
                lap = cv2.Laplacian(I1, cv2.CV_32F, borderType=cv2.BORDER_REPLICATE)
                I1m = I1 + np.float32(0.5) * s2c * lap
            r = np.where(inside, w0 - I1m, np.float32(np.nan))
            J = wgx * (lev.K[0, 0] * gx) + wgy * (lev.K[1, 1] * gy)
            n = simoncelli_noise(wgx * wgx + wgy * wgy, s1, s2)
            ok = np.isfinite(r) & np.isfinite(J)
            J = np.where(ok, J, 0).astype(np.float32)
            r = np.where(ok, r, 0).astype(np.float32)
            n = np.where(ok, n, 1).astype(np.float32)
            Jn = J / n
            jj = J * Jn
            den = _blur(jj)
            num = _blur(Jn * (J * rho - r))
            last = final and it == n_iter - 1
            lam = np.float32(0.0 if last else p["damping"])
            with np.errstate(divide="ignore", invalid="ignore"):
                # damping towards the current estimate where the window has no texture
                rho_new = (num + lam * _blur(rho) * den.mean()) / (den + lam * den.mean())
            if not last:
                rho_new = np.where(np.isfinite(rho_new), rho_new, rho)
                rho = np.clip(rho_new, -0.2 * rho_max, rho_max).astype(np.float32)
                continue
            if p["centroid_correction"]:
                rho_new = _centroid_corrected(rho_new, jj, den)
            # final measurement at the finest level: sandwich variance and Birge ratio
            with np.errstate(divide="ignore", invalid="ignore"):
                var = _blur(jj, _K5SQ) / (den * den)
                chi2 = _window_chi2(r, J, Jn, n, ok, rho)
            if p["shift_window"] > 0:
                rho_new, var, chi2 = shiftable_windows(rho_new, var, chi2, int(p["shift_window"]))
            var = var * np.maximum(chi2, 1.0) * np.float32(p["var_scale"])
            good = (den > p["min_information"]) & np.isfinite(rho_new) & np.isfinite(var)
            good &= (rho_new > -0.2 * rho_max) & (rho_new < rho_max)
            rho_new = np.where(good, rho_new, np.nan).astype(np.float32)
            var = np.where(good, var, np.nan).astype(np.float32)
            self.last = LevelResult(rho_new, var, gx, gy, x, y)
            return rho_new
        if lev.index > 0 and p["smooth_coarse"]:
            # precision-weighted smoothing spreads estimates into weak-texture areas
            w = den + np.float32(1e-6)
            rho = (_blur(_blur(rho * w)) / _blur(_blur(w))).astype(np.float32)
        return rho


@nb.njit(cache=True, error_model="numpy")  # float division without ZeroDivisionError checks
def _splat_kernel(rho, p, a, b, x, y, R, T, fx, fy, cx, cy, process_var, process_noise):
    """Forward warp of the filter state with a z-buffer (the nearest surface wins).

    One pass over the source pixels (the z-buffer keeps, per target pixel, the source of
    largest rho quantised to 1e-5 1/m, ties to the larger source index), then the
    one-pixel holes of magnification get the source of their 3x3 neighbour of largest
    key. Returns the predicted (rho, p, a, b) (NaN / 0 where nothing lands) and the hole
    mask. The twin in numpy is :meth:`DepthEstimator._predict_numpy` (tests).
    """
    H, W = rho.shape
    n = H * W
    best = np.full(n, -1.0)  # key = quantised rho * 2^21 + source index, as float64
    r1 = np.empty(n, np.float32)
    jc = np.empty(n, np.float32)
    for v in range(H):
        for u in range(W):
            r = rho[v, u]
            pv = p[v, u]
            if not (np.isfinite(r) and r > 0 and np.isfinite(pv)):
                continue
            xx = x[v, u]
            yy = y[v, u]
            r3x = R[2, 0] * xx + R[2, 1] * yy + R[2, 2]
            Xz = r3x + r * T[2]
            if not Xz > 1e-6:
                continue
            Xx = R[0, 0] * xx + R[0, 1] * yy + R[0, 2] + r * T[0]
            Xy = R[1, 0] * xx + R[1, 1] * yy + R[1, 2] + r * T[1]
            u1 = np.rint(fx * Xx / Xz + cx)
            v1 = np.rint(fy * Xy / Xz + cy)
            rr = np.float32(r / Xz)
            if not (u1 >= 0 and u1 < W and v1 >= 0 and v1 < H and rr > 0):
                continue
            src = v * W + u
            r1[src] = rr
            jc[src] = np.float32(r3x / (Xz * Xz))
            key = np.floor(min(rr, 1e3) * 1e5) * 2.0**21 + src
            tgt = int(v1) * W + int(u1)
            if key > best[tgt]:
                best[tgt] = key
    rho_p = np.full((H, W), np.nan, np.float32)
    p_p = np.full((H, W), np.nan, np.float32)
    a_p = np.zeros((H, W), np.float32)
    b_p = np.zeros((H, W), np.float32)
    holes = np.zeros((H, W), np.bool_)
    for v in range(H):
        for u in range(W):
            key = best[v * W + u]
            if key < 0:
                for dv in range(-1, 2):
                    for du in range(-1, 2):
                        vv = v + dv
                        uu = u + du
                        if 0 <= vv < H and 0 <= uu < W and best[vv * W + uu] > key:
                            key = best[vv * W + uu]
                if key < 0:
                    continue
                holes[v, u] = True
            src = int(key % 2.0**21)
            sv = src // W
            su = src - sv * W
            rr = r1[src]
            jj = jc[src]
            rho_p[v, u] = rr
            pn = np.float32(process_noise) * rr
            p_p[v, u] = jj * jj * p[sv, su] * np.float32(1.0 + process_var) + pn * pn
            a_p[v, u] = a[sv, su]
            b_p[v, u] = b[sv, su]
    return rho_p, p_p, a_p, b_p, holes


@nb.njit(cache=True, error_model="numpy")
def _resample_kernel(rho, p, rho_p, p_p, a_p, holes, x, y, R, T, fx, fy, cx, cy,
                     process_var, process_noise, hole_sigma):
    """Resample the previous state at the exact source of each splatted pixel.

    See :meth:`DepthEstimator._refine_prediction`: bilinear samples of the previous
    (rho, p) (zero outside the image, NaN read as zero), pushed through the MKS predict;
    kept where they agree with the z-buffered value within 5 % (or in holes).
    """
    H, W = rho.shape
    bx = R[0, 0] * T[0] + R[1, 0] * T[1] + R[2, 0] * T[2]
    by = R[0, 1] * T[0] + R[1, 1] * T[1] + R[2, 1] * T[2]
    bz = R[0, 2] * T[0] + R[1, 2] * T[1] + R[2, 2] * T[2]
    rho_n = np.empty((H, W), np.float32)
    p_n = np.empty((H, W), np.float32)
    a_n = np.empty((H, W), np.float32)
    for v in range(H):
        for u in range(W):
            rp = rho_p[v, u]
            pp = p_p[v, u]
            hole = holes[v, u]
            rn = rp
            pnew = pp
            if np.isfinite(rp):
                xx = x[v, u]
                yy = y[v, u]
                ax = R[0, 0] * xx + R[1, 0] * yy + R[2, 0] - rp * bx
                ay = R[0, 1] * xx + R[1, 1] * yy + R[2, 1] - rp * by
                az = R[0, 2] * xx + R[1, 2] * yy + R[2, 2] - rp * bz
                x0 = ax / az
                y0 = ay / az
                u0 = fx * x0 + cx
                v0 = fy * y0 + cy
                if np.isfinite(u0) and np.isfinite(v0) and u0 > -1 and u0 < W and v0 > -1 and v0 < H:
                    i0 = int(np.floor(u0))
                    j0 = int(np.floor(v0))
                    fu = u0 - i0
                    fv = v0 - j0
                    sr = 0.0
                    sp = 0.0
                    for dj in range(2):
                        for di in range(2):
                            ii = i0 + di
                            jj = j0 + dj
                            if 0 <= ii < W and 0 <= jj < H:
                                wgt = (fu if di else 1.0 - fu) * (fv if dj else 1.0 - fv)
                                r0 = rho[jj, ii]
                                q0 = p[jj, ii]
                                if np.isfinite(r0):
                                    sr += wgt * r0
                                if np.isfinite(q0):
                                    sp += wgt * q0
                    r3x = R[2, 0] * x0 + R[2, 1] * y0 + R[2, 2]
                    den = r3x + sr * T[2]
                    rb = sr / den
                    jac = r3x / (den * den)
                    if np.isfinite(rb) and sp > 0 and rb > 0 and (abs(rb - rp) < 0.05 * rp or hole):
                        rn = rb
                        pnb = process_noise * rb
                        pnew = jac * jac * sp * (1.0 + process_var) + pnb * pnb
            if hole:
                hs = hole_sigma * rn
                pnew = 4.0 * pnew + hs * hs
                a_n[v, u] = min(a_p[v, u], 2.0)
            else:
                a_n[v, u] = a_p[v, u]
            rho_n[v, u] = rn
            p_n[v, u] = pnew
    return rho_n, p_n, a_n


# --------------------------------------------------------------------------- the estimator


@dataclass
class DepthResult:
    """Depth map of one frame, on the image's pixel grid.

    depth (H, W) m along the optical axis, var (H, W) m^2 (first order
    var_Z = var_rho / rho^4), rho (H, W) 1/m, var_rho (H, W) 1/m^2; NaN where there is
    no information (no measurement yet, rejected as outlier, or sigma_rho >= rho).
    ``measured`` counts the pixels of this frame's measurement (before fusion).
    """

    depth: np.ndarray
    var: np.ndarray
    rho: np.ndarray
    var_rho: np.ndarray
    measured: int = 0
    fused: int = 0


DEFAULTS = dict(
    n_levels=4,            # pyramid levels (finest included)
    iterations=(1, 2, 2, 3),  # Gauss-Newton iterations per level, finest first
    sigma1=0.05,           # Simoncelli gradient-dependent noise (dimensionless)
    sigma2=4.0,            # Simoncelli constant noise (grey levels^2)
    var_scale=2.6,         # correlated residuals (interpolation, pyramid blur, the error
                           # floor that a longer baseline does not shrink); set on simulator
                           # truth for a 2-sigma calibration >= 92 % (benchmarks/bench_depth.py:
                           # 93.2 % / 92.2 % with reference_lag 2, Lanczos resampling,
                           # shiftable windows and the near-side edge term; 2.4 gave 92.8 /
                           # 91.7 %)
    damping=0.05,          # Levenberg damping on coarse levels (relative to mean information)
    min_information=1e-9,  # minimum window information (1/rho^2 units)
    depth_min=2.0,         # m; rho_max = 1/depth_min
    sweep_candidates=16,   # plane-sweep hypotheses at the coarsest level
    sweep_pixels=6.0,      # sweep range in coarsest-level pixels of parallax
    smooth_coarse=True,
    init_from_prior=False,  # True: start the coarsest level from the prediction (the
                            # measurement then leans on the state it is fused with)
    motion_sigma=(0.02, 0.0005),  # frame-to-frame relative motion error: m, rad (1 sigma)
    process_noise=0.01,    # relative inflation of rho per frame (predict)
    process_var=0.02,      # extra relative variance inflation per frame (fraction of p)
    hole_sigma=0.05,       # relative sigma added to splat-hole pixels (predict)
    gate=0.5,              # minimum inlier posterior to fuse a measurement
    min_inliers=2,         # measurements fused before a pixel is reported
    max_rel_sigma=0.5,     # report only where sigma_rho / rho < this
    edge_radius=4,         # px (full resolution): neighbourhood of the occlusion-edge term
    edge_scale=0.5,        # sigma_rho >= edge_scale * (max - min of rho in that neighbourhood)
    edge_min_jump=0.2,     # ... where max - min exceeds this fraction of max (a discontinuity)
    edge_near_radius=1,    # px: on the near side of a jump, the range over this smaller window
                           # (edge_variance). Measured (map, samples / long, sigma_max 4):
                           # detection 89.90 -> 90.89 % / 88.38 -> 90.34 %, false alarms
                           # 0.77 -> 0.98 % / 0.60 -> 0.83 % (0: symmetric, as before)
    warp_interpolation="lanczos",  # resampling of the reference image at the finest level
                                   # (its gradients stay bilinear): "lanczos" (8x8), "cubic"
                                   # or "linear". Bilinear pulls sub-pixel positions towards
                                   # the pixel grid, a fixed-pattern error that fusion does not
                                   # average out (Lanczos: -8 to -12 % depth error at 50-80 m
                                   # on the benchmark flights); OpenCV's cubic (Keys a = -0.75)
                                   # is biased +-0.9 % at a single sub-pixel phase
    centroid_correction=False,  # move the windowed estimate from the window's information
                                # centroid to its centre (first order, _centroid_corrected).
                                # Measured (bench_depth.py): median error 2.47 -> 2.46 % /
                                # 2.03 -> 1.97 %, coverage 73.6 -> 73.8 % / 67.8 -> 71.7 %,
                                # but the risk map does not gain (88.4 -> 87.7 % / 82.9 ->
                                # 82.9 % detection) and measure costs +1.4 ms: off
    blur_match=0.0,        # px^2, sigma_psf^2 of the camera's blur: the warp magnifies the
                           # reference's blur by m = Z0/Z1, so the current image is blurred by
                           # sigma_psf^2 (m^2 - 1) to match (0 = off). Measured at 2 px^2,
                           # before shiftable windows: 60-80 m error 5.1 -> 4.9 %, map
                           # detection +1.0 / +0.4 points (samples / long): small, off
    shift_window=3,        # px: each pixel takes the best-fitting of its own window and the 4
                           # windows this far away (shiftable_windows; 0 = off). Measured
                           # (bench_depth.py): median error 2.36 -> 2.06 % / 1.91 -> 1.74 %,
                           # coverage 74.0 -> 77.8 % / 71.2 -> 74.0 %; 95th percentile at
                           # 30-40 m 23 -> 13 % (samples); shifts 2-6 px tried, 3-4 best
    reference_lag=2,       # measure against the image this many frames back (the filter
                           # still predicts frame to frame): twice the parallax for far
                           # pixels, at no extra cost (1: consecutive frames)
)


class DepthEstimator:
    """Depth and its variance from a monocular image sequence with known poses.

    Parameters
    ----------
    K : (3, 3) intrinsics (pixels) of the (undistorted) images.
    width, height : image size, pixels.
    **params : see :data:`DEFAULTS` (noise model, pyramid, filter, gating).

    Call :meth:`update` once per image, in time order. The first call only stores the
    image (no depth: all NaN).
    """

    def __init__(self, K, width: int, height: int, **params):
        unknown = set(params) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"unknown DepthEstimator parameters: {sorted(unknown)}")
        if params.get("warp_interpolation", DEFAULTS["warp_interpolation"]) not in _INTERPOLATION:
            raise ValueError(f"warp_interpolation must be one of {sorted(_INTERPOLATION)}")
        self.K = np.asarray(K, float)
        if self.K.shape != (3, 3) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError("K must be a (3, 3) intrinsic matrix with positive focal lengths")
        self.width, self.height = int(width), int(height)
        self._fc = tuple(float(v) for v in (self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]))
        self.params = dict(DEFAULTS, **params)
        self.params["rho_max"] = 1.0 / float(self.params["depth_min"])
        self._prev = None          # (pyramid, gradients, T_world_cam)
        self._hist: list = []      # the last reference_lag + 1 of those, oldest first
        self._state = None         # (rho, p, a, b) on the previous image's grid
        self._cache: dict = {}
        self.timings: dict[str, float] = {}
        self._x, self._y = _pixel_grid(self.K, (self.height, self.width))

    # ------------------------------------------------------------------ helpers

    def _empty(self) -> DepthResult:
        nan = np.full((self.height, self.width), np.nan, np.float32)
        return DepthResult(nan, nan.copy(), nan.copy(), nan.copy())

    def reset(self) -> None:
        """Forget the filter state (e.g. after a gap in the log)."""
        self._prev = None
        self._hist = []
        self._state = None

    def _predict(self, R, T):
        """MKS predict: forward-warp (z-buffered splat) the previous state to this frame."""
        rho, p, a, b = self._state
        fx, fy, cx, cy = self._fc
        pq = self.params
        rho_p, p_p, a_p, b_p, holes = _splat_kernel(
            rho, p, a, b, self._x, self._y, np.ascontiguousarray(R, np.float64),
            np.ascontiguousarray(T, np.float64), fx, fy, cx, cy,
            float(pq["process_var"]), float(pq["process_noise"]))
        rho_n, p_n, a_n = _resample_kernel(
            rho, p, rho_p, p_p, a_p, holes, self._x, self._y, np.ascontiguousarray(R, np.float64),
            np.ascontiguousarray(T, np.float64), fx, fy, cx, cy, float(pq["process_var"]),
            float(pq["process_noise"]), float(pq["hole_sigma"]))
        return rho_n, p_n, a_n, b_p

    def _predict_numpy(self, R, T):
        """The numpy twin of :meth:`_predict` (vectorised splat with ``np.maximum.at``)."""
        rho, p, a, b = self._state
        H, W = rho.shape
        x, y = self._x, self._y
        R = [[float(v) for v in row] for row in R]  # Python floats keep float32 arrays float32
        T = [float(v) for v in T]
        ok = np.isfinite(rho) & (rho > 0) & np.isfinite(p)
        rho_s = np.where(ok, rho, np.float32(0))
        Xx = R[0][0] * x + R[0][1] * y + R[0][2] + rho_s * T[0]
        Xy = R[1][0] * x + R[1][1] * y + R[1][2] + rho_s * T[1]
        Xz = R[2][0] * x + R[2][1] * y + R[2][2] + rho_s * T[2]
        rho1, jac = predict_inverse_depth(rho_s, R, T, x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            fx, fy, cx, cy = self._fc
            u1 = np.rint(fx * Xx / Xz + cx)
            v1 = np.rint(fy * Xy / Xz + cy)
        ok &= (Xz > 1e-6) & (u1 >= 0) & (u1 < W) & (v1 >= 0) & (v1 < H) & (rho1 > 0)
        src = np.flatnonzero(ok)
        tgt = (v1.ravel()[src] * W + u1.ravel()[src]).astype(np.int64)
        # z-buffer: the nearest surface (largest rho) wins; key packs rho and the source
        key = np.floor(np.minimum(rho1.ravel()[src], 1e3) * 1e5) * 2.0**21 + src
        buf = np.full(H * W, -1.0)
        np.maximum.at(buf, tgt, key)
        buf = buf.reshape(H, W)
        holes = buf < 0
        if holes.any():  # one-pixel holes from magnification: seed from a neighbour, then
            dil = cv2.dilate(buf, np.ones((3, 3), np.uint8))  # resampled exactly below
            buf = np.where(holes, dil, buf)
        holes &= buf >= 0
        have = buf >= 0
        src_all = np.where(have, np.mod(buf, 2.0**21), 0).astype(np.intp)
        pq = self.params
        # one gather of the stacked source state (faster than masked scatters)
        g = np.stack([rho1.astype(np.float32), jac.astype(np.float32), p, a, b], axis=-1)
        g = g.reshape(-1, 5)[src_all.ravel()].reshape(H, W, 5)
        r1 = g[..., 0]
        rho_p = np.where(have, r1, np.float32(np.nan))
        p_p = np.where(have, g[..., 1] ** 2 * g[..., 2] * np.float32(1.0 + pq["process_var"])
                       + (np.float32(pq["process_noise"]) * r1) ** 2, np.float32(np.nan))
        a_p = np.where(have, g[..., 3], np.float32(0))
        b_p = np.where(have, g[..., 4], np.float32(0))
        return self._refine_prediction(R, T, rho_p, p_p, a_p, b_p, holes)

    def _refine_prediction(self, R, T, rho_p, p_p, a_p, b_p, holes):
        """Remove the splat's rounding: resample the previous state at the exact source.

        With the splatted rho' each new pixel x1 maps back to x0 = pi(R^T x1 - rho' R^T T);
        the previous rho and p are sampled there bilinearly and pushed through the MKS
        predict again. Where the bilinear sample mixes surfaces (it disagrees with the
        z-buffered value by more than 5 %), the splatted value is kept, except in the
        splat's holes: their seed came from a neighbour (the nearest surface), and keeping
        it would grow near surfaces into far ones frame after frame.
        """
        rho, p, _a, _b = self._state
        x, y = self._x, self._y
        bvec = [float(v) for v in np.asarray(R).T @ np.asarray(T)]
        Rt = [[float(R[j][i]) for j in range(3)] for i in range(3)]
        r0 = np.nan_to_num(rho_p, nan=0.0)
        ax = Rt[0][0] * x + Rt[0][1] * y + Rt[0][2] - r0 * bvec[0]
        ay = Rt[1][0] * x + Rt[1][1] * y + Rt[1][2] - r0 * bvec[1]
        az = Rt[2][0] * x + Rt[2][1] * y + Rt[2][2] - r0 * bvec[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x0 = ax / az
            y0 = ay / az
        fx, fy, cx, cy = self._fc
        u0 = (fx * x0 + cx).astype(np.float32)
        v0 = (fy * y0 + cy).astype(np.float32)
        st = cv2.remap(cv2.merge([np.nan_to_num(rho, nan=0.0).astype(np.float32),
                                  np.nan_to_num(p, nan=0.0).astype(np.float32)]),
                       u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0))
        rho_b, jac = predict_inverse_depth(st[..., 0], R, T, x0, y0)
        ok = np.isfinite(rho_p) & np.isfinite(rho_b) & (st[..., 1] > 0) & (rho_b > 0)
        ok &= (np.abs(rho_b - rho_p) < 0.05 * rho_p) | holes
        pq = self.params
        rho_n = np.where(ok, rho_b, rho_p).astype(np.float32)
        p_b = jac**2 * st[..., 1] * (1.0 + pq["process_var"]) + (pq["process_noise"] * rho_b) ** 2
        p_n = np.where(ok, p_b, p_p).astype(np.float32)
        # hole pixels carry a neighbour's guess (at a disocclusion: the foreground's):
        # weak prior, weak inlier record, so the background's measurement takes over
        p_n = np.where(holes, 4.0 * p_n + (pq["hole_sigma"] * rho_n) ** 2, p_n).astype(np.float32)
        a_p = np.where(holes, np.minimum(a_p, 2.0), a_p).astype(np.float32)
        return rho_n, p_n, a_p, b_p

    def update(self, image, T_world_cam, pose_cov=None) -> DepthResult:
        """Add an image with its camera pose; return this frame's depth and variance.

        Parameters
        ----------
        image : (H, W) uint8 or float grey image (undistorted).
        T_world_cam : (4, 4) camera optical frame -> world (any fixed metric frame).
        pose_cov : (6, 6) absolute pose covariance, ignored by the depth stage (depth
            depends on the frame-to-frame motion error, ``motion_sigma``); accepted so
            the call matches the sinks' signature.

        Returns
        -------
        DepthResult for this image.
        """
        import time

        img = np.asarray(image)
        if img.shape != (self.height, self.width):
            raise ValueError(f"image shape {img.shape} != ({self.height}, {self.width})")
        T_wc = np.asarray(T_world_cam, float)
        if T_wc.shape != (4, 4) or not np.all(np.isfinite(T_wc)):
            raise ValueError("T_world_cam must be a finite (4, 4) transform")
        p = self.params
        t0 = time.perf_counter()
        pyr1 = build_pyramid(img.astype(np.float32), p["n_levels"])
        grad1 = [gradients(im) for im in pyr1]
        t1 = time.perf_counter()
        self._add_time("pyramid", t1 - t0)
        if self._prev is None:
            self._prev = (pyr1, grad1, T_wc)
            self._hist = [(pyr1, grad1, T_wc)]
            return self._empty()
        _pyr_p, _grad_p, T_wp = self._prev
        self._hist.append((pyr1, grad1, T_wc))
        lag = max(1, int(p["reference_lag"]))
        self._hist = self._hist[-(lag + 1):]
        pyr0, grad0, T_w0 = self._hist[0]
        lag_used = len(self._hist) - 1
        T_p = np.linalg.inv(T_wc) @ T_wp  # previous frame -> current: the predict's motion
        T_10 = np.linalg.inv(T_wc) @ T_w0  # reference frame -> current: the measurement's
        R, T = T_10[:3, :3], T_10[:3, 3]
        Rp, Tp = T_p[:3, :3], T_p[:3, 3]
        self._prev = (pyr1, grad1, T_wc)
        if np.linalg.norm(T) < 1e-6:  # no baseline: no depth information, keep the state
            if self._state is not None:
                self._state = self._predict(Rp, Tp)
            return self._result(0, 0)
        prior = None
        if self._state is not None:
            prior = self._predict(Rp, Tp)
        t2 = time.perf_counter()
        self._add_time("predict", t2 - t1)
        p["n_levels_used"] = len(pyr1)
        solver = DirectSolver(R, T, p, grad0, self._cache)
        init = None
        if prior is not None and p["init_from_prior"]:
            init = np.where(prior[2] >= 1, prior[0], np.nan).astype(np.float32)
        coarse_to_fine(pyr0, pyr1, self.K, solver, init)
        t3 = time.perf_counter()
        self._add_time("measure", t3 - t2)
        m = solver.last
        # the frame-to-frame motion errors add up over the lag like a random walk
        ms = np.sqrt(lag_used) * np.asarray(p["motion_sigma"], float)
        var_m = m.var + pose_variance(m.x, m.y, m.gx, m.gy, np.abs(m.rho), float(ms[0]), float(ms[1]))
        var_m = var_m.astype(np.float32)
        meas_ok = np.isfinite(m.rho) & np.isfinite(var_m) & (var_m > 0)
        self.last_measurement = (m.rho, var_m)  # this frame's measurement before fusion
        fused = self._fuse(prior, m.rho, var_m, meas_ok)
        self._add_time("update", time.perf_counter() - t3)
        return self._result(int(meas_ok.sum()), fused)

    def _fuse(self, prior, rho_m, var_m, meas_ok) -> int:
        """Kalman update with the REMODE-style inlier gate; returns pixels fused."""
        p = self.params
        shape = rho_m.shape
        if prior is None:
            rho_p = np.full(shape, np.nan, np.float32)
            p_p = np.full(shape, np.nan, np.float32)
            a_p = np.zeros(shape, np.float32)
            b_p = np.zeros(shape, np.float32)
        else:
            rho_p, p_p, a_p, b_p = prior
        have = np.isfinite(rho_p) & np.isfinite(p_p)
        both = have & meas_ok
        S = np.where(both, p_p + var_m, 1.0)
        nu = np.where(both, rho_m - rho_p, 0.0)
        lik_in = np.exp(-0.5 * nu * nu / S) / np.sqrt(2 * np.pi * S)
        lik_out = 1.0 / p["rho_max"]
        pi = (a_p + 1.0) / (a_p + b_p + 2.0)
        post = pi * lik_in / (pi * lik_in + (1 - pi) * lik_out)
        inlier = both & (post >= p["gate"])
        outlier = both & ~inlier
        rho_u, p_u = kalman_update(rho_p, p_p, rho_m, var_m)
        rho_n = np.where(inlier, rho_u, rho_p)
        p_n = np.where(inlier, p_u, p_p)
        # Beta counts with forgetting: an outlier halves the inlier record, so a state
        # that the images keep contradicting (disocclusion, wrong convergence) is
        # replaced after two or three frames, not after as many frames as it was seen
        a_n = np.where(outlier, 0.5 * a_p, a_p + inlier)
        b_n = np.where(inlier, 0.5 * b_p, b_p + outlier)
        # new pixels and pixels that keep contradicting their state start afresh
        fresh = meas_ok & (~have | (b_n > a_n + 1))
        rho_n = np.where(fresh, rho_m, rho_n)
        p_n = np.where(fresh, var_m, p_n)
        a_n = np.where(fresh, 1.0, a_n)
        b_n = np.where(fresh, 0.0, b_n)
        self._state = (rho_n.astype(np.float32), p_n.astype(np.float32), a_n.astype(np.float32),
                       b_n.astype(np.float32))
        return int(inlier.sum())

    def _result(self, measured: int, fused: int) -> DepthResult:
        if self._state is None:
            return self._empty()
        p = self.params
        rho, var, a, b = self._state
        ok = np.isfinite(rho) & (a >= p["min_inliers"]) & (rho > 0)
        var = var + edge_variance(np.where(ok, rho, np.nan), p["edge_radius"], p["edge_scale"],
                                  p["edge_min_jump"], var, near_radius=p["edge_near_radius"])
        ok &= np.sqrt(var) < p["max_rel_sigma"] * rho
        rho_o = np.where(ok, rho, np.nan).astype(np.float32)
        var_o = np.where(ok, var, np.nan).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (1.0 / rho_o).astype(np.float32)
            var_z = (var_o / rho_o**4).astype(np.float32)
        return DepthResult(depth, var_z, rho_o, var_o, measured, fused)

    def _add_time(self, stage: str, dt: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + dt
