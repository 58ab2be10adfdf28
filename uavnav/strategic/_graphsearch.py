"""Array kernels behind :mod:`uavnav.strategic.graphsearch`: the dense 8-neighbour table and an
exact Dijkstra / A* that settles a whole bucket of nodes per numpy step.

The search is label-correcting over buckets of key width ``delta`` (the smallest edge weight):
each step takes every open node whose key (``dist``, plus the potential for A*) is within
``delta`` of the smallest open key and relaxes all their edges at once. A node whose distance
later improves is opened again, and the search stops when no open key can lead to a cheaper
path than the best known (or a given upper bound), so the result is the exact shortest path,
as with a binary heap, in a number of numpy steps of the order of the path's length in cells
instead of one Python step per node. A node is reached one step after its predecessor, so
A* runs from both ends at once (a forward and a backward front in the same numpy step): half
the steps. With ``delta`` the smallest edge weight and no heuristic every node of a bucket is
final when it is expanded (Dial's buckets): Dijkstra runs forward only, each node once.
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


def _search(nbr, w, px, py, rate, start, goal, bound=np.inf, opposite=None):
    """Exact least-cost path from ``start`` to ``goal``: ``(cost, pred, expanded)``.

    ``nbr`` (K, 8) neighbour indices (-1: none), ``w`` (K, 8) non-negative edge weights,
    ``px``/``py`` (K,) node positions (m) and ``rate`` the admissible cost per metre of the
    straight-line heuristic (0: Dijkstra). ``bound``: a known upper bound of the cost (e.g. a
    feasible path's): nodes that cannot beat it are never opened. ``opposite`` (8,): the
    column of the reverse of each neighbour offset (default ``7 - n``, as in
    :data:`~uavnav.strategic.graphsearch.OFFSETS`). ``cost`` is inf when the goal cannot be
    reached (below ``bound``); ``pred`` the predecessor of every node of the path found;
    ``expanded`` the number of distinct nodes expanded (in either direction).

    A* (``rate`` > 0) is bidirectional: a forward search from ``start`` and a backward one
    from ``goal`` (on the reversed edges) run as one search over two copies of the graph,
    so each numpy step advances both fronts. Both use the average potential
    ``p = (h_goal - h_start) / 2`` of the two straight-line heuristics, consistent in both
    directions (Ikeda et al. 1994): one set of non-negative reduced weights
    ``w + p(v) - p(u)``. ``mu``, the cheapest start-goal path through a node labelled by
    both, is the least cost once the two smallest open reduced keys add up to at least mu's
    reduced cost (Goldberg & Harrelson 2005). Dijkstra is the forward search alone, with
    ``mu`` the goal's label.
    """
    k = nbr.shape[0]
    if start == goal:
        return 0.0, np.full(k, -1, np.int32), 0
    opp = np.arange(7, -1, -1) if opposite is None else np.asarray(opposite, np.int64)
    k2 = 2 * k  # node v forward, k + v its backward copy; 2k: a sentinel that never improves
    missing = nbr < 0
    nb = np.empty((k2, 8), np.int64)
    np.add(nbr, k, out=nb[k:])
    nb[:k] = nbr
    nb[k:][missing] = nb[:k][missing] = k2
    ww = np.empty((k2, 8))
    ww[:k] = w
    ww[:k][missing] = np.inf
    both = rate > 0  # A*: bidirectional; Dijkstra: the forward search alone
    if both:  # backward copy: the edge v -> u weighs what u -> v does (column opp[n] of node u)
        np.take(ww[:k].reshape(-1), (nb[:k] % k2) * 8 + opp, out=ww[k:], mode="clip")
        ww[k:][missing] = np.inf
    other = np.r_[np.arange(k, k2), np.arange(k), k2]  # the node's copy in the other direction
    dist = np.full(k2 + 1, np.inf)
    dist[k2] = -np.inf
    pred = np.full(k2, -1, np.int64)
    hp = np.zeros(k2 + 1)  # admissible bound of the cost still to go (to the goal / to the start)
    h = np.zeros(k2 + 1)  # key offset: the reduced distance is dist + h
    c0 = 0.0  # reduced cost of a start-goal path = its cost + c0
    if both:
        hf = rate * np.hypot(px - px[goal], py - py[goal])
        hb = rate * np.hypot(px - px[start], py - py[start])
        p = 0.5 * (hf - hb)
        hp[:k], hp[k:k2] = hf, hb
        h[:k], h[k:k2] = p - p[start], p[goal] - p
        c0 = float(p[goal] - p[start])
    fkey = dist + h
    delta = float(ww[:k].min())
    delta = delta if np.isfinite(delta) else 0.0
    ub0 = float(bound) * (1.0 + 1e-9) + 1e-9 if np.isfinite(bound) else np.inf
    in_open = np.zeros(k2 + 1, bool)
    settled = np.zeros(k2 + 1, bool)
    stamp = np.zeros(k2 + 1, np.int64)
    dist[start] = dist[k + goal] = 0.0  # forward alone: mu is the goal's label
    open_ = np.array([start, k + goal] if both else [start], np.int64)
    fkey[open_] = h[open_]
    in_open[open_] = True
    stop = 2.0 if both else 1.0
    mu, meet = np.inf, -1
    while open_.size:
        key = fkey[open_]
        kmin = key.min()
        ub = min(ub0, mu)
        # (both) smallest open reduced keys are >= kmin: no open node leads to a cheaper path
        if stop * kmin >= ub + c0:
            break
        lim = ub + c0  # a node keyed at or above it cannot be on a cheaper path
        sel = key <= kmin + delta if kmin + delta < lim else key < lim
        s = open_[sel]
        open_ = open_[~sel]
        in_open[s] = False
        settled[s] = True
        t = nb[s]
        c = ww[s]
        c += dist[s][:, None]
        better = c < dist[t]
        if ub < np.inf:  # prune what cannot beat the best path known
            better &= c + hp[t] < ub
        i = better.reshape(-1).nonzero()[0]
        if not i.size:
            continue
        t, c, src = t.reshape(-1)[i], c.reshape(-1)[i], s[i >> 3]
        np.minimum.at(dist, t, c)
        won = c == dist[t]
        t, c = t[won], c[won]
        pred[t] = src[won]
        fkey[t] = c + h[t]
        m = c + dist[other[t]]  # start-goal paths through the improved nodes
        j = int(m.argmin())
        if m[j] < mu:
            mu, meet = float(m[j]), int(t[j])
        new = t[~in_open[t]]
        if new.size > 1:  # equal costs from two sources: open the node once
            j = np.arange(new.size)
            stamp[new] = j
            new = new[stamp[new] == j]
        in_open[new] = True
        open_ = np.concatenate([open_, new])
    out = np.full(k, -1, np.int32)
    expanded = int(np.count_nonzero(settled[:k] | settled[k:k2]))
    if not np.isfinite(mu):
        return np.inf, out, expanded
    # the path: forward predecessors from the meeting node back to the start, then the
    # backward copies' predecessors (the next node towards the goal) on to the goal
    v = meet % k
    while v != start:
        u = int(pred[v])
        out[v] = u
        v = u
    v = meet % k
    while v != goal:
        u = int(pred[k + v]) - k
        out[u] = v
        v = u
    return mu, out, expanded
