"""The Bayesian 3D risk map: occupancy probability per cubic cell (Sinopoli et al. 2001, §3).

Each cell of a :class:`~uavnav.grid.GridSpec` (map frame: x easting, y northing in the
planning CRS, z metres AMSL) holds the probability R that it is occupied. R starts at
the prior R_0 (:func:`~uavnav.riskmap.prior.prior_from_dem`, or a flat value) and is
refined by every depth map with the paper's **updating law (4)**, written in log-odds,
and the **sensor model (5)** in its corrected form (both in :mod:`uavnav.riskmap.model`,
docs/method.md §3). The map owns its settings, as an OctoMap tree does: its
:class:`~uavnav.riskmap.model.SensorModel` and the clamp ``r_clamp`` of R.

The update (:meth:`RiskMap.update`) is the paper's method, not ray casting: every cell
centre of the camera frustum's sub-block is projected into the depth image and its
distance along the optical axis is compared with the measured depth at its projection,
``s = z_cell - d(u, v)``. ``s << 0``: the camera saw through the cell (free);
``s`` a little above 0: the cell holds the visible surface (occupied);
``s >> 0``: hidden behind it (p -> R_0, no change). σ² of ``s`` = depth variance at
the pixel + camera position error along the ray + the cell's extent (c²/12).

By default (``SensorModel.footprint``) the comparison is made at 5 points of the cell's
image footprint widened by the lateral pose uncertainty (the centre and ±√3·σ_lat along
both image axes, σ_lat² = c²/12 + the pose error across the ray) and the cell takes the
*second largest* of the 5 values of (5) (``footprint_rank``). A cell is occupied if any
part of it holds a surface, so the rays through it combine as an "or", not an average:
averaging let the background seen past a thin tree or a building's edge outvote the
rays that hit it (a cell at a silhouette edge averaged to about its prior). The second
largest rather than the largest, so that one pixel of foreground depth bled across an
occlusion edge cannot mark the free cell beside an obstacle. Measured against the
average of the same 5 values (``benchmarks/bench_riskmap.py``): +5 to +8 points of
detection at the same false-alarm rate. ``footprint=False`` is the paper's centre
pixel.
The kernel (:mod:`uavnav.riskmap._kernels`) is compiled with numba and runs the altitude
layers of the frustum block in parallel (``numba.set_num_threads`` sets the threads; the
per-cell work does not vectorise well in numpy: a numpy twin of the centre method,
:class:`uavnav.riskmap._reference.ReferenceRiskMap`, is kept as a reference).

Only what can change is visited: the frustum's sub-block, cut per row to the cells
that project into the image, and in depth to the farthest *usable* surface (σ within
``sigma_max``) plus its thickness and uncertainty — far terrain whose depth is too vague
to use costs nothing. Within that block, a cell that lies beyond every usable surface
its footprint samples can reach by more than 6·sqrt(σ² + ξ²) (the kernel's "hidden"
test, bounded per 8×8-pixel tile) is skipped before any depth lookup, and one far in
front of every surface there (s < −8·sqrt(σ² + ξ²) at every sample, all usable) takes
p = 0 without lookups: the map is the same bit for bit, and on the 489-frame benchmark
flight the map update takes 22 % less time (70 % of the sampled cells were hidden).

Skipping large σ matters (``SensorModel.sigma_max``: 4 m with the DEM prior in
``build-riskmap``; measured on the benchmark flights with the depth's near-side edge
term, 4 → 4.25 m gives +0.2 points of detection and takes the samples' false alarms past
1 %; about 2 m with a flat prior of 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec
from uavnav.riskmap import _kernels
from uavnav.riskmap.model import SensorModel, logit, probability_interval, sigmoid

__all__ = ["RiskMap", "UpdateStats", "pose_terms"]

HIDDEN_TILE = 8  # px: tiles of the early "hidden" test (_kernels.hidden_tiles)
FOOTPRINT_MIN_USED = 3  # footprint samples with usable depth needed to update a cell


@dataclass
class UpdateStats:
    """What one :meth:`RiskMap.update` did."""

    block: tuple[slice, slice, slice] | None  # (k, i, j) sub-block touched, None if outside
    cells_in_view: int  # cells of the block projecting into the image within range
    cells_measured: int  # of those, cells with a usable depth and σ
    cells_changed: int  # cells whose log-odds changed by more than 1e-3


def pose_terms(pose_sigma, R: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The camera pose uncertainty as (constant variance m², position cov m², attitude cov rad²).

    Parameters
    ----------
    pose_sigma : float, (3, 3) or (6, 6) array
        See :meth:`RiskMap.update`.
    R : ndarray (3, 3)
        Rotation camera optical frame -> map frame.

    Returns
    -------
    (float, ndarray (3, 3), ndarray (3, 3))
        A variance along every ray (m², from a scalar ``pose_sigma``), and the position
        and attitude covariances in camera axes (non-finite entries taken as 0).
    """
    ps = np.asarray(pose_sigma, dtype=float)
    zero = np.zeros((3, 3))
    if ps.ndim == 0:
        return float(ps) ** 2, zero, zero
    if ps.shape == (6, 6):
        pos, ang = ps[:3, :3], ps[3:, 3:]
    elif ps.shape == (3, 3):
        pos, ang = ps, zero
    else:
        raise InputError(f"pose_sigma must be a scalar, 3x3 or 6x6, got shape {ps.shape}")
    pos = np.where(np.isfinite(pos), pos, 0.0)
    ang = np.where(np.isfinite(ang), ang, 0.0)
    # small attitude errors (roll, pitch, yaw ~ rotations about the map axes) -> camera axes
    return 0.0, R.T @ pos @ R, R.T @ ang @ R


class RiskMap:
    """Bayesian occupancy grid with the updating law (4) and the sensor model (5).

    Parameters
    ----------
    spec : GridSpec
        Grid geometry (map frame: planning CRS metres, z m AMSL).
    prior : float or ndarray (nz, ny, nx)
        Prior occupancy R_0 per cell (kept: law (4) needs it), in (0, 1).
    sensor : SensorModel, optional
        The sensor model (5) and its settings (ξ, p clamp, usable depth, range,
        footprint); default ``SensorModel()``. With ``footprint``, a cell needs at least
        ``FOOTPRINT_MIN_USED`` samples with usable depth.
    r_clamp : (float, float)
        Clamp of the map's probability R (applied in log-odds, as OctoMap's clamping
        thresholds). A cell whose prior lies outside this range may stay at its prior:
        the bounds are widened per cell to include R_0.

    Attributes
    ----------
    logodds : ndarray (nz, ny, nx) float32
        Log-odds of the posterior R.
    observations : ndarray (nz, ny, nx) uint16
        Frames in which each cell was observed: changed, or measured and not hidden far
        behind the surface (saturates at 65535).
    frames, cell_updates : int
        Depth maps received; cell changes made.
    """

    def __init__(
        self,
        spec: GridSpec,
        prior=0.5,
        *,
        sensor: SensorModel | None = None,
        r_clamp: tuple[float, float] = (0.1192, 0.971),
    ):
        self.spec = spec
        self.sensor = SensorModel() if sensor is None else sensor
        self.r_clamp = probability_interval("r_clamp", r_clamp)
        prior = np.asarray(prior, dtype=np.float32)
        if prior.ndim == 0:
            prior = np.full(spec.shape, float(prior), np.float32)
        if prior.shape != spec.shape:
            raise InputError(f"prior shape {prior.shape} does not match grid {spec.shape}")
        if not (np.all(prior > 0) and np.all(prior < 1)):
            raise ConfigError("prior", "probabilities must lie strictly between 0 and 1")
        self.prior = prior
        self._l0 = logit(prior.astype(np.float64)).astype(np.float32)
        self.logodds = self._l0.copy()
        self.observations = np.zeros(spec.shape, np.uint16)
        self.frames = 0
        self.cell_updates = 0

    @property
    def prior_logodds(self) -> np.ndarray:
        """logit R_0 per cell (nz, ny, nx), float64 (a copy)."""
        return self._l0.astype(np.float64)

    @property
    def logodds_clamp(self) -> tuple[float, float]:
        """``r_clamp`` in log-odds (before the per-cell widening to include R_0)."""
        lmin, lmax = (float(x) for x in logit(np.array(self.r_clamp)))
        return lmin, lmax

    # -- queries -------------------------------------------------------------------------

    def probability(self) -> np.ndarray:
        """Posterior R (nz, ny, nx) float32."""
        return sigmoid(self.logodds).astype(np.float32)

    def set_probability(self, risk: np.ndarray) -> None:
        """Replace the posterior (e.g. to resume from a saved map)."""
        risk = np.clip(np.asarray(risk, np.float64), 1e-6, 1 - 1e-6)
        self.logodds = logit(risk).astype(np.float32)

    # -- geometry ------------------------------------------------------------------------

    def frustum_block(
        self, K: np.ndarray, width: int, height: int, T_map_cam: np.ndarray, far: float
    ) -> tuple[slice, slice, slice] | None:
        """Index box (k, i, j slices) of the grid enclosing the view frustum up to ``far`` m."""
        R = T_map_cam[:3, :3]
        t = T_map_cam[:3, 3]
        kinv = np.linalg.inv(K)
        px = np.array(
            [
                [-0.5, -0.5, 1],
                [width - 0.5, -0.5, 1],
                [-0.5, height - 0.5, 1],
                [width - 0.5, height - 0.5, 1],
            ],
            float,
        )
        rays = px @ kinv.T  # z = 1
        pts = np.concatenate([rays * self.sensor.min_range, rays * far]) @ R.T + t
        lo = pts.min(axis=0)
        hi = pts.max(axis=0)
        sp = self.spec
        c = sp.cell
        j0 = max(0, int(math.floor((lo[0] - sp.west) / c)))
        j1 = min(sp.nx, int(math.floor((hi[0] - sp.west) / c)) + 1)
        i0 = max(0, int(math.floor((sp.north - hi[1]) / c)))
        i1 = min(sp.ny, int(math.floor((sp.north - lo[1]) / c)) + 1)
        k0 = max(0, int(math.floor((lo[2] - sp.z_bottom) / c)))
        k1 = min(sp.nz, int(math.floor((hi[2] - sp.z_bottom) / c)) + 1)
        if j0 >= j1 or i0 >= i1 or k0 >= k1:
            return None
        return slice(k0, k1), slice(i0, i1), slice(j0, j1)

    # -- update --------------------------------------------------------------------------

    def update(
        self, depth: np.ndarray, var: np.ndarray, K: np.ndarray, T_map_cam: np.ndarray, pose_sigma=0.0
    ) -> UpdateStats:
        """Fuse one depth map into the grid (sensor model (5) + updating law (4)).

        Parameters
        ----------
        depth : ndarray (H, W)
            Depth in metres along the optical axis (camera optical frame: x right,
            y down, z forward). NaN or <= 0: no information (skipped); +inf: the ray
            hit nothing within range (every cell along it is seen free).
        var : ndarray (H, W) or float
            Variance of the depth (m²); NaN / inf: skipped.
        K : ndarray (3, 3)
            Camera intrinsics (pixels; pixel (0, 0) centred at u = v = 0).
        T_map_cam : ndarray (4, 4)
            Camera optical frame -> map frame.
        pose_sigma : float, (3, 3) or (6, 6) array
            Camera pose uncertainty: a standard deviation (m) along every ray, or a
            position covariance (m², map axes), or a pose covariance
            [x, y, z, roll, pitch, yaw] (m², rad²; the attitude errors taken as small
            rotations about the map axes). The position part is projected on each
            cell's ray; the attitude part adds the variance of the ray's lateral shift
            at the cell, range²·(tr Σ_θ − uᵀΣ_θu), as a depth error (a surface at 45°
            to the ray).

        Returns
        -------
        UpdateStats
        """
        depth = np.asarray(depth)
        if depth.ndim != 2:
            raise InputError(f"depth must be a 2D image, got shape {depth.shape}")
        h, w = depth.shape
        var = np.broadcast_to(np.asarray(var, dtype=np.float32), depth.shape)
        K = np.asarray(K, dtype=float)
        T = np.asarray(T_map_cam, dtype=float)
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise InputError("K must be 3x3 and T_map_cam 4x4")
        self.frames += 1
        if not (np.all(np.isfinite(T)) and np.all(np.isfinite(K))):
            return UpdateStats(None, 0, 0, 0)  # no pose for this frame: nothing to fuse

        sm = self.sensor
        with np.errstate(invalid="ignore"):
            # pixels some cell can use (σ of s >= the depth's own σ)
            finite = (np.isfinite(depth) & (depth > 0) & (var <= sm.sigma_max**2)
                      & (np.sqrt(var) <= sm.rel_sigma_max * depth + self.spec.cell))
        sky = bool(np.isinf(depth).any())
        far = sm.max_range
        if finite.any() and not sky:
            # nothing beyond the farthest usable surface (+ its thickness) can change
            dmax = float(np.max(depth[finite]))
            far = min(far, dmax + 3.0 * sm.xi + 2.0 * self.spec.cell + 3.0 * sm.sigma_max)
        if not (finite.any() or sky) or far <= sm.min_range:
            return UpdateStats(None, 0, 0, 0)
        block = self.frustum_block(K, w, h, T, far)
        if block is None:
            return UpdateStats(None, 0, 0, 0)
        n_view, n_meas, changed = self._fuse_block(block, depth, var, K, T, far, pose_sigma)
        self.cell_updates += changed
        return UpdateStats(block, int(n_view), int(n_meas), int(changed))

    def _fuse_block(self, block, depth, var, K, T, far, pose_sigma) -> tuple[int, int, int]:
        """Sensor model (5) and law (4) on the cells of ``block`` (the compiled kernel).

        Returns (cells in view, cells measured, cells changed); updates ``logodds`` and
        ``observations`` in place. Arguments as :meth:`update`'s (``far``: m along the
        optical axis).
        """
        ks, is_, js = block
        R = T[:3, :3]
        const_var, cov_cam, ang_cam = pose_terms(pose_sigma, R)
        lmin, lmax = self.logodds_clamp
        sm = self.sensor
        sp = self.spec
        tile = HIDDEN_TILE if sm.footprint else 0
        if tile > 0:
            tiles = _kernels.hidden_tiles(
                depth, var, sp.cell**2 / 12.0 + const_var,
                sp.cell**2 / 12.0 + const_var + float(np.linalg.eigvalsh(cov_cam)[-1]),
                sm.xi, sm.sigma_max, sm.rel_sigma_max, sm.max_range, sp.cell, tile)
        else:
            tiles = np.zeros((2, 1, 1), np.float32)
        return _kernels.update_kernel(
            self.logodds,
            self._l0,
            self.prior,
            self.observations,
            ks.start,
            ks.stop,
            is_.start,
            is_.stop,
            js.start,
            js.stop,
            sp.west,
            sp.north,
            sp.z_bottom,
            sp.cell,
            np.ascontiguousarray(R.T),
            T[:3, 3].copy(),
            K,
            np.ascontiguousarray(depth, dtype=np.float32),
            np.ascontiguousarray(var, dtype=np.float32),
            sm.min_range,
            float(far),
            sp.cell**2 / 12.0,
            np.ascontiguousarray(cov_cam),
            np.ascontiguousarray(ang_cam),
            const_var,
            sm.sigma_max,
            sm.rel_sigma_max,
            sm.max_range,
            sm.xi,
            sm.p_clamp[0],
            sm.p_clamp[1],
            lmin,
            lmax,
            len(_kernels.DU) if sm.footprint else 1,
            sm.footprint_rank if sm.footprint else 1,
            FOOTPRINT_MIN_USED if sm.footprint else 1,
            1.0,
            tiles,
            tile,
        )

    # -- summary -------------------------------------------------------------------------

    def summary(self, threshold: float = 0.8) -> dict:
        """Frames used, cell updates, cells observed, occupied cells (R > threshold)."""
        r = self.probability()
        obs = self.observations > 0
        return {
            "frames": self.frames,
            "cell_updates": int(self.cell_updates),
            "cells_observed": int(np.count_nonzero(obs)),
            "cells_total": int(r.size),
            "occupied_observed": int(np.count_nonzero((r > threshold) & obs)),
            "occupied_total": int(np.count_nonzero(r > threshold)),
        }
