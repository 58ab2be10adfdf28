"""Numba kernels of the risk-map update (:meth:`uavnav.riskmap.map.RiskMap.update`).

Kept behind :mod:`uavnav.riskmap.map` (as scikit-image keeps ``_mcp.pyx`` behind
``mcp.py``): :func:`update_kernel` projects every cell of the frustum's sub-block into the
depth image, evaluates the sensor model (5) at its footprint samples and applies the
updating law (4) in log-odds with both clamps (docs/method.md §3); :func:`hidden_tiles`
bounds, per image tile, where cells are surely hidden or surely free so the kernel skips
their lookups without changing the result.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_SQRT1_2 = 1.0 / math.sqrt(2.0)
# footprint samples: the centre and four points at ±√3 σ_lateral on the image axes (the
# unscented points of the projection's 2D distribution)
DU = np.array([0.0, 1.0, -1.0, 0.0, 0.0])
DV = np.array([0.0, 0.0, 0.0, 1.0, -1.0])


@nb.njit(cache=True, inline="always")
def _ndtr(x):
    return 0.5 * math.erfc(-x * _SQRT1_2)


@nb.njit(cache=True, inline="always")
def _sensor_model_scalar(s, sig, xi, r0):
    # sensor model (5), corrected: the same expression as model.sensor_model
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


def hidden_tiles(depth, var, var_al_min, var_al_max, xi, sigma_max, rel_sigma_max, max_range, cell, tile):
    """Per image tile, the distance beyond which every cell is hidden at all its samples.

    A footprint sample is "hidden deep behind the surface" (no information, see the
    kernel) when s > 6 sqrt(σ² + ξ²), σ² = depth variance + the cell's along-ray variance
    (at most ``var_al_max``). Each pixel's bound d + 6 sqrt(var + var_al_max + ξ²) (+inf
    for sky, -inf where no cell can use the pixel) is maximised over its tile and the 8
    neighbouring tiles, so it covers every sample within ``tile`` px of a projection.

    Second, the distance before which every cell is far in front of the surface at all
    its samples (s < -8 sqrt(σ² + ξ²): p = 0, see the kernel), where every pixel of the
    tile and its neighbours is usable (else -inf).

    Parameters
    ----------
    depth, var : ndarray (H, W)
        Depth (m along the optical axis; +inf sky, NaN none) and its variance (m²).
    var_al_min, var_al_max : float
        Least and largest along-ray variance of a cell (m²): the cell's extent and the
        pose error.
    xi, sigma_max, rel_sigma_max, max_range : float
        The sensor model's settings (:class:`~uavnav.riskmap.model.SensorModel`).
    cell : float
        Cell size (m).
    tile : int
        Tile size (px).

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
    """Updating law (4) in log-odds with the map's clamp for one cell; returns 1 if it changed.

    ``lp`` is logit(p) of the cell's sensor model (5) value; the clamp [lmin, lmax] is
    widened to include the cell's prior log-odds; ``seen`` counts an unchanged cell as observed.
    """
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
def update_kernel(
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
    tiles,
    tile,
):
    """Update the cells of the block [k0:k1, i0:i1, j0:j1] in place; returns counts.

    Per cell: camera-frame centre, projection, depth lookup, σ, sensor model (5), law (4)
    in log-odds with both clamps. Cells far in front of the surface take p = p_min
    without evaluating (5), cells hidden far behind it are skipped (p = R_0 to 1e-9).
    With ``tile`` > 0, a cell is skipped before any lookup when it lies beyond
    ``tiles[0]`` at its projection (see :func:`hidden_tiles`): every footprint
    sample would be unusable or hidden; and it takes p = 0 without lookups before
    ``tiles[1]``, where every sample would be usable, in the image and far in front
    of its surface. Both give the result of the full evaluation.

    Parameters
    ----------
    logodds, l0, prior : ndarray (nz, ny, nx) float32
        The map's log-odds (updated in place), the prior's log-odds and the prior R_0.
    obs : ndarray (nz, ny, nx) uint16
        Observation counts (updated in place).
    k0, k1, i0, i1, j0, j1 : int
        The block (layers, rows, columns).
    west, north, zb, cell : float
        Grid geometry (m, map frame; ``zb`` the bottom of layer 0).
    Rt, t : ndarray (3, 3), (3,)
        Map -> camera rotation (R_map_cam transposed) and the camera position (m, map frame).
    K : ndarray (3, 3)
        Intrinsics (px).
    depth, var : ndarray (H, W) float32
        Depth (m along the optical axis) and its variance (m²).
    min_range, far : float
        Cells between these distances (m along the optical axis) are visited.
    cell_var, pos_cov_cam, ang_cov_cam, const_var : float, (3, 3), (3, 3), float
        The cell's variance c²/12 (m²), the pose's position (m²) and attitude (rad²)
        covariances in camera axes, a variance added along every ray (m²).
    sigma_max, rel_sigma_max, max_range, xi, pmin, pmax : float
        The sensor model's settings (:class:`~uavnav.riskmap.model.SensorModel`).
    lmin, lmax : float
        The map clamp in log-odds (widened per cell to include its prior).
    n_samples, rank, min_used : int
        Footprint samples (5, or 1 for the centre pixel), the order statistic taken
        (0: the weighted mean) and the usable samples a cell needs.
    lat_to_depth : float
        With the centre pixel only: the weight of the lateral pose variance added as depth variance.
    tiles : ndarray (2, ceil(H / tile), ceil(W / tile)) float32
        :func:`hidden_tiles`'s bounds (m along the optical axis); unused when ``tile`` is 0.
    tile : int
        Tile size (px) of ``tiles``; 0 turns the early tests off.

    Returns
    -------
    (int, int, int)
        Cells in view, cells measured (enough usable depth), cells changed.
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
                hid = zc > tiles[0, ti, tj]
                fr = zc < tiles[1, ti, tj]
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

