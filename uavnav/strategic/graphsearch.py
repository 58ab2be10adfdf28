"""Exact shortest paths on 8-connected grids: Dijkstra and A* (bucketed, in numpy).

A grid graph is a set of cells (row, col) of one level (any subset: a whole masked
grid or a corridor); every cell is linked to the cells of the set among its 8
neighbours. The search only sees non-negative edge weights ``w`` (K, 8) and, for A*,
a lower bound ``rate`` on the cost per metre of planar travel, so the heuristic
``rate * straight-line distance`` is admissible and consistent and A* stays exact.
It knows nothing of the cost terms (see :mod:`uavnav.strategic.objectives`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.errors import NoPathError
from uavnav.strategic._graphsearch import _dense_nbr, _search

#: Neighbour order used by every (K, 8) table: (drow, dcol).
OFFSETS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], np.int64)
#: Column of the reverse offset of each column (the backward search's edges).
_OPPOSITE = np.array([int(np.flatnonzero((OFFSETS == -o).all(axis=1))[0]) for o in OFFSETS], np.int64)


@dataclass
class GridGraph:
    """Cells of one level and their 8-neighbourhood.

    Attributes
    ----------
    rows, cols : ndarray (K,) int64
        Cell indices at the level, sorted row-major.
    nbr : ndarray (K, 8) int32
        Index of the neighbour at ``OFFSETS[k]``, or -1 if it is not in the set.
    """

    rows: np.ndarray
    cols: np.ndarray
    nbr: np.ndarray
    _keys: np.ndarray
    _stride: int

    @property
    def size(self) -> int:
        return len(self.rows)

    def index(self, rows, cols) -> np.ndarray:
        """Node indices of cells (rows, cols); -1 for cells not in the graph."""
        rows = np.asarray(rows, np.int64)
        cols = np.asarray(cols, np.int64)
        ok = (cols >= -1) & (cols < self._stride - 1) & (rows >= -1)
        k = (rows + 1) * self._stride + (cols + 1)
        i = np.searchsorted(self._keys, k)
        i = np.minimum(i, len(self._keys) - 1)
        hit = ok & (self._keys[i] == k)
        return np.where(hit, i, -1)


def grid_graph(rows, cols) -> GridGraph:
    """Build the 8-connected graph of a set of cells (duplicates removed)."""
    rows = np.asarray(rows, np.int64).ravel()
    cols = np.asarray(cols, np.int64).ravel()
    if rows.size == 0:
        raise NoPathError("empty search region")
    stride = int(cols.max()) + 3
    keys = np.unique((rows + 1) * stride + (cols + 1))
    r = keys // stride - 1
    c = keys % stride - 1
    g = GridGraph(r, c, np.empty((len(keys), 8), np.int32), keys, stride)
    for k, (dr, dc) in enumerate(OFFSETS):
        g.nbr[:, k] = g.index(r + dr, c + dc)
    return g


def dense_graph(valid: np.ndarray) -> GridGraph:
    """Graph of the ``True`` cells of a (H, W) mask, nodes in row-major order."""
    h, w = valid.shape
    r, c, nbr = _dense_nbr(np.ascontiguousarray(valid, np.bool_), OFFSETS)
    if r.size == 0:
        raise NoPathError("empty search region")
    stride = w + 2
    return GridGraph(r, c, nbr, (r + 1) * stride + c + 1, stride)


@dataclass
class SearchResult:
    cost: float
    nodes: np.ndarray  # (P,) node indices start..goal
    expanded: int


def shortest_path(graph: GridGraph, w: np.ndarray, start: int, goal: int, algorithm: str = "astar",
                  dx: float = 1.0, dy: float = 1.0, rate: float = 0.0,
                  bound: float = np.inf) -> SearchResult:
    """Exact least-cost path from node ``start`` to node ``goal``.

    Parameters
    ----------
    graph : GridGraph
    w : ndarray (K, 8)
        Non-negative edge weights (``inf`` or any value where ``nbr == -1``).
    algorithm : ``"astar"`` or ``"dijkstra"``
    dx, dy : float
        Cell size (metres) east and north, for the A* heuristic.
    rate : float
        Lower bound of the edge cost per metre of planar length (0 -> Dijkstra).
    bound : float
        A known upper bound of the least cost (e.g. a feasible path's): nodes that cannot
        beat it are not explored. The path found is still the least-cost one.

    Raises
    ------
    NoPathError
        If the goal cannot be reached.
    """
    if algorithm not in ("astar", "dijkstra"):
        raise ValueError(f"unknown algorithm {algorithm!r}")
    if algorithm == "dijkstra":
        rate = 0.0
    px = graph.cols.astype(np.float64) * dx
    py = graph.rows.astype(np.float64) * dy
    w = np.ascontiguousarray(w, np.float64)
    cost, pred, nexp = _search(graph.nbr, w, px, py, float(rate), int(start), int(goal), float(bound),
                               _OPPOSITE)
    if not np.isfinite(cost) and np.isfinite(bound):  # bound below the true cost: search without it
        cost, pred, nexp = _search(graph.nbr, w, px, py, float(rate), int(start), int(goal),
                                   opposite=_OPPOSITE)
    if not np.isfinite(cost):
        raise NoPathError("no path between start and goal (blocked by nodata or the corridor)")
    nodes = [goal]
    pred = pred.tolist()
    while nodes[-1] != start:
        nodes.append(pred[nodes[-1]])
    return SearchResult(float(cost), np.array(nodes[::-1], np.int64), int(nexp))
