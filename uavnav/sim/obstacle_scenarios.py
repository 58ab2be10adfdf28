"""Obstacle scenarios for the closed loop (``uavnav fly --scenario NAME --seed N``).

Each scenario is a world the DEM does not fully describe — procedural terrain
(:func:`~uavnav.sim.terrain.fractal_terrain`, low relief) plus obstacles
(:mod:`uavnav.sim.world`) standing on or across a straight strategic route — and the
route itself. The seed draws the terrain, the route's heading and the obstacles' sizes and
offsets, so each scenario is a family of worlds. Obstacles are placed in the route's frame
(``u`` metres along the route from its start, ``v`` metres to its left):

=========  ==============================================================================
name       what the vehicle meets
=========  ==============================================================================
wall       a wall across the route (3 m thick, 56-80 m wide, far taller than the flight):
           it must be flown around
gap        two tall blocks with a 14-18 m gap between them near the route: through the
           gap or around both
pole       a thin pole (radius 0.4-0.7 m) on the route, rising above the flight level
hill       a ridge across the route and a building just behind its crest, hidden from the
           camera until the vehicle nears the crest
deadend    a U of walls open towards the start, the route ending inside it behind the
           closed side: climb over the back wall or detour around the U
=========  ==============================================================================

Frames: map x easting, y northing (UTM 10N near La Honda), z metres AMSL (orthometric);
the odometry origin is the route's start on the ground. Metres, seconds, radians.

To add them to a randomized suite, iterate ``for name in SCENARIOS: build(name, seed)``;
each returns a :class:`FlightWorld` (world, route, camera, rates, noise).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import ConfigError
from uavnav.geo import LocalFrame, crs_to_lonlat, crs_to_string, lonlat_to_crs
from uavnav.io.dem import Heightfield
from uavnav.io.route import Route
from uavnav.sim.camera import PinholeCamera, base_to_camera
from uavnav.sim.flight import SensorNoise
from uavnav.sim.terrain import fractal_terrain
from uavnav.sim.world import Box, Cylinder, World, _ground_range

CENTER = (-122.2740, 37.3190)  # WGS 84 lon, lat of the worlds' centre (the samples' area)
CRS = "EPSG:32610"
GEOID = -32.0  # m, geoid undulation N of the area (ellipsoidal = orthometric + N)


@dataclass
class FlightWorld:
    """What the closed loop flies in: the true world, the strategic route and the sensors.

    world : the truth (terrain + obstacles, map frame); route : the strategic route
    (``uavnav.io.route.Route``, waypoints in ``world.crs``, altitudes m AMSL); origin : the
    odometry's ENU origin; camera, T_base_cam (4x4 camera optical -> base_link); rate : camera
    Hz; noise : sensor noise figures; agl : preferred height above ground, m.
    """

    name: str
    world: World
    route: Route
    origin: LocalFrame
    camera: PinholeCamera
    T_base_cam: np.ndarray
    rate: float
    noise: SensorNoise
    agl: float
    description: str = ""
    seed: int | None = None
    scene_params: dict = field(default_factory=dict)


def origin_at(world: World, xy, geoid_offset: float = GEOID) -> LocalFrame:
    """The odometry origin on the ground at map ``xy`` (as ``uavnav simulate`` sets it)."""
    lon, lat = crs_to_lonlat(world.crs, xy[0], xy[1])
    g = float(world.terrain.height(xy[0], xy[1]))
    return LocalFrame(float(lon[0]), float(lat[0]), g + geoid_offset, crs_to_string(world.crs), geoid_offset)


class _Layout:
    """Terrain and route frame of one scenario world (``u`` along the route, ``v`` to its left)."""

    def __init__(
        self,
        rng: np.random.Generator,
        length: float,
        size: float = 900.0,
        cell: float = 5.0,
        relief: float = 12.0,
    ):
        n = int(round(size / cell))
        cx, cy = lonlat_to_crs(CRS, CENTER[0], CENTER[1])
        self.west = float(np.round((float(cx[0]) - size / 2) / cell) * cell)
        self.north = float(np.round((float(cy[0]) + size / 2) / cell) * cell)
        self.cell, self.n = cell, n
        self.z = fractal_terrain(n, n, cell, int(rng.integers(2**31)), relief=relief, base=80.0).astype(
            np.float64
        )
        self.heading = float(rng.uniform(-np.pi, np.pi))
        self.length = float(length)
        mid = np.array([self.west + size / 2, self.north - size / 2])
        self.e_u = np.array([np.cos(self.heading), np.sin(self.heading)])
        self.e_v = np.array([-self.e_u[1], self.e_u[0]])
        self.start = mid - 0.5 * length * self.e_u
        self.ridge_u: float | None = None  # u (m) of a ridge's crest (add_ridge)

    def xy(self, u, v) -> np.ndarray:
        return self.start + np.multiply.outer(u, self.e_u) + np.multiply.outer(v, self.e_v)

    def add_ridge(self, u0: float, height: float, sigma: float) -> None:
        """A ridge across the route: a Gaussian bump in ``u`` (m high, sigma m wide)."""
        self.ridge_u = float(u0)
        j = np.arange(self.n)
        x = self.west + (j[None, :] + 0.5) * self.cell
        y = self.north - (j[:, None] + 0.5) * self.cell
        u = (x - self.start[0]) * self.e_u[0] + (y - self.start[1]) * self.e_u[1]
        self.z += height * np.exp(-0.5 * ((u - u0) / sigma) ** 2)

    def terrain(self) -> Heightfield:
        return Heightfield(self.z.astype(np.float32), self.west, self.north, self.cell, self.cell, CRS)

    def box(
        self,
        hf: Heightfield,
        u,
        v,
        along: float,
        across: float,
        top_agl: float,
        kind="building",
        yaw_jitter: float = 0.0,
    ) -> Box:
        """A box centred at (u, v): ``along`` x ``across`` m, top ``top_agl`` above its highest ground."""
        c = self.xy(u, v)
        yaw = self.heading + yaw_jitter
        r = 0.5 * np.hypot(along, across)
        lo, hi = _ground_range(hf, c, r)
        return Box(float(c[0]), float(c[1]), along / 2, across / 2, yaw, lo - 1.0, hi + top_agl, kind)

    def cylinder(self, hf: Heightfield, u, v, radius: float, top_agl: float, kind="pole") -> Cylinder:
        c = self.xy(u, v)
        lo, hi = _ground_range(hf, c, radius)
        return Cylinder(float(c[0]), float(c[1]), radius, lo - 1.0, hi + top_agl, kind)

    def route(self, hf: Heightfield, agl: float) -> Route:
        """The straight strategic route start -> goal at ``agl`` above the highest ground under it."""
        pts = self.xy(np.array([0.0, self.length]), np.zeros(2))
        u = np.linspace(0, self.length, 200)
        line = self.xy(u, np.zeros_like(u))
        g = hf.height(line[:, 0], line[:, 1])
        alt = np.array([g[0], g[-1]]) + agl
        return Route(
            crs=CRS,
            xy=pts,
            alt_amsl=alt,
            path_xy=line,
            props={"agl_m": agl, "source": "uavnav.sim.obstacle_scenarios", "max_terrain_m": float(g.max())},
        )


AGL = 20.0  # m, the scenarios' flight height above ground


def _wall(rng, lay: _Layout, hf):
    u = lay.length * rng.uniform(0.45, 0.6)
    v = rng.uniform(-10.0, 10.0)
    across = rng.uniform(56.0, 80.0)
    return [
        lay.box(hf, u, v, 3.0, across, AGL + 40.0, yaw_jitter=rng.uniform(-0.3, 0.3))
    ], "a wall across the route, to be flown around"


def _gap(rng, lay: _Layout, hf):
    u = lay.length * rng.uniform(0.45, 0.6)
    gap = rng.uniform(14.0, 18.0)
    vc = rng.uniform(-4.0, 4.0)
    w1, w2 = rng.uniform(20.0, 28.0, size=2)
    depth = rng.uniform(6.0, 10.0)
    return [
        lay.box(hf, u, vc + gap / 2 + w1 / 2, depth, w1, AGL + 40.0),
        lay.box(hf, u, vc - gap / 2 - w2 / 2, depth, w2, AGL + 40.0),
    ], f"two blocks with a {gap:.0f} m gap between them"


def _pole(rng, lay: _Layout, hf):
    u = lay.length * rng.uniform(0.45, 0.6)
    r = rng.uniform(0.4, 0.7)
    return [
        lay.cylinder(hf, u, rng.uniform(-1.0, 1.0), r, AGL * rng.uniform(1.6, 2.2))
    ], f"a pole of radius {r:.1f} m on the route"


def _hill(rng, lay: _Layout, hf):
    # the ridge is made before the terrain is frozen (see build); here only the obstacle behind it
    u = lay.ridge_u + rng.uniform(18.0, 28.0)
    return [
        lay.box(hf, u, rng.uniform(-3.0, 3.0), rng.uniform(6.0, 10.0), rng.uniform(16.0, 24.0), AGL + 15.0)
    ], "a building just behind a hill crest"


def _deadend(rng, lay: _Layout, hf):
    u = lay.length * rng.uniform(0.6, 0.7)
    half = rng.uniform(16.0, 20.0)
    depth = rng.uniform(30.0, 40.0)
    top = AGL + rng.uniform(8.0, 12.0)
    vc = rng.uniform(-3.0, 3.0)
    return [
        lay.box(hf, u, vc, 3.0, 2 * half + 3.0, top),
        lay.box(hf, u - depth / 2, vc + half, depth, 3.0, top),
        lay.box(hf, u - depth / 2, vc - half, depth, 3.0, top),
    ], f"a U of walls {top - AGL:.0f} m above the flight level, open towards the start"


_BUILDERS: dict[str, Callable] = {
    "wall": _wall,
    "gap": _gap,
    "pole": _pole,
    "hill": _hill,
    "deadend": _deadend,
}
SCENARIOS = tuple(_BUILDERS)
ROUTE_LENGTH = 260.0  # m


def build(
    name: str,
    seed: int,
    *,
    rate: float = 20.0,
    width: int = 320,
    height: int = 240,
    hfov: float = 70.0,
    pitch: float = 20.0,
    noise: SensorNoise | None = None,
    length: float = ROUTE_LENGTH,
) -> FlightWorld:
    """The scenario ``name`` (one of :data:`SCENARIOS`) drawn with ``seed``.

    Camera: ``width`` x ``height`` px, ``hfov`` degrees, ``pitch`` degrees below the body's
    forward axis, ``rate`` Hz; ``length``: of the route, m (>= 120). Raises
    ConfigError("scenario") for an unknown name.
    """
    if length < 120.0:
        raise ConfigError("length", f"must be >= 120 m, got {length:g}")
    if name not in _BUILDERS:
        raise ConfigError("scenario", f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    rng = np.random.default_rng([int(seed), SCENARIOS.index(name), 17])
    lay = _Layout(rng, length)
    if name == "hill":
        lay.add_ridge(lay.length * rng.uniform(0.4, 0.5), rng.uniform(22.0, 30.0), rng.uniform(18.0, 25.0))
    hf = lay.terrain()
    obstacles, what = _BUILDERS[name](rng, lay, hf)
    world = World(hf, obstacles)
    route = lay.route(hf, AGL)
    return FlightWorld(
        name=name,
        world=world,
        route=route,
        origin=origin_at(world, route.xy[0]),
        camera=PinholeCamera.from_hfov(width, height, hfov),
        T_base_cam=base_to_camera(pitch),
        rate=float(rate),
        noise=noise or SensorNoise(),
        agl=AGL,
        description=what,
        seed=int(seed),
    )
