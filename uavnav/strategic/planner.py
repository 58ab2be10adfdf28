"""The strategic planner (paper §3, docs/method.md §1): coarse-to-fine least-cost route over a DEM.

Pipeline (one function per step, the per-level solver plugged into one driver):

1. :class:`TerrainModel` reads the DEM by strips and builds the coarse level ``L`` of the
   pseudocoiflet multiresolution model: per ``2**L`` block the mean height of ``P_L f``,
   the RMS roughness of ``f - P_R f`` (R = max(L, 2): the approximation error at a scale of
   at least 4 cells, the same field at every level) and whether every fine cell has data (nodata cells
   are impassable). Only the coarse grid is kept.
2. The coarse grid is searched exactly (Dijkstra or A*) with the cost of eq. (1).
3. :func:`refine`: the path is projected to the next finer level, dilated into a corridor
   and re-planned there, down to ``refine_to``; tiles of the DEM under the corridor are
   read and transformed on demand (cached), so memory is the coarse level plus the corridor.
4. :func:`select_waypoints`: Ramer-Douglas-Peucker in the horizontal plane plus a maximum
   spacing; each waypoint flies ``agl`` metres above the highest terrain of the legs that
   meet there, so the straight 3D legs clear the ground by at least ``agl``.

Units: metres in the planning CRS (x east, y north), heights metres of the DEM's vertical
datum (AMSL). Level ``j`` cells are ``2**j`` DEM cells a side; cell (r, c) at level j covers
DEM rows ``r 2**j .. (r+1) 2**j - 1``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import ConfigError, InputError, NoPathError
from uavnav.io.dem import Dem
from uavnav.io.route import Route
from uavnav.objectives import Objective
from uavnav.strategic import wavelets as wv
from uavnav.strategic.graphsearch import GridGraph, dense_graph, grid_graph, shortest_path
from uavnav.strategic.objectives import CellFields, edge_costs, eq1_objective, path_cost

DEFAULT_WEIGHTS = (1.0, 0.5, 0.5)


def default_level(height: int, width: int, target: int = 500) -> int:
    """Planning level so the coarse grid is about ``target`` cells on its larger side."""
    n = max(height, width)
    return max(0, int(round(math.log2(max(n / target, 1.0)))))


@dataclass
class LevelGrid:
    """A dense level of the model: (H_j, W_j) arrays."""

    level: int
    z: np.ndarray
    rough: np.ndarray
    valid: np.ndarray


class TerrainModel:
    """Multiresolution model of a :class:`Dem` for planning level ``level``.

    Parameters
    ----------
    dem : Dem
    level : int
        Coarse planning level L (cells of ``2**L`` DEM cells).
    tile : int
        Side (DEM cells) of the tiles read along corridors; rounded to a multiple of ``2**L``.
    strip_cells : int
        Cells per strip of the coarse pass (bounds its memory).
    """

    def __init__(self, dem: Dem, level: int, tile: int = 256, strip_cells: int = 2_000_000,
                 rough_level: int | None = None):
        self.dem = dem
        self.L = int(level)
        # Roughness scale R >= L: |f - P_R f| keeps the term alive when planning at full resolution.
        self.R = max(self.L, 2) if rough_level is None else int(rough_level)
        if self.R < self.L:
            raise ConfigError("rough_level", f"{self.R} must be >= the planning level {self.L}")
        b = 2**self.R
        self.tile = max(b, -(-tile // b) * b)
        self.halo = wv.halo(self.R)
        self.strip_cells = strip_cells
        self._tiles: dict[tuple[int, int], dict[int, tuple[np.ndarray, ...]]] = {}
        self._raw: dict[tuple[int, int], np.ndarray] = {}
        self.z_min = self.z_max = None

    def level_shape(self, j: int) -> tuple[int, int]:
        b = 2**j
        return -(-self.dem.height // b), -(-self.dem.width // b)

    def _model(self, z: np.ndarray, levels: list[int], rows: slice, cols: slice):
        """(filled heights, valid, {j: P_j f on z[rows, cols]} for R and ``levels``) of a
        window ``z`` with its halo (the projections are synthesised for the inner part only)."""
        zf, valid = wv.fill_nodata(z)
        coeffs = wv.approximations(zf, self.R)
        r, c = (rows.start, rows.stop), (cols.start, cols.stop)
        proj = {j: wv.project_window(coeffs, j, r, c) for j in {self.R, *levels}}
        return zf, valid, proj

    def coarse(self, progress=None) -> LevelGrid:
        """Level-L grid by strips of full-resolution rows (also sets ``z_min``/``z_max``)."""
        b = 2**self.L
        bR = 2**self.R
        h, w = self.dem.shape
        rows = max(bR, (self.strip_cells // max(w, 1)) // bR * bR)
        hl, wl = self.level_shape(self.L)
        z = np.full((hl, wl), np.nan, np.float32)
        rough = np.full((hl, wl), np.nan, np.float32)
        valid = np.zeros((hl, wl), bool)
        zmin, zmax = np.inf, -np.inf
        e2, ne = 0.0, 0
        for r0 in range(0, h, rows):
            r1 = min(r0 + rows, h)
            a0 = max(r0 - self.halo, 0)
            win = self.dem.read(a0, r1 + self.halo, 0, w)
            s = slice(r0 - a0, r0 - a0 + (r1 - r0))
            zf, v, proj = self._model(win, [self.L], s, slice(0, w))
            q0, q1 = r0 // b, -(-r1 // b)
            zb, rb, vb, se, n, fmin, fmax = wv.block_stats(zf[s], proj[self.L], proj[self.R], v[s], b)
            del win, zf, v, proj
            z[q0:q1], rough[q0:q1], valid[q0:q1] = zb, rb, vb
            e2, ne = e2 + se, ne + n
            if n:
                zmin, zmax = min(zmin, float(fmin)), max(zmax, float(fmax))
            if progress is not None:
                progress(r1 - r0)
        if not np.isfinite(zmin):
            raise InputError(f"{self.dem.path}: the raster holds no valid height")
        self.z_min, self.z_max = zmin, zmax
        # RMS roughness of the whole raster: the level-independent normalisation of c_e
        self.e_ref = math.sqrt(e2 / max(ne, 1))
        return LevelGrid(self.L, z, rough, valid)

    def _tile_levels(self, ti: int, tj: int) -> dict[int, tuple[np.ndarray, ...]]:
        """Per-level (z, rough, valid) arrays of one tile, levels 0..L-1 (cached)."""
        key = (ti, tj)
        if key in self._tiles:
            return self._tiles[key]
        t, hal = self.tile, self.halo
        h, w = self.dem.shape
        r0, c0 = ti * t, tj * t
        r1, c1 = min(r0 + t, h), min(c0 + t, w)
        a0, b0 = max(r0 - hal, 0), max(c0 - hal, 0)
        win = self.dem.read(a0, r1 + hal, b0, c1 + hal)
        levels = list(range(self.L))
        si, sj = slice(r0 - a0, r1 - a0), slice(c0 - b0, c1 - b0)
        zf, v, proj = self._model(win, levels, si, sj)
        vi, fi, pr = v[si, sj], zf[si, sj], proj[self.R]
        out = {}
        for j in levels:
            out[j] = wv.block_stats(fi, proj[j], pr, vi, 2**j)[:3]
        self._tiles[key] = out
        return out

    def release(self, j: int | None = None) -> None:
        """Forget the cached tile data of level ``j`` (all levels if None): the refinement
        only goes finer, so a finished level is never read again."""
        if j is None:
            self._tiles.clear()
            return
        for t in self._tiles.values():
            t.pop(j, None)

    def cells(self, j: int, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, ...]:
        """(z, rough, valid) of level-j cells (rows, cols) with j < L, read through tiles."""
        if j >= self.L:
            raise ValueError("cells() serves the refinement levels below L")
        b = 2**j
        per = self.tile // b  # level-j cells per tile side
        ti, tj = rows // per, cols // per
        z = np.empty(len(rows), np.float32)
        rough = np.empty(len(rows), np.float32)
        valid = np.empty(len(rows), bool)
        key = ti * (10**7) + tj
        order = np.argsort(key, kind="stable")
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        ends = np.r_[starts[1:], len(ks)]
        for s, e in zip(starts, ends, strict=True):
            idx = order[s:e]
            zt, rt, vt = self._tile_levels(int(ti[idx[0]]), int(tj[idx[0]]))[j]
            lr, lc = rows[idx] - ti[idx[0]] * per, cols[idx] - tj[idx[0]] * per
            z[idx], rough[idx], valid[idx] = zt[lr, lc], rt[lr, lc], vt[lr, lc]
        return z, rough, valid

    def heights(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Full-resolution DEM heights (metres, NaN = nodata) at cells (rows, cols)."""
        t = self.tile
        out = np.full(len(rows), np.nan, np.float32)
        h, w = self.dem.shape
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        idx = np.flatnonzero(inside)
        if not idx.size:
            return out
        ti, tj = rows[idx] // t, cols[idx] // t
        order = np.argsort(ti * (w // t + 1) + tj, kind="stable")  # grouped by tile
        idx, ti, tj = idx[order], ti[order], tj[order]
        starts = np.flatnonzero(np.r_[True, (ti[1:] != ti[:-1]) | (tj[1:] != tj[:-1])])
        for a, b in zip(starts, np.r_[starts[1:], idx.size], strict=True):
            key = (int(ti[a]), int(tj[a]))
            if key not in self._raw:
                self._raw[key] = self.dem.read(key[0] * t, key[0] * t + t, key[1] * t, key[1] * t + t)
            m = idx[a:b]
            out[m] = self._raw[key][rows[m] - key[0] * t, cols[m] - key[1] * t]
        return out


# --- planning -----------------------------------------------------------------------------

@dataclass
class LevelPath:
    """The least-cost path found on one level: cells (rows, cols) of that level, start to goal.

    ``cost`` is in equivalent metres (eq. 1); ``cells`` the size of the searched graph,
    ``expanded`` the nodes the search settled; ``lifted_cost`` the cost, on this level, of
    the coarser level's path lifted to it (None on the coarse level).
    """

    level: int
    rows: np.ndarray
    cols: np.ndarray
    cost: float
    cells: int
    expanded: int
    lifted_cost: float | None = None


@dataclass
class Plan:
    """Everything the planner found (the CLI writes the route and the figure from it)."""

    route: Route
    path_xy: np.ndarray
    coarse_xy: np.ndarray
    levels: list[LevelPath]
    legs: list[dict]
    stats: dict = field(default_factory=dict)


def _fields(z, rough, dx, dy) -> CellFields:
    return CellFields(np.asarray(z, np.float64), np.asarray(rough, np.float64), dx, dy)


def _search_level(graph: GridGraph, fields: CellFields, objective: Objective, s: int, g: int,
                  algorithm: str):
    costs = edge_costs(objective, graph, fields)
    res = shortest_path(graph, costs.weights, s, g, algorithm, fields.dx, fields.dy, costs.rate_bound)
    return res, costs.weights


def lift_path(rows: np.ndarray, cols: np.ndarray, start_rc, goal_rc) -> tuple[np.ndarray, np.ndarray]:
    """A level-(j-1) 8-connected path following a level-j path: child (2r, 2c) of every
    interior cell, the given start/goal cells at the ends, gaps filled by straight steps."""
    pr = np.r_[start_rc[0], 2 * np.asarray(rows[1:-1], np.int64), goal_rc[0]].astype(np.int64)
    pc = np.r_[start_rc[1], 2 * np.asarray(cols[1:-1], np.int64), goal_rc[1]].astype(np.int64)
    dr, dc = np.diff(pr), np.diff(pc)
    m = np.maximum(np.abs(dr), np.abs(dc))  # steps from each point to the next
    seg = np.repeat(np.arange(len(m)), m)
    t = np.arange(len(seg)) - np.repeat(np.cumsum(m) - m, m) + 1  # step number within its gap, 1..m
    # each step moves every axis one cell towards the next point until it is reached
    out_r = pr[seg] + np.sign(dr[seg]) * np.minimum(t, np.abs(dr[seg]))
    out_c = pc[seg] + np.sign(dc[seg]) * np.minimum(t, np.abs(dc[seg]))
    return np.r_[pr[0], out_r], np.r_[pc[0], out_c]


def corridor_cells(rows: np.ndarray, cols: np.ndarray, radius: int, shape: tuple[int, int]):
    """Children of the level-j cells (rows, cols), dilated by ``radius`` level-(j-1) cells."""
    cr = (2 * rows[:, None] + np.array([0, 0, 1, 1])).ravel()
    cc = (2 * cols[:, None] + np.array([0, 1, 0, 1])).ravel()
    d = np.arange(-radius, radius + 1)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    r = (cr[:, None] + dr.ravel()).ravel()
    c = (cc[:, None] + dc.ravel()).ravel()
    ok = (r >= 0) & (r < shape[0]) & (c >= 0) & (c < shape[1])
    key = np.unique(r[ok] * shape[1] + c[ok])
    return key // shape[1], key % shape[1]


def refine(model: TerrainModel, objective: Objective, coarse: LevelPath, start_rc0, goal_rc0,
           refine_to: int, corridor: int, algorithm: str, dx: float, dy: float,
           max_cells: int = 30_000_000) -> list[LevelPath]:
    """Project the path level by level down to ``refine_to``, re-planning inside corridors.

    ``start_rc0``/``goal_rc0`` are the DEM (level-0) cells of the endpoints. Each level's
    result also carries the cost, at that level, of the lifted coarser path
    (``lifted_cost``): the refined cost is never larger, as the lifted path lies inside
    the corridor and the search is exact. Refinement stops early (at the finest level that
    fits) when a corridor would exceed ``max_cells`` cells (memory bound, ~60 bytes/cell).
    """
    out = [coarse]
    cur = coarse
    for j in range(coarse.level - 1, refine_to - 1, -1):
        b = 2**j
        shape = model.level_shape(j)
        s_rc = (start_rc0[0] // b, start_rc0[1] // b)
        g_rc = (goal_rc0[0] // b, goal_rc0[1] // b)
        lr, lc = lift_path(cur.rows, cur.cols, s_rc, g_rc)
        radius = corridor
        for _attempt in range(4):
            cr, cc = corridor_cells(cur.rows, cur.cols, radius, shape)
            cr = np.r_[cr, lr, s_rc[0], g_rc[0]]
            cc = np.r_[cc, lc, s_rc[1], g_rc[1]]
            if len(cr) > max_cells:
                return out  # finest level that fits the memory bound
            z, rough, valid = model.cells(j, cr, cc)
            is_end = ((cr == s_rc[0]) & (cc == s_rc[1])) | ((cr == g_rc[0]) & (cc == g_rc[1]))
            keep = valid | is_end
            graph = grid_graph(cr[keep], cc[keep])
            idx = graph.index(cr[keep], cc[keep])
            zz = np.empty(graph.size)
            rr = np.empty(graph.size)
            zz[idx], rr[idx] = z[keep], rough[keep]
            fields = _fields(zz, rr, dx * b, dy * b)
            s = int(graph.index([s_rc[0]], [s_rc[1]])[0])
            g = int(graph.index([g_rc[0]], [g_rc[1]])[0])
            try:
                res, w = _search_level(graph, fields, objective, s, g, algorithm)
                break
            except NoPathError:
                radius *= 2
        else:
            raise NoPathError(f"refinement at level {j} found no path inside the corridor")
        lifted = None
        li = graph.index(lr, lc)
        if np.all(li >= 0):
            lifted = path_cost(w, graph, li)
        cur = LevelPath(j, graph.rows[res.nodes], graph.cols[res.nodes], res.cost, graph.size,
                          res.expanded, lifted)
        out.append(cur)
        del graph, w, fields
        if j > refine_to:
            model.release(j)
    return out


def rdp(xy: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: indices of the vertices kept (first and last always)."""
    n = len(xy)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, k = stack.pop()
        if k <= i + 1:
            continue
        a, b = xy[i], xy[k]
        seg = b - a
        p = xy[i + 1 : k] - a
        ln = np.hypot(*seg)
        if ln == 0:
            d = np.hypot(p[:, 0], p[:, 1])
        else:
            d = np.abs(seg[0] * p[:, 1] - seg[1] * p[:, 0]) / ln
        m = int(np.argmax(d))
        if d[m] > tol:
            keep[i + 1 + m] = True
            stack += [(i, i + 1 + m), (i + 1 + m, k)]
    return np.flatnonzero(keep)


def select_waypoints(xy: np.ndarray, tol: float, max_spacing: float) -> np.ndarray:
    """Waypoint indices into the path ``xy`` (M, 2): RDP with ``tol`` metres, then legs
    longer than ``max_spacing`` metres split at path vertices of equal arc length."""
    idx = rdp(xy, tol)
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    out = [int(idx[0])]
    for i, k in zip(idx[:-1], idx[1:], strict=True):
        ln = np.hypot(*(xy[k] - xy[i]))
        n = int(math.ceil(ln / max_spacing)) if max_spacing > 0 else 1
        for m in range(1, n):
            target = s[i] + (s[k] - s[i]) * m / n
            j = int(np.clip(np.searchsorted(s, target), i + 1, k - 1))
            if j > out[-1]:
                out.append(j)
        out.append(int(k))
    return np.array(out)


def leg_terrain(model: TerrainModel, a_xy, b_xy) -> tuple[np.ndarray, np.ndarray]:
    """Terrain along a straight leg: (t (S,) in [0,1], highest DEM height (S,) of the cells
    around each sample, metres), sampled at a quarter cell."""
    return legs_terrain(model, np.array([a_xy, b_xy], float))[0]


def legs_terrain(model: TerrainModel, xy: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`leg_terrain` of every leg ``xy[i] -> xy[i+1]`` of a polyline (N, 2), in one pass."""
    dem = model.dem
    xy = np.asarray(xy, float)
    ln = np.hypot(*np.diff(xy, axis=0).T)
    n = np.maximum(2, np.ceil(ln / (0.25 * min(dem.dx, dem.dy))).astype(np.int64) + 1)
    ts = [np.linspace(0.0, 1.0, k) for k in n]
    t = np.concatenate(ts)
    leg = np.repeat(np.arange(len(n)), n)
    x = xy[leg, 0] + t * (xy[leg + 1, 0] - xy[leg, 0])
    y = xy[leg, 1] + t * (xy[leg + 1, 1] - xy[leg, 1])
    r, c = dem.xy_to_rowcol(x, y)
    # the 2x2 cells around each sample: conservative for any interpolation of the DEM
    r0, c0 = np.floor(r - 0.5).astype(np.int64), np.floor(c - 0.5).astype(np.int64)
    hs = np.stack([model.heights(r0 + i, c0 + k) for i in (0, 1) for k in (0, 1)])
    with np.errstate(all="ignore"):
        h = np.where(np.isfinite(hs).any(axis=0), np.nanmax(np.where(np.isfinite(hs), hs, -np.inf), axis=0),
                     np.nan)
    return list(zip(ts, np.split(h, np.cumsum(n)[:-1]), strict=True))


def plan_route(dem: Dem, start_xy, goal_xy, weights=DEFAULT_WEIGHTS, level: int | None = None,
               algorithm: str = "astar", refine_to: int = 0, corridor: int = 3, agl: float = 60.0,
               climb_weight: float = 1.0, simplify: float | None = None, max_spacing: float = 500.0,
               tile: int = 256, rough_level: int | None = None, progress=None) -> Plan:
    """Plan a route from ``start_xy`` to ``goal_xy`` (planning-CRS metres) over ``dem``.

    Parameters
    ----------
    weights : (a1, a2, a3)
        Dimensionless weights of distance, roughness and altitude (eq. 1).
    level : int, optional
        Coarse planning level (default :func:`default_level`).
    refine_to : int
        Finest level to refine to (0 = the DEM's resolution).
    corridor : int
        Corridor half-width, in cells of the level being refined, around the projected path.
    agl : float
        Clearance (metres) of every leg above the highest terrain along it.
    climb_weight : float
        Weight of vertical metres in the distance term (1 = 3D length, 0 = planar).
    simplify : float, optional
        RDP tolerance in metres (default: two cell diagonals of the final level, >= 20 m).
    max_spacing : float
        Longest leg between waypoints (metres).
    rough_level : int, optional
        Level R of the roughness field |f - P_R f| (default max(level, 2)).

    Raises
    ------
    ConfigError
        A bad setting (``field`` names the parameter).
    InputError
        Start or goal outside the DEM, on nodata, or in one cell.
    NoPathError
        No path between start and goal.
    """
    t0 = time.perf_counter()
    h, w = dem.shape
    if algorithm not in ("astar", "dijkstra"):
        raise ConfigError("algorithm", f"must be astar or dijkstra, got {algorithm!r}")
    if agl < 0 or not np.isfinite(agl):
        raise ConfigError("agl", f"must be >= 0 metres, got {agl}")
    L = default_level(h, w) if level is None else int(level)
    lmax = max(0, int(math.floor(math.log2(max(min(h, w), 1)))) - 1)
    if not 0 <= L <= max(lmax, 0):
        raise ConfigError("level", f"{L} is out of range 0..{lmax} for a {w}x{h} raster")
    for name, v in (("refine_to", refine_to), ("corridor", corridor)):
        if v < 0:
            raise ConfigError(name, f"must be >= 0, got {v}")
    if not max_spacing > 0:
        raise ConfigError("max_spacing", f"must be > 0 metres, got {max_spacing}")
    if simplify is not None and not simplify >= 0:
        raise ConfigError("simplify", f"must be >= 0 metres, got {simplify}")
    refine_to = min(refine_to, L)  # refining "to" a level coarser than L means no refinement
    # endpoints: DEM cells
    ends = []
    for name, (x, y) in (("start", start_xy), ("goal", goal_xy)):
        r, c = dem.xy_to_rowcol(x, y)
        r, c = int(np.floor(r)), int(np.floor(c))
        if not (0 <= r < h and 0 <= c < w):
            raise InputError(f"{name} ({x:.1f}, {y:.1f}) is outside the DEM ({dem.crs.to_string()})")
        ends.append((r, c))
    model = TerrainModel(dem, L, tile=tile, rough_level=max(L, 2) if rough_level is None else rough_level)
    for name, (r, c) in zip(("start", "goal"), ends, strict=True):
        if not np.isfinite(model.heights(np.array([r]), np.array([c]))[0]):
            raise InputError(f"{name} lies on a nodata cell of the DEM (row {r}, col {c})")
    if ends[0] == ends[1]:
        raise InputError("start and goal are in the same DEM cell")
    coarse = model.coarse(progress)
    dem.check_heights(model.z_min, model.z_max)  # a Dem opened with check_heights=False: every cell
    t_coarse = time.perf_counter()
    vz = coarse.valid
    e_ref = model.e_ref
    objective = eq1_objective(tuple(weights), e_ref, model.z_min, model.z_max - model.z_min, climb_weight)
    b = 2**L
    s_rc, g_rc = (ends[0][0] // b, ends[0][1] // b), (ends[1][0] // b, ends[1][1] // b)
    valid = vz.copy()
    valid[s_rc] = valid[g_rc] = True
    graph = dense_graph(valid)  # nodes in row-major order of the valid cells
    fields = _fields(np.nan_to_num(coarse.z[graph.rows, graph.cols]), coarse.rough[graph.rows, graph.cols],
                     dem.dx * b, dem.dy * b)
    s = int(graph.index([s_rc[0]], [s_rc[1]])[0])
    g = int(graph.index([g_rc[0]], [g_rc[1]])[0])
    res, _ = _search_level(graph, fields, objective, s, g, algorithm)
    cres = LevelPath(L, graph.rows[res.nodes], graph.cols[res.nodes], res.cost, graph.size, res.expanded)
    del graph, fields, valid
    t_search = time.perf_counter()
    levels = refine(model, objective, cres, ends[0], ends[1], refine_to, corridor, algorithm, dem.dx, dem.dy)
    fin = levels[-1]
    if fin.level < L:
        zf, rf, _ = model.cells(fin.level, fin.rows, fin.cols)
    else:
        zf, rf = coarse.z[fin.rows, fin.cols], coarse.rough[fin.rows, fin.cols]
    model.release()
    t_refine = time.perf_counter()

    def centres(lr: LevelPath) -> np.ndarray:
        bb = 2**lr.level
        x, y = dem.rowcol_to_xy((lr.rows + 0.5) * bb, (lr.cols + 0.5) * bb)
        return np.column_stack([x, y])

    path_xy = centres(fin)
    path_xy[0], path_xy[-1] = start_xy, goal_xy
    coarse_xy = centres(cres)
    coarse_xy[0], coarse_xy[-1] = start_xy, goal_xy
    bf = 2**fin.level
    # default: two cell diagonals of the final level, at least 20 m ("a few waypoints"; the
    # leg altitudes are computed on the straight legs, so simplifying never costs clearance)
    tol = simplify if simplify is not None else max(2.0 * float(np.hypot(dem.dx, dem.dy)) * bf, 20.0)
    wp = select_waypoints(path_xy, tol, max_spacing)
    wxy = path_xy[wp]
    # leg terrain and altitudes
    legs = []
    for i, (t, hh) in enumerate(legs_terrain(model, wxy)):
        legs.append({"t": t, "terrain": hh, "max": float(np.nanmax(hh)),
                     "length": float(np.hypot(*(wxy[i + 1] - wxy[i])))})
    leg_max = np.array([lg["max"] for lg in legs])
    alt = np.empty(len(wxy))
    alt[0] = leg_max[0]
    alt[-1] = leg_max[-1]
    alt[1:-1] = np.maximum(leg_max[:-1], leg_max[1:])
    alt += agl
    wprops = []
    wr, wc = dem.xy_to_rowcol(wxy[:, 0], wxy[:, 1])
    terrain_wp = model.heights(np.floor(wr).astype(np.int64), np.floor(wc).astype(np.int64))
    for i, lg in enumerate(legs):
        line = alt[i] + lg["t"] * (alt[i + 1] - alt[i])
        lg["clearance"] = float(np.nanmin(line - lg["terrain"]))
        wprops.append({"terrain_m": round(float(terrain_wp[i]), 2), "leg_length_m": round(lg["length"], 2),
                       "leg_max_terrain_m": round(lg["max"], 2),
                       "min_clearance_m": round(lg["clearance"], 2)})
    wprops.append({"terrain_m": round(float(terrain_wp[-1]), 2), "leg_length_m": 0.0,
                   "leg_max_terrain_m": None, "min_clearance_m": None})
    # path statistics on the finest level's model
    bb = 2**fin.level
    seg = np.hypot(np.diff(fin.rows) * dem.dy * bb, np.diff(fin.cols) * dem.dx * bb)
    dz = np.diff(np.asarray(zf, float))
    stats = {
        "level": L, "refine_to": fin.level, "coarse_shape": list(coarse.z.shape),
        "cells_searched": int(sum(lv.cells for lv in levels)),
        "cells_expanded": int(sum(lv.expanded for lv in levels)),
        "path_length_m": float(np.sum(np.hypot(seg, dz))), "planar_length_m": float(seg.sum()),
        "climb_m": float(dz[dz > 0].sum()), "max_roughness_m": float(np.nanmax(rf)),
        "cost": fin.cost, "coarse_cost": cres.cost, "e_ref_m": e_ref,
        "z_min_m": model.z_min, "z_max_m": model.z_max,
        "min_clearance_m": float(min(lg["clearance"] for lg in legs)),
        "waypoints": len(wxy), "time_s": time.perf_counter() - t0,
        "time_coarse_model_s": t_coarse - t0, "time_coarse_search_s": t_search - t_coarse,
        "time_refine_s": t_refine - t_search,
        "refine_stopped_early": fin.level > refine_to,
    }
    props = {
        "agl_m": agl, "weights": list(map(float, weights)), "algorithm": algorithm, "level": L,
        "refine_to": fin.level, "climb_weight": climb_weight, "dem": dem.path, "dem_z_units": dem.z_units,
        "cell_m": [dem.dx, dem.dy],
        "coarse_path_x": [round(float(v), 2) for v in coarse_xy[:, 0]],
        "coarse_path_y": [round(float(v), 2) for v in coarse_xy[:, 1]],
        "path_length_m": round(stats["path_length_m"], 2), "climb_m": round(stats["climb_m"], 2),
        "min_clearance_m": round(stats["min_clearance_m"], 2), "cost": round(fin.cost, 3),
    }
    from uavnav.geo import crs_to_string

    route = Route(crs=crs_to_string(dem.crs), xy=wxy, alt_amsl=alt, path_xy=path_xy,
                  waypoint_props=wprops, props=props)
    return Plan(route, path_xy, coarse_xy, levels, legs, stats)
