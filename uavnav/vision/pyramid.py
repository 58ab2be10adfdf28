"""Coarse-to-fine pyramid driver (the pattern of ``skimage.registration._optical_flow_utils``).

The driver is written once; the per-level solver is plugged in. A solver is called as
``solver(level: Level, estimate) -> estimate`` from the coarsest level to the finest,
where ``estimate`` is a (h, w) float32 map (here: inverse depth rho, 1/m) or None at the
coarsest level when no initial guess is given. Between levels the estimate is resized
bilinearly; inverse depth is a per-pixel scalar that does not scale with the image
(unlike optical flow, no doubling is needed). All resampling keeps ``cv2.pyrDown``'s
pixel-centre convention (see :func:`scale_intrinsics`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Level:
    """One pyramid level: images, intrinsics and index (0 = finest)."""

    index: int
    image0: np.ndarray
    image1: np.ndarray
    K: np.ndarray


def scale_intrinsics(K: np.ndarray, factor: float) -> np.ndarray:
    """Intrinsics of an image resampled by ``factor`` (0.5 per ``cv2.pyrDown``).

    ``cv2.pyrDown`` centres output pixel i on input pixel 2i, so every image
    coordinate, the principal point included, scales by ``factor``.
    """
    Ks = np.array(K, dtype=float)
    Ks[:2, :] *= factor
    return Ks


def build_pyramid(image: np.ndarray, n_levels: int, min_size: int = 16) -> list[np.ndarray]:
    """Gaussian pyramid (``cv2.pyrDown``), finest first, float32; stops at ``min_size``."""
    pyr = [np.ascontiguousarray(image, dtype=np.float32)]
    while len(pyr) < n_levels and min(pyr[-1].shape[:2]) // 2 >= min_size:
        pyr.append(cv2.pyrDown(pyr[-1]))
    return pyr


def resize_to(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Upsample a (h, w) map to the next finer level ``shape`` with ``cv2.pyrUp``.

    ``pyrUp`` is the geometric inverse of ``pyrDown`` (same pixel-centre convention);
    other size ratios fall back to a bilinear resize.
    """
    if a.shape[:2] == tuple(shape):
        return a
    h, w = a.shape[:2]
    if 0 <= 2 * h - shape[0] <= 1 and 0 <= 2 * w - shape[1] <= 1:
        return cv2.pyrUp(np.ascontiguousarray(a, np.float32), dstsize=(shape[1], shape[0]))
    return cv2.resize(a, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def coarse_to_fine(pyr0: list[np.ndarray], pyr1: list[np.ndarray], K: np.ndarray,
                   solver: Callable[[Level, np.ndarray | None], np.ndarray],
                   init: np.ndarray | None = None) -> np.ndarray:
    """Run ``solver`` from the coarsest to the finest level of two image pyramids.

    Parameters
    ----------
    pyr0, pyr1 : list of (h_l, w_l) float32
        Pyramids of the reference and current images (finest first, same lengths).
    K : (3, 3)
        Intrinsics of the finest level, pixels.
    solver : callable
        ``solver(level, estimate) -> estimate`` for one level.
    init : (H, W) or None
        Initial estimate at the finest resolution (resized to the coarsest level;
        NaN marks pixels without a guess).

    Returns
    -------
    (H, W) float32, the finest level's estimate.
    """
    if len(pyr0) != len(pyr1):
        raise ValueError("pyramids must have the same number of levels")
    n = len(pyr0)
    est = None
    if init is not None:
        est = init
        for lev in range(1, n):  # area-average with NaN handling: resize validity separately
            est = _downsample_nan(est, pyr0[lev].shape[:2])
    for lev in range(n - 1, -1, -1):
        if est is not None:
            est = resize_to(est, pyr0[lev].shape[:2])
        est = solver(Level(lev, pyr0[lev], pyr1[lev], scale_intrinsics(K, 0.5**lev)), est)
    return est


def _downsample_nan(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    ok = np.isfinite(a)
    v = cv2.pyrDown(np.where(ok, a, 0).astype(np.float32), dstsize=(shape[1], shape[0]))
    w = cv2.pyrDown(ok.astype(np.float32), dstsize=(shape[1], shape[0]))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / w
    out[w < 0.5] = np.nan
    return out
