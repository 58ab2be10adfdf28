"""Numba kernels of the depth estimator (compiled once, cached on disk).

* :func:`shiftable_kernel`: the shiftable-window selection of
  :func:`uavnav.vision.direct.shiftable_windows`;
* :func:`splat_kernel`, :func:`resample_kernel`: the Kalman filter's predict
  (:class:`uavnav.vision.depth_filter.Predictor`), a z-buffered forward warp of the
  per-pixel state followed by an exact resampling at each pixel's source.

Arrays are (H, W) float32 on the image's pixel grid; rho in 1/m, p in 1/m^2; ``R``,
``T`` the motion X1 = R X0 + T (m) between the two camera optical frames.
"""

import numba as nb
import numpy as np


@nb.njit(cache=True)
def shiftable_kernel(rho, var, chi2, k, r_out, v_out, c_out):
    """Per pixel, the (rho, var, chi2) of the least-chi2 window of itself and its 4 neighbours ``k`` px away
    (NaN rho never chosen); see :func:`uavnav.vision.direct.shiftable_windows`."""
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


@nb.njit(cache=True, error_model="numpy")  # float division without ZeroDivisionError checks
def splat_kernel(rho, p, a, b, x, y, R, T, fx, fy, cx, cy, process_var, process_noise):
    """Forward warp of the filter state with a z-buffer (the nearest surface wins).

    One pass over the source pixels (the z-buffer keeps, per target pixel, the source of
    largest rho quantised to 1e-5 1/m, ties to the larger source index), then the
    one-pixel holes of magnification get the source of their 3x3 neighbour of largest
    key. Returns the predicted (rho, p, a, b) (NaN / 0 where nothing lands) and the hole
    mask. The twin in numpy is :meth:`uavnav.vision.depth_filter.Predictor.numpy` (tests).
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
def resample_kernel(rho, p, rho_p, p_p, a_p, holes, x, y, R, T, fx, fy, cx, cy,
                     process_var, process_noise, hole_sigma):
    """Resample the previous state at the exact source of each splatted pixel.

    See :meth:`uavnav.vision.depth_filter.Predictor.refine`: bilinear samples of the previous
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
