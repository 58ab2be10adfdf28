"""Settings of the closed loop (``uavnav fly``): map, planner, vehicle and clock."""

from __future__ import annotations

import math
from dataclasses import dataclass

from uavnav.errors import ConfigError


@dataclass(frozen=True)
class FlyConfig:
    """Settings of :func:`uavnav.loop.fly.fly` (metres, seconds, radians unless named).

    Attributes
    ----------
    cell : float
        Risk-map cell size, m.
    corridor : float
        The map covers the route widened by this many metres on each side.
    z_margin : float
        The map's altitude axis reaches this far above the highest route altitude, m.
    risk_threshold : float
        Cells above it are never entered (the tactical planner's threshold).
    margin_cells : int
        Safety margin: the planner sees R maximised over ``2 m + 1`` cells (0 = none).
    unknown_risk : float
        R the planner assumes in cells no depth map has observed yet (at least their prior).
    k_r : float
        Weight of the risk term per metre flown at R = 1 (the tactical objective's k_r).
    replan_every : float
        Replan at least this often, s (and whenever a cell of the path ahead crosses the
        threshold).
    cruise_speed, max_speed, max_climb, max_accel : float
        Vehicle limits, m/s and m/s^2.
    max_turn_rate : float
        Vehicle heading rate limit, rad/s.
    min_turn_radius : float
        Radius of the trajectory's fillets, m.
    rate : float or None
        Camera frame rate, Hz (None: the world's).
    realtime : bool
        Enforce the camera period: a frame arriving while the on-board work (depth, map,
        replanning) of the previous one is still running is skipped, as on a vehicle.
    max_time : float or None
        Give up after this many seconds of flight (None: 3 x the route at cruise speed + 30 s).
    seed : int
        Seed of the sensor noise (image, odometry, GPS, IMU).
    depth_min : float
        Nearest depth searched, m.
    """

    cell: float = 2.0
    corridor: float = 60.0
    z_margin: float = 20.0
    risk_threshold: float = 0.7
    margin_cells: int = 2
    unknown_risk: float = 0.5
    k_r: float = 5.0
    replan_every: float = 1.0
    cruise_speed: float = 6.0
    max_speed: float = 10.0
    max_climb: float = 3.0
    max_accel: float = 3.0
    max_turn_rate: float = math.radians(60.0)
    min_turn_radius: float = 4.0
    rate: float | None = None
    realtime: bool = False
    max_time: float | None = None
    seed: int = 0
    depth_min: float = 2.0

    def __post_init__(self):
        positive = (
            "cell",
            "replan_every",
            "cruise_speed",
            "max_speed",
            "max_climb",
            "max_accel",
            "max_turn_rate",
            "min_turn_radius",
            "depth_min",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(name, f"must be > 0, got {v}")
        for name in ("corridor", "z_margin"):
            if not getattr(self, name) >= 0:
                raise ConfigError(name, f"must be >= 0 m, got {getattr(self, name)}")
        if not 0 < self.risk_threshold <= 1:
            raise ConfigError("risk_threshold", f"must be in (0, 1], got {self.risk_threshold}")
        if not 0 <= self.unknown_risk < 1:
            raise ConfigError("unknown_risk", f"must be in [0, 1), got {self.unknown_risk}")
        if not (math.isfinite(self.k_r) and self.k_r >= 0):
            raise ConfigError("k_r", f"must be >= 0, got {self.k_r}")
        if self.margin_cells < 0:
            raise ConfigError("margin_cells", f"must be >= 0, got {self.margin_cells}")
        if self.rate is not None and not (0 < self.rate <= 100):
            raise ConfigError("rate", f"must be in (0, 100] Hz, got {self.rate}")
        if self.max_time is not None and not self.max_time > 0:
            raise ConfigError("max_time", f"must be > 0 s, got {self.max_time}")
        if self.cruise_speed > self.max_speed:
            raise ConfigError("cruise_speed", f"must not exceed max_speed ({self.max_speed:g} m/s)")
