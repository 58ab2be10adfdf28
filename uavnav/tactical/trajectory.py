"""Trajectory planner: from the tactical planner's cells to a smooth, timed, flyable path.

Out of the paper's scope (its §2 leaves it to a lower layer), expected by users. Three steps:

1. :func:`shortcut` — greedy line-of-sight shortcutting of the discrete path (cell centres,
   map frame x, y, z metres). A straight segment replaces a stretch of the path only if every
   cell it crosses (exact traversal, :func:`traverse`) is (a) at or below the risk
   threshold and (b) at least as far from the cells above the threshold as the stretch was
   (Euclidean distance transform, so the margin a slip-aware policy kept is not shaved off),
   and (c) the segment does not cost more than the stretch under the planner's own cost
   fields, both measured by the same line integral ``int (node(p) / cell + rate(p)) ds``
   (node: cost per cell entered, rate: cost per metre; see :mod:`uavnav.tactical`). So the
   planner's trade-offs (altitude preference, risk) survive the shortcut.
2. :func:`fillet` — every corner of the polyline is rounded by a circular arc of radius
   ``min_turn_radius`` (curvature exactly ``1 / min_turn_radius``, in the plane of the two
   segments), tangent to both segments. Where an arc does not fit (segments too short, or the
   arc would enter a cell above the threshold) the corner is kept and the vehicle stops and
   turns there (a multirotor can; reported in ``Trajectory.stops``).
3. :func:`time_parametrize` — a speed profile along the arc length: cruise speed, limited on
   arcs by the lateral acceleration (``v^2 / R <= max_accel``), zero at the ends and at stop
   corners, accelerations bounded by ``max_accel``; sampled every ``dt`` seconds.

Frames and units: map frame (x easting, y northing in the planning CRS, z metres AMSL);
metres, seconds, m/s.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt

from uavnav.errors import ConfigError
from uavnav.grid import GridSpec


@dataclass
class SafetyMap:
    """What the trajectory checks: risk, threshold, clearance and height above ground per cell."""

    risk: np.ndarray  # (nz, ny, nx)
    spec: GridSpec
    threshold: float
    ground: np.ndarray  # (ny, nx) m AMSL (NaN allowed)
    node: np.ndarray | None = None  # (nz, ny, nx) planner's cost per cell entered (None: 0)
    rate: np.ndarray | None = None  # (nz, ny, nx) planner's cost per metre (None: 1)
    clearance: np.ndarray = field(init=False)  # (nz, ny, nx) m, centre to nearest blocked centre

    def __post_init__(self):
        blocked = ~(np.asarray(self.risk) <= self.threshold)
        if blocked.any():
            self.clearance = distance_transform_edt(~blocked) * self.spec.cell
        else:
            self.clearance = np.full(self.risk.shape, np.inf)

    def with_costs(self, node: np.ndarray | None, rate: np.ndarray | None) -> SafetyMap:
        """The same map (sharing its clearance field) with other planner cost fields."""
        out = copy.copy(self)
        out.node, out.rate = node, rate
        return out

    def cells_of(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) map points -> (n, 3) cell indices and (n,) inside-the-grid mask."""
        kij = self.spec.world_to_index(xyz)
        return kij, self.spec.contains_index(kij)

    def hag(self, xyz: np.ndarray, kij: np.ndarray) -> np.ndarray:
        g = self.ground[kij[:, 1], kij[:, 2]]
        return np.where(np.isfinite(g), xyz[:, 2] - g, np.nan)

    def line_cost(self, pts: np.ndarray) -> float:
        """``int (node / cell + rate) ds`` along the polyline ``pts`` (n, 3), exact per cell."""
        pts = np.asarray(pts, float)
        pairs = zip(pts[:-1], pts[1:], strict=True)
        return float(sum(self.cells_cost(*traverse(self.spec, a, b)) for a, b in pairs))

    def cells_cost(self, kij: np.ndarray, length: np.ndarray) -> float:
        """``sum (node / cell + rate) * length`` over the cells (m, 3) of a traversal (m,) m."""
        if not len(length):
            return 0.0
        idx = tuple(np.clip(kij, 0, np.array(self.spec.shape) - 1).T)
        node = 0.0 if self.node is None else self.node[idx] / self.spec.cell
        rate = 1.0 if self.rate is None else self.rate[idx]
        return float(np.sum((node + rate) * length))


def traverse(spec: GridSpec, p0, p1) -> tuple[np.ndarray, np.ndarray]:
    """Cells crossed by the segment p0 -> p1 (map frame, m) and the length (m) inside each.

    Exact: the segment is cut where it crosses cell faces; cells touched only at an edge or
    corner (zero length) are not listed. Returns ((m, 3) int (k, i, j), (m,) metres).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))

    def q(p):  # continuous index (k, i, j); cell centres at integers
        return np.array([(p[2] - spec.z_bottom) / spec.cell - 0.5, (spec.north - p[1]) / spec.cell - 0.5,
                         (p[0] - spec.west) / spec.cell - 0.5])

    q0, q1 = q(p0), q(p1)
    if L == 0:
        return np.rint(q0)[None].astype(np.int64), np.zeros(1)
    dq = q1 - q0
    ts = [np.array([0.0, 1.0])]
    for ax in range(3):
        if dq[ax] != 0:
            lo, hi = sorted((q0[ax], q1[ax]))
            faces = np.arange(np.ceil(lo - 0.5), np.floor(hi - 0.5) + 1) + 0.5
            ts.append((faces - q0[ax]) / dq[ax])
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    dt = np.diff(t)
    ok = dt > 1e-12
    tm = 0.5 * (t[:-1] + t[1:])[ok]
    kij = np.rint(q0 + tm[:, None] * dq).astype(np.int64)
    return kij, dt[ok] * L


def _samples(p0: np.ndarray, p1: np.ndarray, step: float) -> np.ndarray:
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / step)), 1)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return p0 + t * (p1 - p0)


def segment_ok(sm: SafetyMap, p0, p1, min_clear: float, max_cost: float) -> bool:
    """Whether the straight segment p0 -> p1 passes the shortcut tests (a)-(c) of the module doc."""
    kij, length = traverse(sm.spec, p0, p1)
    if not sm.spec.contains_index(kij).all():
        return False
    idx = tuple(kij.T)
    if not np.all(sm.risk[idx] <= sm.threshold):
        return False
    if np.any(sm.clearance[idx] < min_clear - 1e-9):
        return False
    return sm.cells_cost(kij, length) <= max_cost * (1 + 1e-9) + 1e-9


def shortcut(points: np.ndarray, sm: SafetyMap) -> np.ndarray:
    """Indices of the points kept by greedy line-of-sight shortcutting (first and last always).

    Parameters
    ----------
    points : (n, 3) float
        The discrete path, cell centres in the map frame (m).
    sm : SafetyMap
    """
    pts = np.asarray(points, float)
    n = len(pts)
    if n <= 2:
        return np.arange(n)
    kij, _ = sm.cells_of(pts)
    clear = sm.clearance[tuple(kij.T)]
    # cumulative line cost along the discrete path, so a stretch's cost is a difference
    seg_cost = np.array([sm.line_cost(pts[m:m + 2]) for m in range(n - 1)])
    cum = np.concatenate([[0.0], np.cumsum(seg_cost)])
    keep = [0]
    a = 0
    while a < n - 1:
        best = a + 1
        j = a + 2
        while j < n:
            if not segment_ok(sm, pts[a], pts[j], clear[a:j + 1].min(), cum[j] - cum[a]):
                break
            best = j
            j += 1
        keep.append(best)
        a = best
    return np.array(keep)


@dataclass
class Trajectory:
    """A timed trajectory in the map frame.

    t (m,) s from the start; xyz (m, 3) metres; speed (m,) m/s; vertices (v, 3) the shortcut
    polyline (mission waypoints); stops: vertex indices where the vehicle stops to turn;
    geometry (g, 3) the dense geometric samples; curvature (g,) 1/m; length m.
    """

    t: np.ndarray
    xyz: np.ndarray
    speed: np.ndarray
    vertices: np.ndarray
    stops: list[int]
    geometry: np.ndarray
    curvature: np.ndarray
    length: float
    min_turn_radius: float

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0


def _arc(v: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float, step: float):
    """Arc of ``radius`` rounding the corner at ``v`` (unit directions a in, b out)."""
    theta = float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    d = radius * np.tan(theta / 2.0)
    p0, p1 = v - d * a, v + d * b
    bis = b - a
    bis /= np.linalg.norm(bis)
    c = v + bis * radius / np.cos(theta / 2.0)
    u0, u1 = (p0 - c) / radius, (p1 - c) / radius
    n = max(int(np.ceil(radius * theta / step)), 2)
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    st = np.sin(theta)
    u = (np.sin((1 - s) * theta) * u0 + np.sin(s * theta) * u1) / st
    return c + radius * u


def fillet(vertices: np.ndarray, min_turn_radius: float, sm: SafetyMap | None = None,
           step: float = 0.5) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Round the polyline's corners with arcs of radius ``min_turn_radius`` (m).

    Returns (geometry (g, 3) dense points, curvature (g,) 1/m at each point, stop vertex indices).
    """
    V = np.asarray(vertices, float)
    # drop repeated vertices
    keep = np.concatenate([[True], np.linalg.norm(np.diff(V, axis=0), axis=1) > 1e-9])
    V = V[keep]
    nv = len(V)
    if nv < 2:
        return V.copy(), np.zeros(len(V)), []
    seg = np.diff(V, axis=0)
    L = np.linalg.norm(seg, axis=1)
    u = seg / L[:, None]
    R = float(min_turn_radius)
    d = np.zeros(nv)
    theta = np.zeros(nv)
    for i in range(1, nv - 1):
        theta[i] = np.arccos(np.clip(u[i - 1] @ u[i], -1.0, 1.0))
        d[i] = R * np.tan(theta[i] / 2.0) if theta[i] < np.pi - 1e-6 else np.inf
    small = theta < 1e-6
    d[small] = 0.0
    stops: set[int] = set()
    # fillets sharing a segment must fit in it; drop the larger one until they do
    changed = True
    while changed:
        changed = False
        for s in range(nv - 1):
            if d[s] + d[s + 1] > L[s] + 1e-9:
                w = s if d[s] >= d[s + 1] else s + 1
                d[w] = 0.0
                stops.add(w)
                changed = True
    arcs: dict[int, np.ndarray] = {}
    for i in range(1, nv - 1):
        if d[i] > 0:
            arc = _arc(V[i], u[i - 1], u[i], R, step)
            if sm is not None:
                kij, inside = sm.cells_of(arc)
                if not inside.all() or np.any(sm.risk[tuple(kij[inside].T)] > sm.threshold):
                    d[i] = 0.0
                    stops.add(i)
                    continue
            arcs[i] = arc
    pts = [V[0][None]]
    curv = [np.zeros(1)]
    for s in range(nv - 1):
        a = V[s] + d[s] * u[s]
        b = V[s + 1] - d[s + 1] * u[s]
        line = _samples(a, b, step)
        pts.append(line[1:])
        curv.append(np.zeros(len(line) - 1))
        if s + 1 in arcs:
            arc = arcs[s + 1]
            pts.append(arc[1:])
            curv.append(np.full(len(arc) - 1, 1.0 / R))
    stops = sorted(i for i in stops if 0 < i < nv - 1 and not small[i])
    return np.concatenate(pts), np.concatenate(curv), stops


def time_parametrize(geometry: np.ndarray, curvature: np.ndarray, stop_points: np.ndarray,
                     cruise_speed: float, max_accel: float, dt: float):
    """Speed profile and uniform-time samples; returns (t, xyz, speed)."""
    g = np.asarray(geometry, float)
    ds = np.linalg.norm(np.diff(g, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    vmax = np.full(len(g), float(cruise_speed))
    with np.errstate(divide="ignore"):
        vlat = np.where(curvature > 0, np.sqrt(max_accel / np.maximum(curvature, 1e-12)), np.inf)
    vmax = np.minimum(vmax, vlat)
    vmax[0] = vmax[-1] = 0.0
    for p in stop_points:
        vmax[int(np.argmin(np.linalg.norm(g - p, axis=1)))] = 0.0
    v = vmax.copy()
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * max_accel * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * max_accel * ds[i]))
    vm = v[:-1] + v[1:]
    dtk = np.where(vm > 0, 2.0 * ds / np.where(vm > 0, vm, 1.0), 0.0)
    tg = np.concatenate([[0.0], np.cumsum(dtk)])
    if tg[-1] <= 0:
        return np.zeros(1), g[:1].copy(), np.zeros(1)
    tu = np.arange(0.0, tg[-1], dt)
    if tg[-1] - tu[-1] > 0.25 * dt or len(tu) == 1:
        tu = np.append(tu, tg[-1])
    else:  # a sliver of a step: move the last sample to the end (no near-duplicate stamp)
        tu[-1] = tg[-1]
    # s(t) is monotone; interpolate geometry on (unique) time stamps
    uniq = np.concatenate([[True], np.diff(tg) > 0])
    su = np.interp(tu, tg[uniq], s[uniq])
    xyz = np.column_stack([np.interp(su, s, g[:, c]) for c in range(3)])
    sp = np.interp(su, s, v)
    return tu, xyz, sp


def smooth_path(points: np.ndarray, sm: SafetyMap, *, min_turn_radius: float = 10.0,
                cruise_speed: float = 5.0, max_accel: float = 2.0, dt: float = 0.5,
                keep: list[int] | None = None, range_maps: list[SafetyMap] | None = None) -> Trajectory:
    """Discrete path (n, 3) cell centres (map frame, m) -> :class:`Trajectory` (see module doc).

    ``keep``: indices of points that must stay vertices (e.g. the joins between legs); the
    shortcut works between them, with ``range_maps[n]`` (e.g. each leg's cost fields) for the
    n-th stretch when given, else ``sm``.
    """
    for name, v in (("cruise_speed", cruise_speed), ("max_accel", max_accel), ("dt", dt),
                    ("min_turn_radius", min_turn_radius)):
        if not v > 0:
            raise ConfigError(name, f"must be > 0, got {v}")
    pts = np.asarray(points, float)
    bounds = sorted({0, len(pts) - 1, *(int(k) for k in (keep or []))})
    idx = [0]
    for n, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        m = range_maps[n] if range_maps is not None else sm
        idx.extend((a + shortcut(pts[a:b + 1], m))[1:].tolist())
    V = pts[np.array(idx)]
    geom, curv, stops = fillet(V, min_turn_radius, sm, step=min(0.5, sm.spec.cell / 4))
    t, xyz, sp = time_parametrize(geom, curv, V[stops], cruise_speed, max_accel, dt)
    length = float(np.sum(np.linalg.norm(np.diff(geom, axis=0), axis=1)))
    return Trajectory(t=t, xyz=xyz, speed=sp, vertices=V, stops=stops, geometry=geom, curvature=curv,
                      length=length, min_turn_radius=float(min_turn_radius))


def discrete_curvature(points: np.ndarray) -> np.ndarray:
    """Curvature (1/m) of the circle through each consecutive triple of points (n-2,)."""
    p = np.asarray(points, float)
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ca = (np.linalg.norm(x, axis=1) for x in (b - a, c - b, a - c))
    cross = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    den = ab * bc * ca
    return np.where(den > 1e-12, 2.0 * cross / np.where(den > 1e-12, den, 1.0), 0.0)
