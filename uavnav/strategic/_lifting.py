"""Compiled kernels of :mod:`uavnav.strategic.wavelets`: the pseudocoiflet (4,4) lifting scheme
(predict (-1, 9, 9, -1)/16, update (-1, 9, 9, -1)/32; docs/method.md §1.1) and the per-block
statistics of the coarse terrain model. Kept behind the public module as scikit-image keeps
``_mcp.pyx`` behind ``mcp.py``.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _mir(i: int, n: int) -> int:
    # Whole-sample mirror about 0 and n-1 (repeated for tiny n).
    if n == 1:
        return 0
    while i < 0 or i >= n:
        if i < 0:
            i = -i
        if i >= n:
            i = 2 * (n - 1) - i
    return i


@nb.njit(cache=True)
def _analysis_rows(x: np.ndarray) -> np.ndarray:
    """One lifting analysis step along axis 1: (H, W) -> approximation (H, ceil(W/2))."""
    h, w = x.shape
    ne = (w + 1) // 2
    no = w // 2
    s = np.empty((h, ne), np.float32)
    d = np.empty(no, np.float32)
    # interior ranges where no index needs mirroring (the borders go through _mir)
    klo_d, khi_d = 1, max(1, (w - 5) // 2 + 1)
    klo_s, khi_s = 2, max(2, no - 1)
    for r in range(h):
        xr = x[r]
        for k in range(no):
            if klo_d <= k < khi_d:
                a = xr[2 * k - 2] + xr[2 * k + 4]
                b = xr[2 * k] + xr[2 * k + 2]
            else:  # predict the odd sample from the 4 nearest even samples (mirrored)
                a = xr[_mir(2 * k - 2, w)] + xr[_mir(2 * k + 4, w)]
                b = xr[2 * k] + xr[_mir(2 * k + 2, w)]
            d[k] = xr[2 * k + 1] - (9.0 * b - a) / 16.0
        for k in range(ne):
            if no == 0:
                s[r, k] = xr[2 * k]
                continue
            if klo_s <= k < khi_s:
                a = d[k - 2] + d[k + 1]
                b = d[k - 1] + d[k]
            else:
                a = d[_mir(k - 2, no)] + d[_mir(k + 1, no)]
                b = d[_mir(k - 1, no)] + d[_mir(k, no)]
            s[r, k] = xr[2 * k] + (9.0 * b - a) / 32.0
    return s


@nb.njit(cache=True)
def _synthesis_rows(s: np.ndarray, w: int) -> np.ndarray:
    """Inverse lifting step along axis 1 with zero details: (H, ceil(w/2)) -> (H, w).

    With d = 0 the update is undone trivially and the odd samples are the 4-point
    Deslauriers-Dubuc interpolation of the even ones.
    """
    h, ne = s.shape
    x = np.empty((h, w), np.float32)
    klo, khi = 1, max(1, (w - 5) // 2 + 1)
    for r in range(h):
        xr = x[r]
        sr = s[r]
        for k in range(ne):
            xr[2 * k] = sr[k]
        for k in range(w // 2):
            if klo <= k < khi:
                a = xr[2 * k - 2] + xr[2 * k + 4]
                b = xr[2 * k] + xr[2 * k + 2]
            else:
                a = xr[_mir(2 * k - 2, w)] + xr[_mir(2 * k + 4, w)]
                b = xr[2 * k] + xr[_mir(2 * k + 2, w)]
            xr[2 * k + 1] = (9.0 * b - a) / 16.0
    return x


@nb.njit(cache=True)
def _analysis_cols(x: np.ndarray) -> np.ndarray:
    """The lifting step of :func:`_analysis_rows` along axis 0 (rows of x combined whole,
    so the inner loop runs over contiguous memory: no transposes)."""
    h, w = x.shape
    ne = (h + 1) // 2
    no = h // 2
    d = np.empty((no, w), np.float32)
    s = np.empty((ne, w), np.float32)
    for k in range(no):
        i0, i1, i2, i3 = _mir(2 * k - 2, h), 2 * k, _mir(2 * k + 2, h), _mir(2 * k + 4, h)
        for c in range(w):
            d[k, c] = x[2 * k + 1, c] - (9.0 * (x[i1, c] + x[i2, c]) - (x[i0, c] + x[i3, c])) / 16.0
    for k in range(ne):
        if no == 0:
            s[k] = x[2 * k]
            continue
        j0, j1, j2, j3 = _mir(k - 2, no), _mir(k - 1, no), _mir(k, no), _mir(k + 1, no)
        for c in range(w):
            s[k, c] = x[2 * k, c] + (9.0 * (d[j1, c] + d[j2, c]) - (d[j0, c] + d[j3, c])) / 32.0
    return s


@nb.njit(cache=True)
def _synthesis_cols(s: np.ndarray, h: int) -> np.ndarray:
    """The zero-detail synthesis step of :func:`_synthesis_rows` along axis 0."""
    ne, w = s.shape
    x = np.empty((h, w), np.float32)
    for k in range(ne):
        x[2 * k] = s[k]
    for k in range(h // 2):
        i0, i1, i2, i3 = _mir(2 * k - 2, h), 2 * k, _mir(2 * k + 2, h), _mir(2 * k + 4, h)
        for c in range(w):
            x[2 * k + 1, c] = (9.0 * (x[i1, c] + x[i2, c]) - (x[i0, c] + x[i3, c])) / 16.0
    return x


@nb.njit(cache=True)
def _block_stats(f, p, pr, valid, b):
    h, w = f.shape
    hb, wb = (h + b - 1) // b, (w + b - 1) // b
    z = np.full((hb, wb), np.nan, np.float32)
    rough = np.full((hb, wb), np.nan, np.float32)
    allv = np.ones((hb, wb), np.bool_)
    sp = np.zeros(wb)
    se = np.zeros(wb)
    n = np.zeros(wb, np.int64)
    e2, ne = 0.0, 0
    fmin, fmax = np.inf, -np.inf
    for i in range(hb):
        sp[:] = 0.0
        se[:] = 0.0
        n[:] = 0
        for r in range(i * b, min(h, i * b + b)):
            for j in range(wb):
                a_sp, a_se, a_n = 0.0, 0.0, 0
                for c in range(j * b, min(w, j * b + b)):
                    if valid[r, c]:
                        v = f[r, c]
                        a_sp += p[r, c]
                        dd = v - pr[r, c]
                        a_se += dd * dd
                        a_n += 1
                        fmin = min(fmin, v)
                        fmax = max(fmax, v)
                    else:
                        allv[i, j] = False
                sp[j] += a_sp
                se[j] += a_se
                n[j] += a_n
        for j in range(wb):
            if n[j] > 0:
                z[i, j] = sp[j] / n[j]
                rough[i, j] = np.sqrt(se[j] / n[j])
                e2 += se[j]
                ne += n[j]
    return z, rough, allv, e2, ne, fmin, fmax
