"""Frame-to-frame rotation refined from the images, with the inverse depth eliminated.

Why: a rotation error δ of the ego-motion is a flow error f·δ that biases the inverse depth
of every pixel by f·δ / parallax, and no number of frames averages it out (docs/method.md
§2.2): on a far world (surfaces 150-600 m away, a few pixels of parallax) the gyro's 0.1-1
mrad is several per cent of depth. The images themselves constrain the rotation: the
rotational flow B(x) δ is the same field over the whole image, while the translational flow
rho A(x) t points along each pixel's epipolar direction with an unknown length. Its
components across the epipolar directions fix δ (the bundle-adjustment idea of eliminating
the structure, in the direct form of Horn and Weldon's per-window depth).

Model, per pixel j of the current image, linearised about the current warp (the reference
image sampled at the current rho and rotation): residual r_j = I0(w(x_j)) - I1(x_j),

    r_j + J_j Δrho_c + G_j · δ = noise,   noise ~ N(0, n_j),

with J_j the derivative of the warped intensity w.r.t. rho (the depth solver's Jacobian)
and G_j (3,) its derivative w.r.t. a small rotation δ of the current camera. Each window c
(the depth solver's binomial window) has its own Δrho_c; minimising over Δrho_c in closed form
leaves a quadratic in δ alone:

    Σ_c [ Σ_j w_cj e_j² / n_j  -  (Σ_j w_cj J_j e_j / n_j)² / D_c ],   e = r + G δ,
    D_c = Σ_j w_cj J_j² / n_j,

whose normal equations are 3 x 3 (window sums are binomial blurs). A Gaussian prior from
the odometry's motion error (σ per axis) keeps the directions the image cannot see (e.g.
rotation about an axis whose flow is all along the epipolar lines) at the odometry's value;
Huber weights on the depth-eliminated residual keep moving shadows, occlusions and pixels
with a wrong rho linearisation from pulling on it.

Frames and units: camera optical frame of the current image (x right, y down, z forward);
δ is a rotation vector (rad) applied to the current camera, R' = exp([δ]x) R, T' = exp([δ]x) T
for the motion X1 = R X0 + T, so the baseline in the reference frame, Rᵀ T, is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.vision.motion import binomial_blur

__all__ = ["RotationFit", "rotation_normal_equations", "solve_rotation"]


@dataclass(frozen=True)
class RotationFit:
    """One Gauss-Newton step of the rotation refinement.

    ``delta`` (3,) rad, the correction; ``cov`` (3, 3) rad², its posterior covariance
    (prior included, pixel information divided by ``info_scale``); ``pixels`` the number of
    pixels that carried information.
    """

    delta: np.ndarray
    cov: np.ndarray
    pixels: int


def rotation_normal_equations(r, J, G, n, ok, huber: float = 2.0) -> tuple[np.ndarray, np.ndarray, int]:
    """Normal equations of the depth-eliminated photometric cost in the rotation δ.

    Parameters
    ----------
    r : (H, W) float32
        Photometric residual at the current warp (grey levels), 0 where not ``ok``.
    J : (H, W) float32
        d r / d rho (grey levels per 1/m), 0 where not ``ok``.
    G : (H, W, 3) float32
        d r / d δ_k (grey levels per rad) for the three axes of the current camera.
    n : (H, W) float32
        Noise variance of r (grey levels²; Simoncelli's model).
    ok : (H, W) bool
        Pixels with a valid residual.
    huber : float
        Huber threshold on the depth-eliminated residual, in its standard deviations.

    Returns
    -------
    H : (3, 3) float64, g : (3,) float64, pixels : int
        The cost is ½ δᵀ H δ + gᵀ δ + const, so the least-squares step is δ = -H⁻¹ g.
    """
    okf = ok.astype(np.float32)
    # Huber weights from the residual left after each pixel's own window takes its rho
    wJ = J * okf / n
    DB = binomial_blur(np.dstack([J * wJ, wJ * r]))
    with np.errstate(divide="ignore", invalid="ignore"):
        e = r - J * np.where(DB[..., 0] > 0, DB[..., 1] / DB[..., 0], 0.0).astype(np.float32)
    z = np.abs(e) / np.sqrt(n)
    w = np.where(z > huber, huber / np.maximum(z, np.float32(1e-12)), np.float32(1.0)) * okf
    wn = (w / n).astype(np.float32)
    wJ = J * wn
    # window sums: D = Σ w J²/n, B = Σ w J r/n, A_k = Σ w J G_k/n
    S = binomial_blur(np.dstack([J * wJ, wJ * r, wJ[..., None] * G])).reshape(-1, 5).astype(np.float64)
    D = S[:, 0]
    has = D > 1e-12 * max(float(D.max()), 1e-30)
    Y = S[:, [2, 3, 4, 1]]                        # (A_0, A_1, A_2, B) per window
    M2 = (Y * np.where(has, 1.0 / np.where(has, D, 1.0), 0.0)[:, None]).T @ Y
    X = np.dstack([G, r]).reshape(-1, 4).astype(np.float64)
    M1 = (X * wn.reshape(-1, 1)).T @ X
    M = M1 - M2
    return M[:3, :3], M[:3, 3], int(np.count_nonzero(w > 0))


def solve_rotation(H: np.ndarray, g: np.ndarray, prior_sigma: float, info_scale: float,
                   pixels: int, max_step: float, current: np.ndarray | None = None) -> RotationFit:
    """MAP rotation step from the normal equations and the odometry's prior.

    Parameters
    ----------
    H, g : from :func:`rotation_normal_equations`.
    prior_sigma : float
        1-sigma error of the odometry's rotation per axis (rad): the prior, centred on the
        odometry's rotation.
    info_scale : float
        Divides the image information (neighbouring pixels' errors are correlated by the
        pyramid's blur and the resampling: each pixel is not an independent measurement).
    pixels : int
        Pixels behind H (none: the prior alone, no step).
    max_step : float
        Largest accepted step (rad); a larger one means the linearisation failed (no step).
    current : (3,), optional
        Correction accumulated by earlier steps (rad): H and g are about it, the prior is
        about zero, so this is one Gauss-Newton step of the MAP cost.
    """
    P = np.eye(3) / max(prior_sigma, 1e-9) ** 2
    Hs = np.asarray(H, float) / info_scale
    gs = np.asarray(g, float) / info_scale
    if current is not None:
        gs = gs + P @ np.asarray(current, float)
    M = Hs + P
    try:
        cov = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        return RotationFit(np.zeros(3), np.diag(np.full(3, prior_sigma**2)), 0)
    delta = -cov @ gs
    if pixels == 0 or not np.all(np.isfinite(delta)) or float(np.linalg.norm(delta)) > max_step:
        return RotationFit(np.zeros(3), np.diag(np.full(3, prior_sigma**2)), 0)
    return RotationFit(delta, cov, pixels)
