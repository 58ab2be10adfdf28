"""The Bayesian 3D risk map: occupancy probability per cubic cell (Sinopoli et al. 2001, §3).

Each cell of a :class:`~uavnav.grid.GridSpec` (map frame: x easting, y northing in the
planning CRS, z metres AMSL) holds the probability R that it is occupied. R starts at
the prior R_0 (:func:`prior_from_dem`, or a flat value) and is refined by every depth
map with the paper's **updating law (4)**, written in log-odds
(:func:`update_logodds`), and the **sensor model (5)** in its corrected form
(:func:`sensor_model`, see ``REFERENCE.md`` §3).

The update (:meth:`RiskMap.update`) is the paper's method, not ray casting: every cell
centre of the camera frustum's sub-block is projected into the depth image and its
distance along the optical axis is compared with the measured depth at its projection,
``s = z_cell - d(u, v)``. ``s << 0``: the camera saw through the cell (free);
``s`` a little above 0: the cell holds the visible surface (occupied);
``s >> 0``: hidden behind it (p -> R_0, no change). σ² of ``s`` = depth variance at
the pixel + camera position error along the ray + the cell's extent (c²/12).

By default (``footprint=True``) the comparison is made at 5 points of the cell's image
footprint widened by the lateral pose uncertainty (the centre and ±√3·σ_lat along both
image axes, σ_lat² = c²/12 + the pose error across the ray) and the cell takes the
*second largest* of the 5 values of (5) (``footprint_rank``). A cell is occupied if any
part of it holds a surface, so the rays through it combine as an "or", not an average:
averaging let the background seen past a thin tree or a building's edge outvote the
rays that hit it (a cell at a silhouette edge averaged to about its prior). The second
largest rather than the largest, so that one pixel of foreground depth bled across an
occlusion edge cannot mark the free cell beside an obstacle. Measured against the
average of the same 5 values (``benchmarks/bench_riskmap.py``): +5 to +8 points of
detection at the same false-alarm rate. ``footprint=False`` is the paper's centre
pixel.
The kernel is compiled with numba and runs the altitude layers of the frustum block in
parallel (``numba.set_num_threads`` sets the threads; the per-cell work does not
vectorise well in numpy: a numpy twin of the centre method, ``engine="numpy"``, is kept
as a reference).

Only what can change is visited: the frustum's sub-block, cut per row to the cells
that project into the image, and in depth to the farthest *usable* surface (σ within
``sigma_max``) plus its thickness and uncertainty — far terrain whose depth is too vague
to use costs nothing. Within that block, a cell that lies beyond every usable surface
its footprint samples can reach by more than 6·sqrt(σ² + ξ²) (the kernel's "hidden"
test, bounded per 8×8-pixel tile) is skipped before any depth lookup, and one far in
front of every surface there (s < −8·sqrt(σ² + ξ²) at every sample, all usable) takes
p = 0 without lookups: the map is the same bit for bit, and on the 489-frame benchmark
flight the map update takes 22 % less time (70 % of the sampled cells were hidden).

Skipping large σ matters: the expected evidence that (5) gives a cell truly holding the
surface (measured s ~ N(+1 m, σ²)) turns negative when σ grows too large — for ξ = 3 m
near σ = 4.5 m at R_0 = 0.3 and σ = 2.2 m at R_0 = 0.5 (later at the smaller R_0 of
most cells in the air) — so ``sigma_max`` (4 m with the DEM prior, whose R_0 is
0.05-0.4 in the air, in ``build-riskmap``; measured on the benchmark flights with the
depth's near-side edge term: 4 → 4.25 m gives +0.2 points of detection and takes the
samples' false alarms past 1 %) should be about 2 m with a flat prior of 0.5.

Engineering additions the paper leaves out (REFERENCE §3): p is clamped to
``[p_min, p_max]`` so one frame cannot make a cell certain, the map's log-odds are
clamped (OctoMap's 0.1192 / 0.971 by default) so a newly appeared obstacle is still
detected within a few frames, and pixels without usable depth or with a too large σ are
skipped (as σ -> inf the formula tends to R_0/2, a spurious "free" vote).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.special import ndtr

from uavnav.errors import InputError
from uavnav.grid import GridSpec

__all__ = [
    "HeightPrior",
    "RiskMap",
    "UpdateStats",
    "altitude_span",
    "extent_around_route",
    "extent_around_trajectory",
    "ground_from_dem",
    "logit",
    "make_grid",
    "prior_from_dem",
    "sensor_model",
    "update_logodds",
    "update_probability",
]


# ---------------------------------------------------------------------------------------
# Sensor model (eq. 5, corrected) and updating law (eq. 4)
# ---------------------------------------------------------------------------------------


def sensor_model(s, sigma, xi, r0):
    """P̂(occ | d): probability that a cell is occupied given one depth measurement (eq. 5).

    The corrected form of the paper's formula (REFERENCE.md §3)::

        p = R0·Φ(s/σ) + (1−R0)·ξ/√(σ²+ξ²)·exp(−s²/(2(σ²+ξ²)))·Φ(ξ·s/(σ·√(σ²+ξ²)))

    derived with the surface depth D ~ N(d, σ²) along the ray and an obstacle thickness
    T Rayleigh-distributed with scale ξ (P(T ≥ u) = exp(−u²/2ξ²)); cells hidden behind
    the obstacle keep the prior.

    Parameters
    ----------
    s : array_like
        Signed distance (m) of the cell centre behind the measured surface: distance of
        the cell from the camera minus the measured depth at its projection, both along
        the optical axis. ``-inf`` (the ray saw nothing, e.g. sky) gives p = 0.
    sigma : array_like
        Standard deviation of ``s`` (m), > 0.
    xi : float or array_like
        Obstacle-depth (thickness) scale ξ (m), > 0.
    r0 : array_like
        Prior occupancy R_0 of the cell, in (0, 1).

    Returns
    -------
    ndarray
        p in [0, 1], broadcast shape of the inputs. Check values (σ=0.5, ξ=2, R_0=0.3):
        s=−1 → 0.022626, s=0 → 0.48955, s=1 → 0.8811, s=5 → 0.335859.
    """
    s = np.asarray(s)
    dtype = np.result_type(s, np.float32)
    s = s.astype(dtype, copy=False)
    sigma = np.asarray(sigma, dtype=dtype)
    r0 = np.asarray(r0, dtype=dtype)
    xi = np.asarray(xi, dtype=dtype)
    q2 = sigma * sigma + xi * xi
    q = np.sqrt(q2)
    with np.errstate(invalid="ignore", over="ignore"):
        a = r0 * ndtr(s / sigma)
        # exp(-s²/…)·Φ(…) -> 0·0 for s = -inf; the product is defined as 0 there
        b = (1 - r0) * (xi / q) * np.exp(-(s * s) / (2 * q2)) * ndtr(xi * s / (sigma * q))
    b = np.where(np.isfinite(b), b, 0).astype(dtype, copy=False)
    return a + b


def logit(p):
    """Log-odds ln(p / (1 − p)) of a probability (array_like, in (0, 1))."""
    p = np.asarray(p)
    return np.log(p) - np.log1p(-p)


def update_logodds(l_prev, p, r0):
    """Updating law (eq. 4) in log-odds form: l_k = l_{k−1} + logit(p) − logit(R_0).

    Parameters
    ----------
    l_prev : array_like
        Log-odds of R_{k−1}.
    p : array_like
        Sensor model output P̂(occ | d_k), in (0, 1) (clamp it first).
    r0 : array_like
        Prior R_0, in (0, 1).

    Returns
    -------
    ndarray
        Log-odds of R_k. A measurement equal to the prior (p = R_0) changes nothing,
        and independent measurements commute (the increments add).
    """
    return np.asarray(l_prev) + logit(p) - logit(r0)


def update_probability(r_prev, p, r0):
    """Updating law (eq. 4) as printed in the paper, in probabilities (reference form).

    R_k = 1 − {1 + [p/(1−p)]·[R_{k−1}/(1−R_{k−1})]·[(1−R_0)/R_0]}⁻¹.
    Equivalent to :func:`update_logodds`; kept for checking it.
    """
    r_prev, p, r0 = (np.asarray(x, dtype=float) for x in (r_prev, p, r0))
    return 1.0 - 1.0 / (1.0 + (p / (1 - p)) * (r_prev / (1 - r_prev)) * ((1 - r0) / r0))


def _sigmoid(l):
    return 1.0 / (1.0 + np.exp(-l))


_SQRT1_2 = 1.0 / math.sqrt(2.0)
HIDDEN_TILE = 8  # px: tiles of the early "hidden" test (_hidden_tiles)
FOOTPRINT_MIN_USED = 3  # footprint samples with usable depth needed to update a cell
# footprint samples: the centre and four points at ±√3 σ_lateral on the image axes (the
# unscented points of the projection's 2D distribution)
DU = np.array([0.0, 1.0, -1.0, 0.0, 0.0])
DV = np.array([0.0, 0.0, 0.0, 1.0, -1.0])


@nb.njit(cache=True, inline="always")
def _ndtr(x):
    return 0.5 * math.erfc(-x * _SQRT1_2)


@nb.njit(cache=True, inline="always")
def _sensor_model_scalar(s, sig, xi, r0):
    # eq. (5) corrected; the same expression as sensor_model
    q2 = sig * sig + xi * xi
    q = math.sqrt(q2)
    return r0 * _ndtr(s / sig) + (1.0 - r0) * (xi / q) * math.exp(-(s * s) / (2.0 * q2)) * _ndtr(
        xi * s / (sig * q)
    )


@nb.njit(cache=True, inline="always")
def _quad(c, x, y, z):
    return (
        c[0, 0] * x * x
        + c[1, 1] * y * y
        + c[2, 2] * z * z
        + 2.0 * (c[0, 1] * x * y + c[0, 2] * x * z + c[1, 2] * y * z)
    )


@nb.njit(cache=True, inline="always")
def _interval(a, b, lo, hi):
    """Restrict the integer range [lo, hi) to the j with a + b*j >= 0 (kept a cell wider)."""
    if b == 0.0:
        if a < 0.0:
            return hi, hi
        return lo, hi
    j = -a / b
    if b > 0.0:
        jl = int(math.floor(j)) - 1
        if jl > lo:
            lo = jl
    else:
        jh = int(math.ceil(j)) + 2
        if jh < hi:
            hi = jh
    return lo, hi


def _hidden_tiles(depth, var, var_al_min, var_al_max, xi, sigma_max, rel_sigma_max, max_range, cell, tile):
    """Per image tile, the distance beyond which every cell is hidden at all its samples.

    A footprint sample is "hidden deep behind the surface" (no information, see the
    kernel) when s > 6 sqrt(σ² + ξ²), σ² = depth variance + the cell's along-ray variance
    (at most ``var_al_max``). Each pixel's bound d + 6 sqrt(var + var_al_max + ξ²) (+inf
    for sky, -inf where no cell can use the pixel) is maximised over its tile and the 8
    neighbouring tiles, so it covers every sample within ``tile`` px of a projection.

    Second, the distance before which every cell is far in front of the surface at all
    its samples (s < -8 sqrt(σ² + ξ²): p = 0, see the kernel), where every pixel of the
    tile and its neighbours is usable (else -inf).

    Returns
    -------
    ndarray (2, ceil(H / tile), ceil(W / tile)) float32, m along the optical axis: the
    "hidden beyond" and the "free before" bounds.
    """
    d = np.ascontiguousarray(depth, np.float32)
    v = np.ascontiguousarray(var, np.float32)
    return _tiles_kernel(d, v, float(var_al_min), float(var_al_max), float(xi), float(sigma_max),
                         float(rel_sigma_max), float(max_range), float(cell), int(tile))


@nb.njit(cache=True)
def _tiles_kernel(d, v, var_al_min, var_al_max, xi, sigma_max, rel_sigma_max, max_range, cell, tile):
    h, w = d.shape
    ht, wt = (h + tile - 1) // tile, (w + tile - 1) // tile
    t = np.empty((2, ht, wt), np.float32)
    t[0] = -np.inf
    t[1] = np.inf
    smax2 = sigma_max * sigma_max
    xi2 = xi * xi
    for i in range(ht * tile):
        ti = i // tile
        for j in range(wt * tile):
            tj = j // tile
            hb = -np.inf
            fb = -np.inf
            if i < h and j < w:
                dd = d[i, j]
                vv = v[i, j]
                if dd > 0.0 and math.isfinite(vv):
                    lim = rel_sigma_max * (dd if math.isfinite(dd) else max_range) + cell
                    q = math.sqrt(vv + var_al_max + xi2)
                    s2 = vv + var_al_min
                    if s2 <= smax2 and s2 <= lim * lim:
                        hb = dd + 6.0 * q
                    s2 = vv + var_al_max  # usable even with the largest along-ray variance
                    if s2 <= smax2 and s2 <= lim * lim:
                        fb = dd - 8.0 * q
            if hb > t[0, ti, tj]:
                t[0, ti, tj] = hb
            if fb < t[1, ti, tj]:
                t[1, ti, tj] = fb
    out = np.empty_like(t)
    for ti in range(ht):
        for tj in range(wt):
            mx = -np.inf
            mn = np.inf
            for a in range(max(ti - 1, 0), min(ti + 2, ht)):
                for b in range(max(tj - 1, 0), min(tj + 2, wt)):
                    if t[0, a, b] > mx:
                        mx = t[0, a, b]
                    if t[1, a, b] < mn:
                        mn = t[1, a, b]
            out[0, ti, tj] = mx
            out[1, ti, tj] = mn
    return out


@nb.njit(cache=True, inline="always")
def _apply_law4(logodds, l0, obs, k, i, j, lp, lmin, lmax, seen):
    """Law (4) in log-odds with the map's clamp for one cell; returns 1 if it changed."""
    lc0 = l0[k, i, j]
    lold = logodds[k, i, j]
    lnew = lold + lp - lc0
    lo_c = lmin if lmin < lc0 else lc0
    hi_c = lmax if lmax > lc0 else lc0
    if lnew < lo_c:
        lnew = lo_c
    elif lnew > hi_c:
        lnew = hi_c
    logodds[k, i, j] = lnew
    changed = abs(lnew - lold) > 1e-3
    if (seen or changed) and obs[k, i, j] < 65535:
        obs[k, i, j] += 1
    return 1 if changed else 0


@nb.njit(cache=True, parallel=True)
def _update_kernel(
    logodds,
    l0,
    prior,
    obs,
    k0,
    k1,
    i0,
    i1,
    j0,
    j1,
    west,
    north,
    zb,
    cell,
    Rt,
    t,
    K,
    depth,
    var,
    min_range,
    far,
    cell_var,
    pos_cov_cam,
    ang_cov_cam,
    const_var,
    sigma_max,
    rel_sigma_max,
    max_range,
    xi,
    pmin,
    pmax,
    lmin,
    lmax,
    n_samples,
    rank,
    min_used,
    lat_to_depth,
    hidden_tiles,
    tile,
):
    """Update the cells of the block [k0:k1, i0:i1, j0:j1] in place; returns counts.

    Per cell: camera-frame centre, projection, depth lookup, σ, sensor model (5), law (4)
    in log-odds with both clamps. Cells far in front of the surface take p = p_min
    without evaluating (5), cells hidden far behind it are skipped (p = R_0 to 1e-9).
    With ``tile`` > 0, a cell is skipped before any lookup when it lies beyond
    ``hidden_tiles[0]`` at its projection (see :func:`_hidden_tiles`): every footprint
    sample would be unusable or hidden; and it takes p = 0 without lookups before
    ``hidden_tiles[1]``, where every sample would be usable, in the image and far in front
    of its surface. Both give the result of the full evaluation.
    """
    h, w = depth.shape
    fx, sk, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    sigma_max2 = sigma_max * sigma_max
    lpmin = math.log(pmin) - math.log1p(-pmin)
    lpmax = math.log(pmax) - math.log1p(-pmax)
    ang_trace = ang_cov_cam[0, 0] + ang_cov_cam[1, 1] + ang_cov_cam[2, 2]
    pos_trace = pos_cov_cam[0, 0] + pos_cov_cam[1, 1] + pos_cov_cam[2, 2]
    use_pose = ang_trace > 0.0 or pos_trace > 0.0
    n_view = 0
    n_meas = 0
    n_changed = 0
    xi2 = xi * xi
    nk = k1 - k0
    # rows (k, i) in parallel, interleaved over the layers so that each thread's share
    # holds low (mostly hidden) and high (mostly free) layers alike
    for r in nb.prange(nk * (i1 - i0)):
        k = k0 + r % nk
        i = i0 + r // nk
        dz = zb + (k + 0.5) * cell - t[2]
        dy = north - (i + 0.5) * cell - t[1]
        dx0 = west + 0.5 * cell - t[0]  # x of column 0
        # camera coordinates along the row: c(j) = a + b*j
        ax = Rt[0, 0] * dx0 + Rt[0, 1] * dy + Rt[0, 2] * dz
        ay = Rt[1, 0] * dx0 + Rt[1, 1] * dy + Rt[1, 2] * dz
        az = Rt[2, 0] * dx0 + Rt[2, 1] * dy + Rt[2, 2] * dz
        bx = Rt[0, 0] * cell
        by = Rt[1, 0] * cell
        bz = Rt[2, 0] * cell
        lo, hi = j0, j1
        lo, hi = _interval(az - min_range, bz, lo, hi)
        lo, hi = _interval(far - az, -bz, lo, hi)
        # -0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5, multiplied by z > 0
        lo, hi = _interval(
            fx * ax + sk * ay + (cx + 0.5) * az, fx * bx + sk * by + (cx + 0.5) * bz, lo, hi
        )
        lo, hi = _interval(
            (w - 0.5 - cx) * az - fx * ax - sk * ay, (w - 0.5 - cx) * bz - fx * bx - sk * by, lo, hi
        )
        lo, hi = _interval(fy * ay + (cy + 0.5) * az, fy * by + (cy + 0.5) * bz, lo, hi)
        lo, hi = _interval((h - 0.5 - cy) * az - fy * ay, (h - 0.5 - cy) * bz - fy * by, lo, hi)
        for j in range(lo, hi):
            zc = az + bz * j
            if not (zc > min_range and zc < far):
                continue
            xc = ax + bx * j
            yc = ay + by * j
            iz = 1.0 / zc
            ui = int(math.floor((fx * xc + sk * yc) * iz + cx + 0.5))
            vi = int(math.floor(fy * yc * iz + cy + 0.5))
            if ui < 0 or ui >= w or vi < 0 or vi >= h:
                continue
            n_view += 1
            if tile > 0:
                ti, tj = vi // tile, ui // tile
                hid = zc > hidden_tiles[0, ti, tj]
                fr = zc < hidden_tiles[1, ti, tj]
                if hid or fr:
                    # do the samples stay within a tile? var_lat <= cell_var + (pos + ang r²) / 2
                    r2 = xc * xc + yc * yc + zc * zc
                    a_max = math.sqrt(3.0 * (cell_var + 0.5 * (pos_trace + ang_trace * r2))) * fx * iz + 1.0
                    if a_max <= tile:
                        if hid:
                            continue  # hidden behind every usable surface its samples can reach
                        inside = ui - a_max >= 0 and ui + a_max <= w - 1
                        if inside and vi - a_max >= 0 and vi + a_max <= h - 1:
                            # every sample usable, in the image and far in front of its
                            # surface: p = 0 at each, as the full evaluation would find
                            n_meas += 1
                            n_changed += _apply_law4(logodds, l0, obs, k, i, j, lpmin, lmin, lmax, True)
                            continue
            # variance of s along the ray (cell extent + position error on the ray) and of
            # the lateral position of the cell centre (cell extent + pose error across it)
            var_al = cell_var + const_var
            var_lat = cell_var
            if use_pose:
                r2 = xc * xc + yc * yc + zc * zc
                qp = _quad(pos_cov_cam, xc, yc, zc) / r2
                var_al += qp
                var_lat += 0.5 * (pos_trace - qp) + 0.5 * (
                    ang_trace * r2 - _quad(ang_cov_cam, xc, yc, zc)
                )
            if n_samples == 1:
                # the paper's centre sample only: the lateral pose error becomes a depth error
                var_al += (var_lat - cell_var) * lat_to_depth
                a_px = 0.0
            else:
                a_px = math.sqrt(3.0 * var_lat) * fx * iz
            uc = (fx * xc + sk * yc) * iz + cx
            vc = fy * yc * iz + cy
            r0 = prior[k, i, j]
            # the three largest sample values, t1 >= t2 >= t3, and the weighted mean
            psum = 0.0
            wsum = 0.0
            t1 = -1.0
            t2 = -1.0
            t3 = -1.0
            seen = False
            n_used = 0
            n_hidden = 0
            for q in range(n_samples):
                if q == 0:
                    uq, vq = ui, vi
                else:
                    uq = int(math.floor(uc + a_px * DU[q] + 0.5))
                    vq = int(math.floor(vc + a_px * DV[q] + 0.5))
                    if uq < 0 or uq >= w or vq < 0 or vq >= h:
                        continue
                d = depth[vq, uq]
                dv = var[vq, uq]
                if not (d > 0.0) or not math.isfinite(dv):
                    continue
                s2 = dv + var_al
                # σ tests on squares: the square roots are only needed inside the band
                if s2 > sigma_max2:
                    continue
                lim = rel_sigma_max * (d if math.isfinite(d) else max_range) + cell
                if s2 > lim * lim:
                    continue
                s = zc - d
                q2 = s2 + xi2
                n_used += 1
                if s * s < 9.0 * q2 or s < 0.0:
                    seen = True
                if s > 0.0 and s * s > 36.0 * q2:
                    p = r0  # hidden deep behind the surface
                    n_hidden += 1
                elif s < 0.0 and (s * s > 64.0 * q2 or s * s * xi2 > 36.0 * s2 * q2):
                    # far in front of it: both Φ arguments of (5) below -6, p < 1e-9
                    p = 0.0
                else:
                    p = _sensor_model_scalar(s, math.sqrt(s2), xi, r0)
                wq = 1.0 / 3.0 if q == 0 else (2.0 / 3.0) / (n_samples - 1)
                psum += wq * p
                wsum += wq
                if p > t1:
                    t3 = t2
                    t2 = t1
                    t1 = p
                elif p > t2:
                    t3 = t2
                    t2 = p
                elif p > t3:
                    t3 = p
            if n_used < min_used:
                continue  # not enough usable depth around the projection
            n_meas += 1
            if n_hidden == n_used:
                continue  # every sample hidden: no information
            if rank == 0:
                p = psum / wsum  # the weighted mean (5) marginalised over the footprint
            else:
                # the rank-th largest value: "at least `rank` rays through the cell say so"
                p = t1 if rank == 1 else (t2 if rank == 2 else t3)
            if p <= pmin:
                lp = lpmin  # the common case (free space): no logarithm
            elif p >= pmax:
                lp = lpmax
            else:
                lp = math.log(p) - math.log1p(-p)
            n_changed += _apply_law4(logodds, l0, obs, k, i, j, lp, lmin, lmax, seen)
    return n_view, n_meas, n_changed


# ---------------------------------------------------------------------------------------
# Prior from the DEM
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeightPrior:
    """Prior occupancy as a function of height above ground h (m).

    ``R_0(h) = p_high + (p_ground − p_high)·exp(−h / scale)`` for h ≥ 0: obstacles
    (trees, buildings, masts) are likely near the ground and rare high up. With the
    defaults: 0.40 at the ground, 0.23 at 10 m, 0.14 at 20 m, 0.07 at 50 m, → 0.05.
    Cells below the terrain surface get ``p_under``; a cell cut by the surface gets the
    volume-weighted mix of the two.
    """

    p_ground: float = 0.40
    p_high: float = 0.05
    scale: float = 15.0
    p_under: float = 0.98

    def __post_init__(self):
        for name in ("p_ground", "p_high", "p_under"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InputError(f"prior {name} must be in (0, 1), got {v}")
        if self.scale <= 0:
            raise InputError(f"prior height scale must be > 0 m, got {self.scale}")

    def __call__(self, h):
        h = np.maximum(np.asarray(h, dtype=float), 0.0)
        return self.p_high + (self.p_ground - self.p_high) * np.exp(-h / self.scale)

    def describe(self) -> str:
        return (
            f"R0(h) = {self.p_high:g} + ({self.p_ground:g} - {self.p_high:g})*exp(-h/{self.scale:g} m) "
            f"above ground (h = height above the DEM), {self.p_under:g} below it, "
            "volume-weighted in cells cut by the surface"
        )


def prior_from_dem(
    spec: GridSpec, ground: np.ndarray, curve: HeightPrior | None = None, flat: float = 0.5
) -> np.ndarray:
    """Prior R_0 per cell from the terrain elevation of each grid column.

    Parameters
    ----------
    spec : GridSpec
        The risk-map grid.
    ground : ndarray, shape (ny, nx)
        Terrain elevation (m AMSL) per column (:func:`ground_from_dem`); NaN where
        unknown: those columns get the flat prior.
    curve : HeightPrior, optional
        Prior above ground (default :class:`HeightPrior`).
    flat : float
        Prior of columns with no terrain information (and of the whole grid when
        ``ground`` is all NaN).

    Returns
    -------
    ndarray, shape (nz, ny, nx), float32
        R_0 in (0, 1).
    """
    curve = curve or HeightPrior()
    ground = np.asarray(ground, dtype=float)
    if ground.shape != (spec.ny, spec.nx):
        raise InputError(f"ground shape {ground.shape} does not match grid {(spec.ny, spec.nx)}")
    if not 0.0 < flat < 1.0:
        raise InputError(f"--prior must be in (0, 1), got {flat}")
    z_lo = spec.z_bottom + np.arange(spec.nz) * spec.cell  # lower face of each layer
    zc = z_lo + 0.5 * spec.cell
    g = ground[None]
    frac_under = np.clip((g - z_lo[:, None, None]) / spec.cell, 0.0, 1.0)
    # height above ground of the free part of the cell: its middle
    z_free_mid = (
        np.maximum(zc[:, None, None] - 0.5 * spec.cell, g) / 2 + (zc[:, None, None] + 0.5 * spec.cell) / 2
    )
    above = curve(z_free_mid - g)
    r0 = frac_under * curve.p_under + (1.0 - frac_under) * above
    r0 = np.where(np.isfinite(g), r0, flat)
    return r0.astype(np.float32)


def ground_from_dem(spec: GridSpec, dem_path) -> np.ndarray:
    """Terrain elevation (m AMSL) per grid column: the DEM averaged over each column.

    The DEM is reprojected onto the grid's 2D raster (same CRS and cell) with average
    resampling; columns the DEM does not cover are NaN.
    """
    import rasterio
    from rasterio.warp import Resampling, reproject

    from uavnav.geo import as_crs

    out = np.full((spec.ny, spec.nx), np.nan, np.float32)
    try:
        with rasterio.open(dem_path) as src:
            reproject(
                source=rasterio.band(src, 1),
                destination=out,
                src_nodata=src.nodata,
                dst_transform=spec.transform,
                dst_crs=as_crs(spec.crs),
                dst_nodata=np.nan,
                resampling=Resampling.average,
            )
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"cannot read DEM {dem_path}: {exc}") from exc
    return out


# ---------------------------------------------------------------------------------------
# Grid extent
# ---------------------------------------------------------------------------------------

Bounds = tuple[float, float, float, float]  # west, south, east, north (m, planning CRS)


def extent_around_route(route, corridor: float) -> Bounds:
    """Bounding box (west, south, east, north) of the route's path widened by ``corridor`` m.

    Uses the refined path if the route has one, else the waypoints.
    """
    if corridor < 0:
        raise InputError(f"--corridor must be >= 0 m, got {corridor}")
    xy = route.path_xy if route.path_xy is not None and len(route.path_xy) >= 2 else route.xy
    xy = np.asarray(xy, dtype=float)
    return (
        float(xy[:, 0].min() - corridor),
        float(xy[:, 1].min() - corridor),
        float(xy[:, 0].max() + corridor),
        float(xy[:, 1].max() + corridor),
    )


def extent_around_trajectory(positions, reach: float) -> Bounds:
    """Bounding box of the flown positions ((M, 3) or (M, 2), map frame m) plus ``reach`` m.

    ``reach`` is the camera's useful range: nothing farther can be observed.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or len(p) == 0:
        raise InputError("the trajectory is empty: cannot size the risk-map grid")
    return (
        float(p[:, 0].min() - reach),
        float(p[:, 1].min() - reach),
        float(p[:, 0].max() + reach),
        float(p[:, 1].max() + reach),
    )


def intersect_bounds(a: Bounds, b: Bounds) -> Bounds:
    """Intersection of two (west, south, east, north) boxes (raises if empty)."""
    w, s, e, n = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    if not (e > w and n > s):
        raise InputError("the route corridor and the flown trajectory do not overlap")
    return (w, s, e, n)


def altitude_span(ground, flight_z, margin: float = 20.0, reach: float = 150.0) -> tuple[float, float]:
    """Altitude axis (z_min, z_max) in m AMSL: from the terrain to the flight height + margin.

    Terrain higher than the top (a ridge beside the corridor) simply fills its columns.

    The bottom is the lowest terrain in the box, but not lower than the lowest flight
    altitude minus the camera's reach (the camera cannot see deeper), minus one margin
    of safety below the terrain so cells under the surface are in the grid. Without
    terrain information (``ground`` all NaN) the bottom is the lowest flight altitude
    minus ``reach``.
    """
    fz = np.asarray(flight_z, dtype=float)
    if fz.size == 0 or not np.all(np.isfinite(fz)):
        raise InputError("flight altitudes are missing or not finite")
    g = np.asarray(ground, dtype=float) if ground is not None else np.array([np.nan])
    top = float(fz.max() + margin)
    deepest = float(fz.min() - reach)
    if np.isfinite(g).any():
        bottom = max(float(np.nanmin(g)), deepest) - min(margin, 10.0)
    else:
        bottom = deepest
    return bottom, top


def make_grid(
    crs: str, bounds: Bounds, z_span: tuple[float, float], cell: float, max_cells: float = 40e6
) -> GridSpec:
    """A :class:`GridSpec` covering ``bounds`` × ``z_span`` with cubic ``cell`` m cells.

    The corners are snapped outwards to multiples of the cell size (so grids of the same
    cell size built from different inputs align). Raises :class:`InputError` if the grid
    would exceed ``max_cells`` cells (the map holds several arrays of that size).
    """
    if not cell > 0:
        raise InputError(f"--cell must be > 0 m, got {cell}")
    w, s, e, n = bounds
    z0, z1 = z_span
    if not (e > w and n > s and z1 > z0):
        raise InputError(f"empty risk-map extent: bounds {bounds}, altitudes {z_span}")
    west = math.floor(w / cell) * cell
    north = math.ceil(n / cell) * cell
    z_bottom = math.floor(z0 / cell) * cell
    nx = max(1, math.ceil((e - west) / cell))
    ny = max(1, math.ceil((north - s) / cell))
    nz = max(1, math.ceil((z1 - z_bottom) / cell))
    if nx * ny * nz > max_cells:
        raise InputError(
            f"risk-map grid of {nx}x{ny}x{nz} = {nx * ny * nz / 1e6:.0f} M cells of {cell:g} m is too large "
            f"(limit {max_cells / 1e6:.0f} M): use a larger --cell, a narrower --corridor or --bounds"
        )
    return GridSpec(
        crs=crs,
        west=float(west),
        north=float(north),
        z_bottom=float(z_bottom),
        cell=float(cell),
        nx=int(nx),
        ny=int(ny),
        nz=int(nz),
    )


# ---------------------------------------------------------------------------------------
# The risk map
# ---------------------------------------------------------------------------------------


@dataclass
class UpdateStats:
    """What one :meth:`RiskMap.update` did."""

    block: tuple[slice, slice, slice] | None  # (k, i, j) sub-block touched, None if outside
    cells_in_view: int  # cells of the block projecting into the image within range
    cells_measured: int  # of those, cells with a usable depth and σ
    cells_changed: int  # cells whose log-odds changed by more than 1e-3


class RiskMap:
    """Bayesian occupancy grid with the updating law (4) and the sensor model (5).

    Parameters
    ----------
    spec : GridSpec
        Grid geometry (map frame: planning CRS metres, z m AMSL).
    prior : float or ndarray (nz, ny, nx)
        Prior occupancy R_0 per cell (kept: law (4) needs it), in (0, 1).
    xi : float
        Obstacle-depth scale ξ of the sensor model (m), set off-line.
    p_clamp : (float, float)
        Clamp of the sensor model output p per measurement.
    r_clamp : (float, float)
        Clamp of the map's probability R (applied in log-odds). A cell whose prior lies
        outside this range may stay at its prior: the bounds are widened per cell to
        include R_0.
    max_range : float
        Useful range of the camera (m along the optical axis); farther cells are not
        updated.
    min_range : float
        Cells closer than this (m) to the camera plane are not updated.
    sigma_max : float
        Skip measurements whose σ of s exceeds this (m).
    rel_sigma_max : float
        ... or whose σ exceeds this fraction of the measured depth (plus one cell).
    footprint : bool
        True (default): compare the cell with the depth at 5 points of its image
        footprint widened by the lateral pose uncertainty (the centre and ±√3·σ_lat
        along both image axes: the unscented points of the projection's distribution)
        and take the ``footprint_rank``-th largest of the 5 sensor-model values (at
        least ``FOOTPRINT_MIN_USED`` of them with usable depth). False: the paper's
        centre pixel only, the lateral pose error then counted as depth error.
    footprint_rank : {0, 1, 2, 3}
        0: the cell's p is the weighted mean of the footprint's values (centre 1/3, the
        others 1/6: (5) marginalised over where the cell projects; kept for comparison).
        Else which order statistic of the footprint's values is the cell's p: 1 the largest
        (the cell is as occupied as its most occupied ray), 2 (default) the second
        largest (two rays must agree: one pixel of foreground depth bled across an
        occlusion edge cannot mark the free cell beside an obstacle), 3 the third.
    engine : {"numba", "numpy"}
        The compiled per-cell kernel (default) or the vectorised numpy twin of the
        centre-pixel method (same result to float32 rounding; about 8x slower).
    """

    def __init__(
        self,
        spec: GridSpec,
        prior=0.5,
        *,
        xi: float = 3.0,
        p_clamp: tuple[float, float] = (0.02, 0.98),
        r_clamp: tuple[float, float] = (0.1192, 0.971),
        max_range: float = 150.0,
        min_range: float = 0.5,
        sigma_max: float = 4.0,
        rel_sigma_max: float = 0.15,
        footprint: bool = True,
        footprint_rank: int = 2,
        engine: str = "numba",
    ):
        if engine not in ("numba", "numpy"):
            raise ValueError(f"engine must be 'numba' or 'numpy', got {engine!r}")
        self.engine = engine
        self.footprint = bool(footprint)
        if footprint_rank not in (0, 1, 2, 3):
            raise InputError(f"footprint rank must be 0, 1, 2 or 3, got {footprint_rank}")
        self.footprint_rank = int(footprint_rank)
        if self.footprint and engine != "numba":
            raise ValueError("the numpy engine implements the centre-pixel method only: pass footprint=False")
        self.spec = spec
        prior = np.asarray(prior, dtype=np.float32)
        if prior.ndim == 0:
            prior = np.full(spec.shape, float(prior), np.float32)
        if prior.shape != spec.shape:
            raise InputError(f"prior shape {prior.shape} does not match grid {spec.shape}")
        if not (np.all(prior > 0) and np.all(prior < 1)):
            raise InputError("prior probabilities must lie strictly between 0 and 1")
        if not (xi > 0):
            raise InputError(f"--xi must be > 0 m, got {xi}")
        lo, hi = p_clamp
        if not 0 < lo < hi < 1:
            raise InputError(f"--p-clamp must satisfy 0 < min < max < 1, got {p_clamp}")
        rlo, rhi = r_clamp
        if not 0 < rlo < rhi < 1:
            raise InputError(f"--r-clamp must satisfy 0 < min < max < 1, got {r_clamp}")
        if not 0 <= min_range < max_range:
            raise InputError(f"need 0 <= min_range < max_range, got {min_range}, {max_range}")
        self.prior = prior
        self.xi = float(xi)
        self.p_clamp = (float(lo), float(hi))
        self.r_clamp = (float(rlo), float(rhi))
        self.max_range = float(max_range)
        self.min_range = float(min_range)
        self.sigma_max = float(sigma_max)
        self.rel_sigma_max = float(rel_sigma_max)
        self._l0 = logit(prior.astype(np.float64)).astype(np.float32)
        self.logodds = self._l0.copy()
        #: frames in which each cell was observed: changed, or measured and not hidden far behind
        #: the surface (saturates at 65535)
        self.observations = np.zeros(spec.shape, np.uint16)
        self.frames = 0
        self.cell_updates = 0
        # separable cell-centre coordinates
        self._xc = spec.x_centers()
        self._yc = spec.y_centers()
        self._zc = spec.z_centers()

    # -- queries -------------------------------------------------------------------------

    def probability(self) -> np.ndarray:
        """Posterior R (nz, ny, nx) float32."""
        return _sigmoid(self.logodds).astype(np.float32)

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
        pts = np.concatenate([rays * self.min_range, rays * far]) @ R.T + t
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

        with np.errstate(invalid="ignore"):
            # pixels some cell can use (σ of s >= the depth's own σ)
            finite = (np.isfinite(depth) & (depth > 0) & (var <= self.sigma_max**2)
                      & (np.sqrt(var) <= self.rel_sigma_max * depth + self.spec.cell))
        sky = bool(np.isinf(depth).any())
        far = self.max_range
        if finite.any() and not sky:
            # nothing beyond the farthest usable surface (+ its thickness) can change
            dmax = float(np.max(depth[finite]))
            far = min(far, dmax + 3.0 * self.xi + 2.0 * self.spec.cell + 3.0 * self.sigma_max)
        if not (finite.any() or sky) or far <= self.min_range:
            return UpdateStats(None, 0, 0, 0)
        block = self.frustum_block(K, w, h, T, far)
        if block is None:
            return UpdateStats(None, 0, 0, 0)
        if self.engine == "numba":
            return self._update_numba(block, depth, var, K, T, far, pose_sigma)
        return self._update_numpy(block, depth, var, K, T, far, pose_sigma)

    def _pose_terms(self, pose_sigma, R):
        """(constant variance m², position covariance, attitude covariance), both in camera axes."""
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

    def _update_numba(self, block, depth, var, K, T, far, pose_sigma) -> UpdateStats:
        ks, is_, js = block
        R = T[:3, :3]
        const_var, cov_cam, ang_cam = self._pose_terms(pose_sigma, R)
        lmin, lmax = (float(x) for x in logit(np.array(self.r_clamp)))
        sp = self.spec
        tile = HIDDEN_TILE if self.footprint else 0
        if tile > 0:
            tiles = _hidden_tiles(depth, var, sp.cell**2 / 12.0 + const_var,
                                  sp.cell**2 / 12.0 + const_var + float(np.linalg.eigvalsh(cov_cam)[-1]),
                                  self.xi, self.sigma_max, self.rel_sigma_max, self.max_range, sp.cell, tile)
        else:
            tiles = np.zeros((2, 1, 1), np.float32)
        n_view, n_meas, changed = _update_kernel(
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
            self.min_range,
            float(far),
            sp.cell**2 / 12.0,
            np.ascontiguousarray(cov_cam),
            np.ascontiguousarray(ang_cam),
            const_var,
            self.sigma_max,
            self.rel_sigma_max,
            self.max_range,
            self.xi,
            self.p_clamp[0],
            self.p_clamp[1],
            lmin,
            lmax,
            len(DU) if self.footprint else 1,
            self.footprint_rank if self.footprint else 1,
            FOOTPRINT_MIN_USED if self.footprint else 1,
            1.0,
            tiles,
            tile,
        )
        self.cell_updates += changed
        return UpdateStats(block, int(n_view), int(n_meas), int(changed))

    def _update_numpy(self, block, depth, var, K, T, far, pose_sigma) -> UpdateStats:
        h, w = depth.shape
        ks, is_, js = block
        R = T[:3, :3].astype(np.float32)
        t = T[:3, 3]
        Rt = R.T
        # camera-frame coordinates of the block's cell centres, built from separable parts
        dx = (self._xc[js] - t[0]).astype(np.float32)
        dy = (self._yc[is_] - t[1]).astype(np.float32)
        dz = (self._zc[ks] - t[2]).astype(np.float32)
        ni, nj = len(dy), len(dx)
        cam = [
            Rt[a, 2][None] * dz[:, None, None] + Rt[a, 1] * dy[None, :, None] + Rt[a, 0] * dx[None, None, :]
            for a in range(3)
        ]
        zc = cam[2]
        inview = (zc > self.min_range) & (zc < far)
        sel = np.flatnonzero(inview)
        if sel.size == 0:
            return UpdateStats(block, 0, 0, 0)
        xs = cam[0].ravel()[sel]
        ys = cam[1].ravel()[sel]
        zs = zc.ravel()[sel]
        inv_z = 1.0 / zs
        u = (K[0, 0] * xs + K[0, 1] * ys) * inv_z + K[0, 2]
        v = K[1, 1] * ys * inv_z + K[1, 2]
        ui = np.rint(u).astype(np.int32)
        vi = np.rint(v).astype(np.int32)
        inimg = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        sel, xs, ys, zs, ui, vi = sel[inimg], xs[inimg], ys[inimg], zs[inimg], ui[inimg], vi[inimg]
        n_view = int(sel.size)
        pix = vi * w + ui
        d = depth.ravel()[pix].astype(np.float32)
        dv = var.ravel()[pix]
        ok = (d > 0) & np.isfinite(dv) & ~np.isnan(d)
        # variance of s: depth + pose along the ray + the cell's own extent (uniform, c²/12)
        s2 = dv + np.float32(self.spec.cell**2 / 12.0)
        s2 = s2 + self._pose_variance(pose_sigma, R, xs, ys, zs)
        sig = np.sqrt(s2)
        dfin = np.where(np.isfinite(d), d, np.float32(self.max_range))
        ok &= (sig <= self.sigma_max) & (sig <= self.rel_sigma_max * dfin + self.spec.cell)
        sel, zs, d, sig = sel[ok], zs[ok], d[ok], sig[ok]
        n_meas = int(sel.size)
        if n_meas == 0:
            return UpdateStats(block, n_view, 0, 0)

        # flat indices into the full grid
        sp = self.spec
        kk, rem = np.divmod(sel, ni * nj)
        ii, jj = np.divmod(rem, nj)
        gidx = ((kk + ks.start) * sp.ny + (ii + is_.start)) * sp.nx + (jj + js.start)
        l_flat = self.logodds.reshape(-1)
        l0 = self._l0.reshape(-1)[gidx]
        r0 = self.prior.reshape(-1)[gidx]
        s = zs - d  # -inf where the ray saw nothing
        p = sensor_model(s, sig, self.xi, r0)
        p = np.clip(p, self.p_clamp[0], self.p_clamp[1])
        l_old = l_flat[gidx]
        l_new = update_logodds(l_old, p, r0).astype(np.float32)
        lmin, lmax = (np.float32(x) for x in logit(np.array(self.r_clamp)))
        l_new = np.clip(l_new, np.minimum(lmin, l0), np.maximum(lmax, l0))
        l_flat[gidx] = l_new
        # a cell counts as observed if it changed or was not hidden far behind the surface
        ch = np.abs(l_new - l_old) > 1e-3
        seen = (s < 3.0 * np.sqrt(sig * sig + self.xi**2)) | ch
        o_flat = self.observations.reshape(-1)
        og = gidx[seen]
        o_flat[og] = np.minimum(o_flat[og], 65534) + 1
        changed = int(np.count_nonzero(ch))
        self.cell_updates += changed
        return UpdateStats(block, n_view, n_meas, changed)

    def _pose_variance(self, pose_sigma, R, xs, ys, zs):
        const_var, c, a = self._pose_terms(pose_sigma, R.astype(float))
        if not (np.trace(c) > 0 or np.trace(a) > 0):
            return np.float32(const_var)

        def quad(m):
            m = m.astype(np.float32)
            return (
                m[0, 0] * xs * xs
                + m[1, 1] * ys * ys
                + m[2, 2] * zs * zs
                + 2 * (m[0, 1] * xs * ys + m[0, 2] * xs * zs + m[1, 2] * ys * zs)
            )

        rng2 = xs * xs + ys * ys + zs * zs
        along = quad(c) / rng2
        # lateral shift of the cell centre per image axis (half the variance across the ray),
        # taken as a depth error on a surface at 45 degrees to the ray
        lateral = 0.5 * (np.float32(np.trace(c)) - along) + 0.5 * (np.float32(np.trace(a)) * rng2 - quad(a))
        return (along + lateral + np.float32(const_var)).astype(np.float32)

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
