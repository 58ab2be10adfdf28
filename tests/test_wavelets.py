"""Pseudocoiflet (4,4): the wavelet's defining properties and the fast lifting path."""

import warnings

import numpy as np
import pytest
import pywt

from uavnav.strategic import wavelets as wv

RNG = np.random.default_rng(42)


@pytest.mark.parametrize("mode", ["symmetric", "periodization", "smooth", "reflect", "zero"])
def test_perfect_reconstruction(mode):
    w = wv.pseudocoiflet44()
    warnings.simplefilter("ignore", UserWarning)  # pywt: "level too high" boundary warning
    f = RNG.standard_normal((70, 96))
    c = pywt.wavedec2(f, w, mode=mode, level=3)
    r = pywt.waverec2(c, w, mode=mode)[:70, :96]
    np.testing.assert_allclose(r, f, atol=1e-12)
    x = RNG.standard_normal(101)
    r1 = pywt.waverec(pywt.wavedec(x, w, mode=mode, level=4), w, mode=mode)[:101]
    np.testing.assert_allclose(r1, x, atol=1e-12)


def test_filter_bank_is_biorthogonal():
    # <analysis filter shifted by 2k, synthesis filter> = delta_k, cross terms 0 (the
    # analysis filters are centred one sample after the synthesis ones in pywt's arrays).
    for k in range(-6, 7):
        lo = np.dot(np.roll(wv.DEC_LO, 2 * k - 1), wv.REC_LO)
        hi = np.dot(np.roll(wv.DEC_HI, 2 * k + 1), wv.REC_HI)
        cross1 = np.dot(np.roll(wv.DEC_LO, 2 * k + 1), wv.REC_HI)
        cross2 = np.dot(np.roll(wv.DEC_HI, 2 * k + 1), wv.REC_LO)
        assert lo == pytest.approx(1.0 if k == 0 else 0.0, abs=1e-14)
        assert hi == pytest.approx(1.0 if k == 0 else 0.0, abs=1e-14)
        assert cross1 == pytest.approx(0.0, abs=1e-14)
        assert cross2 == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize("filt", ["DEC_HI", "REC_HI"])
def test_four_vanishing_moments_both_sides(filt):
    h = getattr(wv, filt)
    k = np.arange(14) - 7.0
    moments = [np.dot(k**p, h) for p in range(6)]
    np.testing.assert_allclose(moments[:4], 0.0, atol=1e-9)
    assert abs(moments[4]) > 1e-3  # exactly four, not more


def test_details_vanish_on_cubics():
    w = wv.pseudocoiflet44()
    y, x = np.mgrid[0:128, 0:128] / 16.0
    f = 0.5 * x**3 - 2 * x * y**2 + y**3 + 4 * x * y - 3 * y + 7
    c = pywt.wavedec2(f, w, mode="periodization", level=1)
    for d in c[1]:
        # away from the periodic wrap the detail coefficients vanish
        assert np.abs(d[8:-8, 8:-8]).max() < 1e-9 * np.abs(f).max()
    g = f + 0.01 * x**4
    dg = pywt.wavedec2(g, w, mode="periodization", level=1)[1]
    assert max(np.abs(d[8:-8, 8:-8]).max() for d in dg) > 1e-6


def test_synthesis_filter_is_interpolating():
    # The synthesis low-pass is the 4-point Deslauriers-Dubuc mask: h[c] = 1/2, h[c +- 2k] = 0,
    # so a reconstruction from approximation coefficients alone passes through them.
    h = wv.REC_LO / np.sqrt(2)
    c = int(np.argmax(h))
    assert h[c] == pytest.approx(0.5)
    for k in (2, 4, 6):
        if c + k < 14:
            assert h[c + k] == 0
        assert h[c - k] == 0
    w = wv.pseudocoiflet44()
    ca = RNG.standard_normal(40)
    r = pywt.idwt(ca, np.zeros_like(ca), w, mode="periodization")
    np.testing.assert_allclose(r[::2], ca / np.sqrt(2), atol=1e-12)
    # the lifting path has the same property at every level: P_j f samples s_j exactly
    f = RNG.standard_normal((64, 48)).astype(np.float32)
    coeffs = wv.approximations(f, 3)
    for j in (1, 2, 3):
        p = wv.project(coeffs, j)
        np.testing.assert_allclose(p[:: 2**j, :: 2**j], coeffs[j], atol=1e-5)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_lifting_equals_pywt_filter_bank(level):
    """The fast lifting path and the 14-tap pywt.Wavelet give the same P_j f in the
    interior (pywt's coefficient lattice is offset by (-6 mod 2**j) samples)."""
    f = RNG.standard_normal((260, 240)).astype(np.float32)
    s = (-6) % 2**level
    ours = wv.approximation(f, level)[s:, s:]
    ref = wv.approximation_pywt(f[s:, s:].astype(float), level, mode="symmetric")
    h = wv.halo(level)
    np.testing.assert_allclose(ours[h:-h, h:-h], ref[h:-h, h:-h], atol=2e-5)


def test_cubic_terrain_has_no_roughness():
    y, x = np.mgrid[0:200, 0:200] * 30.0
    f = (1e-7 * x**3 - 2e-7 * y**3 + 1e-4 * x * y + 0.3 * x + 100).astype(np.float32)
    e = wv.approximation_error(f, 3)
    h = wv.halo(3)
    assert e[h:-h, h:-h].max() < 1e-5 * np.ptp(f)
    noisy = f + RNG.normal(0, 2.0, f.shape).astype(np.float32)
    en = wv.approximation_error(noisy, 3)[h:-h, h:-h]
    # white noise of 2 m: most of it is in the dropped details
    assert 1.5 < np.sqrt(np.mean(en**2)) < 2.1


def test_halo_makes_windows_exact():
    f = RNG.standard_normal((300, 200)).astype(np.float32)
    L = 3
    whole = wv.approximation(f, L)
    h = wv.halo(L)
    r0, r1 = 96, 160  # aligned to 2**L
    win = wv.approximation(f[r0 - h : r1 + h], L)[h:-h]
    np.testing.assert_allclose(win, whole[r0:r1], atol=1e-5)


def test_block_reduce():
    a = np.arange(30, dtype=float).reshape(5, 6)
    m = np.ones_like(a, bool)
    m[0, 0] = False
    out = wv.block_reduce(a, 2, "mean", m)
    assert out.shape == (3, 3)
    assert out[0, 0] == pytest.approx((1 + 6 + 7) / 3)
    assert out[2, 2] == pytest.approx((28 + 29) / 2)
    assert wv.block_reduce(m, 2, "all").tolist() == [[False, True, True]] + [[True] * 3] * 2
    rms = wv.block_reduce(np.full((4, 4), -3.0), 4, "rms")
    assert rms[0, 0] == pytest.approx(3.0)


def _mirror(i, n):
    if n == 1:
        return 0
    while i < 0 or i >= n:
        i = -i if i < 0 else 2 * (n - 1) - i
    return i


def _lifting_1d(x):
    """Analysis by the lifting scheme itself, sample by sample, on the whole-sample symmetric
    extension of x (an independent reference for the fast filters, borders included)."""
    n = len(x)
    pad = 20  # even, more than the 13-tap support
    xe = [float(x[_mirror(i - pad, n)]) for i in range(n + 2 * pad)]
    d = {m: xe[m] - (9 * (xe[m - 1] + xe[m + 1]) - (xe[m - 3] + xe[m + 3])) / 16
         for m in range(3, len(xe) - 3, 2)}
    return np.array([xe[m] + (9 * (d[m - 1] + d[m + 1]) - (d[m - 3] + d[m + 3])) / 32
                     for m in range(pad, pad + n, 2)])


def _synthesis_1d(s, n):
    x = np.zeros(n)
    x[::2] = s
    for m in range(1, n, 2):
        g = [x[_mirror(i, n)] for i in (m - 3, m - 1, m + 1, m + 3)]
        x[m] = (9 * (g[1] + g[2]) - (g[0] + g[3])) / 16
    return x


@pytest.mark.parametrize("h", [1, 2, 3, 4, 5, 8, 13, 17])
def test_fast_levels_are_the_lifting_scheme_up_to_the_borders(h):
    for w in (1, 2, 3, 6, 9, 33):
        f = RNG.standard_normal((h, w)).astype(np.float32)
        ref = np.array([_lifting_1d(c) for c in np.array([_lifting_1d(r) for r in f]).T]).T
        np.testing.assert_allclose(wv.analysis2d(f), ref, atol=2e-6)
        s = RNG.standard_normal(((h + 1) // 2, (w + 1) // 2)).astype(np.float32)
        up = np.array([_synthesis_1d(c, h) for c in s.T]).T
        up = np.array([_synthesis_1d(r, w) for r in up])
        np.testing.assert_allclose(wv.synthesis2d(s, (h, w)), up, atol=2e-6)
