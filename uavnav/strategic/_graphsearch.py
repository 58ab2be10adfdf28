"""Numba kernels behind :mod:`uavnav.strategic.graphsearch`: the dense 8-neighbour table and
Dijkstra / A* with an indexed binary heap."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _dense_nbr(valid, offsets):
    h, w = valid.shape
    idx = np.full((h + 2, w + 2), -1, np.int32)
    n = 0
    for r in range(h):
        for c in range(w):
            if valid[r, c]:
                idx[r + 1, c + 1] = n
                n += 1
    rows = np.empty(n, np.int64)
    cols = np.empty(n, np.int64)
    nbr = np.empty((n, 8), np.int32)
    i = 0
    for r in range(h):
        for c in range(w):
            if valid[r, c]:
                rows[i] = r
                cols[i] = c
                for k in range(8):
                    nbr[i, k] = idx[r + 1 + offsets[k, 0], c + 1 + offsets[k, 1]]
                i += 1
    return rows, cols, nbr


@nb.njit(cache=True, inline="always")
def _swap(hk, hv, pos, a, b):
    """Exchange heap slots ``a`` and ``b`` (keys, values and the values' slot index)."""
    hk[a], hk[b] = hk[b], hk[a]
    hv[a], hv[b] = hv[b], hv[a]
    pos[hv[a]] = a
    pos[hv[b]] = b


@nb.njit(cache=True, inline="always")
def _sift_up(hk, hv, pos, i):
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= hk[i]:
            break
        _swap(hk, hv, pos, p, i)
        i = p


@nb.njit(cache=True, inline="always")
def _sift_down(hk, hv, pos, i, n):
    while True:
        a = 2 * i + 1
        if a >= n:
            break
        b = a + 1
        m = a if (b >= n or hk[a] <= hk[b]) else b
        if hk[i] <= hk[m]:
            break
        _swap(hk, hv, pos, m, i)
        i = m


@nb.njit(cache=True)
def _search(nbr, w, px, py, rate, start, goal):
    """Dijkstra / A* with an indexed binary heap (decrease-key): O(K) memory."""
    k_nodes = nbr.shape[0]
    dist = np.full(k_nodes, np.inf)
    pred = np.full(k_nodes, -1, np.int32)
    pos = np.full(k_nodes, -1, np.int32)  # heap slot, -1 = never queued, -2 = closed
    hk = np.empty(k_nodes, np.float64)
    hv = np.empty(k_nodes, np.int32)
    gx, gy = px[goal], py[goal]
    dist[start] = 0.0
    hk[0] = rate * np.hypot(px[start] - gx, py[start] - gy)
    hv[0] = start
    pos[start] = 0
    n = 1
    nexp = 0
    while n > 0:
        u = hv[0]
        n -= 1
        if n > 0:
            hk[0] = hk[n]
            hv[0] = hv[n]
            pos[hv[0]] = 0
            _sift_down(hk, hv, pos, 0, n)
        pos[u] = -2
        nexp += 1
        if u == goal:
            break
        du = dist[u]
        for k in range(8):
            v = nbr[u, k]
            if v < 0 or pos[v] == -2:
                continue
            nd = du + w[u, k]
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                key = nd + rate * np.hypot(px[v] - gx, py[v] - gy)
                i = pos[v]
                if i < 0:
                    i = n
                    n += 1
                hk[i] = key
                hv[i] = v
                pos[v] = i
                _sift_up(hk, hv, pos, i)
    return dist[goal], pred, nexp
