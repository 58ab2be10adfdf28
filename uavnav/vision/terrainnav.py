"""Terrain-referenced position correction: the depth maps' ground points registered to the DEM.

The odometry's position error is a slow drift (about 2 m after 50 s in the simulator's
model, like an EKF between GNSS fixes), and the GNSS fixes themselves carry a correlated
error of the same size, so neither can place the camera to better than a metre. The
depth maps can: most of their pixels see the terrain, whose shape the DEM gives. Shifting
the camera by an offset o = (ox, oy, oz) moves every back-projected point X_i by o, and
the vertical residual to the DEM

    r_i(o) = (z_i + oz) − h(x_i + ox, y_i + oy)

vanishes for the true offset on every terrain pixel. The DEM's slopes make the two
horizontal components observable (the Jacobian row is [−∂h/∂x, −∂h/∂y, 1]); on flat
ground only oz is, and the filter then keeps the horizontal offset at its prediction.
This is terrain-aided navigation (TERCOM/SITAN) with a dense depth map as the altimeter.

:class:`TerrainNavigator` is a Kalman filter over o, a random walk between frames (the
drift's rate, ``walk`` m/√s); each frame's measurement is an iterated (Gauss-Newton) MAP
solve over a sub-sampled set of pixels with usable depth, with

* Tukey weights on r_i/σ_i, σ_i = the depth error along the ray projected on the
  surface normal plus the DEM's own error, so gross outliers do not pull;
* points more than ``obstacle_margin`` above the DEM dropped: trees and buildings stand
  on the terrain, the DEM does not know them; and points whose surface normal (from the
  depth map's neighbours) is tilted more than ``max_tilt`` (30°) from the vertical:
  walls and tree sides below that margin, and depth edges, pulled the registration
  (measured on the 489-frame benchmark flight: corrected position rms [0.32, 0.42, 0.19]
  -> [0.28, 0.33, 0.13] m; 15° leaves too little slope to observe x, 0.60 m);
* the measurement information divided by ``inflation``: the depth errors of one frame are
  correlated over pixels and from frame to frame (the depth filter's state is carried
  over), so the formal (J^T W J)^-1 is far too optimistic;
* a per-frame depth scale error k (X_i -> t + (1 + k)(X_i - t), prior σ ``scale_sigma``
  0.01) solved jointly and discarded: on nearly flat ground k moves every point
  vertically by k·AGL, which would otherwise be taken for a height offset. The points'
  ranges and directions vary too little within one frame to separate k from the offset
  when its prior is loose (σ 0.03 roughly doubled the corrected position's error on the
  suite's fit half, see the parameter);
* no registration during the first ``warmup`` seconds (0.25): the odometry's drift starts
  at zero and the depth filter's first frames are the least converged; the σ gate above
  already keeps what has not converged out, so the wait is short.

The corrected pose is the odometry's translated by o; its position covariance becomes
the filter's plus ``floor``² (the DEM's unmodelled error). Frames: map frame (x easting,
y northing in the DEM's CRS, z metres AMSL), camera optical frame (x right, y down,
z forward); metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.io.dem import Heightfield

__all__ = ["TerrainFix", "TerrainNavigator"]


@dataclass
class TerrainFix:
    """One frame's terrain registration."""

    offset: np.ndarray  # (3,) m, the filter's offset after this frame (map frame)
    sigma: np.ndarray  # (3,) m, its 1-sigma
    n_points: int  # terrain points used (non-zero weight)
    updated: bool  # False: too few points, prediction only


class TerrainNavigator:
    """Kalman filter of the odometry's position offset, measured against the DEM.

    The offset is a random walk of ``walk`` m/√s between frames, or, with
    ``use_odometry_cov``, grows as the odometry's own stated position covariance does.

    Parameters
    ----------
    heights : Heightfield
        The DEM in the map frame's CRS (heights m AMSL, bilinear between samples).
    stride : int or None
        Pixel sub-sampling of the depth map (both axes). None: scaled with the image,
        ``round(4 sqrt(W H / (320 x 240)))``, so every resolution gives about 4800 samples
        (the 320 x 240 value of 4 px, at which ``min_points`` and ``inflation`` were set)
        and the normals' baseline covers the same angle.
    walk : float
        Random-walk rate of the offset (m/√s): the odometry's drift velocity.
    use_odometry_cov : bool
        Take the process noise from the growth of the odometry's stated covariance
        instead (measured worse on the long benchmark flight: it grows too fast early).
    inflation : float
        Divisor of the measurement information (correlated depth errors, see module).
    dem_sigma : float
        1-sigma vertical error (m) of the DEM, added to every point's residual σ.
    obstacle_margin : float
        Points higher than this (m) above the DEM (plus 2σ) are not terrain.
    max_rel_sigma : float
        Depth pixels with σ_d > this × depth are not used. The depth errors are
        correlated over the image, so fewer, better points beat more, worse ones: 0.05 ->
        0.03 took the 489-frame benchmark flight's corrected position rms from
        [0.28, 0.33, 0.13] to [0.29, 0.26, 0.12] m and its map detection from 87.79 % to
        89.23 % (0.02 leaves too little slope to observe x: 0.60 m).
    floor : float
        1-sigma (m) added to the corrected position's stated covariance.
    min_points : int
        Fewer usable points: the frame only predicts. 40, fitted on the fit half of the
        scenario suite (benchmarks/bench_suite.py --only fit --terrain-param min_points=N):
        200 / 80 / 40 registered 34 / 213 / 215 of world 01's 240 frames and 0 / 4 / 12 of
        world 03's 78, corrected position error 0.50 / 0.47 / 0.47 m and 0.94 / 0.24 /
        0.15 m; the other four worlds unchanged.
    initial_sigma : float or (3,) floats
        1-sigma (m) of the offset at the first frame (east, north, up). The vertical one is
        the datum's uncertainty: small when the geoid undulation was given, about 1 m when
        it came from the EGM96 model.
    scale_sigma : float
        Prior 1-sigma of the per-frame depth scale error (dimensionless); 0 = not estimated.
        0.01, fitted on the fit half of the scenario suite (``--terrain-param
        scale_sigma=S``): S = 0 / 0.003 / 0.01 / 0.02 / 0.03 gave corrected position errors
        01 0.14 / 0.14 / 0.09 / 0.13 / 0.27 m, 03 0.17 / 0.18 / 0.20 / 0.23 / 0.28, 07 0.17 /
        0.15 / 0.06 / 0.19 / 0.33, 09 0.34 / 0.33 / 0.33 / 0.56 / 0.97, 11 0.36 / 0.31 / 0.26
        / 0.26 / 0.27 (05 registers none). Check half, 0 -> 0.01: 02 0.17 -> 0.25, 04 0.26 ->
        0.26, 06 0.33 -> 0.24, 08 1.09 -> 1.08, 10 0.40 -> 0.37, 12 0.15 -> 0.07 m.
    warmup : float
        Seconds from the first frame before registering (prediction only until then).
        0.25, fitted on the fit half of the scenario suite (``--terrain-param warmup=W``):
        W = 1 / 0.5 / 0.25 / 0 registered 215 / 227 / 233 / 233 of world 01's 240 frames,
        9 / 23 / 29 / 29 of 03's 78, 27 / 38 / 44 / 48 of 07's 50, 21 / 33 / 35 / 35 of 11's
        46, corrected position error 01 0.22 / 0.20 / 0.20 / 0.20 m, 03 0.28 / 0.17 / 0.17 /
        0.17, 07 0.25 / 0.22 / 0.17 / 0.17, 11 0.33 / 0.22 / 0.21 / 0.21 (05, 09 unchanged).
        Check half, 1 -> 0.25: 06 registered 11 -> 32 of 40, error 0.77 -> 0.32 m, its map
        detection 88.9 -> 90.7 %; 02 210 -> 232 of 240; 04 59 -> 73 of 78.
    max_tilt : float
        Degrees: only points whose surface normal is within this of the vertical are
        registered (0: all).
    """

    def __init__(self, heights: Heightfield, *, stride: int | None = None, walk: float = 0.05,
                 inflation: float = 10.0, dem_sigma: float = 0.2, obstacle_margin: float = 1.5,
                 max_rel_sigma: float = 0.03, floor: float = 0.3, min_points: int = 40,
                 initial_sigma: float | tuple[float, float, float] = 0.1,
                 scale_sigma: float = 0.01, warmup: float = 0.25,
                 use_odometry_cov: bool = False, max_tilt: float = 30.0):
        if (stride is not None and stride < 1) or walk < 0 or inflation <= 0 or dem_sigma <= 0 or floor < 0:
            raise ValueError("stride >= 1, walk >= 0, inflation > 0, dem_sigma > 0, floor >= 0")
        self.heights = heights
        self._stride = None if stride is None else int(stride)
        self.stride = 4 if stride is None else int(stride)  # set per image size in _grid
        self.walk = float(walk)
        self.inflation = float(inflation)
        self.dem_sigma = float(dem_sigma)
        self.obstacle_margin = float(obstacle_margin)
        self.max_rel_sigma = float(max_rel_sigma)
        self.floor = float(floor)
        self.min_points = int(min_points)
        self.use_odometry_cov = bool(use_odometry_cov)
        self.scale_sigma = float(scale_sigma)
        self.warmup = float(warmup)
        self.max_tilt = float(max_tilt)
        self._t0: float | None = None
        self.offset = np.zeros(3)
        self.P = np.diag(np.broadcast_to(np.asarray(initial_sigma, float), (3,)) ** 2)
        self._stamp: float | None = None
        self._S: np.ndarray | None = None
        self._rays: tuple | None = None

    def _grid(self, K, shape):
        key = (shape, tuple(np.asarray(K, float).ravel()))
        if self._rays is None or self._rays[0] != key:
            h, w = shape
            if self._stride is None:
                self.stride = max(1, int(round(4.0 * np.sqrt(h * w / (320.0 * 240.0)))))
            s = self.stride
            v, u = np.mgrid[s // 2:h:s, s // 2:w:s]
            Ki = np.linalg.inv(np.asarray(K, float))
            pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 0)
            self._rays = (key, v.ravel(), u.ravel(), (Ki @ pix).T)  # rays with z = 1
        return self._rays[1:]

    def _ground_like(self, depth, K, R, vi, ui):
        """Sampled pixels whose surface normal (from the depth map's neighbours ``stride``
        px away) is within ``max_tilt`` degrees of the vertical: terrain, not walls or
        the sides of trees, and not depth edges."""
        h, w = depth.shape
        s = self.stride
        Ki = np.linalg.inv(np.asarray(K, float))

        def point(v, u):
            vv, uu = np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)
            d = depth[vv, uu].astype(float)
            ray = np.stack([uu, vv, np.ones_like(uu)], 1).astype(float) @ Ki.T
            return ray * d[:, None]

        a = point(vi, ui + s) - point(vi, ui - s)
        b = point(vi + s, ui) - point(vi - s, ui)
        n = np.cross(a, b) @ R.T
        norm = np.linalg.norm(n, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.abs(n[:, 2]) / norm
        return np.isfinite(c) & (c >= np.cos(np.radians(self.max_tilt)))

    def _slope(self, x, y, e: float = 0.25):
        hf = self.heights
        gx = (hf.height(x + e, y) - hf.height(x - e, y)) / (2 * e)
        gy = (hf.height(x, y + e) - hf.height(x, y - e)) / (2 * e)
        return gx, gy

    def update(self, stamp: float, depth: np.ndarray, var: np.ndarray, K: np.ndarray,
               T_map_cam: np.ndarray, pose_cov: np.ndarray | None = None) -> TerrainFix:
        """Predict to ``stamp`` (s) and register this frame's depth (m along z, (H, W); NaN =
        none) with variance ``var`` (m², (H, W)) seen from the odometry pose ``T_map_cam``
        (4, 4) with intrinsics ``K`` (3, 3). Returns the filter's state after the frame.

        With ``use_odometry_cov`` and the odometry's stated covariance ``pose_cov`` (6, 6;
        position block m²), the offset's process noise is its growth (the drift the
        odometry itself declares) and the first frame starts from it; otherwise ``walk``
        and ``initial_sigma``."""
        S = None
        if self.use_odometry_cov and pose_cov is not None and np.all(np.isfinite(pose_cov[:3, :3])):
            S = np.diag(np.diag(np.asarray(pose_cov, float)[:3, :3]))
        if self._stamp is not None:
            dt = max(float(stamp) - self._stamp, 0.0)
            if S is not None and self._S is not None:
                self.P = self.P + np.maximum(S - self._S, 0.0)
            else:
                self.P = self.P + np.eye(3) * (self.walk**2 * dt)
        elif S is not None:
            self.P = S.copy()
        self._S = S
        self._stamp = float(stamp)
        if self._t0 is None:
            self._t0 = self._stamp
        vi, ui, rays = self._grid(K, depth.shape)
        d = depth[vi, ui].astype(float)
        sd = np.sqrt(var[vi, ui].astype(float))
        ok = np.isfinite(d) & (d > 0) & np.isfinite(sd) & (sd <= self.max_rel_sigma * d)
        T = np.asarray(T_map_cam, float)
        if self.max_tilt > 0 and np.all(np.isfinite(T)):
            ok &= self._ground_like(depth, K, T[:3, :3], vi, ui)
        hf = self.heights
        n_used = 0
        warm = self._stamp - self._t0 >= self.warmup
        if warm and ok.sum() >= self.min_points and np.all(np.isfinite(T)):
            pc = rays[ok] * d[ok, None]  # camera frame
            rng = np.linalg.norm(pc, axis=1)
            R, t = T[:3, :3], T[:3, 3]
            X = pc @ R.T + t
            ray = (X - t) / rng[:, None]
            sig_ray = sd[ok] * rng / d[ok]  # the depth error along the ray
            inside = hf.contains(X[:, 0], X[:, 1])
            X, ray, sig_ray = X[inside], ray[inside], sig_ray[inside]
            # unknowns: the offset o (prior: the prediction) and the frame's depth scale k
            Pinv = np.zeros((4, 4))
            Pinv[:3, :3] = np.linalg.inv(self.P)
            Pinv[3, 3] = 1.0 / self.scale_sigma**2 if self.scale_sigma > 0 else 1e12
            prior = np.r_[self.offset, 0.0]
            th = prior.copy()
            rel = X - t
            A = Pinv
            w = np.zeros(0)
            for _ in range(8):
                Xs = X + th[3] * rel
                x, y = Xs[:, 0] + th[0], Xs[:, 1] + th[1]
                r = Xs[:, 2] + th[2] - hf.height(x, y)
                gx, gy = self._slope(x, y)
                # a depth error along the ray moves the point by sig_ray·ray; its vertical
                # residual changes by (ray_z − ∇h·ray_xy) per metre
                sr = np.abs(ray[:, 2] - gx * ray[:, 0] - gy * ray[:, 1]) * sig_ray + self.dem_sigma
                z = r / sr
                w = np.where(np.abs(z) < 3.0, (1.0 - (z / 3.0) ** 2) ** 2, 0.0) / (sr * sr)
                w[r > self.obstacle_margin + 2.0 * sr] = 0.0
                J = np.stack([-gx, -gy, np.ones_like(gx), rel[:, 2] - gx * rel[:, 0] - gy * rel[:, 1]],
                             axis=1)
                Jw = J * w[:, None]
                A = Jw.T @ J / self.inflation + Pinv
                b = -(Jw.T @ r) / self.inflation - Pinv @ (th - prior)
                step = np.linalg.solve(A, b)
                th = th + step
                if np.max(np.abs(step[:3])) < 1e-3:
                    break
            n_used = int(np.count_nonzero(w))
            if n_used >= self.min_points:
                P = np.linalg.inv(A)[:3, :3]  # the offset's marginal (k discarded)
                self.P = 0.5 * (P + P.T)
                self.offset = th[:3]
        return TerrainFix(self.offset.copy(), np.sqrt(np.diag(self.P)), n_used,
                          n_used >= self.min_points)

    def correct(self, T_map_cam: np.ndarray, pose_cov: np.ndarray | None):
        """The odometry pose translated by the current offset, and its covariance with the
        position block replaced by the filter's (+ ``floor``²). Returns (T (4, 4), cov (6, 6) or None)."""
        T = np.array(T_map_cam, float)
        T[:3, 3] += self.offset
        if pose_cov is None:
            return T, None
        cov = np.array(pose_cov, float)
        cov[:3, :] = 0.0
        cov[:, :3] = 0.0
        cov[:3, :3] = self.P + np.eye(3) * self.floor**2
        return T, cov


def terrain_navigator(dem_path, crs: str | None,
                      initial_sigma: float | tuple[float, float, float] = 0.1) -> TerrainNavigator | None:
    """A :class:`TerrainNavigator` on the DEM at ``dem_path`` (:func:`uavnav.io.dem.read_dem`).

    None when the DEM's CRS is not the map CRS ``crs`` (None: any), since the navigator
    works in the DEM's coordinates.
    """
    from uavnav.geo import as_crs
    from uavnav.io.dem import read_dem

    hf = read_dem(dem_path)
    if crs is not None and as_crs(hf.crs) != as_crs(crs):
        return None
    return TerrainNavigator(hf, initial_sigma=initial_sigma)
