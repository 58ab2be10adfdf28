"""Array kernels behind :mod:`uavnav.strategic.graphsearch`: the dense 8-neighbour table and an
exact Dijkstra / A* that settles a whole bucket of nodes per numpy step.

The search is label-correcting over buckets of key width ``delta`` (the smallest edge weight):
each step takes every open node whose key (``dist``, plus the heuristic for A*) is within
``delta`` of the smallest open key and relaxes all their edges at once. A node whose distance
later improves is opened again, and the search stops when no open key is below the goal's
distance (or a given upper bound), so the result is the exact shortest path, as with a
binary heap, in a number of numpy steps of the order of the path's length in cells instead of
one Python step per node. With ``delta`` the smallest edge weight and no heuristic every node
of a bucket is final when it is expanded (Dial's buckets): plain Dijkstra, each node once.
"""

from __future__ import annotations

import numpy as np


def _dense_nbr(valid: np.ndarray, offsets: np.ndarray):
    """(rows, cols, nbr) of the True cells of ``valid`` (H, W), row-major; nbr (K, 8) int32
    indices of the neighbour at each offset, -1 where it is outside or not valid."""
    h, w = valid.shape
    idx = np.full((h + 2, w + 2), -1, np.int32)
    rows, cols = np.nonzero(valid)
    inner = idx[1:-1, 1:-1]
    inner[valid] = np.arange(len(rows), dtype=np.int32)
    nbr = np.empty((len(rows), 8), np.int32)
    for k, (dr, dc) in enumerate(offsets):
        nbr[:, k] = idx[1 + dr:h + 1 + dr, 1 + dc:w + 1 + dc][valid]  # the shifted index grid
    return rows.astype(np.int64), cols.astype(np.int64), nbr


def _search(nbr, w, px, py, rate, start, goal, bound=np.inf):
    """Exact least-cost path from ``start`` to ``goal``: ``(cost, pred, expanded)``.

    ``nbr`` (K, 8) neighbour indices (-1: none), ``w`` (K, 8) non-negative edge weights,
    ``px``/``py`` (K,) node positions (m) and ``rate`` the admissible cost per metre of the
    straight-line heuristic (0: Dijkstra). ``bound``: a known upper bound of the cost (e.g. a
    feasible path's): nodes that cannot beat it are never opened. ``cost`` is inf when the
    goal cannot be reached (below ``bound``); ``pred`` the predecessor of every reached node.
    """
    k = nbr.shape[0]
    nb = np.where(nbr < 0, k, nbr).astype(np.int64)  # node k: a sentinel that never improves
    dist = np.full(k + 1, np.inf)
    dist[k] = -np.inf
    pred = np.full(k, -1, np.int32)
    h = np.zeros(k + 1)
    if rate > 0:
        h[:k] = rate * np.hypot(px - px[goal], py - py[goal])
    fkey = dist + h  # dist + heuristic of every reached node
    finite = w[(nbr >= 0) & np.isfinite(w)]
    delta = float(finite.min()) if finite.size else 0.0
    ub0 = float(bound) * (1.0 + 1e-9) + 1e-9 if np.isfinite(bound) else np.inf
    in_open = np.zeros(k + 1, bool)
    stamp = np.zeros(k + 1, np.int64)
    dist[start] = 0.0
    fkey[start] = h[start]
    open_ = np.array([start], np.int64)
    in_open[start] = True
    expanded = 0
    while open_.size:
        key = fkey[open_]
        kmin = key.min()
        ub = min(ub0, dist[goal])
        if kmin >= ub:
            break  # no open node leads to a cheaper path to the goal
        sel = (key <= kmin + delta) & (key < ub)  # nodes at the bound cannot improve the goal
        s = open_[sel]
        open_ = open_[~sel]
        in_open[s] = False
        expanded += s.size
        t = nb[s]
        c = w[s]
        c += dist[s][:, None]
        better = c < dist[t]
        if ub < np.inf:  # prune what cannot beat the best path known
            better &= c + h[t] < ub
        i = better.reshape(-1).nonzero()[0]
        if not i.size:
            continue
        t, c, src = t.reshape(-1)[i], c.reshape(-1)[i], s[i >> 3]
        np.minimum.at(dist, t, c)
        won = c == dist[t]
        t, src = t[won], src[won]
        pred[t] = src
        fkey[t] = dist[t] + h[t]
        new = t[~in_open[t]]
        if new.size > 1:  # equal costs from two sources: open the node once
            j = np.arange(new.size)
            stamp[new] = j
            new = new[stamp[new] == j]
        in_open[new] = True
        open_ = np.concatenate([open_, new])
    return float(dist[goal]), pred, expanded
