"""Filters of the logged odometry: Savitzky-Golay smoothing and noise, twist and gyro fusion.

The arrays are a flight log's raw series (:class:`uavnav.io.logseries.OdometrySeries`,
:class:`~uavnav.io.logseries.ImuSeries`); nothing here changes them. The order in which
the filters are applied, and what the depth stage takes from each, is
:meth:`uavnav.vision.odometry.Odometry.condition`'s.

Depth needs the frame-to-frame camera motion (``docs/method.md §2``, motion field), whose
error with the logged pose is the pose's white noise plus its heading-error crab;
integrating the twist instead gives the twist's error (a few mm, a few 0.1 mrad per
frame). Frames: poses base_link -> ENU, twist and gyro rates in base_link (FLU).
Quaternions (x, y, z, w); seconds, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from uavnav.io.logseries import ImuSeries, OdometrySeries


def savgol_window(t: np.ndarray, window_s: float) -> int | None:
    """Length (odd, samples) of a quadratic Savitzky-Golay smoother over ``window_s`` s of stamps ``t``.

    None when the series is too short (< 7 samples) or irregularly sampled (interval
    spread > 25 % of the median); a short series gets the longest odd window that fits.
    """
    if t.size < 7:
        return None
    dt = np.diff(t)
    med = float(np.median(dt))
    if med <= 0 or np.std(dt) > 0.25 * med:
        return None
    n = int(round(window_s / med)) | 1
    if n > t.size:  # short log: the longest odd window that fits
        n = t.size if t.size % 2 else t.size - 1
    if n < 7:
        return None
    return n


def odometry_noise(odom: OdometrySeries, window_s: float = 1.0) -> dict:
    """High-frequency (white) odometry noise, estimated from the data.

    Residuals of a local quadratic fit over ``window_s`` s (Savitzky-Golay): for a
    linear smoother S, E r^2 = sigma^2 (1 - S_ii). Robust (MAD) per axis, then the
    RMS over axes. Returns ``pos`` (m), ``att`` (rad), ``rate`` (Hz) and the noise
    gain ``gain`` of that smoother (std after smoothing = sqrt(gain) * std before);
    NaN figures when the odometry is too short or irregular (:func:`savgol_window`).
    """
    from scipy.signal import savgol_coeffs, savgol_filter

    n = savgol_window(odom.t, window_s)
    if n is None:
        return {"pos": float("nan"), "att": float("nan"), "rate": float("nan"), "gain": 1.0}
    c = savgol_coeffs(n, 2)
    s_ii = float(c[n // 2])
    rv = Rotation.from_quat(odom.q)
    rel = (rv[:-1].inv() * rv[1:]).as_rotvec()          # incremental rotations
    att = np.concatenate([np.zeros((1, 3)), np.cumsum(rel, axis=0)])

    def white(a):
        r = a - savgol_filter(a, n, 2, axis=0, mode="interp")
        mad = np.median(np.abs(r - np.median(r, axis=0)), axis=0) * 1.4826
        return float(np.sqrt(np.mean(mad**2) / max(1.0 - s_ii, 1e-6)))

    return {"pos": white(odom.p), "att": white(att), "rate": 1.0 / float(np.median(np.diff(odom.t))),
            "gain": float(np.sum(c * c))}


def smooth_positions(odom: OdometrySeries, window: int) -> np.ndarray:
    """Positions (N, 3) m smoothed by a quadratic Savitzky-Golay filter of ``window`` samples.

    Removes the white part of the position error before poses are interpolated (the
    frame-to-frame motion limits the depth accuracy). The attitude is left alone: real
    attitude jitter is faster than the window.
    """
    from scipy.signal import savgol_filter

    return savgol_filter(odom.p, window, 2, axis=0, mode="interp")


def _qmul(a, b):
    """Hamilton product of scalar-last quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def _qhalf(q):
    """Half of a rotation (scalar-last, w >= 0 assumed for small rotations)."""
    w = np.sqrt(max(0.5 * (1.0 + q[3]), 0.0))
    if w < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([q[0] / (2 * w), q[1] / (2 * w), q[2] / (2 * w), w])


def _qrot(q, v):
    """Rotate vector v by quaternion q (scalar-last)."""
    u = q[:3]
    w = q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def fuse_gyro(odom: OdometrySeries, imu: ImuSeries, w_mid: np.ndarray,
              bias_window: float = 10.0) -> dict | None:
    """Odometry angular rate over each odometry interval averaged with the IMU gyro's.

    The two are independent measurements of the body rate: the twist's (white noise)
    and the gyro's (white noise, more samples, plus a slowly walking bias). The bias
    is the moving average of gyro - twist over ``bias_window`` s; the two rates are
    then weighted by their white-noise variances, estimated from the data (MAD of
    second differences).

    Parameters
    ----------
    odom : OdometrySeries with a twist
    imu : ImuSeries
        Its rates are rotated into base_link with ``imu.T_base_imu``.
    w_mid : (N-1, 3) float
        The twist's mean angular rate over each odometry interval (rad/s, base_link).

    Returns
    -------
    dict or None
        ``w`` (N-1, 3) rad/s, the IMU's mean ``weight`` and the fused/twist variance
        ratio ``var_ratio``; None without a usable gyro (fewer than 100 samples, or
        fewer than 50 odometry intervals inside its span).
    """
    from scipy.integrate import cumulative_trapezoid
    from scipy.ndimage import uniform_filter1d

    ok = np.all(np.isfinite(imu.w), axis=1)
    t = odom.t
    if int(ok.sum()) < 100:
        return None
    ti, wi = imu.t[ok], imu.w[ok]
    if imu.T_base_imu is not None:
        wi = wi @ imu.T_base_imu[:3, :3].T  # IMU frame -> base_link
    keep = np.concatenate([[True], np.diff(ti) > 0])
    ti, wi = ti[keep], wi[keep]
    inside = (t[:-1] >= ti[0]) & (t[1:] <= ti[-1])
    if inside.sum() < 50:
        return None
    W = cumulative_trapezoid(wi, ti, axis=0, initial=0.0)
    Wt = np.stack([np.interp(t, ti, W[:, k]) for k in range(3)], axis=1)
    dt = np.diff(t)
    w_imu = (Wt[1:] - Wt[:-1]) / dt[:, None]  # mean gyro rate over each interval
    d = np.where(inside[:, None], w_imu - w_mid, np.nan)
    k = max(int(round(bias_window / float(np.median(dt)))), 3)
    dd = np.where(np.isfinite(d), d, 0.0)
    # the mean of the samples inside the window (zero-padded sums over zero-padded counts):
    # padding by the edge values ("nearest") would weigh the first and last intervals'
    # noise as much as the whole flight when the flight is shorter than the window
    # (world 05 of the suite, 2.2 s: bias off by 2-5 mrad/s, depth -25 % at 300-500 m)
    cnt = uniform_filter1d(np.isfinite(d[:, 0]).astype(float), k, mode="constant", cval=0.0)
    bias = uniform_filter1d(dd, k, axis=0, mode="constant", cval=0.0) / np.maximum(cnt, 1e-9)[:, None]

    def white_var(x):  # per-sample white-noise variance from second differences
        d2 = np.diff(x, 2, axis=0)
        return (1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)) ** 2 / 6.0

    var_g = white_var(wi)  # per IMU sample
    var_o = white_var(odom.twist[:, 3:]) / 2.0  # the trapezoid mean of 2 samples
    n_g = np.maximum(dt * (1.0 / float(np.median(np.diff(ti)))), 1.0)
    var_i = var_g[None, :] / n_g[:, None]
    wgt = var_o[None, :] / (var_o[None, :] + var_i)
    fused = w_mid + wgt * (w_imu - bias - w_mid)
    w = np.where(inside[:, None], fused, w_mid)
    ratio = float(np.mean(np.where(inside[:, None], var_i / (var_o[None, :] + var_i), 1.0)))
    return {"w": w, "weight": float(np.mean(wgt[inside])), "var_ratio": ratio}


@dataclass(frozen=True)
class TwistFusion:
    """The result of :func:`fuse_twist`.

    p : (N, 3) fused positions, m ENU; q : (N, 4) fused attitude base_link -> ENU;
    p_dr : (N, 3) positions and q_dr : (N, 4) attitudes dead-reckoned with the twist
    alone (only their differences between nearby stamps are meaningful); info : the
    noise figures (see :func:`fuse_twist`).
    """

    p: np.ndarray
    q: np.ndarray
    p_dr: np.ndarray
    info: dict
    q_dr: np.ndarray | None = None


def fuse_twist(odom: OdometrySeries, imu: ImuSeries | None = None, tau: float = 1.0) -> TwistFusion | None:
    """Complementary filter of the odometry pose with its own twist.

    Between consecutive odometry samples the pose is propagated with the body-frame
    twist (gyro and velocity: low noise, high bandwidth) and pulled towards the
    logged pose with gain dt/tau (which carries the low-frequency truth). The
    frame-to-frame camera motion then has the twist's small error instead of the
    pose's white noise. With ``imu``, the twist's angular rate is averaged with the
    IMU gyro's (:func:`fuse_gyro`). The motion is also dead reckoned with the twist
    alone (``q_dr``, ``p_dr``), for the frame-to-frame motion of the depth stage: its
    steps are the body-frame rate and velocity integrals, free of the pose's crab error
    (heading error x track) and of the pose's slow attitude drift, which the pull
    towards the logged pose passes on (an odometry yaw drifting at 1.5 mrad/s put a
    rotation bias of 0.06 mrad per frame, +12 % depth at 160-220 m, on the suite's
    world 12).

    Returns
    -------
    TwistFusion or None
        None when the odometry has no twist, fewer than 3 samples, or ``tau`` <= 0.
        ``info``: the per-sample noise figures used: ``lin`` m/s, ``ang`` rad/s,
        ``pos`` m, ``att`` rad, ``dt`` s, ``alpha``, ``drift`` m/s (slow velocity
        error of the pose), ``gyro_weight`` (None without the gyro).
    """
    tw = odom.twist
    t = odom.t
    if tw is None or t.size < 3 or tau <= 0:
        return None
    p_o, q_o = odom.p, odom.q
    dt = np.diff(t)
    n = t.size
    # increments from the twist (trapezoid), in the body frame
    w_mid = 0.5 * (tw[1:, 3:] + tw[:-1, 3:])
    v_mid = 0.5 * (tw[1:, :3] + tw[:-1, :3])
    gyro = fuse_gyro(odom, imu, w_mid) if imu is not None else None
    if gyro is not None:
        w_mid = gyro["w"]
    dq = Rotation.from_rotvec(w_mid * dt[:, None]).as_quat()
    p = np.empty_like(p_o)
    q = np.empty_like(q_o)
    alpha = np.clip(dt / tau, 0.0, 1.0)
    qc = _initial_attitude(q_o, dq, t, tau)
    p[0], q[0] = p_o[0], qc
    pc = p_o[0].copy()
    p_dr = np.empty_like(p_o)
    p_dr[0] = p_o[0]
    q_dr = np.empty_like(q_o)
    q_dr[0] = qc
    for i in range(n - 1):  # a scalar recursion over odometry samples (not pixels)
        qm = _qmul(qc, dq[i])
        rm = _qrot(_qmul(qc, _qhalf(dq[i])), v_mid[i] * dt[i])
        p_dr[i + 1] = p_dr[i] + _qrot(_qmul(q_dr[i], _qhalf(dq[i])), v_mid[i] * dt[i])
        qd = _qmul(q_dr[i], dq[i])
        q_dr[i + 1] = qd / np.sqrt(np.dot(qd, qd))
        pm = pc + rm
        qt = q_o[i + 1]
        if np.dot(qm, qt) < 0:
            qt = -qt
        a = alpha[i]
        qc = (1 - a) * qm + a * qt
        qc /= np.sqrt(np.dot(qc, qc))
        pc = (1 - a) * pm + a * p_o[i + 1]
        p[i + 1], q[i + 1] = pc, qc
    return TwistFusion(p, q, p_dr, _fusion_info(odom, dt, alpha, gyro), q_dr)


def _initial_attitude(q_o: np.ndarray, dq: np.ndarray, t: np.ndarray, tau: float) -> np.ndarray:
    """Start of the complementary filter: the logged attitudes of the first ``tau`` s, averaged.

    Each logged attitude q_o[j] is carried back to the first stamp with the twist's
    increments (q_o[j] dq_{j-1}^-1 ... dq_0^-1) and the rotations are averaged. Started
    from the first logged attitude alone, the filter would pull its white error e0 out
    over the first tau seconds, a rotation of alpha e0 per sample in the same direction
    every frame: a bias of the frame-to-frame motion that the depth stage turns into a
    range bias (world 05 of the suite, 2.2 s flown, 0.07 mrad per frame, -15 % depth at
    300-500 m).
    """
    m = int(np.searchsorted(t, t[0] + tau, side="right"))
    m = min(max(m, 1), t.size)
    delta = Rotation.identity()
    back = [Rotation.from_quat(q_o[0])]
    for j in range(1, m):
        delta = delta * Rotation.from_quat(dq[j - 1])
        back.append(Rotation.from_quat(q_o[j]) * delta.inv())
    q0 = Rotation.concatenate(back).mean().as_quat()
    return q0 if np.dot(q0, q_o[0]) >= 0 else -q0


def _fusion_info(odom: OdometrySeries, dt: np.ndarray, alpha: np.ndarray, gyro: dict | None) -> dict:
    """The noise figures of :func:`fuse_twist` (twist noise, pose noise, pose drift)."""
    from scipy.signal import savgol_filter

    tw = odom.twist
    var = odom.twist_var
    nz = odometry_noise(odom, 1.0)
    if var is None:  # no twist covariance: residual of the twist itself
        k = savgol_window(odom.t, 1.0)
        if k is None:
            var = np.full(6, np.nan)
        else:
            r = tw - savgol_filter(tw, k, 2, axis=0, mode="interp")
            var = (np.median(np.abs(r), axis=0) * 1.4826) ** 2
    # slow velocity error of the pose (drift): pose-derived velocity vs rotated twist
    drift = float("nan")
    k = savgol_window(odom.t, 2.0)
    if k is not None:
        v_pose = savgol_filter(odom.p, k, 2, deriv=1, delta=float(np.median(dt)), axis=0, mode="interp")
        v_tw = Rotation.from_quat(odom.q).apply(tw[:, :3].copy())  # (scipy needs a writable array)
        v_tw = savgol_filter(v_tw, k, 2, axis=0, mode="interp")
        dv = (v_pose - v_tw)[k // 2: -(k // 2) or None]
        if dv.size:
            drift = float(np.sqrt(np.mean(np.median(np.abs(dv - np.median(dv, axis=0)), axis=0)
                                          * 1.4826) ** 2))
    ang = float(np.sqrt(np.mean(var[3:])))
    if gyro is not None:
        ang *= float(np.sqrt(gyro["var_ratio"]))
    return {"lin": float(np.sqrt(np.mean(var[:3]))), "ang": ang,
            "gyro_weight": None if gyro is None else float(gyro["weight"]),
            "drift": drift,
            "pos": nz["pos"], "att": nz["att"], "dt": float(np.median(dt)),
            "alpha": float(np.median(alpha))}
