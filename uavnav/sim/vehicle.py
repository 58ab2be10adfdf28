"""The simulated vehicle of the closed loop: a point mass tracking a path, and its odometry.

Frames and units: map frame (x easting, y northing in the world's CRS, z metres AMSL);
body frame ``base_link`` FLU (x forward, y left, z up); odometry frame ENU at the
origin (:class:`~uavnav.geo.LocalFrame`); metres, seconds, radians.

Vehicle model (:class:`PointMassVehicle`): a point mass with velocity ``v`` integrated at
``dt`` (semi-implicit Euler), commanded by a path follower:

* **path**: a dense polyline (n, 3) in the map frame (the tactical trajectory's
  geometry) with a speed limit per point: ``cruise_speed``, lowered where the curvature
  kappa is high (``v <= sqrt(max_accel / kappa)`` and ``v <= max_turn_rate / kappa``),
  zero at the end, and spread backwards so that braking at ``max_accel`` reaches every
  limit (the same forward/backward profile as a time parametrisation, but without the
  stop at the path's start: a new plan does not brake a moving vehicle);
* **carrot**: the vehicle's projection on the path (searched forward from the last one),
  and the point ``lookahead = max(lookahead_min, speed * lookahead_time)`` further along;
  the commanded velocity points at the carrot with the speed limit at the projection;
* **limits**: the acceleration ``(v_cmd - v) / tau`` is clipped to ``max_accel``
  (3D norm), the horizontal heading may turn at most ``max_turn_rate`` rad/s, the
  horizontal speed is at most ``max_speed`` and the vertical speed ``max_climb``;
* **attitude** (what the camera sees through): yaw along the horizontal velocity (held
  when hovering), roll of a coordinated turn ``-atan(a_lat / g)`` (the sign convention of
  :class:`~uavnav.sim.flight.FlightTrajectory`), pitch ``trim_pitch`` scaled by the speed
  plus ``atan(a_forward / g)`` (nose down when accelerating).

The states are recorded at every step; :class:`FlownTrajectory` interpolates them with
the interface of :class:`~uavnav.sim.flight.FlightTrajectory` (``duration``,
``position``, ``rotation``, ``pose``), so :func:`~uavnav.sim.flight.simulate_sensors` and
:class:`~uavnav.sim.flight.EnuRotations` make the log's GPS and IMU from the flown states.

Odometry (:class:`OdometryModel`): the simulator's odometry model
(:class:`~uavnav.sim.flight.SensorNoise`, drawn with
:func:`~uavnav.sim.flight.integrated_ou`): the absolute pose in ENU = truth + a smooth drift
(integrated Ornstein-Uhlenbeck velocity) + white noise, the yaw with its own drift; and the
dead-reckoned pose of the twist (body velocity + ``odom_vel_noise``, angular rate +
``gyro_noise``, integrated at the vehicle's step), whose frame-to-frame motion is what
depth needs (as :meth:`uavnav.vision.odometry.Odometry.motion_pose_at` gives from a log).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from uavnav.errors import ConfigError
from uavnav.sim.flight import GRAVITY, Pose, SensorNoise, integrated_ou


@dataclass(frozen=True)
class VehicleLimits:
    """Limits and gains of :class:`PointMassVehicle` (SI units; see the module docstring)."""

    cruise_speed: float = 6.0  # m/s, commanded on straight stretches
    max_speed: float = 10.0  # m/s, horizontal
    max_climb: float = 3.0  # m/s, vertical (up or down)
    max_accel: float = 3.0  # m/s^2, 3D norm of the commanded acceleration
    max_turn_rate: float = np.radians(60.0)  # rad/s, of the horizontal heading
    tau: float = 0.4  # s, velocity-tracking time constant
    lookahead_time: float = 0.8  # s
    lookahead_min: float = 2.0  # m
    trim_pitch: float = np.radians(3.0)  # rad nose down at cruise speed

    def __post_init__(self):
        for name in (
            "cruise_speed",
            "max_speed",
            "max_climb",
            "max_accel",
            "max_turn_rate",
            "tau",
            "lookahead_time",
            "lookahead_min",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, f"must be > 0, got {v}")
        if self.cruise_speed > self.max_speed:
            raise ConfigError("cruise_speed", f"must not exceed max_speed ({self.max_speed:g} m/s)")


def speed_profile(path: np.ndarray, limits: VehicleLimits) -> np.ndarray:
    """Speed limit (n,) m/s along a polyline (n, 3): curvature limits, stop at the end, braking."""
    p = np.asarray(path, float)
    n = len(p)
    v = np.full(n, limits.cruise_speed)
    if n < 2:
        return np.zeros(n)
    ds = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if n >= 3:
        a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        cosang = np.einsum("ij,ij->i", a, b) / np.maximum(la * lb, 1e-12)
        turn = np.arccos(np.clip(cosang, -1.0, 1.0))
        kappa = turn / np.maximum(0.5 * (la + lb), 1e-6)  # 1/m
        with np.errstate(divide="ignore"):
            vk = np.minimum(
                np.sqrt(limits.max_accel / np.maximum(kappa, 1e-12)),
                limits.max_turn_rate / np.maximum(kappa, 1e-12),
            )
        v[1:-1] = np.minimum(v[1:-1], vk)
    v[-1] = 0.0
    for i in range(n - 2, -1, -1):  # braking: v_i^2 <= v_{i+1}^2 + 2 a ds
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * limits.max_accel * ds[i]))
    return v


class PointMassVehicle:
    """Point mass with speed, acceleration and turn-rate limits following a path (module docstring).

    Parameters
    ----------
    position : (3,) map frame, m
    yaw : float
        Initial heading, rad counter-clockwise from east (map x).
    limits : VehicleLimits
    dt : float
        Integration step, s.
    """

    def __init__(self, position, yaw: float, limits: VehicleLimits | None = None, dt: float = 0.01):
        self.limits = limits or VehicleLimits()
        self.dt = float(dt)
        self.t = 0.0
        self.p = np.asarray(position, float).copy()
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.yaw = float(yaw)
        self.path: np.ndarray | None = None
        self.vlim: np.ndarray | None = None
        self._s: np.ndarray | None = None
        self._idx = 0
        self.history: list[np.ndarray] = []  # rows: t, p(3), v(3), a(3), yaw, pitch, roll
        self._record()

    # -- path ----------------------------------------------------------------------------
    def set_path(self, path: np.ndarray, position_estimate=None) -> None:
        """Follow a new path (n, 3) map frame; the projection restarts at the nearest point."""
        P = np.asarray(path, float).reshape(-1, 3)
        self.path = P
        self.vlim = speed_profile(P, self.limits)
        self._s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        q = self.p if position_estimate is None else np.asarray(position_estimate, float)
        self._idx = int(np.argmin(np.linalg.norm(P - q, axis=1)))

    def remaining(self) -> float:
        """Arc length (m) from the current projection to the end of the path (0 without one)."""
        if self.path is None:
            return 0.0
        return float(self._s[-1] - self._s[self._idx])

    def _command(self, q: np.ndarray) -> np.ndarray:
        """Commanded velocity (3,) from the position estimate ``q``."""
        if self.path is None or len(self.path) < 2:
            return np.zeros(3)
        P, s = self.path, self._s
        lim = self.limits
        # projection: the nearest of the next points (the path is followed forwards)
        hi = min(len(P), self._idx + 200)
        d = np.linalg.norm(P[self._idx : hi] - q, axis=1)
        self._idx += int(np.argmin(d))
        speed = float(np.linalg.norm(self.v))
        look = max(lim.lookahead_min, speed * lim.lookahead_time)
        j = int(np.searchsorted(s, s[self._idx] + look))
        carrot = P[min(j, len(P) - 1)]
        to = carrot - q
        dist = float(np.linalg.norm(to))
        vmax = float(self.vlim[min(self._idx, len(P) - 2)])
        end = float(np.linalg.norm(P[-1] - q))
        if j >= len(P) - 1:  # the carrot is the end point: brake onto it (from either side)
            vmax = min(vmax, np.sqrt(2.0 * lim.max_accel * 0.5 * end), end / lim.tau)
        if dist < 1e-6:
            return np.zeros(3)
        return to / dist * vmax

    # -- dynamics ------------------------------------------------------------------------
    def step(self, position_estimate=None) -> None:
        """Advance one step ``dt``; the follower feeds back ``position_estimate`` (default: truth)."""
        lim, dt = self.limits, self.dt
        q = self.p if position_estimate is None else np.asarray(position_estimate, float)
        v_cmd = self._command(q)
        a = (v_cmd - self.v) / lim.tau
        na = float(np.linalg.norm(a))
        if na > lim.max_accel:
            a *= lim.max_accel / na
        v = self.v + a * dt
        vh_old, vh = self.v[:2], v[:2]
        sp_old, sp = float(np.linalg.norm(vh_old)), float(np.linalg.norm(vh))
        if sp_old > 0.3 and sp > 1e-6:  # heading turns at most max_turn_rate
            h_old, h = np.arctan2(vh_old[1], vh_old[0]), np.arctan2(vh[1], vh[0])
            dh = (h - h_old + np.pi) % (2 * np.pi) - np.pi
            lim_h = lim.max_turn_rate * dt
            if abs(dh) > lim_h:
                h = h_old + np.sign(dh) * lim_h
                v[:2] = sp * np.array([np.cos(h), np.sin(h)])
        sp = float(np.linalg.norm(v[:2]))
        if sp > lim.max_speed:
            v[:2] *= lim.max_speed / sp
        v[2] = float(np.clip(v[2], -lim.max_climb, lim.max_climb))
        self.a = (v - self.v) / dt
        self.v = v
        self.p = self.p + v * dt
        self.t += dt
        if float(np.linalg.norm(v[:2])) > 0.3:
            self.yaw = float(np.arctan2(v[1], v[0]))
        self._record()

    def _attitude(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll) rad of the body (ZYX Euler, FLU -> map)."""
        lim = self.limits
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        a_fwd = c * self.a[0] + s * self.a[1]
        a_lat = -s * self.a[0] + c * self.a[1]  # to the left
        speed = float(np.linalg.norm(self.v[:2]))
        pitch = lim.trim_pitch * min(speed / lim.cruise_speed, 1.5) + np.arctan(a_fwd / GRAVITY)
        roll = -np.arctan(a_lat / GRAVITY)
        return self.yaw, float(pitch), float(roll)

    def _record(self) -> None:
        self.history.append(np.concatenate([[self.t], self.p, self.v, self.a, self._attitude()]))

    def T_map_base(self) -> np.ndarray:
        """(4, 4) base_link -> map of the current state."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("ZYX", self._attitude()).as_matrix()
        T[:3, 3] = self.p
        return T

    def flown(self) -> FlownTrajectory:
        """The recorded states as a :class:`FlownTrajectory`."""
        return FlownTrajectory(np.array(self.history))


class FlownTrajectory:
    """Recorded vehicle states with the interface of :class:`~uavnav.sim.flight.FlightTrajectory`.

    ``rows`` (n, 13): t, position (3), velocity (3), acceleration (3), yaw, pitch, roll
    (ZYX Euler, FLU -> map), map frame, SI units. Positions, velocities and accelerations
    are interpolated linearly, attitudes by slerp; times outside are clamped.
    """

    def __init__(self, rows: np.ndarray):
        rows = np.asarray(rows, float)
        self.t = rows[:, 0]
        self.positions = rows[:, 1:4]
        self.velocities = rows[:, 4:7]
        self.accelerations = rows[:, 7:10]
        self.duration = float(self.t[-1])
        self._slerp = Slerp(self.t, Rotation.from_euler("ZYX", rows[:, 10:13]))

    def _interp(self, arr: np.ndarray, t) -> np.ndarray:
        t = np.clip(np.atleast_1d(np.asarray(t, float)), self.t[0], self.t[-1])
        return np.column_stack([np.interp(t, self.t, arr[:, i]) for i in range(arr.shape[1])])

    def position(self, t) -> np.ndarray:
        return self._interp(self.positions, t)

    def rotation(self, t) -> Rotation:
        return self._slerp(np.clip(np.atleast_1d(np.asarray(t, float)), self.t[0], self.t[-1]))

    def pose(self, t) -> Pose:
        t = np.atleast_1d(np.asarray(t, float))
        h = 1e-3
        rel = self.rotation(t - h).inv() * self.rotation(t + h)
        return Pose(
            t,
            self.position(t),
            self._interp(self.velocities, t),
            self._interp(self.accelerations, t),
            self.rotation(t),
            rel.as_rotvec() / (2 * h),
        )

    def length(self) -> float:
        """Length of the flown path, m."""
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))


class OdometryModel:
    """The vehicle's odometry: the simulator's noise model, drawn causally (module docstring).

    Parameters
    ----------
    noise : SensorNoise
    rng : numpy Generator
    horizon : float
        Longest flight (s) the drift is drawn for (later times reuse its last value).
    """

    def __init__(self, noise: SensorNoise, rng: np.random.Generator, horizon: float):
        self.noise = noise
        self.rate = float(noise.odom_rate)
        n = int(np.ceil(horizon * self.rate)) + 2
        dt = 1.0 / self.rate
        drift = np.column_stack(
            [
                integrated_ou(rng, n, dt, noise.odom_drift_vel_h, noise.odom_drift_tau, 2),
                integrated_ou(rng, n, dt, noise.odom_drift_vel_v, noise.odom_drift_tau, 1),
            ]
        )
        yaw_drift = integrated_ou(rng, n, dt, noise.odom_yaw_drift_rate, noise.odom_drift_tau, 1)[:, 0]
        self.err_pos = drift + rng.standard_normal((n, 3)) * noise.odom_pos_white  # (n, 3) m ENU
        aerr = rng.standard_normal((n, 3)) * noise.odom_att_white
        self.err_att = np.column_stack([yaw_drift + aerr[:, 0], aerr[:, 1], aerr[:, 2]])  # ZYX, rad
        self._rng = rng
        self.T_motion: np.ndarray | None = None  # dead-reckoned T_dr_base (4, 4)

    def _k(self, t: float) -> int:
        return int(min(round(t * self.rate), len(self.err_pos) - 1))

    def absolute(self, t: float, T_enu_base_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Odometry pose T_enu_base (4, 4) at time ``t`` (s) and its covariance (6, 6)."""
        k = self._k(t)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("ZYX", self.err_att[k]).as_matrix() @ T_enu_base_true[:3, :3]
        T[:3, 3] = T_enu_base_true[:3, 3] + self.err_pos[k]
        nz = self.noise
        vh, vv = nz.odom_pos_var(np.array([t]))
        cov = np.diag(
            [
                vh[0],
                vh[0],
                vv[0],
                nz.odom_att_white**2,
                nz.odom_att_white**2,
                float(nz.odom_yaw_var(np.array([t]))[0]),
            ]
        )
        return T, cov

    def error_map_xy(self, t: float) -> np.ndarray:
        """The odometry position error (3,) m at ``t`` (ENU axes; the map's up to the convergence)."""
        return self.err_pos[self._k(t)]

    def start(self, T_enu_base_true: np.ndarray) -> None:
        """Start dead reckoning at the true pose T_enu_base (4, 4)."""
        self.T_motion = np.array(T_enu_base_true, float)

    def dead_reckon(self, dt: float, v_body: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
        """Integrate the noisy twist (body velocity m/s, angular rate rad/s) over ``dt`` s.

        Returns the dead-reckoned T_dr_base (4, 4); call :meth:`start` first.
        """
        nz = self.noise
        w = omega_body + self._rng.standard_normal(3) * nz.gyro_noise
        v = v_body + self._rng.standard_normal(3) * nz.odom_vel_noise
        R = self.T_motion[:3, :3]
        self.T_motion[:3, 3] = self.T_motion[:3, 3] + R @ v * dt
        self.T_motion[:3, :3] = R @ Rotation.from_rotvec(w * dt).as_matrix()
        return self.T_motion

    def motion_sigma(self, frame_dt: float, step_dt: float) -> tuple[float, float]:
        """1-sigma frame-to-frame motion error (m, rad) of the dead-reckoned pose."""
        n = max(frame_dt / step_dt, 1.0)
        return (
            float(self.noise.odom_vel_noise * step_dt * np.sqrt(n)),
            float(self.noise.gyro_noise * step_dt * np.sqrt(n)),
        )
