"""The per-level solver of the depth estimator: windowed direct inverse depth with warping.

The finite-motion form of the direct estimator (docs/method.md §2;
:func:`uavnav.vision.motion.direct_inverse_depth` is the differential one): at each level
of the pyramid (:func:`uavnav.vision.pyramid.coarse_to_fine`) the reference image is
warped with the full rigid motion and the current rho (Lanczos resampling at the finest
level), and the correction is solved by windowed weighted least squares on the
linearised residual r + J (rho - rho_c), J = grad I . d x/d rho (which tends to
(A t) . grad I for small motion), each pixel weighted by Simoncelli's noise model. The
coarsest level is initialised by the Kalman prediction or, where there is none, by a
short plane sweep.

The finest level's measurement carries the weighted-least-squares sandwich variance,
scaled up by the window's reduced chi-square (Birge ratio) where the fit is poor.
**Shiftable windows** (:func:`shiftable_windows`): each pixel then takes the estimate of
the best-fitting of its own window and the 4 windows ``shift_window`` px away, so a pixel
beside an occlusion edge, or beside a patch where brightness constancy fails, is measured
by a window that does not straddle it.

Frames and units: camera optical frame (x right, y down, z forward); rho in 1/m,
variances in 1/m^2; images in grey levels (0..255).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uavnav.vision._depth_kernels import shiftable_kernel
from uavnav.vision.motion import BINOMIAL5, BINOMIAL5_SQ, binomial_blur, pixel_grid, simoncelli_noise
from uavnav.vision.pyramid import Level
from uavnav.vision.rotation import rotation_normal_equations, solve_rotation

INTERPOLATION = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "lanczos": cv2.INTER_LANCZOS4}


def _blur64(a: np.ndarray) -> np.ndarray:
    """:func:`~uavnav.vision.motion.binomial_blur` in float64."""
    return cv2.sepFilter2D(a, cv2.CV_64F, BINOMIAL5.astype(np.float64), BINOMIAL5.astype(np.float64),
                           borderType=cv2.BORDER_REPLICATE)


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
        du = binomial_blur(np.ascontiguousarray(info * u)) / den - u
        dv = binomial_blur(np.ascontiguousarray(info * v)) / den - v
    rs = binomial_blur(binomial_blur(np.nan_to_num(rho, nan=0.0)))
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
            np.maximum(binomial_blur(ok.astype(np.float32)), 1e-3)).astype(np.float32)
    return chi2 / np.float32(1.0 - float(BINOMIAL5_SQ.sum()) ** 2)


def _rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues), (3, 3)."""
    R, _ = cv2.Rodrigues(np.asarray(v, np.float64).reshape(3, 1))
    return R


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
    shiftable_kernel(rho, var, chi2, int(shift), *out)
    return tuple(out)


@dataclass(frozen=True)
class DepthLevel:
    """The finest level's measurement of one frame (:attr:`DirectSolver.last`).

    Every array is (H, W) float32 on the current image's pixel grid: ``rho`` the inverse
    depth (1/m, NaN where rejected), ``var`` its image-term variance (1/m^2, scaled by the
    Birge ratio and ``var_scale``), ``gx``, ``gy`` the depth-sensitive direction
    d x / d rho of the reference image's point (normalised units per 1/m), ``x``, ``y``
    the pixels' normalised coordinates.
    """

    rho: np.ndarray
    var: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    x: np.ndarray
    y: np.ndarray


class DirectSolver:
    """Per-level solver: windowed direct inverse depth with warping (finite-motion form).

    Called by :func:`uavnav.vision.pyramid.coarse_to_fine` once per level (docs/method.md
    §2). The motion is ``X1 = R X0 + T`` (reference camera 0 -> current camera 1); the
    estimate lives on the current image's pixel grid.

    Parameters
    ----------
    R : (3, 3), T : (3,)
        Rotation and translation (m) from the reference camera's optical frame to the
        current one's.
    params : dict
        The estimator's settings (:data:`uavnav.vision.depth_filter.DEFAULTS` keys, plus
        ``rho_max`` = 1 / ``depth_min``).
    grad0 : list of (gx, gy)
        Scharr gradients of the reference pyramid, finest first.
    cache : dict
        Pixel grids per level, kept across frames.
    n_levels : int
        Levels of this frame's pyramids (the coarsest is initialised by a plane sweep).
    rotation_sigma : float
        1-sigma error (rad per axis) of R: with ``rotation_refine``, the prior of the
        rotation refined from the images (:mod:`uavnav.vision.rotation`); 0 = R is exact.

    Attributes
    ----------
    delta : (3,) float
        Rotation (rad, current camera's frame) the images added to R: R = exp([delta]x) R_given.
    rotation_cov : (3, 3) float
        Its posterior covariance (rad^2); the prior's where it was not refined.
    """

    def __init__(self, R, T, params: dict, grad0: list, cache: dict, n_levels: int,
                 rotation_sigma: float = 0.0):
        self.R = np.asarray(R, float)
        self.T = np.asarray(T, float)
        self.b = self.R.T @ self.T
        self.p = params
        self.grad0 = grad0
        self.cache = cache
        self.n_levels = int(n_levels)
        self.rotation_sigma = float(rotation_sigma)
        self.delta = np.zeros(3)
        self.rotation_cov = np.eye(3) * self.rotation_sigma**2
        self.last: DepthLevel | None = None

    def _geometry(self, lev: Level):
        key = (lev.index, lev.image1.shape)
        if key not in self.cache:
            self.cache[key] = pixel_grid(lev.K, lev.image1.shape)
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

    def rotation_jacobian(self, lev, geo, rho, wgx, wgy) -> np.ndarray:
        """d (warped reference intensity) / d delta, (h, w, 3) float32 (grey levels per rad).

        A rotation delta of the current camera (R' = exp([delta]x) R, baseline R^T T kept)
        turns the back-projected ray a = R'^T x~ into R^T (x~ - delta x x~), so
        da/d delta_k = -R^T (e_k x x~), linear in the pixel's (1, x, y); the chain rule
        through the projection x0 = (a_x - rho b_x) / (a_z - rho b_z) and the reference
        image's gradient (wgx, wgy: per pixel) gives the intensity change
        P da_x + Q da_y + S da_z with P = f_x wgx / d, Q = f_y wgy / d,
        S = -(P x0 + Q y0): nine per-pixel products combined by one (9, 3) matrix.
        """
        x, y, ax, ay, az = geo
        bx, by, bz = (float(v) for v in self.b)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.float32(1.0) / (az - rho * bz)
        P = wgx * (np.float32(lev.K[0, 0]) * inv)
        Q = wgy * (np.float32(lev.K[1, 1]) * inv)
        S = -(P * ((ax - rho * bx) * inv) + Q * ((ay - rho * by) * inv))
        h, w = x.shape
        basis = np.empty((h, w, 9), np.float32)
        for i, c in enumerate((P, Q, S)):
            basis[..., 3 * i] = c
            basis[..., 3 * i + 1] = c * x
            basis[..., 3 * i + 2] = c * y
        # -R^T (e_k x (x, y, 1)) = coefficients of (1, x, y) for each ray component i
        Rt = self.R.T
        C = np.zeros((9, 3))
        for i in range(3):
            C[3 * i:3 * i + 3, 0] = (Rt[i, 1], 0.0, -Rt[i, 2])   # e_x x x~ = (0, -1, y)
            C[3 * i:3 * i + 3, 1] = (-Rt[i, 0], Rt[i, 2], 0.0)   # e_y x x~ = (1, 0, -x)
            C[3 * i:3 * i + 3, 2] = (0.0, -Rt[i, 1], Rt[i, 0])   # e_z x x~ = (-y, x, 0)
        return (basis.reshape(-1, 9) @ C.astype(np.float32)).reshape(h, w, 3)

    def _refine_rotation(self, lev: Level, geo, stack0, rho):
        """One Gauss-Newton step of the rotation with the inverse depth eliminated per window."""
        p = self.p
        I1 = lev.image1
        u0, v0, gx, gy = self._warp(lev, geo, rho)
        inside = (u0 >= 0) & (u0 <= I1.shape[1] - 1) & (v0 >= 0) & (v0 <= I1.shape[0] - 1)
        W = cv2.remap(stack0, u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        w0, wgx, wgy = W[..., 0], W[..., 1], W[..., 2]
        r = np.where(inside, w0 - I1, np.float32(np.nan))
        J = wgx * (lev.K[0, 0] * gx) + wgy * (lev.K[1, 1] * gy)
        n = simoncelli_noise(wgx * wgx + wgy * wgy, np.float32(p["sigma1"]), np.float32(p["sigma2"]))
        G = self.rotation_jacobian(lev, geo, rho, wgx, wgy)
        ok = np.isfinite(r) & np.isfinite(J) & np.isfinite(rho) & np.isfinite(G.sum(axis=2))
        r = np.where(ok, r, 0).astype(np.float32)
        J = np.where(ok, J, 0).astype(np.float32)
        n = np.where(ok, n, 1).astype(np.float32)
        G = np.where(ok[..., None], G, 0).astype(np.float32)
        H, g, pixels = rotation_normal_equations(r, J, G, n, ok, huber=float(p["rotation_huber"]))
        fit = solve_rotation(H, g, self.rotation_sigma, float(p["rotation_info_scale"]), pixels,
                             max_step=max(5.0 * self.rotation_sigma, 2e-3), current=self.delta)
        self.rotation_cov = fit.cov
        if fit.pixels == 0:
            return geo
        Rd = _rotvec_matrix(fit.delta)
        self.R = Rd @ self.R
        self.T = Rd @ self.T
        self.delta = self.delta + fit.delta
        return self._geometry(lev)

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
            cost = binomial_blur(np.where(np.isfinite(r), r * r, np.float32(1e4)).astype(np.float32))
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
        coarsest = rho is None or lev.index == self.n_levels - 1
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
                cost = binomial_blur(np.where(np.isfinite(r), r * r, np.float32(1e4)).astype(np.float32))
                use_sweep = ~np.isfinite(rho) | (sweep_cost < 0.5 * cost)
                rho = np.where(use_sweep, sweep, rho).astype(np.float32)
        rho = np.ascontiguousarray(rho, np.float32)
        if (p["rotation_refine"] and self.rotation_sigma > 0 and not coarsest
                and p["rotation_min_level"] <= lev.index <= p["rotation_max_level"]):
            for _ in range(int(p["rotation_steps"])):
                geo = self._refine_rotation(lev, geo, stack0, rho)
            x, y = geo[0], geo[1]
        n_iter = p["iterations"][min(lev.index, len(p["iterations"]) - 1)]
        final = lev.index == 0
        s1, s2 = np.float32(p["sigma1"]), np.float32(p["sigma2"])
        # the finest level makes the measurement; coarser levels only initialise it
        # (bilinear there: same error on both benchmark flights, a fifth of the cost)
        interp = INTERPOLATION[p["warp_interpolation"]] if final else cv2.INTER_LINEAR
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
            den = binomial_blur(jj)
            num = binomial_blur(Jn * (J * rho - r))
            last = final and it == n_iter - 1
            lam = np.float32(0.0 if last else p["damping"])
            with np.errstate(divide="ignore", invalid="ignore"):
                # damping towards the current estimate where the window has no texture
                rho_new = (num + lam * binomial_blur(rho) * den.mean()) / (den + lam * den.mean())
            if not last:
                rho_new = np.where(np.isfinite(rho_new), rho_new, rho)
                rho = np.clip(rho_new, -0.2 * rho_max, rho_max).astype(np.float32)
                continue
            if p["centroid_correction"]:
                rho_new = _centroid_corrected(rho_new, jj, den)
            # final measurement at the finest level: sandwich variance and Birge ratio
            with np.errstate(divide="ignore", invalid="ignore"):
                var = binomial_blur(jj, BINOMIAL5_SQ) / (den * den)
                chi2 = _window_chi2(r, J, Jn, n, ok, rho)
            if p["shift_window"] > 0:
                rho_new, var, chi2 = shiftable_windows(rho_new, var, chi2, int(p["shift_window"]))
            var = var * np.maximum(chi2, 1.0) * np.float32(p["var_scale"])
            good = (den > p["min_information"]) & np.isfinite(rho_new) & np.isfinite(var)
            good &= (rho_new > -0.2 * rho_max) & (rho_new < rho_max)
            rho_new = np.where(good, rho_new, np.nan).astype(np.float32)
            var = np.where(good, var, np.nan).astype(np.float32)
            self.last = DepthLevel(rho_new, var, gx, gy, x, y)
            return rho_new
        if lev.index > 0 and p["smooth_coarse"]:
            # precision-weighted smoothing spreads estimates into weak-texture areas
            w = den + np.float32(1e-6)
            rho = (binomial_blur(binomial_blur(rho * w)) / binomial_blur(binomial_blur(w))).astype(np.float32)
        return rho
