"""Pseudocoiflet (4,4) wavelet and the multiresolution terrain model (paper §3, eq. 1).

The pseudocoiflet (4,4) (Reissell 1993; Pai & Reissell 1998) is a biorthogonal,
interpolating wavelet with 4 vanishing moments. :func:`pseudocoiflet44` builds it as a
custom :class:`pywt.Wavelet` from the coefficients in docs/method.md §1.1, for use with
``pywt.wavedec2`` / ``pywt.waverec2``.

The planner needs, per level ``j``, the approximation ``P_j f`` of the DEM ``f`` (all
details finer than ``j`` set to zero) and the approximation error ``f - P_j f``, over
windows of rasters of tens of thousands of cells a side. For that speed the same wavelet
is also computed as its lifting scheme's equivalent filters (predict taps (-1, 9, 9, -1)/16,
update taps (-1, 9, 9, -1)/32, the "Deslauriers-Dubuc (13,7)" filter: a 13-tap analysis
low-pass, a 7-tap interpolating synthesis) with OpenCV (:mod:`uavnav.strategic._lifting`).
Both give the same ``P_j f`` away from the array borders (tests pin this); at the borders the
fast path works on the signal mirrored about its first/last sample.

Arrays are (rows, cols); heights in metres. Level ``j`` has cells of ``2**j`` fine cells
a side; its approximation coefficients ``s_j`` sit on the fine samples ``2**j * k``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from uavnav.strategic import _lifting
from uavnav.strategic._lifting import _block_stats

if TYPE_CHECKING:
    import pywt

_S2 = np.sqrt(2.0)
#: Analysis low-pass (13 taps, zero-padded to 14), docs/method.md §1.1.
DEC_LO = _S2 / 512.0 * np.array([0, -1, 0, 18, -16, -63, 144, 348, 144, -63, -16, 18, 0, -1], float)
#: Synthesis low-pass: the 4-point Deslauriers-Dubuc interpolating mask (7 taps, padded to 14).
REC_LO = _S2 / 32.0 * np.array([0, 0, 0, -1, 0, 9, 16, 9, 0, -1, 0, 0, 0, 0], float)
_K = np.arange(14)
DEC_HI = (-1.0) ** (_K + 1) * REC_LO
REC_HI = (-1.0) ** _K * DEC_LO


def pseudocoiflet44() -> pywt.Wavelet:
    """The pseudocoiflet (4,4) as a ``pywt.Wavelet`` (biorthogonal, 14-tap filter bank)."""
    import pywt  # the reference transform only (tests, figures): the planner uses _lifting's filters

    w = pywt.Wavelet("pseudocoiflet44", filter_bank=[DEC_LO, DEC_HI, REC_LO, REC_HI])
    w.orthogonal = False
    w.biorthogonal = True
    return w


def approximation_pywt(f: np.ndarray, level: int, mode: str = "symmetric") -> np.ndarray:
    """``P_level f`` with PyWavelets: ``wavedec2`` then ``waverec2`` with every detail zeroed.

    Reference implementation (slow on large rasters); ``f`` (H, W) -> (H, W).
    """
    if level == 0:
        return np.asarray(f, float).copy()
    import pywt

    w = pseudocoiflet44()
    c = pywt.wavedec2(f, w, mode=mode, level=level)
    c = [c[0]] + [tuple(np.zeros_like(d) for d in dd) for dd in c[1:]]
    r = pywt.waverec2(c, w, mode=mode)
    return r[: f.shape[0], : f.shape[1]]


def analysis2d(f: np.ndarray) -> np.ndarray:
    """One 2D analysis level (rows then columns): (H, W) -> s (ceil(H/2), ceil(W/2))."""
    return _lifting.analysis2d(f)


def synthesis2d(s: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """One 2D synthesis level with zero details: s -> (H, W) = ``shape``."""
    return _lifting.synthesis2d(s, shape)


def approximations(f: np.ndarray, level: int) -> list[np.ndarray]:
    """Approximation coefficients ``[s_0 = f, s_1, ..., s_level]`` (lifting, float32).

    ``s_j`` has shape ceil(H / 2**j) x ceil(W / 2**j); ``s_j[k, l]`` is the level-j model
    height at fine sample (2**j k, 2**j l). NaNs must be filled beforehand.
    """
    out = [np.asarray(f, np.float32)]
    for _ in range(level):
        out.append(analysis2d(out[-1]))
    return out


def project(coeffs: list[np.ndarray], j: int) -> np.ndarray:
    """``P_j f`` at full resolution from the output of :func:`approximations` (details zeroed)."""
    x = coeffs[j]
    for i in range(j, 0, -1):
        x = synthesis2d(x, coeffs[i - 1].shape)
    return x


def project_window(coeffs: list[np.ndarray], j: int, rows: tuple[int, int],
                   cols: tuple[int, int]) -> np.ndarray:
    """``P_j f`` on the window ``rows`` x ``cols`` (half-open, fine cells) of the array of
    :func:`approximations`: ``project(coeffs, j)[r0:r1, c0:c1]``, synthesised from the
    coefficients around the window only.

    A synthesis level reaches 3 samples of the finer level each side, so the window grows by
    a margin of ``3 * 2**j`` fine cells (>= 3 (2**j - 1), on the dyadic lattice) and is cut
    to that: the cut's own mirroring only changes the margin, never the window.
    """
    if j == 0:
        return coeffs[0][rows[0]:rows[1], cols[0]:cols[1]]
    b = 2**j
    m = 3 * b
    lo, hi, full = [], [], []
    for (a0, a1), n in zip((rows, cols), coeffs[0].shape, strict=True):
        s0 = max(0, (a0 - m) // b * b)
        s1 = min(n, -(-(a1 + m) // b) * b)
        lo.append(s0)
        hi.append(s1)
        full.append(s1 == n)
    x = coeffs[j][lo[0] // b:-(-hi[0] // b), lo[1] // b:-(-hi[1] // b)]
    for i in range(j, 0, -1):
        bi = 2 ** (i - 1)
        shape = tuple(-(-coeffs[0].shape[a] // bi) - lo[a] // bi if full[a] else (hi[a] - lo[a]) // bi
                      for a in (0, 1))
        x = synthesis2d(x, shape)
    return x[rows[0] - lo[0]:rows[1] - lo[0], cols[0] - lo[1]:cols[1] - lo[1]]


def approximation(f: np.ndarray, level: int) -> np.ndarray:
    """``P_level f`` (H, W), float32, by lifting: the terrain at that level of detail."""
    return project(approximations(f, level), level)


def approximation_error(f: np.ndarray, level: int) -> np.ndarray:
    """``|f - P_level f|`` (H, W), metres: the hierarchical approximation error (roughness)."""
    return np.abs(np.asarray(f, np.float32) - approximation(f, level))


def halo(level: int) -> int:
    """Fine cells of context a window needs so its interior ``P_level f`` equals the whole
    raster's: the analysis (+-6) and synthesis (+-3) supports summed over the levels,
    rounded up to a multiple of ``2**level`` (keeps the dyadic phase)."""
    if level == 0:
        return 0
    need = 9 * (2**level - 1) + 2
    step = 2**level
    return -(-need // step) * step


def fill_nodata(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace NaNs by the nearest valid height (so the transform does not spread them).

    Returns ``(filled, valid)``; an all-NaN input is filled with zeros.
    """
    valid = np.isfinite(z)
    if valid.all():
        return z, valid
    if not valid.any():
        return np.zeros_like(z), valid
    from scipy.ndimage import distance_transform_edt

    idx = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return z[idx[0], idx[1]], valid


def block_reduce(a: np.ndarray, b: int, how: str = "mean", weights: np.ndarray | None = None) -> np.ndarray:
    """Reduce (H, W) over b x b blocks (edge blocks partial). ``how``: mean, rms, all, max.

    With boolean ``weights`` only those cells enter ``mean``/``rms``/``max``; blocks with
    no weighted cell give NaN.
    """
    if b == 1:
        if how == "rms":
            out = np.abs(a)
        else:
            out = a.copy()
        if weights is not None and how != "all":
            out = np.where(weights, out, np.nan)
        return out
    h, w = a.shape
    hb, wb = -(-h // b), -(-w // b)
    if how == "all":
        p = np.ones((hb * b, wb * b), bool)
        p[:h, :w] = a
        return p.reshape(hb, b, wb, b).all(axis=(1, 3))
    m = np.zeros((hb * b, wb * b), bool)
    m[:h, :w] = True if weights is None else weights
    v = np.zeros((hb * b, wb * b), np.float64)
    v[:h, :w] = a
    v = np.where(m, v, 0.0)
    v4, m4 = v.reshape(hb, b, wb, b), m.reshape(hb, b, wb, b)
    n = m4.sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        if how == "mean":
            out = v4.sum(axis=(1, 3)) / n
        elif how == "rms":
            out = np.sqrt((v4**2).sum(axis=(1, 3)) / n)
        elif how == "max":
            out = np.where(m4, v4, -np.inf).max(axis=(1, 3))
        else:
            raise ValueError(how)
    return np.where(n > 0, out, np.nan)


def block_stats(f: np.ndarray, p: np.ndarray, pr: np.ndarray, valid: np.ndarray, b: int):
    """Per b x b block (edge blocks partial) over the valid cells: mean of ``p`` (the level-j
    model ``P_j f``), RMS of ``f - pr`` (the approximation error against ``pr = P_R f``) and
    whether every cell is valid; plus the sum of squared errors, the valid count and the
    min / max of ``f`` (for normalisations).

    Returns ``(z (Hb, Wb) f32, rough (Hb, Wb) f32, all_valid (Hb, Wb) bool, sum_e2, n, fmin, fmax)``.
    """
    if b == 1:  # full resolution: nothing to reduce
        e = np.abs(np.asarray(f, np.float32) - pr)
        allv = bool(valid.all())
        e2 = float(np.sum(np.square(e if allv else e[valid], dtype=np.float64)))
        fv = f if allv else f[valid]
        if allv and fv.size:
            return (np.array(p, np.float32), e, valid.copy(), e2, int(fv.size), float(fv.min()),
                    float(fv.max()))
        fmin, fmax = (float(fv.min()), float(fv.max())) if fv.size else (np.inf, -np.inf)
        return (np.where(valid, p, np.nan).astype(np.float32), np.where(valid, e, np.nan).astype(np.float32),
                valid.copy(), e2, int(fv.size), fmin, fmax)
    return _block_stats(np.asarray(f, np.float32), np.asarray(p, np.float32), np.asarray(pr, np.float32),
                        np.asarray(valid, bool), int(b))


def levels_of_detail(f: np.ndarray, levels: list[int]) -> list[np.ndarray]:
    """``P_j f`` for each j in ``levels`` (for the paper's Figs 3-4 style panels)."""
    z, _ = fill_nodata(np.asarray(f, np.float32))
    c = approximations(z, max(levels))
    return [project(c, j) for j in levels]
