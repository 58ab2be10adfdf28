"""Per-pixel depth with an error variance from an image sequence with known camera motion.

The paper's vision stage (Sinopoli et al. 2001, sec. 3): "multi-scale probabilistic
optical flow modified to recover depth", Kalman-filtered over frames (docs/method.md §2).
:class:`DepthEstimator` runs, per image:

1. **Measurement** (:class:`uavnav.vision.direct.DirectSolver` over the pyramid of
   :func:`uavnav.vision.pyramid.coarse_to_fine`): direct inverse depth with the known
   motion, against the image ``reference_lag`` frames back (default 2), not the previous
   one: far pixels, with a fraction of a pixel of parallax per frame in forward flight,
   get twice the parallax per measurement (median depth error at 40-80 m -20 %). Its
   variance adds the relative-pose noise (:func:`uavnav.vision.motion.pose_variance`).
2. **Kalman filter over frames** (Matthies, Kanade, Szeliski 1989) on rho per pixel:
   predict (:class:`Predictor`) by forward-warping the previous map with the known motion
   (rho' = rho / (r3.x + rho T_z); z-buffered splat and exact resampling, compiled with
   numba), variance through d rho'/d rho, inflated; update with the new measurement
   (:func:`kalman_update`).
3. **Outliers** (:func:`fuse`): a REMODE-style inlier model (Vogiatzis & Hernandez 2011,
   Pizzoli et al. 2014): each measurement is an inlier N(rho, p + s^2) with probability
   pi = a/(a+b) or an outlier uniform on [0, rho_max]; measurements more likely outliers
   are not fused, Beta counts (a, b) track the inlier ratio and a pixel is re-initialised
   when b > a.
4. **Honest variance**: the reported variance adds the occlusion-edge term
   (:func:`uavnav.vision.motion.edge_variance`): near a depth discontinuity the estimate
   mixes the two surfaces, a systematic error that fusion does not reduce, so the pixel
   gets the neighbourhood's range of rho.

Frames and units: camera optical frame (x right, y down, z forward); depth Z in metres
along the optical axis, rho = 1/Z in 1/m, variances in m^2 and 1/m^2; images in grey
levels (0..255). ``T_world_cam`` (4, 4) maps camera points into any fixed world frame.
The filter state is (rho, p, a, b): inverse depth, its variance, and the Beta counts of
inlier and outlier measurements, each (H, W) float32.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from uavnav.vision._depth_kernels import resample_kernel, splat_kernel
from uavnav.vision.direct import INTERPOLATION, DirectSolver
from uavnav.vision.motion import edge_variance, gradients, pixel_grid, pose_variance
from uavnav.vision.pyramid import build_pyramid, coarse_to_fine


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
    var_scale=3.4,         # correlated residuals (interpolation, pyramid blur, the error
                           # floor that a longer baseline does not shrink). Fitted on the fit
                           # half of the scenario suite (benchmarks/bench_suite.py --only fit,
                           # with reference_parallax): 2.6 (the value set on the sample
                           # flight alone) put 2 of 6 worlds in 90-98 % 2-sigma calibration,
                           # 3.4 puts 3 (world 01 86.6 -> 89.0 %, 07 85.7 -> 88.3 %, 11 88.0
                           # -> 90.1 %, 03 97.1 -> 97.9 %) for -2 points of coverage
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
                                # centroid to its centre (first order, direct._centroid_corrected).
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
                           # pixels, at no extra cost (1: consecutive frames). With
                           # reference_parallax, only until the filter has a depth map
    reference_parallax=10.0,  # px: afterwards the reference is the most recent past frame
                           # whose baseline B gives f B / Z_med >= this parallax (Z_med the
                           # state's median depth, f the focal length in px), at most
                           # max_reference_lag frames back: the parallax a measurement sees
                           # no longer depends on the frame rate, speed, height or resolution
                           # (0 = always reference_lag). 10 px = the sample flight's lag 2
    motion_lag_exponent=1.0,  # the motion error of a measurement lag frames back, as
                           # motion_sigma * lag**this: 0.5 is the random walk of the motion
                           # errors over the lag; 1.0 also counts the overlap of consecutive
                           # measurements' intervals (lag - 1 of lag shared: correlated
                           # errors the Kalman filter would fuse as independent). Fit half of
                           # the suite at max_reference_lag 10: 0.75 puts world 05 at 83.8 %
                           # 2-sigma calibration, 1.0 all five of 01/05/07/09/11 in 90-98 %
    rotation_refine=True,  # refine the measurement's rotation from the images, the inverse
                           # depth eliminated per window (uavnav.vision.rotation), prior: the
                           # lag-grown motion_sigma[1]
    rotation_max_level=2,  # ... at the pyramid levels rotation_min_level..rotation_max_level
    rotation_min_level=0,  # (0 = finest; never the coarsest, whose depth is a plane sweep)
    rotation_steps=1,      # Gauss-Newton steps per level
    rotation_info_scale=4.0,  # image information divided by this (correlated pixel errors)
    rotation_huber=2.0,    # Huber threshold, sigmas of the depth-eliminated residual
    rotation_posterior=True,  # the motion term's rotation part from the refinement's posterior
                           # covariance instead of the lag-grown motion_sigma[1]
    max_reference_lag=10,  # frames kept for the reference (memory: one pyramid each). Fit
                           # half of the suite (motion_lag_exponent 1): cap 5 / 10 / 20 ->
                           # coverage 01 52 / 59 / 61 %, 05 12 / 25 / 26 %, 11 68 / 75 / 76 %;
                           # calibration 01 95.9 / 92.9 / 89.5 %, 05 95.3 / 92.4 / 91.8 %.
                           # (Before, with the random-walk exponent 0.5 and the rotation bias
                           # of the odometry since removed, 10 put world 01 at 79 %)
)


def kalman_update(rho_prior, p_prior, rho_meas, var_meas):
    """Scalar Kalman update per pixel (Matthies-Kanade-Szeliski; docs/method.md §2).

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


class Predictor:
    """The filter's predict (MKS): the per-pixel state carried to the next frame.

    A z-buffered forward warp (splat) of the previous state with the motion
    X1 = R X0 + T, the nearest surface winning, then an exact resampling of the previous
    state at each pixel's source (:meth:`refine`); the variance goes through
    d rho'/d rho and is inflated by ``process_var`` (relative) and ``process_noise``
    (relative sigma of rho); the splat's one-pixel holes get ``hole_sigma`` more.

    Parameters
    ----------
    K : (3, 3)
        Intrinsics, pixels.
    shape : (H, W)
        Image size, pixels.
    process_var, process_noise, hole_sigma : float
        See :data:`DEFAULTS`.
    """

    def __init__(self, K, shape: tuple[int, int], process_var: float, process_noise: float,
                 hole_sigma: float):
        K = np.asarray(K, float)
        self.fc = tuple(float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        self.x, self.y = pixel_grid(K, shape)
        self.process_var = float(process_var)
        self.process_noise = float(process_noise)
        self.hole_sigma = float(hole_sigma)

    def __call__(self, state, R, T):
        """The predicted state (rho, p, a, b) after the motion (R (3, 3), T (3,) m); compiled."""
        rho, p, a, b = state
        fx, fy, cx, cy = self.fc
        R = np.ascontiguousarray(R, np.float64)
        T = np.ascontiguousarray(T, np.float64)
        rho_p, p_p, a_p, b_p, holes = splat_kernel(rho, p, a, b, self.x, self.y, R, T, fx, fy, cx, cy,
                                                   self.process_var, self.process_noise)
        rho_n, p_n, a_n = resample_kernel(rho, p, rho_p, p_p, a_p, holes, self.x, self.y, R, T,
                                          fx, fy, cx, cy, self.process_var, self.process_noise,
                                          self.hole_sigma)
        return rho_n, p_n, a_n, b_p

    def numpy(self, state, R, T):
        """The numpy twin of :meth:`__call__` (vectorised splat with ``np.maximum.at``)."""
        rho, p, a, b = state
        H, W = rho.shape
        x, y = self.x, self.y
        R = [[float(v) for v in row] for row in R]  # Python floats keep float32 arrays float32
        T = [float(v) for v in T]
        ok = np.isfinite(rho) & (rho > 0) & np.isfinite(p)
        rho_s = np.where(ok, rho, np.float32(0))
        Xx = R[0][0] * x + R[0][1] * y + R[0][2] + rho_s * T[0]
        Xy = R[1][0] * x + R[1][1] * y + R[1][2] + rho_s * T[1]
        Xz = R[2][0] * x + R[2][1] * y + R[2][2] + rho_s * T[2]
        rho1, jac = predict_inverse_depth(rho_s, R, T, x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            fx, fy, cx, cy = self.fc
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
        # one gather of the stacked source state (faster than masked scatters)
        g = np.stack([rho1.astype(np.float32), jac.astype(np.float32), p, a, b], axis=-1)
        g = g.reshape(-1, 5)[src_all.ravel()].reshape(H, W, 5)
        r1 = g[..., 0]
        rho_p = np.where(have, r1, np.float32(np.nan))
        p_p = np.where(have, g[..., 1] ** 2 * g[..., 2] * np.float32(1.0 + self.process_var)
                       + (np.float32(self.process_noise) * r1) ** 2, np.float32(np.nan))
        a_p = np.where(have, g[..., 3], np.float32(0))
        b_p = np.where(have, g[..., 4], np.float32(0))
        return self.refine(state, R, T, rho_p, p_p, a_p, b_p, holes)

    def refine(self, state, R, T, rho_p, p_p, a_p, b_p, holes):
        """Remove the splat's rounding: resample the previous state at the exact source.

        With the splatted rho' each new pixel x1 maps back to x0 = pi(R^T x1 - rho' R^T T);
        the previous rho and p are sampled there bilinearly and pushed through the MKS
        predict again. Where the bilinear sample mixes surfaces (it disagrees with the
        z-buffered value by more than 5 %), the splatted value is kept, except in the
        splat's holes: their seed came from a neighbour (the nearest surface), and keeping
        it would grow near surfaces into far ones frame after frame.
        """
        rho, p, _a, _b = state
        x, y = self.x, self.y
        bvec = [float(v) for v in np.asarray(R).T @ np.asarray(T)]
        Rt = [[float(R[j][i]) for j in range(3)] for i in range(3)]
        r0 = np.nan_to_num(rho_p, nan=0.0)
        ax = Rt[0][0] * x + Rt[0][1] * y + Rt[0][2] - r0 * bvec[0]
        ay = Rt[1][0] * x + Rt[1][1] * y + Rt[1][2] - r0 * bvec[1]
        az = Rt[2][0] * x + Rt[2][1] * y + Rt[2][2] - r0 * bvec[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x0 = ax / az
            y0 = ay / az
        fx, fy, cx, cy = self.fc
        u0 = (fx * x0 + cx).astype(np.float32)
        v0 = (fy * y0 + cy).astype(np.float32)
        st = cv2.remap(cv2.merge([np.nan_to_num(rho, nan=0.0).astype(np.float32),
                                  np.nan_to_num(p, nan=0.0).astype(np.float32)]),
                       u0, v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0))
        rho_b, jac = predict_inverse_depth(st[..., 0], R, T, x0, y0)
        ok = np.isfinite(rho_p) & np.isfinite(rho_b) & (st[..., 1] > 0) & (rho_b > 0)
        ok &= (np.abs(rho_b - rho_p) < 0.05 * rho_p) | holes
        rho_n = np.where(ok, rho_b, rho_p).astype(np.float32)
        p_b = jac**2 * st[..., 1] * (1.0 + self.process_var) + (self.process_noise * rho_b) ** 2
        p_n = np.where(ok, p_b, p_p).astype(np.float32)
        # hole pixels carry a neighbour's guess (at a disocclusion: the foreground's):
        # weak prior, weak inlier record, so the background's measurement takes over
        p_n = np.where(holes, 4.0 * p_n + (self.hole_sigma * rho_n) ** 2, p_n).astype(np.float32)
        a_p = np.where(holes, np.minimum(a_p, 2.0), a_p).astype(np.float32)
        return rho_n, p_n, a_p, b_p


def fuse(prior, rho_m, var_m, meas_ok, rho_max: float, gate: float):
    """Kalman update with the REMODE-style inlier gate (see the module docstring).

    Parameters
    ----------
    prior : (rho, p, a, b) or None
        The predicted state (None: no state yet).
    rho_m, var_m : (H, W) float32
        This frame's measurement (1/m) and its variance (1/m^2).
    meas_ok : (H, W) bool
        Where the measurement is valid.
    rho_max : float
        Upper end of the outliers' uniform distribution, 1/m.
    gate : float
        Minimum inlier posterior to fuse.

    Returns
    -------
    state : (rho, p, a, b), each (H, W) float32
    fused : int
        Pixels fused (inliers).
    """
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
    lik_out = 1.0 / rho_max
    pi = (a_p + 1.0) / (a_p + b_p + 2.0)
    post = pi * lik_in / (pi * lik_in + (1 - pi) * lik_out)
    inlier = both & (post >= gate)
    outlier = both & ~inlier
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # kept only where inlier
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
    state = (rho_n.astype(np.float32), p_n.astype(np.float32), a_n.astype(np.float32),
             b_n.astype(np.float32))
    return state, int(inlier.sum())


class DepthEstimator:
    """Depth and its variance from a monocular image sequence with known poses.

    Parameters
    ----------
    K : (3, 3) intrinsics (pixels) of the (undistorted) images.
    width, height : image size, pixels.
    **params : see :data:`DEFAULTS` (noise model, pyramid, filter, gating).

    Call :meth:`update` once per image, in time order. The first call only stores the
    image (no depth: all NaN). :attr:`state` is the filter state (rho, p, a, b) on the
    last image's grid (None before the first measurement); :attr:`last_measurement`
    the last frame's measurement (rho, var_rho) before fusion.
    """

    def __init__(self, K, width: int, height: int, **params):
        unknown = set(params) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"unknown DepthEstimator parameters: {sorted(unknown)}")
        if params.get("warp_interpolation", DEFAULTS["warp_interpolation"]) not in INTERPOLATION:
            raise ValueError(f"warp_interpolation must be one of {sorted(INTERPOLATION)}")
        self.K = np.asarray(K, float)
        if self.K.shape != (3, 3) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError("K must be a (3, 3) intrinsic matrix with positive focal lengths")
        self.width, self.height = int(width), int(height)
        self.params = dict(DEFAULTS, **params)
        self.params["rho_max"] = 1.0 / float(self.params["depth_min"])
        pq = self.params
        self.predictor = Predictor(self.K, (self.height, self.width), pq["process_var"], pq["process_noise"],
                                   pq["hole_sigma"])
        self._prev = None          # (pyramid, gradients, T_world_cam)
        self._hist: list = []      # the last max_reference_lag + 1 of those, oldest first
        self._state = None         # (rho, p, a, b) on the previous image's grid
        self._cache: dict = {}
        self.timings: dict[str, float] = {}
        self.last_measurement: tuple[np.ndarray, np.ndarray] | None = None
        self.last_rotation = np.zeros(3)  # rad: the last measurement's rotation refinement

    @property
    def state(self):
        """The filter state (rho, p, a, b), each (H, W) float32, or None."""
        return self._state

    def _empty(self) -> DepthResult:
        nan = np.full((self.height, self.width), np.nan, np.float32)
        return DepthResult(nan, nan.copy(), nan.copy(), nan.copy())

    def reset(self) -> None:
        """Forget the filter state (e.g. after a gap in the log)."""
        self._prev = None
        self._hist = []
        self._state = None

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
        keep = max(1, int(p["reference_lag"]),
                   int(p["max_reference_lag"]) if p["reference_parallax"] > 0 else 0)
        self._hist = self._hist[-(keep + 1):]
        lag_used = self._reference_lag(T_wc)
        pyr0, grad0, T_w0 = self._hist[-1 - lag_used]
        T_p = np.linalg.inv(T_wc) @ T_wp  # previous frame -> current: the predict's motion
        T_10 = np.linalg.inv(T_wc) @ T_w0  # reference frame -> current: the measurement's
        R, T = T_10[:3, :3], T_10[:3, 3]
        Rp, Tp = T_p[:3, :3], T_p[:3, 3]
        self._prev = (pyr1, grad1, T_wc)
        if np.linalg.norm(T) < 1e-6:  # no baseline: no depth information, keep the state
            if self._state is not None:
                self._state = self.predictor(self._state, Rp, Tp)
            return self._result(0, 0)
        prior = None
        if self._state is not None:
            prior = self.predictor(self._state, Rp, Tp)
        t2 = time.perf_counter()
        self._add_time("predict", t2 - t1)
        # the frame-to-frame motion errors add up over the lag like a random walk, and the
        # measurements of consecutive frames share lag - 1 of those intervals: the filter
        # fuses them as independent, so the motion term is inflated by their overlap
        ms = float(lag_used) ** float(p["motion_lag_exponent"]) * np.asarray(p["motion_sigma"], float)
        solver = DirectSolver(R, T, p, grad0, self._cache, n_levels=len(pyr1), rotation_sigma=float(ms[1]))
        init = None
        if prior is not None and p["init_from_prior"]:
            init = np.where(prior[2] >= 1, prior[0], np.nan).astype(np.float32)
        coarse_to_fine(pyr0, pyr1, self.K, solver, init)
        t3 = time.perf_counter()
        self._add_time("measure", t3 - t2)
        m = solver.last
        self.last_rotation = solver.delta
        rot_cov = solver.rotation_cov if p["rotation_refine"] and p["rotation_posterior"] else None
        var_m = m.var + pose_variance(m.x, m.y, m.gx, m.gy, np.abs(m.rho), float(ms[0]), float(ms[1]),
                                      rotation_cov=rot_cov)
        var_m = var_m.astype(np.float32)
        meas_ok = np.isfinite(m.rho) & np.isfinite(var_m) & (var_m > 0)
        self.last_measurement = (m.rho, var_m)  # this frame's measurement before fusion
        self._state, fused = fuse(prior, m.rho, var_m, meas_ok, p["rho_max"], p["gate"])
        self._add_time("update", time.perf_counter() - t3)
        return self._result(int(meas_ok.sum()), fused)

    def _reference_lag(self, T_wc: np.ndarray) -> int:
        """Frames back to the reference image (see ``reference_parallax`` in :data:`DEFAULTS`)."""
        p = self.params
        n = len(self._hist) - 1
        lag = min(max(1, int(p["reference_lag"])), n)
        if p["reference_parallax"] <= 0 or self._state is None:
            return lag
        rho = self._state[0][::8, ::8]
        rho = rho[np.isfinite(rho) & (rho > 0)]
        if rho.size < 16:
            return lag
        f = float(np.sqrt(self.K[0, 0] * self.K[1, 1]))
        need = float(p["reference_parallax"]) / (f * float(np.median(rho)))  # baseline, m
        c = T_wc[:3, 3]
        for k in range(1, n + 1):
            if np.linalg.norm(self._hist[-1 - k][2][:3, 3] - c) >= need:
                return k
        return n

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
