"""Flight: a smooth terrain-following trajectory and the vehicle's noisy sensors.

Frames and units: the true trajectory lives in the **map frame** (x easting, y northing
in the DEM's CRS, z metres AMSL); the body frame ``base_link`` is FLU (x forward, y
left, z up); angles in radians, times in seconds since the log's epoch.

Trajectory (:class:`FlightTrajectory`):

* the waypoint polyline is resampled every metre and smoothed with a Gaussian of
  ``turn_sigma`` metres (ends pinned by odd reflection), which rounds corners into
  turns of radius of the order of ``turn_sigma``;
* the height is terrain-following: the highest ground within ``clearance_radius`` of
  the track, spread ahead and behind by a running maximum over ``lookahead`` metres
  and smoothed, plus ``agl`` metres — the vehicle is never lower than ``agl`` above
  ground along the track;
* constant horizontal speed; yaw along the track; roll from the centripetal
  acceleration (coordinated turn), pitch from a forward-flight trim; plus a small
  smooth attitude disturbance (Ornstein-Uhlenbeck, part of the truth).

Sensor models (:class:`SensorNoise`, every figure configurable and written to the
truth file): GPS fixes with white + first-order Gauss-Markov error; IMU gyro with
white noise and a constant bias plus a bias random walk, accelerometer with white
noise and bias, AHRS orientation with white error; fused odometry in ENU whose
error is a smooth drift (integrated Ornstein-Uhlenbeck velocity, like an EKF between
GPS corrections) plus a small white noise, with a covariance that states its growth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial.transform import Rotation

from uavnav.errors import InputError
from uavnav.io.dem import Heightfield

GRAVITY = 9.80665


@dataclass(frozen=True)
class SensorNoise:
    """Noise figures of the simulated sensors (1-sigma; SI units).

    GPS (NavSatFix, ``gps_rate`` Hz): per-axis error = white + Gauss-Markov with time
    constant ``gps_tau``; horizontal (E, N) and vertical (U) figures, metres.
    IMU (``imu_rate`` Hz): gyro white noise per sample ``gyro_noise`` rad/s, constant
    bias drawn per axis with ``gyro_bias`` rad/s plus a random walk ``gyro_bias_walk``
    rad/s/sqrt(s); accelerometer white ``accel_noise`` and bias ``accel_bias`` m/s^2;
    orientation (AHRS) white error ``orient_rp`` (roll, pitch) and ``orient_yaw`` rad.
    Odometry (``odom_rate`` Hz, ENU): position error = integral of an
    Ornstein-Uhlenbeck drift velocity (sigma ``odom_drift_vel_h`` / ``_v`` m/s, time
    constant ``odom_drift_tau`` s) + white ``odom_pos_white`` m; yaw error = integral
    of an OU rate (``odom_yaw_drift_rate`` rad/s, ``odom_drift_tau``) + white
    ``odom_att_white`` rad (also on roll and pitch); twist noise ``odom_vel_noise``
    m/s and ``gyro_noise``. Camera: Gaussian read noise ``image_noise`` DN before
    8-bit quantisation.
    """

    gps_rate: float = 5.0
    gps_white_h: float = 0.5
    gps_white_v: float = 0.8
    gps_markov_h: float = 1.2
    gps_markov_v: float = 2.0
    gps_tau: float = 30.0
    imu_rate: float = 100.0
    gyro_noise: float = 0.006
    gyro_bias: float = 0.003
    gyro_bias_walk: float = 1e-4
    accel_noise: float = 0.05
    accel_bias: float = 0.05
    orient_rp: float = 0.003
    orient_yaw: float = 0.01
    odom_rate: float = 50.0
    odom_drift_vel_h: float = 0.04
    odom_drift_vel_v: float = 0.02
    odom_drift_tau: float = 20.0
    odom_yaw_drift_rate: float = 0.0015
    odom_pos_white: float = 0.03
    odom_att_white: float = 0.002
    odom_vel_noise: float = 0.05
    image_noise: float = 2.0

    def as_dict(self) -> dict:
        return asdict(self)

    def odom_pos_var(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Variance (m^2) of the odometry position error after ``t`` s: (horizontal, vertical)."""
        g = _iou_var_factor(np.asarray(t, float), self.odom_drift_tau)
        return (self.odom_pos_white**2 + self.odom_drift_vel_h**2 * g,
                self.odom_pos_white**2 + self.odom_drift_vel_v**2 * g)

    def odom_yaw_var(self, t: np.ndarray) -> np.ndarray:
        """Variance (rad^2) of the odometry yaw error after ``t`` s."""
        g = _iou_var_factor(np.asarray(t, float), self.odom_drift_tau)
        return self.odom_att_white**2 + self.odom_yaw_drift_rate**2 * g


# Units and one-line descriptions of the noise figures (``uavnav simulate --help``).
NOISE_UNITS = {
    "gps_rate": "Hz", "gps_white_h": "m", "gps_white_v": "m", "gps_markov_h": "m", "gps_markov_v": "m",
    "gps_tau": "s", "imu_rate": "Hz", "gyro_noise": "rad/s", "gyro_bias": "rad/s",
    "gyro_bias_walk": "rad/s/sqrt(s)", "accel_noise": "m/s^2", "accel_bias": "m/s^2", "orient_rp": "rad",
    "orient_yaw": "rad", "odom_rate": "Hz", "odom_drift_vel_h": "m/s", "odom_drift_vel_v": "m/s",
    "odom_drift_tau": "s", "odom_yaw_drift_rate": "rad/s", "odom_pos_white": "m", "odom_att_white": "rad",
    "odom_vel_noise": "m/s", "image_noise": "DN (8-bit)",
}
NOISE_TEXT = {
    "gps_white_h": "GPS white error, east/north", "gps_white_v": "GPS white error, up",
    "gps_markov_h": "GPS Gauss-Markov error, east/north", "gps_markov_v": "GPS Gauss-Markov error, up",
    "gps_tau": "GPS Gauss-Markov time constant", "gps_rate": "GPS fix rate",
    "imu_rate": "IMU rate", "gyro_noise": "gyro white noise per sample", "gyro_bias": "gyro constant bias",
    "gyro_bias_walk": "gyro bias random walk", "accel_noise": "accelerometer white noise",
    "accel_bias": "accelerometer bias", "orient_rp": "IMU orientation error, roll/pitch",
    "orient_yaw": "IMU orientation error, yaw", "odom_rate": "odometry rate",
    "odom_drift_vel_h": "odometry drift velocity (OU), horizontal",
    "odom_drift_vel_v": "odometry drift velocity (OU), vertical",
    "odom_drift_tau": "odometry drift time constant",
    "odom_yaw_drift_rate": "odometry yaw drift rate (OU)", "odom_pos_white": "odometry white position noise",
    "odom_att_white": "odometry white attitude noise", "odom_vel_noise": "odometry twist noise",
    "image_noise": "camera read noise",
}


def _iou_var_factor(t: np.ndarray, tau: float) -> np.ndarray:
    """Var of the integral of a stationary unit OU process over [0, t]: 2 tau^2 (t/tau - 1 + e^(-t/tau))."""
    return 2.0 * tau**2 * (t / tau - 1.0 + np.exp(-t / tau))


def ou_process(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float,
               dims: int = 1) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples (n, dims), std ``sigma``, time constant ``tau``."""
    a = np.exp(-dt / tau)
    q = sigma * np.sqrt(1.0 - a * a)
    w = rng.standard_normal((n, dims))
    x = np.empty((n, dims))
    x[0] = sigma * w[0]
    for k in range(1, n):
        x[k] = a * x[k - 1] + q * w[k]
    return x


def integrated_ou(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float,
                  dims: int = 1) -> np.ndarray:
    """Integral from 0 of an OU process (a smooth drift starting at zero), (n, dims)."""
    v = ou_process(rng, n, dt, sigma, tau, dims)
    x = np.zeros_like(v)
    x[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)
    return x


def smooth_polyline(xy: np.ndarray, sigma: float, step: float = 1.0) -> np.ndarray:
    """Resample a polyline every ``step`` m and smooth it (Gaussian, ``sigma`` m), ends pinned."""
    xy = np.asarray(xy, float)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-6])
    xy = xy[keep]
    if len(xy) < 2:
        raise InputError("the flight polyline needs at least two distinct points")
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    n = max(int(np.ceil(cum[-1] / step)) + 1, 2)
    s = np.linspace(0.0, cum[-1], n)
    pts = np.column_stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])])
    if sigma <= 0:
        return pts
    m = min(int(4 * sigma / step) + 1, n - 1)
    # Odd reflection about the end points keeps them fixed and the ends straight.
    pre = 2 * pts[0] - pts[1:m + 1][::-1]
    post = 2 * pts[-1] - pts[-m - 1:-1][::-1]
    ext = np.vstack([pre, pts, post])
    sm = gaussian_filter1d(ext, sigma / step, axis=0, mode="nearest")[m:m + n]
    return sm


@dataclass
class Pose:
    """True state at times ``t`` (map frame): position (n,3) m, velocity (n,3) m/s,
    acceleration (n,3) m/s^2, rotation (scipy Rotation, body FLU -> map), angular
    velocity in the body frame (n,3) rad/s."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: Rotation
    omega_body: np.ndarray

    def matrices(self) -> np.ndarray:
        """(n, 4, 4) ``T_map_base``."""
        T = np.tile(np.eye(4), (len(self.t), 1, 1))
        T[:, :3, :3] = self.rotation.as_matrix()
        T[:, :3, 3] = self.position
        return T


class FlightTrajectory:
    """Smooth terrain-following flight along a polyline (see module docstring).

    Parameters
    ----------
    terrain : Heightfield
        Ground under the flight (map frame).
    waypoints_xy : (N, 2)
        Polyline to follow, map metres.
    agl : float
        Minimum height above the ground along the track, metres.
    speed : float
        Horizontal ground speed, m/s.
    turn_sigma : float
        Smoothing length of the track, metres (larger = wider turns).
    rng : numpy Generator
        Source of the attitude disturbance.
    attitude_jitter : float
        Std of the smooth roll/pitch/yaw disturbance, radians.
    jitter_tau : float
        Time constant of the disturbance, s.
    trim_pitch : float
        Nose-down pitch of forward flight (multirotor), radians.
    """

    def __init__(self, terrain: Heightfield, waypoints_xy: np.ndarray, agl: float, speed: float,
                 rng: np.random.Generator, turn_sigma: float = 25.0, clearance_radius: float = 5.0,
                 lookahead: float = 25.0, attitude_jitter: float = np.radians(0.6),
                 jitter_tau: float = 0.8, trim_pitch: float = np.radians(3.0)):
        if speed <= 0 or agl <= 0:
            raise InputError("speed and height above ground must be positive")
        self.agl = float(agl)
        self.speed = float(speed)
        xy = smooth_polyline(waypoints_xy, turn_sigma, step=1.0)
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        self.length = float(cum[-1])
        if self.length < 5.0:
            raise InputError(f"the flight path is too short ({self.length:.1f} m)")
        # Re-sample uniformly in arc length after smoothing.
        ns = max(int(np.ceil(self.length)) + 1, 4)
        s = np.linspace(0.0, self.length, ns)
        xy = np.column_stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])])
        ds = s[1] - s[0]
        # Highest ground in a disc around each track point.
        ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        offs = np.concatenate([[[0.0, 0.0]], clearance_radius * np.column_stack([np.cos(ang), np.sin(ang)])])
        g = np.max(terrain.height(xy[:, None, 0] + offs[None, :, 0], xy[:, None, 1] + offs[None, :, 1]),
                   axis=1)
        win = max(int(2 * lookahead / ds) | 1, 3)
        env = maximum_filter1d(g, win, mode="nearest")
        sm = gaussian_filter1d(env, lookahead / (3.0 * ds), mode="nearest")
        zref = np.maximum(sm, g) + self.agl
        zref = gaussian_filter1d(np.maximum(gaussian_filter1d(zref, 2.0 / ds, mode="nearest"), g + agl),
                                 1.0 / ds, mode="nearest")
        self.duration = self.length / self.speed
        self._terrain = terrain
        self._s = s
        self.ground = g
        self._px = CubicSpline(s, xy[:, 0])
        self._py = CubicSpline(s, xy[:, 1])
        self._pz = CubicSpline(s, zref)
        # Attitude on a 100 Hz grid, splined (yaw unwrapped).
        self._tg = np.arange(0.0, self.duration + 0.5, 0.01)
        sg = np.clip(self._tg * self.speed, 0, self.length)
        dxs, dys = self._px(sg, 1), self._py(sg, 1)
        ddx, ddy = self._px(sg, 2), self._py(sg, 2)
        yaw = np.unwrap(np.arctan2(dys, dxs))
        kappa = (dxs * ddy - dys * ddx) / np.maximum((dxs**2 + dys**2) ** 1.5, 1e-9)
        # Coordinated turn: bank into the turn; a left turn (kappa > 0) lowers the left side,
        # a negative rotation about FLU +x.
        roll = -np.arctan(self.speed**2 * kappa / GRAVITY)
        roll = gaussian_filter1d(roll, 20, mode="nearest")
        pitch = np.full_like(yaw, trim_pitch)
        jit = ou_process(rng, len(self._tg), 0.01, attitude_jitter, jitter_tau, 3)
        jit = gaussian_filter1d(jit, 5, axis=0, mode="nearest")
        self._eul = CubicSpline(self._tg, np.column_stack([yaw + jit[:, 0], pitch + jit[:, 1],
                                                           roll + jit[:, 2]]))

    def position(self, t) -> np.ndarray:
        """(n, 3) map-frame position at times ``t`` (s since take-off of the log)."""
        s = np.clip(np.asarray(t, float) * self.speed, 0, self.length)
        return np.column_stack([self._px(s), self._py(s), self._pz(s)])

    def rotation(self, t) -> Rotation:
        e = self._eul(np.asarray(t, float))
        return Rotation.from_euler("ZYX", e)

    def pose(self, t) -> Pose:
        """True state at the times ``t`` (1-D array, s)."""
        t = np.atleast_1d(np.asarray(t, float))
        s = np.clip(t * self.speed, 0, self.length)
        v = self.speed
        pos = np.column_stack([self._px(s), self._py(s), self._pz(s)])
        vel = np.column_stack([self._px(s, 1), self._py(s, 1), self._pz(s, 1)]) * v
        acc = np.column_stack([self._px(s, 2), self._py(s, 2), self._pz(s, 2)]) * v * v
        rot = self.rotation(t)
        h = 1e-3
        rel = self.rotation(t - h).inv() * self.rotation(t + h)
        omega = rel.as_rotvec() / (2 * h)
        return Pose(t, pos, vel, acc, rot, omega)

    def height_above_ground(self, t) -> np.ndarray:
        """Height above the terrain directly below (m) at times ``t``."""
        p = self.position(t)
        return p[:, 2] - self._terrain.height(p[:, 0], p[:, 1])


@dataclass
class SensorData:
    """Simulated sensor streams (times in s since the log epoch; ENU = the odometry frame).

    gps_t (n,), gps_lon, gps_lat (deg), gps_alt (m, ellipsoidal), gps_cov (3,) m^2 (E, N, U);
    imu_t (m,), imu_quat (m, 4) x,y,z,w base_link -> ENU, imu_gyro (m, 3) rad/s,
    imu_accel (m, 3) m/s^2 (specific force, body), imu_orient_cov (3,) rad^2,
    imu_gyro_cov (3,), imu_accel_cov (3,);
    odom_t (k,), odom_pos (k, 3) m ENU, odom_quat (k, 4), odom_lin (k, 3) m/s and odom_ang
    (k, 3) rad/s in base_link, odom_cov (k, 6) diagonal of the pose covariance
    [x, y, z, roll, pitch, yaw] (m^2, rad^2); odom_err_pos (k, 3) the true error (truth);
    odom_twist_cov (6,) diagonal of the twist covariance.
    """

    gps_t: np.ndarray
    gps_lon: np.ndarray
    gps_lat: np.ndarray
    gps_alt: np.ndarray
    gps_cov: np.ndarray
    imu_t: np.ndarray
    imu_quat: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    imu_orient_cov: np.ndarray
    imu_gyro_cov: np.ndarray
    imu_accel_cov: np.ndarray
    odom_t: np.ndarray
    odom_pos: np.ndarray
    odom_quat: np.ndarray
    odom_lin: np.ndarray
    odom_ang: np.ndarray
    odom_cov: np.ndarray
    odom_err_pos: np.ndarray
    odom_twist_cov: np.ndarray

    #: the per-message arrays of each stream (first axis = message), by time field
    STREAMS = {
        "gps_t": ("gps_t", "gps_lon", "gps_lat", "gps_alt"),
        "imu_t": ("imu_t", "imu_quat", "imu_gyro", "imu_accel"),
        "odom_t": ("odom_t", "odom_pos", "odom_quat", "odom_lin", "odom_ang", "odom_cov", "odom_err_pos"),
    }

    def until(self, t_end: float) -> SensorData:
        """The streams' messages at times <= ``t_end`` s (1 ns tolerance); constants kept."""
        cut = {}
        for t_name, names in self.STREAMS.items():
            keep = getattr(self, t_name) <= t_end + 1e-9
            cut.update({n: getattr(self, n)[keep] for n in names})
        return replace(self, **cut)


class EnuRotations:
    """Rotation ENU <- map along a trajectory (grid convergence), sampled at 1 Hz and slerped."""

    def __init__(self, origin, traj: FlightTrajectory):
        from scipy.spatial.transform import Slerp

        tg = np.arange(0.0, traj.duration + 2.0, 1.0)
        pm = traj.position(tg)
        pe = origin.map_to_enu(pm)
        rots = Rotation.from_matrix(np.stack([origin.rotation_enu_to_map(p).T for p in pe]))
        self._slerp = Slerp(tg, rots)
        self._tmax = tg[-1]

    def __call__(self, t) -> Rotation:
        return self._slerp(np.clip(np.asarray(t, float), 0.0, self._tmax))


def simulate_sensors(traj: FlightTrajectory, origin, noise: SensorNoise, rng: np.random.Generator,
                     enu_rot: EnuRotations | None = None) -> SensorData:
    """Noisy GPS, IMU and odometry along ``traj`` (see :class:`SensorNoise` for the models).

    ``origin`` is the :class:`~uavnav.geo.LocalFrame` of the odometry (ENU). Times run
    from 0 to the trajectory's duration; each stream starts at t = 0.
    """
    enu_rot = enu_rot or EnuRotations(origin, traj)
    T = traj.duration
    up_g = np.array([0.0, 0.0, GRAVITY])

    # GPS: white + Gauss-Markov per axis, applied in ENU.
    gt = np.arange(0.0, T + 1e-9, 1.0 / noise.gps_rate)
    ps = traj.pose(gt)
    pe = origin.map_to_enu(ps.position)
    gm = ou_process(rng, len(gt), 1.0 / noise.gps_rate, 1.0, noise.gps_tau, 3)
    sig_w = np.array([noise.gps_white_h, noise.gps_white_h, noise.gps_white_v])
    sig_m = np.array([noise.gps_markov_h, noise.gps_markov_h, noise.gps_markov_v])
    err = gm * sig_m + rng.standard_normal((len(gt), 3)) * sig_w
    lon, lat, alt = origin.enu_to_geodetic(pe + err)
    gps_cov = sig_w**2 + sig_m**2

    # IMU.
    it = np.arange(0.0, T + 1e-9, 1.0 / noise.imu_rate)
    pi = traj.pose(it)
    r_enu_map = enu_rot(it)
    r_enu_base = r_enu_map * pi.rotation
    bias = rng.standard_normal(3) * noise.gyro_bias
    walk = (np.cumsum(rng.standard_normal((len(it), 3)), axis=0)
            * noise.gyro_bias_walk * np.sqrt(1.0 / noise.imu_rate))
    gyro = pi.omega_body + bias + walk + rng.standard_normal((len(it), 3)) * noise.gyro_noise
    a_enu = r_enu_map.apply(pi.acceleration)
    f_body = r_enu_base.inv().apply(a_enu + up_g)
    accel = (f_body + rng.standard_normal(3) * noise.accel_bias
             + rng.standard_normal((len(it), 3)) * noise.accel_noise)
    oerr = rng.standard_normal((len(it), 3)) * np.array([noise.orient_yaw, noise.orient_rp, noise.orient_rp])
    r_imu = Rotation.from_euler("ZYX", oerr) * r_enu_base  # error applied in the ENU frame

    # Odometry: smooth drift + white, stated covariance growing with time.
    ot = np.arange(0.0, T + 1e-9, 1.0 / noise.odom_rate)
    po = traj.pose(ot)
    dt = 1.0 / noise.odom_rate
    drift = np.column_stack([
        integrated_ou(rng, len(ot), dt, noise.odom_drift_vel_h, noise.odom_drift_tau, 2),
        integrated_ou(rng, len(ot), dt, noise.odom_drift_vel_v, noise.odom_drift_tau, 1),
    ])
    yaw_drift = integrated_ou(rng, len(ot), dt, noise.odom_yaw_drift_rate, noise.odom_drift_tau, 1)[:, 0]
    werr = rng.standard_normal((len(ot), 3)) * noise.odom_pos_white
    aerr = rng.standard_normal((len(ot), 3)) * noise.odom_att_white
    pe_o = origin.map_to_enu(po.position)
    r_enu_map_o = enu_rot(ot)
    r_true = r_enu_map_o * po.rotation
    err_pos = drift + werr
    odom_pos = pe_o + err_pos
    r_odom = Rotation.from_euler(
        "ZYX", np.column_stack([yaw_drift + aerr[:, 0], aerr[:, 1], aerr[:, 2]])) * r_true
    v_enu = r_enu_map_o.apply(po.velocity)
    lin = r_true.inv().apply(v_enu) + rng.standard_normal((len(ot), 3)) * noise.odom_vel_noise
    ang = po.omega_body + rng.standard_normal((len(ot), 3)) * noise.gyro_noise
    vh, vv = noise.odom_pos_var(ot)
    cov = np.column_stack([vh, vh, vv, np.full_like(ot, noise.odom_att_white**2),
                           np.full_like(ot, noise.odom_att_white**2), noise.odom_yaw_var(ot)])
    return SensorData(
        gps_t=gt, gps_lon=lon, gps_lat=lat, gps_alt=alt, gps_cov=gps_cov,
        imu_t=it, imu_quat=r_imu.as_quat(), imu_gyro=gyro, imu_accel=accel,
        imu_orient_cov=np.array([noise.orient_rp**2, noise.orient_rp**2, noise.orient_yaw**2]),
        imu_gyro_cov=np.full(3, noise.gyro_noise**2 + noise.gyro_bias**2),
        imu_accel_cov=np.full(3, noise.accel_noise**2 + noise.accel_bias**2),
        odom_t=ot, odom_pos=odom_pos, odom_quat=r_odom.as_quat(), odom_lin=lin, odom_ang=ang,
        odom_cov=cov, odom_err_pos=err_pos,
        odom_twist_cov=np.array([noise.odom_vel_noise**2] * 3 + [noise.gyro_noise**2] * 3),
    )
