"""The scenario suite: a fixed, seeded set of worlds x flights that vary what real flights vary.

Each :class:`Scenario` is a :class:`~uavnav.sim.scenario.SimulationConfig` drawn once from
``default_rng([SUITE_SEED, index])`` (so the suite is the same on every machine and in every
version that keeps these lines), with the categorical choices stratified over the suite so
every kind occurs at least twice:

* **place**: twelve sites over the globe (both hemispheres, 45 S to 69 N), the DEM in the
  UTM zone of the site; the geoid undulation N is EGM96 at the site
  (:func:`uavnav.geoid.geoid_undulation`) plus a local deviation uniform in +-1 m (EGM96's
  own error), so GNSS heights are ellipsoidal and a world anywhere is consistent;
* **terrain**: relief 40-420 m, texture grass / rock / snow-like (low texture) / urban;
* **camera**: pitch 0-35 deg down, resolution 320x240 ... 1280x720, frame rate 10-30 Hz,
  plumb_bob distortion (k1 in [-0.2, 0.1], k2 in [-0.05, 0.05], p1, p2 in +-1e-3; k3 0)
  on two thirds of the worlds, raw mono8 or JPEG quality 50-95;
* **light**: exposure 0.7-1.3 (saturating), sun elevation 15-75 deg at any azimuth,
  cast shadows on or off, ambient 0.2-0.5;
* **flight**: height above ground 15-80 m, speed 3-15 m/s;
* **obstacles**: buildings (boxes), trees (cylinders), thin poles (radius 0.15-0.5 m,
  i.e. >= 0.3 m across) and tree-like crowns (a ball on a trunk), in a mix per world;
* **sensors**: IMU with or without an orientation (REP 145), odometry in the ENU tangent
  frame at the geodetic origin (REP 105; always, :mod:`uavnav.sim.flight`).

The number of frames is set per world so that each renders about :data:`PIXEL_BUDGET`
pixels (a suite run stays within its time budget whatever the resolution); obstacles are
placed along the flown line and as far beyond it as the camera sees at the end (a flight of
a few seconds at 30 Hz still has obstacles in view).
The suite is split in two halves: constants are fitted on :data:`FIT` and reported on
:data:`CHECK` (each half holds every texture).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavnav.errors import ConfigError
from uavnav.geoid import geoid_undulation
from uavnav.sim.scenario import SimulationConfig

SUITE_SEED = 20240514
PIXEL_BUDGET = 24e6  # rendered pixels per world (frames = budget / (W H), 40 ... 240)

# (name, lon, lat) of the sites: hills, mountains, plains and towns on five continents
SITES = (
    ("lahonda", -122.274, 37.319), ("alps", 8.05, 46.55), ("patagonia", -71.2, -45.1),
    ("honshu", 138.45, 36.05), ("rift", 36.75, -1.35), ("iceland", -19.0, 64.45),
    ("tasmania", 146.55, -42.05), ("rockies", -105.55, 39.55), ("punjab", 75.8, 30.9),
    ("highlands", -4.55, 57.05), ("atacama", -68.45, -23.05), ("lapland", 25.7, 68.9),
)
TEXTURE_CYCLE = ("grass", "rock", "snow", "urban")
RESOLUTIONS = ((320, 240), (640, 480), (1280, 720), (800, 600), (320, 240), (960, 540))


@dataclass(frozen=True)
class Scenario:
    """One world x flight of the suite.

    name : str (``NN-site-texture``); half : ``"fit"`` or ``"check"``; config : the
    simulator's configuration (procedural terrain, start -> goal line, frames);
    geoid_egm96 : EGM96 N at the site, m (``config.geoid_offset`` adds the local deviation).
    """

    name: str
    half: str
    config: SimulationConfig
    geoid_egm96: float

    def describe(self) -> str:
        c = self.config
        k1 = c.dist[0]
        img = "raw" if c.compressed == "none" else f"jpeg q{c.jpeg_quality}"
        obs = ", ".join(f"{k} {getattr(c, k):g}" for k in ("buildings", "trees", "poles", "crowns")
                        if getattr(c, k) > 0)
        return (f"{self.name:18s} {self.half:5s} {c.width}x{c.height} {c.rate:g} Hz pitch {c.pitch:.0f} "
                f"agl {c.agl:.0f} m {c.speed:.1f} m/s k1 {k1:+.3f} {img}; {c.texture}, relief "
                f"{c.relief:.0f} m, sun {c.sun_elevation:.0f} deg, exposure {c.exposure:.2f}, "
                f"shadows {'on' if c.shadows else 'off'}; imu orientation "
                f"{'yes' if c.imu_orientation else 'no'}; N {c.geoid_offset:+.2f} m; {obs} per 100 m; "
                f"{c.max_frames} frames")


def utm_crs(lon: float, lat: float) -> str:
    """The WGS 84 UTM zone of a point, as ``EPSG:326zz`` (north) or ``EPSG:327zz`` (south)."""
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def _scenario(index: int) -> Scenario:
    rng = np.random.default_rng([SUITE_SEED, index])
    site, lon, lat = SITES[index % len(SITES)]
    # stratified so that each half (even / odd index) holds every texture, resolution and mix
    texture = TEXTURE_CYCLE[(index // 2 + index) % len(TEXTURE_CYCLE)]
    width, height = RESOLUTIONS[(index // 2) % len(RESOLUTIONS)]
    rate = float(np.round(rng.uniform(10.0, 30.0)))
    speed = float(np.round(rng.uniform(3.0, 15.0), 1))
    agl = float(np.round(rng.uniform(15.0, 80.0)))
    pitch = float(np.round(rng.uniform(0.0, 35.0)))
    distorted = index % 3 != 2
    dist = (float(rng.uniform(-0.2, 0.1)), float(rng.uniform(-0.05, 0.05)),
            float(rng.uniform(-1e-3, 1e-3)), float(rng.uniform(-1e-3, 1e-3)), 0.0)
    if not distorted:
        dist = (0.0,) * 5
    jpeg = index % 4 in (1, 2)
    quality = int(rng.integers(50, 96))
    n_egm = float(geoid_undulation(lon, lat))
    n_local = float(np.round(n_egm + rng.uniform(-1.0, 1.0), 2))
    mix = (index // 3) % 4  # obstacle mix: each kind present in most worlds, emphasis rotating
    frames = int(np.clip(PIXEL_BUDGET / (width * height), 40, 240))
    # the line outlasts the frames by what the camera sees ahead (obstacles are placed there
    # too) plus a margin (plan-global may detour)
    ahead = float(np.clip(agl / math.tan(math.radians(max(pitch, 1.0) + 20.0)), 40.0, 120.0))
    length = speed * frames / rate + ahead + 40.0
    az = rng.uniform(0, 2 * math.pi)
    # start and goal about the site, in degrees (flat-earth offsets are ample at 100s of metres)
    m_per_deg = 111_320.0
    dlon = 0.5 * length * math.sin(az) / (m_per_deg * math.cos(math.radians(lat)))
    dlat = 0.5 * length * math.cos(az) / m_per_deg
    config = SimulationConfig(
        name="flight", seed=int(rng.integers(1, 2**31)), center=(lon, lat),
        start=(lon - dlon, lat - dlat), goal=(lon + dlon, lat + dlat), crs=utm_crs(lon, lat),
        size=2000.0, cell=5.0, relief=float(np.round(rng.uniform(40.0, 420.0))), geoid_offset=n_local,
        agl=agl, speed=speed, rate=rate, width=width, height=height,
        hfov=float(np.round(rng.uniform(55, 80))),
        pitch=pitch, dist=dist, max_frames=frames,
        buildings=(4.0, 1.0, 2.0, 0.5)[mix], trees=(4.0, 10.0, 2.0, 4.0)[mix],
        poles=(1.0, 1.0, 4.0, 1.0)[mix], crowns=(2.0, 4.0, 2.0, 8.0)[mix], pole_radius=(0.15, 0.5),
        obstacles_ahead=ahead, corridor=40.0,
        compressed="jpeg" if jpeg else "none", jpeg_quality=quality, texture=texture,
        exposure=float(np.round(rng.uniform(0.7, 1.3), 2)), ambient=float(np.round(rng.uniform(0.2, 0.5), 2)),
        sun_elevation=float(np.round(rng.uniform(15.0, 75.0))),
        sun_azimuth=float(np.round(rng.uniform(0, 360))),
        shadows=index % 5 != 3, imu_orientation=index % 3 != 1,
    )
    half = "fit" if index % 2 == 0 else "check"
    return Scenario(f"{index + 1:02d}-{site}-{texture}", half, config, n_egm)


#: the suite, in order
SUITE: tuple[Scenario, ...] = tuple(_scenario(i) for i in range(len(SITES)))
FIT = tuple(s.name for s in SUITE if s.half == "fit")
CHECK = tuple(s.name for s in SUITE if s.half == "check")


def scenario(name: str) -> Scenario:
    """The suite's scenario ``name`` (its full name or its number, e.g. ``"03"`` or ``"3"``).

    Raises
    ------
    ConfigError
        ``scenario``: no such scenario (the message lists them).
    """
    for s in SUITE:
        if name == s.name or (name.isdigit() and int(name) == int(s.name[:2])):
            return s
    raise ConfigError("scenario", f"no scenario {name!r}; the suite: {', '.join(s.name for s in SUITE)} "
                      "(uavnav simulate --list-scenarios)")
