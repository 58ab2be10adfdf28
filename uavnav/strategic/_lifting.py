"""Array kernels of :mod:`uavnav.strategic.wavelets`: one level of the pseudocoiflet (4,4)
transform with all details zeroed, and the per-block statistics of the coarse terrain model.

The lifting scheme (predict (-1, 9, 9, -1)/16, update (-1, 9, 9, -1)/32; docs/method.md §1.1)
is, on the whole signal, the separable 13-tap analysis low-pass :data:`ANALYSIS` followed by
keeping every other sample; with zero details its inverse is the 4-point Deslauriers-Dubuc
interpolation, i.e. zero-stuffing followed by the 7-tap :data:`SYNTHESIS`. Both are computed
here as such by OpenCV's separable filters (vectorised C++, one thread, float32) on the
signal's whole-sample symmetric extension (``BORDER_REFLECT_101``: mirrored about its first
and last sample), which is the lifting scheme run on that same extension.

OpenCV rather than a JIT: the planner's command starts without compiling or loading any
kernel (numba's import and first dispatch alone cost more than planning a 500 x 500 DEM).
"""

from __future__ import annotations

import cv2
import numpy as np

#: Analysis low-pass of the lifting scheme, sum 1 (13 taps, centred).
ANALYSIS = np.array([-1, 0, 18, -16, -63, 144, 348, 144, -63, -16, 18, 0, -1], np.float32) / 512
#: Zero-detail synthesis (4-point Deslauriers-Dubuc interpolating mask), on a zero-stuffed signal.
SYNTHESIS = np.array([-1, 0, 9, 16, 9, 0, -1], np.float32) / 16
_BORDER = cv2.BORDER_REFLECT_101
_ONE = np.ones(1, np.float32)


def _filter(x: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one thread, like the rest of the planner (predictable on shared machines)
    try:
        return cv2.sepFilter2D(x, cv2.CV_32F, kx, ky, borderType=_BORDER)
    finally:
        cv2.setNumThreads(threads)


def analysis2d(f: np.ndarray) -> np.ndarray:
    """One 2D analysis level: (H, W) float32 -> approximation s (ceil(H/2), ceil(W/2))."""
    x = np.ascontiguousarray(f, np.float32)
    if x.shape[1] > 1:  # along rows, then keep the even columns
        x = np.ascontiguousarray(_filter(x, ANALYSIS, _ONE)[:, ::2])
    if x.shape[0] > 1:
        x = _filter(x, _ONE, ANALYSIS)[::2]
    return np.ascontiguousarray(x)


def synthesis2d(s: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """One 2D synthesis level with zero details: s (ceil(H/2), ceil(W/2)) -> (H, W) = ``shape``."""
    h, w = shape
    u = np.zeros((h, w), np.float32)
    u[::2, ::2] = s
    kx = SYNTHESIS if w > 1 else _ONE
    ky = SYNTHESIS if h > 1 else _ONE
    return _filter(u, kx, ky)


def _sl(a: np.ndarray, start, stop, axis: int, step: int = 1) -> np.ndarray:
    key = [slice(None)] * a.ndim
    key[axis] = slice(start, stop, step)
    return a[tuple(key)]


def _block_sums(a: np.ndarray, b: int) -> np.ndarray:
    """Sums over b x b blocks (b a power of two) of an (H, W) array whose sides are multiples
    of b: pairwise halving along each axis (float32 within a block), float64 result."""
    for axis in (1, 0):
        k = b
        while k > 1:
            a = _sl(a, 0, None, axis, 2) + _sl(a, 1, None, axis, 2)
            k //= 2
    return a.astype(np.float64)


def _block_stats(f, p, pr, valid, b):
    """See :func:`uavnav.strategic.wavelets.block_stats` (``b`` > 1, a power of two)."""
    h, w = f.shape
    hb, wb = -(-h // b), -(-w // b)
    e = f - pr
    np.square(e, out=e)
    allv = bool(valid.all())
    if allv:
        vp, ve = p, e
        fv = f
    else:
        vp, ve = np.where(valid, p, np.float32(0)), np.where(valid, e, np.float32(0))
        fv = f[valid]
    fmin, fmax = (float(fv.min()), float(fv.max())) if fv.size else (np.inf, -np.inf)
    ragged = h % b or w % b
    if ragged:  # partial edge blocks: pad with cells that count neither as data nor as nodata
        pad = ((0, hb * b - h), (0, wb * b - w))
        vp, ve = np.pad(vp, pad), np.pad(ve, pad)
    sp, se = _block_sums(vp, b), _block_sums(ve, b)
    if allv and not ragged:
        n = np.full((hb, wb), float(b * b))
        allb = np.ones((hb, wb), bool)
    else:
        cnt = np.zeros((hb * b, wb * b), np.float32)
        cnt[:h, :w] = valid
        bad = np.zeros((hb * b, wb * b), np.float32)
        bad[:h, :w] = ~valid
        n, allb = _block_sums(cnt, b), _block_sums(bad, b) == 0
    ok = n > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(ok, sp / n, np.nan).astype(np.float32)
        rough = np.where(ok, np.sqrt(se / n), np.nan).astype(np.float32)
    return z, rough, allb, float(se.sum()), int(n.sum()), fmin, fmax
