"""The simulated world: terrain heightfield plus obstacles the DEM does not contain.

Obstacles (map frame: x, y metres in the DEM's CRS, z metres AMSL):

* :class:`Box` — a building: footprint rectangle of half sizes ``hx, hy`` rotated by
  ``yaw`` (radians, counter-clockwise from east) about the vertical through
  ``(cx, cy)``, solid between ``z_base`` and ``z_top``.
* :class:`Cylinder` — a tree trunk/crown, a pole or a tower: vertical circular
  cylinder of radius ``r`` between ``z_base`` and ``z_top``.
* :class:`Sphere` — the crown of a tree-like obstacle (on a thin trunk cylinder):
  a ball of radius ``r`` centred at ``(cx, cy, cz)``.

``z_base`` is set a little below the lowest terrain under the footprint, so no
obstacle floats; the obstacle's height above ground is ``z_top`` minus the terrain.

:meth:`World.occupancy` gives the true occupancy of any :class:`~uavnav.grid.GridSpec`:
the fraction of each cell's volume under the terrain and inside obstacles.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from uavnav.grid import GridSpec
from uavnav.io.dem import Heightfield

MATERIALS = {"building": 0, "tree": 1, "pole": 2, "trunk": 1, "crown": 1}

# Surface kinds of a ray's hit (the renderer's ``kind`` image).
SKY = 0
TERRAIN = 1
BOX = 2
CYLINDER = 3
SPHERE = 4


@dataclass(frozen=True)
class Box:
    """Yawed box (building); see module docstring. Lengths in metres, yaw in radians."""

    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float
    z_base: float
    z_top: float
    kind: str = "building"

    def contains_xy(self, x, y) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = np.asarray(x) - self.cx, np.asarray(y) - self.cy
        u, v = c * dx + s * dy, -s * dx + c * dy
        return (np.abs(u) <= self.hx) & (np.abs(v) <= self.hy)

    def footprint_radius(self) -> float:
        return float(np.hypot(self.hx, self.hy))


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder (tree, pole, tower); see module docstring. Metres."""

    cx: float
    cy: float
    r: float
    z_base: float
    z_top: float
    kind: str = "tree"

    def contains_xy(self, x, y) -> np.ndarray:
        return (np.asarray(x) - self.cx) ** 2 + (np.asarray(y) - self.cy) ** 2 <= self.r**2

    def footprint_radius(self) -> float:
        return float(self.r)


@dataclass(frozen=True)
class Sphere:
    """Ball (a tree's crown); see module docstring. Metres."""

    cx: float
    cy: float
    cz: float
    r: float
    kind: str = "crown"

    @property
    def z_base(self) -> float:
        return self.cz - self.r

    @property
    def z_top(self) -> float:
        return self.cz + self.r

    def contains_xy(self, x, y) -> np.ndarray:
        return (np.asarray(x) - self.cx) ** 2 + (np.asarray(y) - self.cy) ** 2 <= self.r**2

    def disc_radius2(self, z) -> np.ndarray:
        """Squared radius (m^2) of the horizontal section at height ``z`` (<= 0: none)."""
        return self.r**2 - (np.asarray(z, float) - self.cz) ** 2

    def footprint_radius(self) -> float:
        return float(self.r)


Obstacle = Box | Cylinder | Sphere


@dataclass
class World:
    """Terrain plus obstacles, all in the map frame of ``terrain.crs``."""

    terrain: Heightfield
    obstacles: list = field(default_factory=list)

    @property
    def crs(self) -> str:
        return self.terrain.crs

    def boxes(self) -> list[Box]:
        return [o for o in self.obstacles if isinstance(o, Box)]

    def cylinders(self) -> list[Cylinder]:
        return [o for o in self.obstacles if isinstance(o, Cylinder)]

    def spheres(self) -> list[Sphere]:
        return [o for o in self.obstacles if isinstance(o, Sphere)]

    def sphere_array(self) -> np.ndarray:
        """(ns, 5) float64: cx, cy, cz, r, material."""
        rows = [[c.cx, c.cy, c.cz, c.r, MATERIALS[c.kind]] for c in self.spheres()]
        return np.array(rows, dtype=np.float64).reshape(-1, 5)

    def box_array(self) -> np.ndarray:
        """(nb, 9) float64: cx, cy, hx, hy, cos yaw, sin yaw, z_base, z_top, material."""
        rows = [[b.cx, b.cy, b.hx, b.hy, np.cos(b.yaw), np.sin(b.yaw), b.z_base, b.z_top,
                 MATERIALS[b.kind]] for b in self.boxes()]
        return np.array(rows, dtype=np.float64).reshape(-1, 9)

    def cylinder_array(self) -> np.ndarray:
        """(nc, 6) float64: cx, cy, r, z_base, z_top, material."""
        rows = [[c.cx, c.cy, c.r, c.z_base, c.z_top, MATERIALS[c.kind]] for c in self.cylinders()]
        return np.array(rows, dtype=np.float64).reshape(-1, 6)

    def obstacle_records(self) -> np.ndarray:
        """Obstacles as a structured array (for the truth file)."""
        dt = np.dtype([("type", "U8"), ("kind", "U10"), ("cx", "f8"), ("cy", "f8"), ("hx", "f8"),
                       ("hy", "f8"), ("yaw", "f8"), ("r", "f8"), ("z_base", "f8"), ("z_top", "f8")])
        rec = np.zeros(len(self.obstacles), dtype=dt)
        for i, o in enumerate(self.obstacles):
            d = asdict(o)
            if isinstance(o, Sphere):  # centre height kept as the z range
                d = {"kind": o.kind, "cx": o.cx, "cy": o.cy, "r": o.r, "z_base": o.z_base, "z_top": o.z_top}
            rec[i]["type"] = {Box: "box", Cylinder: "cylinder", Sphere: "sphere"}[type(o)]
            for k, v in d.items():
                rec[i][k] = v
        return rec

    @staticmethod
    def obstacles_from_records(rec: np.ndarray) -> list:
        out = []
        for r in rec:
            if str(r["type"]) == "sphere":
                out.append(Sphere(float(r["cx"]), float(r["cy"]), 0.5 * float(r["z_base"] + r["z_top"]),
                                  float(r["r"]), str(r["kind"])))
            elif str(r["type"]) == "box":
                out.append(Box(float(r["cx"]), float(r["cy"]), float(r["hx"]), float(r["hy"]),
                               float(r["yaw"]), float(r["z_base"]), float(r["z_top"]), str(r["kind"])))
            else:
                out.append(Cylinder(float(r["cx"]), float(r["cy"]), float(r["r"]), float(r["z_base"]),
                                    float(r["z_top"]), str(r["kind"])))
        return out

    def occupancy(self, spec: GridSpec, supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """True occupancy of the cells of ``spec``.

        Each cell's footprint is sampled on a ``supersample x supersample`` lattice;
        in z the overlap with the column below the terrain / inside an obstacle is
        exact. Overlapping obstacles are combined by the maximum per sample.

        Returns
        -------
        terrain_frac, obstacle_frac : ndarray, shape (nz, ny, nx), float32 in [0, 1]
            Fraction of each cell's volume below the terrain surface, and inside
            obstacles (the part of an obstacle buried in the ground counts in both).
        """
        s = int(supersample)
        if s < 1:
            raise ValueError("supersample must be >= 1")
        off = (np.arange(s) + 0.5) / s  # sub-sample offsets within a cell, [0, 1)
        xs = spec.west + (np.arange(spec.nx)[:, None] + off[None, :]).ravel() * spec.cell  # (nx*s,)
        ys = spec.north - (np.arange(spec.ny)[:, None] + off[None, :]).ravel() * spec.cell  # (ny*s,)
        zlo = spec.z_bottom + np.arange(spec.nz) * spec.cell  # lower faces, (nz,)

        # Terrain: exact fraction in z of each sub-column, averaged over the s x s samples.
        h = self.terrain.height(xs[None, :], ys[:, None])  # (ny*s, nx*s)
        terr = np.empty(spec.shape, np.float32)
        for k in range(spec.nz):
            f = np.clip((h - zlo[k]) / spec.cell, 0.0, 1.0)
            terr[k] = f.reshape(spec.ny, s, spec.nx, s).mean(axis=(1, 3))

        obst = np.zeros(spec.shape, np.float32)
        for o in self.obstacles:
            rad = o.footprint_radius()
            j0 = max(int(np.floor((o.cx - rad - spec.west) / spec.cell)), 0)
            j1 = min(int(np.floor((o.cx + rad - spec.west) / spec.cell)) + 1, spec.nx)
            i0 = max(int(np.floor((spec.north - (o.cy + rad)) / spec.cell)), 0)
            i1 = min(int(np.floor((spec.north - (o.cy - rad)) / spec.cell)) + 1, spec.ny)
            k0 = max(int(np.floor((o.z_base - spec.z_bottom) / spec.cell)), 0)
            k1 = min(int(np.floor((o.z_top - spec.z_bottom) / spec.cell)) + 1, spec.nz)
            if j0 >= j1 or i0 >= i1 or k0 >= k1:
                continue
            sx, sy = xs[j0 * s:j1 * s], ys[i0 * s:i1 * s]
            if isinstance(o, Sphere):  # not a prism: s sub-layers per cell in z
                d2 = (sx[None, :] - o.cx) ** 2 + (sy[:, None] - o.cy) ** 2
                for k in range(k0, k1):
                    zs = zlo[k] + off * spec.cell
                    inside = (d2[None] <= o.disc_radius2(zs)[:, None, None]).mean(axis=0)
                    frac = inside.reshape(i1 - i0, s, j1 - j0, s).mean(axis=(1, 3)).astype(np.float32)
                    blk = obst[k, i0:i1, j0:j1]
                    np.maximum(blk, frac, out=blk)
                continue
            inside = o.contains_xy(sx[None, :], sy[:, None]).astype(np.float32)  # (ni*s, nj*s)
            for k in range(k0, k1):
                zf = (min(o.z_top, zlo[k] + spec.cell) - max(o.z_base, zlo[k])) / spec.cell
                if zf <= 0:
                    continue
                frac = (inside * zf).reshape(i1 - i0, s, j1 - j0, s).mean(axis=(1, 3))
                blk = obst[k, i0:i1, j0:j1]
                np.maximum(blk, frac, out=blk)
        return terr, obst


def _ground_range(hf: Heightfield, ob_xy, rad: float) -> tuple[float, float]:
    """Min and max terrain height over a disc of radius ``rad`` around ``ob_xy``."""
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    rr = np.array([0.0, 0.5, 1.0]) * rad
    x = ob_xy[0] + (rr[:, None] * np.cos(a)[None, :]).ravel()
    y = ob_xy[1] + (rr[:, None] * np.sin(a)[None, :]).ravel()
    h = hf.height(x, y)
    return float(h.min()), float(h.max())


def place_obstacles(hf: Heightfield, path_xy: np.ndarray, rng: np.random.Generator,
                    n_buildings: int = 6, n_trees: int = 40, n_poles: int = 6,
                    n_crowns: int = 0, pole_radius: tuple[float, float] = (0.3, 1.2),
                    corridor: float = 60.0, on_line_fraction: float = 0.35,
                    keep_clear: float = 30.0, agl: float | None = None,
                    flight_z=None, vertical_clearance: float = 5.0,
                    lateral_clearance: float = 6.0) -> list:
    """Scatter buildings, trees and poles along and near a polyline.

    Parameters
    ----------
    hf : Heightfield
        Terrain (obstacles are seated on it).
    path_xy : ndarray (M, 2)
        The flight line in map metres (dense polyline).
    rng : numpy Generator
        Random source (deterministic placement for a seeded generator).
    n_buildings, n_trees, n_poles, n_crowns : int
        How many of each (a crown: a ball of radius 1.5-5 m on a trunk of radius
        0.15-0.4 m, 2-6 m tall).
    pole_radius : (float, float)
        Range of the pole radii, m.
    corridor : float
        Half width (m) of the band around the line where obstacles are placed.
    on_line_fraction : float
        Fraction placed within a few metres of the line (the vehicle would hit them).
    keep_clear : float
        No obstacle within this distance (m) of the first point (take-off area).
    agl : float or None
        Flight height above ground; if given, some towers are taller than it.
    flight_z : callable or None
        ``flight_z(x, y)`` -> flight altitude (m AMSL) of the nearest track point. If
        given, an obstacle whose footprint comes within ``lateral_clearance`` m of the
        track is capped ``vertical_clearance`` m below the flight (the simulated vehicle
        flies the line blindly, so it must pass over what is on it; what the planner
        should avoid stands beside it or rises above the flight level just off it).
    """
    seg = np.diff(path_xy, axis=0)
    seglen = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    total = cum[-1]

    def point_at(s):
        k = int(np.clip(np.searchsorted(cum, s) - 1, 0, len(seg) - 1))
        f = (s - cum[k]) / max(seglen[k], 1e-9)
        p = path_xy[k] + f * seg[k]
        t = seg[k] / max(seglen[k], 1e-9)
        return p, t

    obstacles: list = []
    taken: list[tuple[float, float, float]] = []

    def free(p, rad):
        return all(np.hypot(p[0] - qx, p[1] - qy) > rad + qr + 2.0 for qx, qy, qr in taken)

    def spot(rad, on_line):
        for _ in range(60):
            s = rng.uniform(min(keep_clear, 0.3 * total), total * 0.97)
            p, t = point_at(s)
            nrm = np.array([-t[1], t[0]])
            if on_line:
                off = rng.uniform(-6.0, 6.0)
            else:
                off = rng.choice([-1, 1]) * rng.uniform(rad + 8.0, corridor)
            q = p + off * nrm
            if hf.contains(q[0], q[1]) and free(q, rad):
                return q, t
        return None, None

    kinds = (["building"] * n_buildings + ["pole"] * n_poles + ["tree"] * n_trees
             + ["crown"] * n_crowns)
    for kind in kinds:
        on_line = rng.uniform() < on_line_fraction
        if kind == "building":
            hx, hy = rng.uniform(5.0, 12.0), rng.uniform(4.0, 9.0)
            rad = float(np.hypot(hx, hy))
        elif kind == "tree":
            rad = rng.uniform(1.5, 4.0)
        elif kind == "crown":
            rad = rng.uniform(1.5, 5.0)
        else:
            rad = rng.uniform(*pole_radius)
        q, t = spot(rad, on_line)
        if q is None:
            continue
        lo, hi = _ground_range(hf, q, rad)
        cap = np.inf
        if flight_z is not None:
            d = np.hypot(path_xy[:, 0] - q[0], path_xy[:, 1] - q[1]).min() - rad
            if d < lateral_clearance:
                cap = flight_z(q[0], q[1]) - vertical_clearance - hi
                if cap < 3.0:
                    continue
        if kind == "building":
            yaw = float(np.arctan2(t[1], t[0]) + rng.uniform(-0.4, 0.4))
            height = min(rng.uniform(6.0, 25.0), cap)
            obstacles.append(Box(float(q[0]), float(q[1]), float(hx), float(hy), yaw,
                                 lo - 1.0, hi + height, "building"))
        elif kind == "tree":
            height = min(rng.uniform(8.0, 30.0), cap)
            obstacles.append(Cylinder(float(q[0]), float(q[1]), float(rad), lo - 1.0, hi + height, "tree"))
        elif kind == "crown":
            trunk = rng.uniform(2.0, 6.0)
            if trunk + 2 * rad > cap:  # a smaller tree under the flight
                rad = (cap - trunk) / 2
                if rad < 1.0:
                    continue
            obstacles.append(Cylinder(float(q[0]), float(q[1]), float(rng.uniform(0.15, 0.4)), lo - 1.0,
                                      hi + trunk + 0.5 * rad, "trunk"))
            obstacles.append(Sphere(float(q[0]), float(q[1]), hi + trunk + rad, float(rad), "crown"))
        else:
            height = rng.uniform(15.0, 45.0) if agl is None else rng.uniform(0.7, 1.6) * agl
            height = min(height, cap)
            obstacles.append(Cylinder(float(q[0]), float(q[1]), float(rad), lo - 1.0, hi + height, "pole"))
        taken.append((float(q[0]), float(q[1]), rad))
    return obstacles
