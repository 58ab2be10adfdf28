"""Numba kernels of the bucket-queue (Dial) shortest-path solver behind :mod:`uavnav.tactical.solver`
(docs/method.md §4), on the padded flat layout of :mod:`uavnav.tactical._kernels`."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _dial(J, pol, active, node, rate, offs, hlens, goal, shape, scan, width, nring):
    """Deterministic (alpha = 1) shortest path in push form over a monotone bucket queue (Dial).

    A cell whose value dropped waits in bucket ``floor(J / width)`` until it pushes its value
    to its 26 predecessors. With ``width`` at most the cheapest move, no push out of the lowest
    bucket lands in it again, so every cell taken from it is final (Dijkstra's argument) and
    is pushed once; a wider bucket (or ``nring`` short of the dearest move) only lets a cell be
    pushed again (label correcting), never changes the fixed point. Forbidden cells and the
    padding hold J = -inf, so no push touches them.

    Buckets are a ring of ``nring`` FIFO lists in one entry pool: a drop appends an entry and
    leaves the cell's older one to be skipped. First in, first out keeps the order of the
    front, so consecutive pushes touch neighbouring cache lines: the difference between this
    and a heap-ordered Dijkstra (and between FIFO and LIFO buckets) is a factor 3 in time.

    The initial queue is every ``active`` cell inside ``scan`` (padded, inclusive box) with a
    finite value (cold start: the goal; warm start: the cells next to a change), fed in value
    order. Returns (pops, updates).
    """
    nzp, nyp, nxp = shape[0], shape[1], shape[2]
    syx = nyp * nxp
    k0, k1 = max(scan[0], 1), min(scan[1], nzp - 2)
    i0, i1 = max(scan[2], 1), min(scan[3], nyp - 2)
    j0, j1 = max(scan[4], 1), min(scan[5], nxp - 2)
    ninit = 0  # (counted first: the initial cells fill arrays of their exact size)
    for k in range(k0, k1 + 1):
        for i in range(i0, i1 + 1):
            s0 = k * syx + i * nxp + j0
            for s in range(s0, s0 + j1 - j0 + 1):
                if active[s] != 0 and abs(J[s]) < np.inf:
                    ninit += 1
    init = np.empty(ninit, np.int64)
    keys = np.empty(ninit)
    q = 0
    for k in range(k0, k1 + 1):
        for i in range(i0, i1 + 1):
            base = k * syx + i * nxp
            for j in range(j0, j1 + 1):
                s = base + j
                if active[s] != 0:
                    active[s] = 0
                    if J[s] < np.inf and J[s] > -np.inf:
                        init[q] = s
                        keys[q] = J[s]
                        q += 1
    # feed order: by bucket (a counting sort), memory order within one (FIFO needs no more)
    if ninit > 0:
        inv = 1.0 / width
        kmin = np.int64(keys.min() * inv)
        nb = np.int64(keys.max() * inv) - kmin + 1
        count = np.zeros(nb + 1, np.int64)
        for q in range(ninit):
            count[np.int64(keys[q] * inv) - kmin + 1] += 1
        for q in range(nb):
            count[q + 1] += count[q]
        order = np.empty(ninit, np.int64)
        for q in range(ninit):
            c = np.int64(keys[q] * inv) - kmin
            order[count[c]] = q
            count[c] += 1
        init = init[order]
        keys = keys[order]
    done = np.zeros(J.size, np.uint8)  # 1 once pushed (and not lowered since)
    head = np.full(nring, -1, np.int64)
    tail = np.full(nring, -1, np.int64)
    cap = 1 << 16
    ecell = np.empty(cap, np.int64)
    enext = np.empty(cap, np.int64)
    state = np.zeros(6, np.int64)  # entries used, entries queued, bucket, next initial, pops, updates
    while _dial_run(J, pol, node, rate, offs, hlens, goal, 1.0 / width, init, keys, done, head, tail,
                    ecell, enext, state):
        ecell, enext = _compact(head, tail, ecell, enext, done, state)
    return state[4], state[5]


@numba.njit(cache=True)
def _dial_run(J, pol, node, rate, offs, hlens, goal, inv, init, keys, done, head, tail, ecell, enext,
              state):
    """The loop of :func:`_dial`; returns True when the entry pool needs room (state saved)."""
    nring = head.size
    cap = ecell.size
    ne, queued, cur, p, pops, updates = state[0], state[1], state[2], state[3], state[4], state[5]
    ninit = init.size
    full = False
    while True:
        if queued == 0:
            if p == ninit:
                break
            cur = max(cur, np.int64(keys[p] * inv))
        slot = cur % nring
        # feed the initial cells whose bucket has come
        while p < ninit and np.int64(keys[p] * inv) <= cur:
            if ne == cap:
                full = True
                break
            ecell[ne] = init[p]
            enext[ne] = -1
            if head[slot] >= 0:
                enext[tail[slot]] = ne
            else:
                head[slot] = ne
            tail[slot] = ne
            ne += 1
            queued += 1
            p += 1
        if full:
            break
        while head[slot] >= 0:
            if cap - ne < 26:
                full = True
                break
            e = head[slot]
            head[slot] = enext[e]
            queued -= 1
            s = ecell[e]
            if done[s]:
                continue  # an older entry of a cell already pushed
            done[s] = 1
            pops += 1
            b = node[s] + J[s]
            rs = rate[s]
            for m in range(26):
                t = s + offs[m]
                cand = b + hlens[m] * (rs + rate[t])
                if cand < J[t] and t != goal:
                    J[t] = cand
                    pol[t] = 25 - m
                    updates += 1
                    done[t] = 0
                    bt = np.int64(cand * inv)
                    if bt < cur:
                        bt = cur  # only with a bucket wider than the cheapest move
                    elif bt - cur >= nring:
                        bt = cur + nring - 1  # only with a ring short of the dearest move
                    st = bt % nring
                    ecell[ne] = t
                    enext[ne] = -1
                    if head[st] < 0:
                        head[st] = ne
                    else:
                        enext[tail[st]] = ne
                    tail[st] = ne
                    ne += 1
                    queued += 1
        if full:
            break
        tail[slot] = -1
        cur += 1
    state[0], state[1], state[2], state[3], state[4], state[5] = ne, queued, cur, p, pops, updates
    return full


@numba.njit(cache=True)
def _compact(head, tail, ecell, enext, done, state):
    """New entry pool holding only the queued entries of cells not yet pushed, lists in order."""
    live = 0
    for r in range(head.size):
        e = head[r]
        while e >= 0:
            if done[ecell[e]] == 0:
                live += 1
            e = enext[e]
    cap = ecell.size
    if live + 1024 > cap // 2:
        cap = 2 * cap
        while live + 1024 > cap // 2:
            cap *= 2
    c2 = np.empty(cap, np.int64)
    n2 = np.empty(cap, np.int64)
    ne = 0
    for r in range(head.size):
        e = head[r]
        first = ne
        while e >= 0:
            if done[ecell[e]] == 0:
                c2[ne] = ecell[e]
                n2[ne] = ne + 1
                ne += 1
            e = enext[e]
        head[r] = first if ne > first else -1
        tail[r] = ne - 1 if ne > first else -1
        if ne > first:
            n2[ne - 1] = -1
    state[0] = ne
    state[1] = ne
    return c2, n2
