"""Depth with variance: motion field, direct estimator, Kalman filter, end to end on truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uavnav.vision.depth_filter import DepthEstimator, kalman_update, predict_inverse_depth
from uavnav.vision.direct import shiftable_windows
from uavnav.vision.motion import (
    direct_inverse_depth,
    edge_variance,
    motion_field,
    motion_field_matrices,
    pose_variance,
)
from uavnav.vision.pyramid import build_pyramid, scale_intrinsics


def test_motion_field_matrices_match_finite_differences():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-20, 20, 50), rng.uniform(-15, 15, 50), rng.uniform(5, 80, 50)])
    t = np.array([1.5, -0.7, 4.0])       # camera velocity, m/s (camera frame)
    w = np.array([0.2, -0.3, 0.15])      # camera angular velocity, rad/s
    h = 1e-5

    def proj(dt):  # scene points seen from the moving camera: X_dot = -t - w x X
        R = Rotation.from_rotvec(-w * dt).as_matrix()
        Xc = X @ R.T - t * dt
        return Xc[:, :2] / Xc[:, 2:]

    fd = (proj(h) - proj(-h)) / (2 * h)
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    u = motion_field(x, y, 1 / X[:, 2], t, w)
    np.testing.assert_allclose(u, fd, rtol=1e-6, atol=1e-8)
    A, B = motion_field_matrices(0.3, -0.2)
    np.testing.assert_allclose(A, [[-1, 0, 0.3], [0, -1, -0.2]])
    np.testing.assert_allclose(B, [[-0.06, -1.09, -0.2], [1.04, 0.06, -0.3]])


def _analytic_texture(x, y):
    """Smooth texture E(x, y) in normalised coordinates and its exact gradient."""
    k = [(37.0, 11.0, 0.3), (-13.0, 29.0, 1.1), (51.0, -23.0, 2.0)]
    E = sum(np.sin(a * x + b * y + c) for a, b, c in k)
    Ex = sum(a * np.cos(a * x + b * y + c) for a, b, c in k)
    Ey = sum(b * np.cos(a * x + b * y + c) for a, b, c in k)
    return E, Ex, Ey


def test_direct_estimator_recovers_inverse_depth_differential_form():
    # Slanted plane, camera translating and rotating: E_t = -grad E . u exactly (REFERENCE 2).
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, 120), np.linspace(-0.4, 0.4, 96))
    x, y = x.astype(np.float32), y.astype(np.float32)
    rho_true = (1 / 40.0 + 0.01 * y + 0.004 * x).astype(np.float32)
    t = np.array([2.0, 0.5, 3.0])
    w = np.array([0.01, -0.02, 0.005])
    _, Ex, Ey = _analytic_texture(x, y)
    u = motion_field(x, y, rho_true, t, w)
    Et = -(Ex * u[..., 0] + Ey * u[..., 1])
    rho, var = direct_inverse_depth(Ex, Ey, Et, x, y, t, w, sigma1=0.0, sigma2=1.0)
    inner = (slice(3, -3), slice(3, -3))
    rel = np.abs(rho[inner] - rho_true[inner]) / rho_true[inner]
    assert np.median(rel) < 2e-3 and np.percentile(rel, 99) < 0.05
    # the window variance is that of weighted least squares: positive, larger where s.t is small
    assert np.all(var[inner] > 0)
    # noise in E_t of std s -> var rho = s^2 sum w^2 (s.t)^2 / (sum w (s.t)^2)^2: check by Monte Carlo
    rng = np.random.default_rng(1)
    s = 0.5
    ests = [direct_inverse_depth(Ex, Ey, Et + rng.normal(0, s, Et.shape).astype(np.float32), x, y, t, w,
                                 sigma1=0.0, sigma2=s * s)[0][48, 60] for _ in range(400)]
    _, var_s = direct_inverse_depth(Ex, Ey, Et, x, y, t, w, sigma1=0.0, sigma2=s * s)
    assert np.var(ests) == pytest.approx(var_s[48, 60], rel=0.2)


def _plane_images(Z0, t_cam, W=240, H=180, f=220.0, seed=0, noise=1.0, n=2):
    """Images of a textured fronto-parallel plane Z = Z0 seen by a translating camera."""
    rng = np.random.default_rng(seed)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    big = np.zeros((1024, 1024), np.float32)
    for s in (4, 8, 16, 32):  # band-limited: the finest scale spans ~3 pixels (no aliasing)
        big += cv2.resize(rng.normal(size=(1024 // s, 1024 // s)).astype(np.float32), (1024, 1024),
                          interpolation=cv2.INTER_CUBIC) * s**0.5
    big = 128 + 40 * big / big.std()
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    imgs, poses = [], []
    for k in range(n):
        c = np.asarray(t_cam, float) * k       # camera centre in the plane's frame
        X = (u - K[0, 2]) / f * (Z0 - c[2]) + c[0]
        Y = (v - K[1, 2]) / f * (Z0 - c[2]) + c[1]
        tex = cv2.remap(big, (X / 0.1 + 512).astype(np.float32), (Y / 0.1 + 512).astype(np.float32),
                        cv2.INTER_CUBIC)
        imgs.append(np.clip(tex + rng.normal(0, noise, tex.shape), 0, 255).astype(np.float32))
        T = np.eye(4)
        T[:3, 3] = c
        poses.append(T)
    return imgs, poses, K


def _pair_errors(t_cam, noise, **params):
    Z0 = 30.0
    imgs, poses, K = _plane_images(Z0, t_cam, n=2, noise=noise)
    est = DepthEstimator(K, imgs[0].shape[1], imgs[0].shape[0], motion_sigma=(0.0, 0.0), min_inliers=1,
                         **params)
    est.update(imgs[0], poses[0])
    res = est.update(imgs[1], poses[1])
    Zt = Z0 - poses[1][2, 3]
    ok = np.isfinite(res.depth)
    return res, ok, (res.depth[ok] - Zt) / Zt, Zt


@pytest.mark.parametrize("t_cam", [(0.6, 0.0, 0.0), (0.3, 0.2, 0.8)])
def test_estimator_recovers_known_inverse_depth_on_translating_texture(t_cam):
    # 2 DN: the noise the model assumes. var_scale 1: the sandwich variance itself (the
    # default inflation is for the correlated errors of real sequences, which this ideal
    # pair does not have)
    res, ok, err, Zt = _pair_errors(t_cam, 2.0, var_scale=1.0)
    assert ok.mean() > 0.5
    assert abs(np.median(err)) < 0.005      # unbiased
    assert np.median(np.abs(err)) < 0.04    # one image pair, 2 DN noise, 4-5 px of parallax
    # measurement variance is calibrated: |error| < 2 sigma for about 95 % of pixels
    cal = np.mean(np.abs(res.rho[ok] - 1 / Zt) < 2 * np.sqrt(res.var_rho[ok]))
    assert 0.92 < cal < 0.985


@pytest.mark.parametrize("t_cam", [(0.3, 0.2, 0.8), (0.45, 0.1, 0.3)])
def test_lanczos_warp_beats_bilinear_on_sub_pixel_motion(t_cam):
    # bilinear resampling pulls sub-pixel positions towards the pixel grid (measured on these
    # pairs: median |error| 1.59 % / 1.37 % bilinear, 1.00 % / 0.88 % Lanczos at the finest level)
    errs = {i: np.median(np.abs(_pair_errors(t_cam, 0.5, warp_interpolation=i)[2]))
            for i in ("linear", "lanczos")}
    assert errs["lanczos"] < 0.75 * errs["linear"]
    with pytest.raises(ValueError, match="warp_interpolation"):
        DepthEstimator(np.eye(3), 8, 8, warp_interpolation="nearest")


@pytest.mark.parametrize("baseline", [0.5, 0.6, 0.65, 0.7])
def test_lanczos_warp_is_unbiased_at_a_single_sub_pixel_phase(baseline):
    # lateral motion past a plane: the same parallax (3.7-5.1 px) and so the same sub-pixel
    # phase at every pixel, the case where a resampling kernel's phase error shows as a bias
    # (measured: Lanczos <= 0.26 %, bilinear <= 0.30 %, OpenCV's bicubic up to 0.82 %)
    err = _pair_errors((baseline, 0.0, 0.0), 1.0, warp_interpolation="lanczos")[2]
    assert abs(np.median(err)) < 0.004


def test_edge_variance_covers_a_depth_step_and_ignores_slopes_and_noise():
    h, w, r = 40, 60, 4
    rng = np.random.default_rng(3)
    # a slanted plane: rho linear across the image, 10 % change over the window
    v = np.arange(h, dtype=np.float32)[:, None]
    slope = np.broadcast_to(0.05 * (1 + 0.0125 * v), (h, w)).astype(np.float32)
    assert np.all(edge_variance(slope, r, 0.5, 0.2) == 0)
    # random error alone does not look like an edge (noise gate on the pixel's own sigma)
    sig = 0.004
    noisy = (slope + sig * rng.standard_normal((h, w))).astype(np.float32)
    assert np.mean(edge_variance(noisy, r, 0.5, 0.2, np.full((h, w), sig**2)) > 0) < 0.01
    # a step 0.05 (20 m) | 0.02 (50 m) at column 30: within r px of it the whole jump is
    # within 2 sigma (sigma = jump / 2), farther away nothing changes
    step = np.where(np.arange(w)[None, :] < 30, 0.05, 0.02).astype(np.float32) * np.ones((h, 1), np.float32)
    ev = edge_variance(step, r, 0.5, 0.2, np.full((h, w), 1e-8))
    cols = np.arange(w)
    near = (cols >= 30 - r) & (cols < 30 + r)
    np.testing.assert_allclose(np.sqrt(ev[:, near]), 0.015, rtol=1e-4)
    assert np.all(ev[:, ~near] == 0)
    # NaN (no estimate) neither spreads nor creates an edge; radius 0 disables the term
    step[:, :5] = np.nan
    assert np.all(np.isfinite(edge_variance(step, r, 0.5, 0.2)))
    assert np.all(edge_variance(step, 0, 0.5, 0.2) == 0)


def test_edge_variance_near_side_keeps_a_small_window():
    # step 0.05 (20 m, near) | 0.02 (50 m, far) at column 30; with near_radius 1 the near
    # side is vague only within 1 px of the jump, the far side (where the near surface
    # bleeds) still within r px
    h, w, r = 20, 60, 4
    step = np.where(np.arange(w)[None, :] < 30, 0.05, 0.02).astype(np.float32) * np.ones((h, 1), np.float32)
    var = np.full((h, w), 1e-8)
    ev0 = edge_variance(step, r, 0.5, 0.2, var)
    ev1 = edge_variance(step, r, 0.5, 0.2, var, near_radius=1)
    cols = np.arange(w)
    far_side = (cols >= 30) & (cols < 30 + r)
    np.testing.assert_array_equal(ev1[:, far_side], ev0[:, far_side])
    near_keep = (cols >= 29) & (cols < 30)          # within 1 px of the jump
    near_free = (cols >= 30 - r) & (cols < 29)      # farther in on the near side
    np.testing.assert_allclose(np.sqrt(ev1[:, near_keep]), 0.015, rtol=1e-4)
    assert np.all(ev1[:, near_free] == 0) and np.all(ev0[:, near_free] > 0)
    assert np.all(ev1[:, cols >= 30 + r] == 0)


def test_kalman_variance_shrinks_as_predicted():
    rng = np.random.default_rng(2)
    n_pix, n_meas = 20000, 12
    rho_true, s2, p0 = 0.02, 1e-5, 1e-4
    rho = rho_true + rng.normal(0, np.sqrt(p0), n_pix)
    p = np.full(n_pix, p0)
    for k in range(1, n_meas + 1):
        rho, p = kalman_update(rho, p, rho_true + rng.normal(0, np.sqrt(s2), n_pix), np.full(n_pix, s2))
        expect = 1.0 / (1.0 / p0 + k / s2)
        np.testing.assert_allclose(p, expect, rtol=1e-12)
        assert np.var(rho - rho_true) == pytest.approx(expect, rel=0.05)


def test_predict_inverse_depth_is_exact_for_rigid_motion():
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-10, 10, 100), rng.uniform(-8, 8, 100), rng.uniform(5, 60, 100)])
    R = Rotation.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    T = np.array([0.3, -0.2, 1.5])
    X1 = X @ R.T + T
    rho1, jac = predict_inverse_depth(1 / X[:, 2], R, T, X[:, 0] / X[:, 2], X[:, 1] / X[:, 2])
    np.testing.assert_allclose(rho1, 1 / X1[:, 2], rtol=1e-12)
    h = 1e-7
    rho1b, _ = predict_inverse_depth(1 / X[:, 2] + h, R, T, X[:, 0] / X[:, 2], X[:, 1] / X[:, 2])
    np.testing.assert_allclose(jac, (rho1b - rho1) / h, rtol=1e-4)


def test_pose_variance_matches_monte_carlo_of_the_motion_error():
    # rho that explains the flow observed under a perturbed motion, to first order
    rng = np.random.default_rng(4)
    x, y, rho = 0.2, -0.1, 0.05
    t = np.array([1.0, 0.2, 0.5])
    A, B = motion_field_matrices(x, y)
    g = A @ t                                  # flow per unit rho
    s_t, s_r = 0.02, 0.001
    errs = []
    for _ in range(20000):
        dT, dw = rng.normal(0, s_t, 3), rng.normal(0, s_r, 3)
        flow_err = rho * A @ dT + B @ dw         # observed flow = true flow + error
        errs.append(g @ flow_err / (g @ g))      # least-squares rho correction along g
    var = pose_variance(x, y, g[0], g[1], rho, s_t, s_r)
    assert np.var(errs) == pytest.approx(var, rel=0.05)


def test_pose_variance_with_an_anisotropic_rotation_covariance_matches_monte_carlo():
    # after refinement from the images one axis keeps most of its error: the full covariance
    rng = np.random.default_rng(5)
    x, y, rho = 0.2, -0.1, 0.05
    A, B = motion_field_matrices(x, y)
    g = A @ np.array([1.0, 0.2, 0.5])
    L = np.array([[1e-3, 0, 0], [4e-4, 2e-4, 0], [-3e-4, 1e-4, 5e-5]])
    C = L @ L.T
    dw = rng.normal(size=(20000, 3)) @ L.T
    errs = (dw @ B.T) @ g / (g @ g)
    var = pose_variance(x, y, g[0], g[1], rho, 0.0, 0.0, rotation_cov=C)
    assert np.var(errs) == pytest.approx(var, rel=0.05)
    iso = pose_variance(x, y, g[0], g[1], rho, 0.0, 1e-3)
    assert var < 0.8 * iso  # not the isotropic figure of the largest axis


def test_pyramid_intrinsics_follow_pyrdown():
    img = np.zeros((64, 80), np.float32)
    img[31, 40] = 1000.0
    pyr = build_pyramid(img, 3)
    K = np.array([[100.0, 0, 40], [0, 100.0, 31], [0, 0, 1]])
    for lev in (1, 2):
        Kl = scale_intrinsics(K, 0.5**lev)
        v, u = np.unravel_index(np.argmax(cv2.GaussianBlur(pyr[lev], (3, 3), 0)), pyr[lev].shape)
        assert abs(u - Kl[0, 2]) <= 0.5 + 1e-9 and abs(v - Kl[1, 2]) <= 0.5 + 1e-9


def test_estimator_over_a_synthetic_flight_is_accurate_and_calibrated(tmp_path):
    from test_flightlog import write_flight

    from uavnav.io.flightlog import open_log
    from uavnav.vision.odometry import Odometry

    truth = write_flight(tmp_path / "f.mcap", n_frames=16, width=200, height=150)
    with open_log(tmp_path / "f.mcap") as log:
        cam = log.camera
        est = DepthEstimator(cam.K, cam.width, cam.height, motion_sigma=(0.005, 2e-4))
        covs, cals, rels, sig_prev = [], [], [], None
        for fr, Zt in zip(Odometry.as_logged(log.odometry).frames(log), truth["depth"], strict=True):
            res = est.update(fr.image, fr.T_enu_cam)
            fin = np.isfinite(res.depth) & np.isfinite(Zt)
            if fr.index < 3:
                continue
            sig = np.sqrt(res.var)
            conf = fin & (sig / res.depth < 0.1)
            covs.append(conf.mean())
            rels.append(np.median(np.abs(res.depth - Zt)[conf] / Zt[conf]))
            cals.append(np.mean(np.abs(res.depth - Zt)[fin] < 2 * sig[fin]))
            med_sig = np.nanmedian(np.sqrt(res.var_rho) / res.rho)
            if sig_prev is not None and fr.index > 6:
                assert med_sig < sig_prev * 1.05  # the filter keeps sharpening
            sig_prev = med_sig
    assert covs[-1] > 0.5
    assert max(rels[-5:]) < 0.05
    assert 0.85 < np.mean(cals[-5:]) < 0.995


def test_estimator_validates_inputs():
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    with pytest.raises(ValueError, match="unknown"):
        DepthEstimator(K, 80, 60, bogus=1)
    est = DepthEstimator(K, 80, 60)
    with pytest.raises(ValueError, match="shape"):
        est.update(np.zeros((10, 10)), np.eye(4))
    res = est.update(np.zeros((60, 80), np.uint8), np.eye(4))
    assert np.isnan(res.depth).all()  # first image: no information


def test_reference_lag_doubles_the_baseline_of_each_measurement():
    """With reference_lag 2 the measurement at frame 2 is made against frame 0: twice the
    parallax, so a quarter of the image-noise variance, and still unbiased."""
    Z0 = 40.0
    imgs, poses, K = _plane_images(Z0, (0.4, 0.0, 0.0), n=3, noise=2.0)
    meas = {}
    for lag in (1, 2):
        est = DepthEstimator(K, imgs[0].shape[1], imgs[0].shape[0], motion_sigma=(0.0, 0.0), min_inliers=1,
                             reference_lag=lag, reference_parallax=0.0)
        for img, T in zip(imgs, poses, strict=True):
            est.update(img, T)
        meas[lag] = est.last_measurement  # frame 2's measurement before fusion: (rho, var)
    ok = np.isfinite(meas[1][0]) & np.isfinite(meas[2][0])
    assert ok.mean() > 0.5
    for lag in (1, 2):
        assert abs(np.median(meas[lag][0][ok]) * Z0 - 1) < 0.01
    ratio = np.median(meas[2][1][ok]) / np.median(meas[1][1][ok])
    assert 0.15 < ratio < 0.4


def test_reference_parallax_reaches_back_as_far_as_the_parallax_needs():
    """A slow (or fast-framing) camera: 0.3 m per frame at 40 m with f = 220 px is 1.65 px of
    parallax; a 6 px target needs 1.09 m, i.e. the frame 4 back (1/16 of the lag-1 variance),
    unless max_reference_lag caps it (2 back: 1/4)."""
    Z0 = 40.0
    imgs, poses, K = _plane_images(Z0, (0.3, 0.0, 0.0), n=7, noise=2.0)
    meas = {}
    for name, extra in (("lag1", dict(reference_lag=1, reference_parallax=0.0)),
                        ("auto", dict(reference_parallax=6.0)),
                        ("cap2", dict(reference_parallax=6.0, max_reference_lag=2))):
        est = DepthEstimator(K, imgs[0].shape[1], imgs[0].shape[0], motion_sigma=(0.0, 0.0), min_inliers=1,
                             **extra)
        for img, T in zip(imgs, poses, strict=True):
            est.update(img, T)
        meas[name] = est.last_measurement
    ok = np.isfinite(meas["lag1"][0]) & np.isfinite(meas["auto"][0]) & np.isfinite(meas["cap2"][0])
    assert ok.mean() > 0.5
    for m in meas.values():
        assert abs(np.median(m[0][ok]) * Z0 - 1) < 0.01
    v1 = np.median(meas["lag1"][1][ok])
    assert 1 / 16 * 0.6 < np.median(meas["auto"][1][ok]) / v1 < 1 / 16 * 1.6
    assert 1 / 4 * 0.6 < np.median(meas["cap2"][1][ok]) / v1 < 1 / 4 * 1.6


def test_compiled_predict_matches_its_numpy_twin():
    """The numba splat + resample (Predictor) against the vectorised numpy version."""
    Z0 = 30.0
    imgs, poses, K = _plane_images(Z0, (0.3, 0.1, 0.6), n=3, noise=1.0)
    est = DepthEstimator(K, imgs[0].shape[1], imgs[0].shape[0], motion_sigma=(0.0, 0.0), min_inliers=1)
    for img, T in zip(imgs[:2], poses[:2], strict=True):
        est.update(img, T)
    rng = np.random.default_rng(5)
    rho, p, a, b = est.state
    # a depth step and holes, so the z-buffer, the hole fill and the 5 % test all act
    rho = rho.copy()
    rho[:, : rho.shape[1] // 3] *= 2.5
    rho[rng.random(rho.shape) < 0.02] = np.nan
    state = (rho, p, a, b)
    T_p = np.linalg.inv(poses[2]) @ poses[1]
    new = est.predictor(state, T_p[:3, :3], T_p[:3, 3])
    old = est.predictor.numpy(state, T_p[:3, :3], T_p[:3, 3])
    # the bilinear weights of the resampling are exact in the kernel and quantised to 1/32
    # in OpenCV's remap, which on this noisy state moves rho by a median 0.014 % and p by
    # 0.15 % (measured); a geometric error would move most pixels by far more
    for name, n, o in zip(("rho", "p", "a", "b"), new, old, strict=True):
        assert np.array_equal(np.isfinite(n), np.isfinite(o)), name
        fin = np.isfinite(o)
        rel = np.abs(n[fin] - o[fin]) / np.maximum(np.abs(o[fin]), 1e-12)
        assert np.median(rel) < (1e-3 if name == "rho" else 1e-2), name
        assert np.mean(rel > 0.05) < 0.01, name
    assert np.array_equal(new[2], old[2]) and np.array_equal(new[3], old[3])  # the counts


def test_centroid_correction_recovers_a_linear_inverse_depth_under_uneven_texture():
    """The windowed estimate of a slanted surface is rho at the information centroid; the
    correction moves it back to the window's centre (option centroid_correction)."""
    from uavnav.vision.direct import _centroid_corrected
    from uavnav.vision.motion import binomial_blur

    rng = np.random.default_rng(1)
    h, w = 60, 80
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    rho = (0.02 + 0.0004 * u + 0.0008 * v).astype(np.float32)  # a plane: linear inverse depth
    info = (rng.random((h, w)) ** 4).astype(np.float32) + np.float32(1e-3)  # uneven texture
    den = binomial_blur(info)
    est = binomial_blur(info * rho) / den  # what the windowed least squares returns (noise-free)
    fixed = _centroid_corrected(est, info, den)
    inner = (slice(4, -4), slice(4, -4))
    before = np.abs(est - rho)[inner] / rho[inner]
    after = np.abs(fixed - rho)[inner] / rho[inner]
    assert np.median(before) > 0.002  # the bias is real: 0.3 % median, up to several %
    assert np.median(after) < 0.25 * np.median(before)


def _step_images(Z_near, Z_far, t_cam, W=240, H=180, f=220.0, seed=3, noise=2.0):
    """Two images of a textured plane Z = Z_near over x < 0 (world) in front of a plane
    Z = Z_far, the camera at the origin and then at ``t_cam`` (sideways).

    Returns the images, poses, K, the true depth of the second image and its mask of
    half-occluded pixels (background hidden behind the near plane in the first image).
    """
    rng = np.random.default_rng(seed)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])

    def texture():
        big = np.zeros((1024, 1024), np.float32)
        for s in (4, 8, 16, 32):
            big += cv2.resize(rng.normal(size=(1024 // s, 1024 // s)).astype(np.float32), (1024, 1024),
                              interpolation=cv2.INTER_CUBIC) * s**0.5
        return 128 + 40 * big / big.std()

    tex = [texture(), texture()]
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    imgs, poses = [], []
    for k in range(2):
        c = np.asarray(t_cam, float) * k
        out = np.zeros((H, W), np.float32)
        Zk = np.zeros((H, W))
        for Z, t, near in ((Z_far, tex[1], False), (Z_near, tex[0], True)):
            X = (u - K[0, 2]) / f * (Z - c[2]) + c[0]
            Y = (v - K[1, 2]) / f * (Z - c[2]) + c[1]
            img = cv2.remap(t, (X / 0.1 + 512).astype(np.float32), (Y / 0.1 + 512).astype(np.float32),
                            cv2.INTER_CUBIC)
            sel = (X < 0) if near else np.ones_like(X, bool)
            out[sel] = img[sel]
            Zk[sel] = Z - c[2]
            if not near:
                X_far = X
        # seen from the origin (the first camera), a background point (X, Z_far) lies
        # behind the near plane's half x < 0 exactly when X < 0
        hidden = (Zk > Z_near - c[2] + 1e-6) & (X_far < 0)
        imgs.append(np.clip(out + rng.normal(0, noise, out.shape), 0, 255).astype(np.float32))
        T = np.eye(4)
        T[:3, 3] = c
        poses.append(T)
    return imgs, poses, K, Zk, hidden


def test_shiftable_windows_sharpen_an_occlusion_edge():
    # near plane 15 m over the left half, far plane 30 m behind; sideways motion. Within
    # 6 px of the edge the 5x5 window straddles the two surfaces; the shifted windows
    # let those pixels use a window on their own side. The half-occluded background
    # (hidden in the first image: no correct match exists) is left out of the score
    imgs, poses, K, Zt, hidden = _step_images(15.0, 30.0, (0.5, 0.0, 0.0))
    jump = np.zeros_like(Zt, bool)
    jump[:, :-1] = np.abs(np.diff(Zt, axis=1)) > 1
    edge = cv2.dilate(jump.astype(np.uint8), np.ones((1, 13), np.uint8)).astype(bool) & ~hidden
    edge[:20] = edge[-20:] = False
    errs = {}
    for shift in (0, 3):
        est = DepthEstimator(K, imgs[0].shape[1], imgs[0].shape[0], motion_sigma=(0.0, 0.0),
                             min_inliers=1, shift_window=shift, edge_scale=0.0)
        est.update(imgs[0], poses[0])
        res = est.update(imgs[1], poses[1])
        ok = np.isfinite(res.depth) & edge
        assert ok.sum() > 0.8 * edge.sum()
        e = np.abs(res.depth - Zt)[ok] / Zt[ok]
        away = ~cv2.dilate(jump.astype(np.uint8), np.ones((1, 41), np.uint8)).astype(bool)
        away &= np.isfinite(res.depth)
        errs[shift] = (np.percentile(e, 90), np.median(np.abs(res.depth - Zt)[away] / Zt[away]))
    (p0, f0), (p3, f3) = errs[0], errs[3]
    assert p3 < 0.5 * p0          # the estimates mixing the two surfaces mostly go
    assert f3 < 1.1 * f0          # and away from the edge nothing is lost


def test_shiftable_windows_pick_the_best_fitting_neighbour():
    rho = np.arange(49, dtype=np.float32).reshape(7, 7)
    var = rho * 0 + 1
    chi2 = np.full((7, 7), 5.0, np.float32)
    chi2[3, 6] = 1.0   # 3 px right of (3, 3)
    chi2[0, 3] = 0.5   # 3 px above: better still
    r, v, c = shiftable_windows(rho, var, chi2, 3)
    assert r[3, 3] == rho[0, 3] and c[3, 3] == 0.5
    assert r[3, 0] == rho[3, 0]       # no better window within reach: its own
    assert r[0, 0] == rho[0, 3]
    chi2[0, 3] = np.nan                # a window without a fit is never taken
    r, v, c = shiftable_windows(rho, var, chi2, 3)
    assert r[3, 3] == rho[3, 6]
    assert np.array_equal(shiftable_windows(rho, var, chi2, 0)[0], rho)


def test_rotation_jacobian_matches_finite_differences_of_the_warp():
    # d(warped intensity)/d delta = grad I0 . d(u0, v0)/d delta, checked on the warp itself
    from uavnav.vision.direct import DirectSolver, _rotvec_matrix
    from uavnav.vision.pyramid import Level

    K = np.array([[220.0, 0, 119.5], [0, 220.0, 89.5], [0, 0, 1]])
    R = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix()
    T = np.array([0.3, 0.2, 0.8])
    lev = Level(0, np.zeros((180, 240), np.float32), np.zeros((180, 240), np.float32), K)
    solver = DirectSolver(R, T, {}, [], {}, 1)
    rng = np.random.default_rng(1)
    rho = (1 / rng.uniform(10, 60, (180, 240))).astype(np.float32)
    geo = solver._geometry(lev)
    u0, v0, _, _ = solver._warp(lev, geo, rho)
    ones, zeros = np.ones_like(rho), np.zeros_like(rho)
    h = 1e-3  # central differences in float32 pixels: truncation ~h^2, rounding ~1e-5 / h

    def warped(e):
        moved = DirectSolver(_rotvec_matrix(e) @ R, _rotvec_matrix(e) @ T, {}, [], {}, 1)
        np.testing.assert_allclose(moved.b, solver.b, atol=1e-12)  # the baseline is kept
        u, v, _, _ = moved._warp(lev, moved._geometry(lev), rho)
        return u.astype(np.float64), v.astype(np.float64)

    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        (up, vp), (um, vm) = warped(e), warped(-e)
        du = solver.rotation_jacobian(lev, geo, rho, ones, zeros)[..., k]  # gradient (1, 0): du/d delta
        dv = solver.rotation_jacobian(lev, geo, rho, zeros, ones)[..., k]
        np.testing.assert_allclose(du, (up - um) / (2 * h), rtol=1e-3, atol=0.05)
        np.testing.assert_allclose(dv, (vp - vm) / (2 * h), rtol=1e-3, atol=0.05)
        assert np.abs(du).max() > 100 or np.abs(dv).max() > 100  # ~f pixels per rad: not trivial


@pytest.mark.parametrize("t_cam", [(0.3, 0.2, 0.8), (0.0, 0.0, 1.0)])
def test_rotation_refinement_removes_an_odometry_rotation_error(t_cam):
    # the given rotation is 2 mrad off about the camera's y axis and 1 mrad about x / z:
    # without refinement that is a 7-14 % depth bias on this pair; the images recover the
    # rotation (the inverse depth eliminated per window) and the depth is unbiased again
    Z0 = 30.0
    imgs, poses, K = _plane_images(Z0, t_cam, n=2, noise=2.0)
    err = np.array([1e-3, 2e-3, -1e-3])
    given = poses[1].copy()
    given[:3, :3] = given[:3, :3] @ Rotation.from_rotvec(err).as_matrix()
    Zt = Z0 - poses[1][2, 3]
    out = {}
    for refine in (False, True):
        est = DepthEstimator(K, 240, 180, motion_sigma=(0.0, 3e-3), min_inliers=1, rotation_refine=refine)
        est.update(imgs[0], poses[0])
        res = est.update(imgs[1], given)
        ok = np.isfinite(res.depth)
        out[refine] = (np.median(np.abs(res.depth[ok] - Zt) / Zt), est.last_rotation)
    assert out[False][0] > 0.05
    assert out[True][0] < 0.035
    np.testing.assert_allclose(out[True][1], err, atol=1e-4)
    np.testing.assert_array_equal(out[False][1], 0.0)


def test_rotation_is_not_refined_when_the_motion_is_exact():
    # motion_sigma 0: the prior says the rotation is exact, so the images cannot move it
    imgs, poses, K = _plane_images(30.0, (0.3, 0.2, 0.8), n=2, noise=2.0)
    est = DepthEstimator(K, 240, 180, motion_sigma=(0.0, 0.0), min_inliers=1)
    est.update(imgs[0], poses[0])
    est.update(imgs[1], poses[1])
    np.testing.assert_array_equal(est.last_rotation, 0.0)
