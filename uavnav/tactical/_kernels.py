"""Numba kernels behind :mod:`uavnav.tactical.solver` (docs/method.md §4).

Padded layout: the (nz, ny, nx) fields get one forbidden cell of border on every side and
are stored flat in C order; ``offs`` holds the flat offsets of the 26 moves, so a cell's
neighbours are ``s + offs[m]`` and no index is ever out of range.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _eval_det(s, J, node, rate, offs, lens, alpha):
    rs = 0.5 * rate[s]
    best = np.inf
    bm = -1
    for m in range(26):
        t = s + offs[m]
        nt = node[t]
        if nt == np.inf:
            continue
        jt = J[t]
        if jt == np.inf:
            continue
        v = nt + lens[m] * (rs + 0.5 * rate[t]) + alpha * jt
        if v < best:
            best = v
            bm = m
    return best, bm


@numba.njit(cache=True, inline="always")
def _eval_slip(s, J, node, rate, offs, lens, alpha, p, crash, slip_tab, slip_cnt, out):
    """Expected cost of each commanded move with slip; returns (best, argmin move).

    The slip outcomes of move m are the cells of the 3x3x3 block around s adjacent to m's
    target, except s and the target: their sum is a box sum, computed separably (3 x 27 adds)
    instead of move by move. ``out`` is scratch of >= 108 floats.
    """
    rs = 0.5 * rate[s]
    # out[0:27]: outcome value of landing on block cell f = 9(dk+1) + 3(di+1) + (dj+1); centre 0
    for v in range(26):
        t = s + offs[v]
        nt = node[t]
        f = v if v < 13 else v + 1
        if nt == np.inf:
            out[f] = crash
        else:
            out[f] = nt + lens[v] * (rs + 0.5 * rate[t]) + alpha * J[t]
    out[13] = 0.0
    # box sums along j, then i, then k; range r = 0: {-1, 0}, 1: {-1, 0, 1}, 2: {0, 1}
    for x in range(9):
        o = 27 + 3 * x
        a0, a1, a2 = out[3 * x], out[3 * x + 1], out[3 * x + 2]
        out[o] = a0 + a1
        out[o + 2] = a1 + a2
        out[o + 1] = out[o] + a2
    for k in range(3):
        for r in range(3):
            a0 = out[27 + 9 * k + r]
            a1 = out[27 + 9 * k + 3 + r]
            a2 = out[27 + 9 * k + 6 + r]
            o = 54 + 9 * k + r
            out[o] = a0 + a1
            out[o + 6] = a1 + a2
            out[o + 3] = out[o] + a2
    for q in range(9):
        a0, a1, a2 = out[54 + q], out[63 + q], out[72 + q]
        out[81 + q] = a0 + a1
        out[99 + q] = a1 + a2
        out[90 + q] = out[81 + q] + a2
    best = np.inf
    bm = -1
    for m in range(26):
        if node[s + offs[m]] == np.inf:
            continue
        f = m if m < 13 else m + 1
        q = (1.0 - p) * out[f] + p * (out[81 + f] - out[f]) / slip_cnt[m]
        if q < best:
            best = q
            bm = m
    return best, bm


@numba.njit(cache=True, inline="always")
def _directions(order):
    """Sweep order 0..7 -> whether k, i, j run upwards (bits 2, 1, 0 clear)."""
    return (order & 4) == 0, (order & 2) == 0, (order & 1) == 0


@numba.njit(cache=True)
def _sweeps(J, pol, dirty, acc, node, rate, offs, lens, alpha, tol, goal, shape, max_sweeps,
            first_order, stochastic, p, crash, slip_tab, slip_cnt):
    """Gauss-Seidel sweeps over dirty cells in alternating orders; returns (sweeps, updates, n_dirty)."""
    nzp, nyp, nxp = shape[0], shape[1], shape[2]
    sx = nxp
    syx = nyp * nxp
    n_dirty = 0
    for s in range(J.size):
        if dirty[s]:
            n_dirty += 1
    out = np.empty(108)
    sweeps = 0
    updates = 0
    order = first_order
    while n_dirty > 0 and sweeps < max_sweeps:
        fk, fi, fj = _directions(order)
        for kk in range(1, nzp - 1):
            k = kk if fk else nzp - 1 - kk
            for ii in range(1, nyp - 1):
                i = ii if fi else nyp - 1 - ii
                base = k * syx + i * sx
                for jj in range(1, nxp - 1):
                    j = jj if fj else nxp - 1 - jj
                    s = base + j
                    if dirty[s] == 0:
                        continue
                    dirty[s] = 0
                    n_dirty -= 1
                    if s == goal or node[s] == np.inf:
                        continue
                    old = J[s]
                    if stochastic:
                        best, bm = _eval_slip(s, J, node, rate, offs, lens, alpha, p, crash,
                                              slip_tab, slip_cnt, out)
                        if best == old:
                            pol[s] = bm
                            continue
                        if best == np.inf or old == np.inf:
                            d = np.inf
                        else:
                            d = abs(best - old)
                    else:
                        best, bm = _eval_det(s, J, node, rate, offs, lens, alpha)
                        if not best < old:
                            continue
                        d = old - best
                    J[s] = best
                    pol[s] = bm
                    updates += 1
                    a = acc[s] + d
                    if a > tol:
                        acc[s] = 0.0
                        for m in range(26):
                            t = s + offs[m]
                            if dirty[t] == 0 and node[t] != np.inf and t != goal:
                                dirty[t] = 1
                                n_dirty += 1
                    else:
                        acc[s] = a
        sweeps += 1
        order = (order + 1) & 7
    return sweeps, updates, n_dirty


@numba.njit(cache=True, inline="always")
def _improve(J, pol, t, m, cand, goal):
    """Push relaxation of cell ``t`` through move ``m`` (from t to the pushing cell): True if it won."""
    if cand < J[t] and t != goal:
        J[t] = cand
        pol[t] = 25 - m
        return True
    return False


@numba.njit(cache=True)
def _push_sweeps(J, pol, active, node, rate, offs, mv, hlens, alpha, goal, shape, max_sweeps, first_order,
                 scan, stop_frac, box):
    """Deterministic Gauss-Seidel sweeps in push form: an active cell relaxes its 26 predecessors.

    Forbidden cells (and the padding) hold J = -inf so no relaxation can touch them. Each sweep
    only visits the bounding box of the cells activated by the previous one (a local repair
    stays local). Active cells must lie in ``scan`` = (k0, k1, i0, i1, j0, j1), padded indices,
    inclusive. Stops early after a sweep that set fewer than ``stop_frac`` times the values the
    busiest sweep set (0: never). Writes the padded inclusive box of the cells left active into
    ``box`` (6,). Returns (sweeps, updates, n_active).
    """
    nzp, nyp, nxp = shape[0], shape[1], shape[2]
    sx = nxp
    syx = nyp * nxp
    n_active = 0
    k0, k1, i0, i1, j0, j1 = nzp, -1, nyp, -1, nxp, -1
    for k in range(max(scan[0], 1), min(scan[1], nzp - 2) + 1):
        for i in range(max(scan[2], 1), min(scan[3], nyp - 2) + 1):
            base = k * syx + i * sx
            for j in range(max(scan[4], 1), min(scan[5], nxp - 2) + 1):
                if active[base + j]:
                    n_active += 1
                    k0, k1 = min(k0, k), max(k1, k)
                    i0, i1 = min(i0, i), max(i1, i)
                    j0, j1 = min(j0, j), max(j1, j)
    sweeps = 0
    updates = 0
    busiest = 0
    order = first_order
    while n_active > 0 and sweeps < max_sweeps:
        before = updates
        fk, fi, fj = _directions(order)
        nk0, nk1, ni0, ni1, nj0, nj1 = nzp, -1, nyp, -1, nxp, -1
        # The visited box grows in the sweep direction as cells ahead are activated, so a
        # front crosses the grid in one sweep; cells activated behind wait for the next one.
        k = k0 if fk else k1
        while k0 <= k <= k1:
            i = i0 if fi else i1
            while i0 <= i <= i1:
                base = k * syx + i * sx
                j = j0 if fj else j1
                while j0 <= j <= j1:
                    s = base + j
                    if active[s] != 0:
                        active[s] = 0
                        n_active -= 1
                        js = J[s]
                        if js < np.inf and js > -np.inf:
                            b = node[s] + alpha * js
                            rs = rate[s]
                            for m in range(26):
                                t = s + offs[m]
                                if _improve(J, pol, t, m, b + hlens[m] * (rs + rate[t]), goal):
                                    updates += 1
                                    if active[t] == 0:
                                        active[t] = 1
                                        n_active += 1
                                        tk, ti, tj = k + mv[m, 0], i + mv[m, 1], j + mv[m, 2]
                                        nk0, nk1 = min(nk0, tk), max(nk1, tk)
                                        ni0, ni1 = min(ni0, ti), max(ni1, ti)
                                        nj0, nj1 = min(nj0, tj), max(nj1, tj)
                                        if fk:
                                            k1 = max(k1, tk)
                                        else:
                                            k0 = min(k0, tk)
                                        if fi:
                                            i1 = max(i1, ti)
                                        else:
                                            i0 = min(i0, ti)
                                        if fj:
                                            j1 = max(j1, tj)
                                        else:
                                            j0 = min(j0, tj)
                    j = j + 1 if fj else j - 1
                i = i + 1 if fi else i - 1
            k = k + 1 if fk else k - 1
        k0, k1, i0, i1, j0, j1 = nk0, nk1, ni0, ni1, nj0, nj1
        sweeps += 1
        order = (order + 1) & 7
        busiest = max(busiest, updates - before)
        if updates - before < stop_frac * busiest:
            break
    box[0], box[1], box[2], box[3], box[4], box[5] = k0, k1, i0, i1, j0, j1
    return sweeps, updates, n_active


@numba.njit(cache=True)
def _residual(J, node, rate, offs, lens, alpha, goal, stochastic, p, crash, slip_tab, slip_cnt):
    out = np.empty(108)
    worst = 0.0
    for s in range(J.size):
        if s == goal or node[s] == np.inf:
            continue
        if stochastic:
            best, _ = _eval_slip(s, J, node, rate, offs, lens, alpha, p, crash, slip_tab, slip_cnt, out)
        else:
            best, _ = _eval_det(s, J, node, rate, offs, lens, alpha)
        old = J[s]
        if best == np.inf and old == np.inf:
            continue
        if best == np.inf or old == np.inf:
            return np.inf
        d = abs(best - old)
        if d > worst:
            worst = d
    return worst


@numba.njit(cache=True, inline="always")
def _activate_neighbours(s, offs, node, active):
    """Flag the free (``node < inf``) neighbours of cell ``s`` active."""
    for m in range(26):
        t = s + offs[m]
        if node[t] != np.inf:
            active[t] = 1


@numba.njit(cache=True, inline="always")
def _apply_change(s, a, b, J, pol, active, node, offs, stochastic, crash):
    """Cell ``s``'s entry cost went from ``b`` to ``a``: fix its stored value, activate it and its
    free neighbours (forbidden: J = -inf, no policy; newly free: J = crash cost with slip, else +inf)."""
    if a == np.inf:
        J[s] = -np.inf
        pol[s] = -1
    elif b == np.inf and stochastic:
        J[s] = crash
    elif b == np.inf:
        J[s] = np.inf
    if a != np.inf:
        active[s] = 1
    _activate_neighbours(s, offs, node, active)


@numba.njit(cache=True)
def _invalidate(seeds, pol, offs, J, reset, active, node, shape):
    """Reset the cells whose stored greedy chain runs through a seed (a cell whose cost rose).

    Breadth-first over the reversed policy tree: t depends on s when t's move leads to s.
    Sets J = +inf and policy = -1 on them, flags them in ``reset``, activates them and their
    neighbours; returns (their number, padded bounding box (k0, k1, i0, i1, j0, j1) of those).
    """
    syx = shape[1] * shape[2]
    sx = shape[2]
    bb = np.array([shape[0], -1, shape[1], -1, shape[2], -1], np.int64)
    queue = np.empty(J.size, np.int64)
    tail = 0
    for s in seeds:
        if reset[s] == 0:
            reset[s] = 1
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        s = queue[head]
        head += 1
        for m in range(26):
            t = s + offs[m]
            if reset[t] == 0 and pol[t] == 25 - m:
                reset[t] = 1
                queue[tail] = t
                tail += 1
    for q in range(tail):
        s = queue[q]
        k = s // syx
        i = (s - k * syx) // sx
        j = s - k * syx - i * sx
        bb[0], bb[1] = min(bb[0], k - 1), max(bb[1], k + 1)
        bb[2], bb[3] = min(bb[2], i - 1), max(bb[3], i + 1)
        bb[4], bb[5] = min(bb[4], j - 1), max(bb[5], j + 1)
        if node[s] != np.inf:
            J[s] = np.inf
            pol[s] = -1
            active[s] = 1
        _activate_neighbours(s, offs, node, active)
    return tail, bb


@numba.njit(cache=True)
def _diff(node, rate, onode, orate, offs, Jold, polold, stochastic, crash):
    """Copy the old field and policy; mark changed cells and their neighbours active.

    Returns (J, policy, active, seeds = flat indices of cells whose cost rose, number changed).
    """
    n = node.size
    J = Jold.copy()
    pol = polold.copy()
    active = np.zeros(n, np.uint8)
    seeds = np.empty(n, np.int64)
    ns = 0
    changed = 0
    for s in range(n):
        a = node[s]
        b = onode[s]
        ra = rate[s]
        rb = orate[s]
        rose = a > b or ra > rb
        if not (rose or a < b or ra < rb):
            continue
        changed += 1
        if rose:
            seeds[ns] = s
            ns += 1
        _apply_change(s, a, b, J, pol, active, node, offs, stochastic, crash)
    return J, pol, active, seeds[:ns], changed


@numba.njit(cache=True)
def _diff_inplace(node, rate, node_p, rate_p, offs, J, pol, active, stochastic, crash, box):
    """:func:`_diff` without copies: write the new (nz, ny, nx) fields into the old padded ones.

    Only the cells inside ``box`` = (k0, k1, i0, i1, j0, j1) (half-open) are compared.
    Returns (seeds, number changed, min free node, min free rate, max free node, max free rate,
    any bad value), the extremes over the changed cells.
    """
    nz, ny, nx = node.shape
    nyp, nxp = ny + 2, nx + 2
    seeds = np.empty(1024, np.int64)
    ns = 0
    changed = 0
    mn = np.inf
    mr = np.inf
    xn = -np.inf
    xr = -np.inf
    bad = False
    for k in range(box[0], box[1]):
        for i in range(box[2], box[3]):
            base = ((k + 1) * nyp + i + 1) * nxp + 1
            nrow = node[k, i]
            rrow = rate[k, i]
            for j in range(box[4], box[5]):
                s = base + j
                a = nrow[j]
                b = node_p[s]
                ra = rrow[j]
                rb = rate_p[s]
                if a == b and ra == rb:
                    continue  # unchanged (and validated when it was first solved)
                if np.isnan(a) or a == -np.inf or np.isnan(ra):
                    bad = True
                elif a != np.inf:
                    mn = min(mn, a)
                    mr = min(mr, ra)
                    xn = max(xn, a)
                    xr = max(xr, ra)
                rose = a > b or ra > rb
                if not (rose or a < b or ra < rb):
                    continue
                changed += 1
                node_p[s] = a
                rate_p[s] = ra
                if rose:
                    if ns == seeds.size:
                        grown = np.empty(2 * ns, np.int64)
                        grown[:ns] = seeds
                        seeds = grown
                    seeds[ns] = s
                    ns += 1
                _apply_change(s, a, b, J, pol, active, node_p, offs, stochastic, crash)
    return seeds[:ns], changed, mn, mr, xn, xr, bad


@numba.njit(cache=True)
def _pad_fields(node, rate, cell):
    """Padded flat copies (border forbidden), the cold start value field and field statistics.

    Returns (node_p, rate_p, J0 = -inf where forbidden else +inf, min and max of the free node
    and rate, roughness (see :func:`_roughness`, from every 4th row), any bad value).
    """
    nz, ny, nx = node.shape
    nyp, nxp = ny + 2, nx + 2
    n = (nz + 2) * nyp * nxp
    node_p = np.empty(n)
    rate_p = np.empty(n)
    J = np.empty(n)
    mn = np.inf
    mr = np.inf
    xn = -np.inf
    xr = -np.inf
    num = 0.0
    den = 0.0
    bad = False
    for kp in range(nz + 2):
        for ip in range(nyp):
            base = (kp * nyp + ip) * nxp
            if kp == 0 or kp == nz + 1 or ip == 0 or ip == ny + 1:
                for jp in range(nxp):
                    node_p[base + jp] = np.inf
                    rate_p[base + jp] = 0.0
                    J[base + jp] = -np.inf
                continue
            k, i = kp - 1, ip - 1
            node_p[base] = np.inf
            rate_p[base] = 0.0
            J[base] = -np.inf
            node_p[base + nxp - 1] = np.inf
            rate_p[base + nxp - 1] = 0.0
            J[base + nxp - 1] = -np.inf
            sample = (i & 3) == 0
            qprev = np.inf
            for j in range(nx):
                a = node[k, i, j]
                r = rate[k, i, j]
                s = base + j + 1
                node_p[s] = a
                rate_p[s] = r
                if a == np.inf:
                    J[s] = -np.inf
                    qprev = np.inf
                    continue
                J[s] = np.inf
                if np.isnan(a) or a == -np.inf or np.isnan(r):
                    bad = True
                    continue
                mn = min(mn, a)
                mr = min(mr, r)
                xn = max(xn, a)
                xr = max(xr, r)
                if sample:
                    q = a + cell * r
                    if qprev != np.inf:
                        num += abs(q - qprev)
                        den += abs(q) + abs(qprev)
                    qprev = q
    rough = 2.0 * num / den if den > 0 else 0.0
    return node_p, rate_p, J, mn, mr, xn, xr, rough, bad
