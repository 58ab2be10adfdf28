"""Tactical planner: dynamic programming over the 26-connected risk map (paper §4, REFERENCE.md §4).

Problem (a Markov decision problem on the voxel grid of :mod:`uavnav.grid`):

* states: the cells ``s = (k, i, j)`` of the risk map, layout ``(nz, ny, nx)``;
* controls: the 26 neighbour moves ``u`` (faces, edges and corners);
* transition cost, a weighted sum of separate objectives (see :class:`WeightedSum`)::

      c(s_i, s_j; u) = node(s_j) + ||s_j - s_i|| * (rate(s_i) + rate(s_j)) / 2

  where every :class:`Objective` contributes a *node* field (cost units charged on entering a
  cell; ``+inf`` = forbidden) and/or a *rate* field (cost units per metre flown through a
  cell, charged as the mean of the two cells times the step length, the convention of
  scikit-image's ``MCP_Geometric``). The paper's terms are:

  - (i)   risk ``k_r * R``, infinite above the risk threshold            (:class:`RiskObjective`)
  - (ii)  length ``k_l * ||s_j - s_i||``                                 (:class:`LengthObjective`)
  - (iii) altitude ``k_h * |h - agl|``, h = height above ground          (:class:`AltitudeObjective`)
  - (iv)  exploration gain ``-k_e * g(R)``, g = 1 at R = 0.5             (:class:`ExplorationObjective`)
  - (v)   ``k_t * distance to the strategic leg``                        (:class:`LegDistanceObjective`)

  Terms (i), (iii)-(v) are per-cell quantities (:class:`CellTerm`) charged in one of two forms:
  ``per="metre"`` (default) as a rate, i.e. the line integral of the cell field along the move
  (mean of both cells x step length), or ``per="cell"``, once per cell entered, ``k * f(s_j)``,
  the paper's literal per-transition form. The per-metre form is the default because the
  per-cell form lets a diagonal move buy up to sqrt(3) cells of progress for the price of one,
  so strong per-cell terms make paths zig-zag along diagonals.
  Cost units are "metres of flight" (``k_l = 1``: one unit per metre). Per-metre form: ``k_r``
  per metre flown at R = 1, ``k_h`` per metre flown per metre of altitude error, ``k_e`` per
  metre flown in an unexplored cell, ``k_t`` per metre flown per metre from the leg. Per-cell
  form: the same quantities per cell entered. Defaults: :data:`DEFAULT_WEIGHTS`.
* discount ``0 < alpha <= 1`` (``alpha = 1``: a stochastic shortest-path problem, which needs
  every transition cost positive); the goal cell is absorbing at zero cost.
* optional slip ``p``: the commanded move ``u`` lands on its target with probability ``1 - p``
  and, with probability ``p``, on one of the other neighbours of ``s_i`` adjacent to the target
  (uniformly). A commanded move into a forbidden cell is not allowed; a *slip* into a forbidden
  cell (or out of the grid) ends the episode with the terminal ``crash_cost``.

Bellman's equation ``J(s) = min_u sum_s' P(s'|s,u) [c(s,s';u) + alpha J(s')]`` is solved by value
iteration with Gauss-Seidel sweeps in the 8 alternating orders of (k, i, j) (the fast-sweeping
scheme), compiled with numba, visiting only cells whose neighbourhood changed:

* deterministic moves (no slip): sweeps in *push* form — a cell whose value dropped relaxes its
  26 predecessors — over the bounding box of the active cells, grown in the sweep direction so a
  front crosses the grid in one sweep. This is an exact label-correcting shortest-path method:
  it stops when nothing changes, at the exact fixed point (Bellman residual 0; ``tol = 0``).
  Started from J = +inf except the goal.
* slip: sweeps in *pull* form (each dirty cell evaluates its 26 expected move costs; slip sums
  are separable 3x3x3 box sums), started from above (J = crash cost), which converges much
  faster than climbing up from the deterministic field. Stopping rule (documented residual):
  every change of a cell's value is accumulated until it exceeds ``tol`` and only then
  propagated to the neighbours; the solver stops when no cell is dirty. At that point every
  cell's Bellman residual ``|J(s) - (T J)(s)|`` is at most ``alpha * tol`` (T is a max-norm
  non-expansion and each neighbour's unpropagated change is <= tol); :func:`bellman_residual`
  checks it.

The greedy policy (index into :func:`moves`) is stored with the field; the path is read off it.

Warm start (:func:`solve` with ``warm=``, optionally ``inplace=True`` and ``changed_box=``):
cells whose stored greedy chain crosses a cell whose cost went up are reset (their old value is
no longer achievable; found by a breadth-first walk of the reversed policy tree), cells next to
any change are activated, and the sweeps repair only what changed — for a local change a small
fraction of a cold solve, with exactly the cold solve's field (see ``benchmarks/bench_tactical.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numba
import numpy as np

from uavnav.errors import InputError, NoPathError
from uavnav.grid import GridSpec

INF = np.inf

# ---------------------------------------------------------------------------------------------
# moves

_MOVES = np.array(
    [(dk, di, dj) for dk in (-1, 0, 1) for di in (-1, 0, 1) for dj in (-1, 0, 1)
     if (dk, di, dj) != (0, 0, 0)],
    dtype=np.int64,
)  # (26, 3) (dk, di, dj)


def moves() -> np.ndarray:
    """The 26 neighbour moves as (26, 3) integer (dk, di, dj); the policy stores indices into it."""
    return _MOVES.copy()


def _slip_table() -> tuple[np.ndarray, np.ndarray]:
    """For each commanded move m, the other moves v whose target is adjacent to m's target."""
    table = np.full((26, 26), -1, np.int64)
    count = np.zeros(26, np.int64)
    for m in range(26):
        n = 0
        for v in range(26):
            if v != m and np.max(np.abs(_MOVES[v] - _MOVES[m])) <= 1:
                table[m, n] = v
                n += 1
        count[m] = n
    return table, count


_SLIP_TABLE, _SLIP_COUNT = _slip_table()


# ---------------------------------------------------------------------------------------------
# objectives


@dataclass
class PlanContext:
    """What the objectives may look at.

    Attributes
    ----------
    risk : ndarray (nz, ny, nx) float
        Occupancy probability R of each cell (eq. 4 posterior).
    spec : GridSpec
        Geometry (cell size in metres, CRS, altitudes AMSL).
    ground : ndarray (ny, nx) float
        Terrain elevation per column, metres AMSL (see :func:`ground_from_prior` when absent).
    """

    risk: np.ndarray
    spec: GridSpec
    ground: np.ndarray

    def __post_init__(self):
        self.risk = np.asarray(self.risk)
        if self.risk.shape != self.spec.shape:
            raise InputError(f"risk array {self.risk.shape} does not match grid {self.spec.shape}")
        self.ground = np.asarray(self.ground, dtype=float)
        if self.ground.shape != self.spec.shape[1:]:
            raise InputError(f"ground array {self.ground.shape} does not match grid {self.spec.shape[1:]}")


@dataclass
class CostFields:
    """Per-cell cost fields read by the solver (which never knows which terms made them).

    node : (nz, ny, nx) float64, cost charged on entering a cell, +inf = forbidden.
    rate : (nz, ny, nx) float64, cost per metre flown through a cell (mean of both cells x step).
    """

    node: np.ndarray
    rate: np.ndarray


class Objective:
    """One cost term. Subclasses return unweighted ``node`` and/or ``rate`` fields (or None)."""

    def node(self, ctx: PlanContext) -> np.ndarray | None:  # pragma: no cover - interface
        return None

    def rate(self, ctx: PlanContext) -> np.ndarray | None:  # pragma: no cover - interface
        return None


class CellTerm(Objective):
    """A term given by a per-cell quantity ``value(ctx)`` (and optionally forbidden cells).

    ``per = "metre"`` (default): charged per metre flown, as the mean of the two cells times the
    step length (the line integral of the cell field between the centres; no bias between face
    and diagonal moves). ``per = "cell"``: charged once per cell entered, ``value(s_j)``, the
    paper's literal per-transition form (a diagonal move then buys up to 1.7 cells of progress for
    the price of one, so strong per-cell terms favour zig-zag diagonal paths).
    """

    per = "metre"

    def value(self, ctx) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def forbidden(self, ctx) -> np.ndarray | None:
        return None

    def node(self, ctx):
        bad = self.forbidden(ctx)
        v = self.value(ctx) if self.per == "cell" else None
        if bad is None:
            return v
        base = np.zeros(ctx.spec.shape) if v is None else v
        return np.where(bad, INF, base)

    def rate(self, ctx):
        return self.value(ctx) if self.per == "metre" else None


def _check_per(per: str) -> str:
    if per not in ("metre", "cell"):
        raise InputError(f"cost form must be 'metre' or 'cell', got {per!r}")
    return per


class RiskObjective(CellTerm):
    """(i) risk ``R(s)``; forbidden (+inf) where ``R > threshold`` (or not finite)."""

    def __init__(self, threshold: float = 0.8, per: str = "metre"):
        if not 0.0 < threshold <= 1.0:
            raise InputError(f"risk threshold must be in (0, 1], got {threshold}")
        self.threshold = threshold
        self.per = _check_per(per)

    def value(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return np.where(np.isfinite(r), np.clip(r, 0.0, 1.0), 1.0)

    def forbidden(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return (r > self.threshold) | ~np.isfinite(r)


class LengthObjective(Objective):
    """(ii) path length: 1 cost unit per metre, i.e. ``||s_j - s_i||`` per move."""

    def node(self, ctx):
        return None

    def rate(self, ctx):
        return np.ones(ctx.spec.shape)


class AltitudeObjective(CellTerm):
    """(iii) ``|height above ground - agl|`` (metres) of the cell; zero at ``agl``."""

    def __init__(self, agl: float, per: str = "metre"):
        self.agl = float(agl)
        self.per = _check_per(per)

    def value(self, ctx):
        hag = ctx.spec.z_centers()[:, None, None] - ctx.ground[None]
        dev = np.abs(hag - self.agl)
        return np.where(np.isfinite(dev), dev, 0.0)


class ExplorationObjective(CellTerm):
    """(iv) gain on unexplored cells: ``-g(R)``, ``g = max(0, 1 - |R - 0.5| / band)``."""

    def __init__(self, band: float = 0.1, per: str = "metre"):
        self.band = float(band)
        self.per = _check_per(per)

    def value(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return -np.clip(1.0 - np.abs(r - 0.5) / self.band, 0.0, 1.0)


class LegDistanceObjective(CellTerm):
    """(v) distance (metres) from the cell centre to the strategic leg segment ``a -> b`` (map x, y, z)."""

    def __init__(self, a, b, per: str = "metre"):
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float)
        self.per = _check_per(per)

    def value(self, ctx):
        s = ctx.spec
        zc, yc, xc = np.meshgrid(s.z_centers(), s.y_centers(), s.x_centers(), indexing="ij")
        p = np.stack([xc, yc, zc], axis=-1)
        d = self.b - self.a
        dd = float(d @ d)
        t = np.zeros(p.shape[:-1]) if dd == 0 else np.clip(((p - self.a) @ d) / dd, 0.0, 1.0)
        return np.linalg.norm(p - (self.a + t[..., None] * d), axis=-1)


class CellRateObjective(Objective):
    """A user-given per-metre cost field (``MCP_Geometric``'s convention); +inf or NaN = forbidden."""

    def __init__(self, costs: np.ndarray):
        self.costs = np.asarray(costs, dtype=float)

    def node(self, ctx):
        bad = ~np.isfinite(self.costs) | (self.costs < 0)
        return np.where(bad, INF, 0.0)

    def rate(self, ctx):
        c = self.costs
        return np.where(np.isfinite(c) & (c >= 0), c, 0.0)


class WeightedSum:
    """Combine objectives: ``node = sum w * node_term``, ``rate = sum w * rate_term``.

    A term's +inf cells stay forbidden whatever its weight (a hard constraint is not a cost).
    """

    def __init__(self, terms: list[tuple[float, Objective]]):
        self.terms = [(float(w), o) for w, o in terms]

    def fields(self, ctx: PlanContext) -> CostFields:
        node = np.zeros(ctx.spec.shape)
        rate = np.zeros(ctx.spec.shape)
        for w, obj in self.terms:
            n = obj.node(ctx)
            if n is not None:
                inf = np.isposinf(n)
                if w != 0.0:
                    node += np.where(inf, 0.0, w * n)
                node[inf] = INF
            r = obj.rate(ctx)
            if r is not None and w != 0.0:
                rate += w * r
        return CostFields(node=node, rate=rate)


DEFAULT_WEIGHTS = {
    # per metre flown: k_r per unit risk, k_h per metre of altitude error, k_e per metre in
    # unexplored cells, k_t per metre of distance from the leg (k_l = 1: cost unit = 1 m)
    "metre": {"k_r": 5.0, "k_l": 1.0, "k_h": 0.05, "k_e": 0.0, "k_t": 0.0},
    # per cell entered (the paper's per-transition form)
    "cell": {"k_r": 20.0, "k_l": 1.0, "k_h": 0.5, "k_e": 0.0, "k_t": 0.0},
}


def tactical_objective(*, threshold: float = 0.8, agl: float | None = None, k_r: float | None = None,
                       k_l: float | None = None, k_h: float | None = None, k_e: float | None = None,
                       k_t: float | None = None, leg: tuple[np.ndarray, np.ndarray] | None = None,
                       explore_band: float = 0.1, per: str = "metre") -> WeightedSum:
    """The paper's weighted sum of terms (i)-(v); weights default to :data:`DEFAULT_WEIGHTS` [per]."""
    w = dict(DEFAULT_WEIGHTS[_check_per(per)])
    for name, v in (("k_r", k_r), ("k_l", k_l), ("k_h", k_h), ("k_e", k_e), ("k_t", k_t)):
        if v is not None:
            w[name] = float(v)
    terms: list[tuple[float, Objective]] = [(w["k_r"], RiskObjective(threshold, per)),
                                           (w["k_l"], LengthObjective())]
    if w["k_h"] and agl is not None:
        terms.append((w["k_h"], AltitudeObjective(agl, per)))
    if w["k_e"]:
        terms.append((w["k_e"], ExplorationObjective(explore_band, per)))
    if w["k_t"] and leg is not None:
        terms.append((w["k_t"], LegDistanceObjective(*leg, per=per)))
    return WeightedSum(terms)


def ground_from_prior(prior: np.ndarray, spec: GridSpec, level: float = 0.5) -> np.ndarray:
    """Terrain estimate per column (m AMSL): top face of the highest cell with prior > ``level``.

    Columns with no such cell get ``spec.z_bottom``. Used when the risk map carries no ground.
    """
    occ = np.asarray(prior) > level
    any_occ = occ.any(axis=0)
    top = spec.nz - 1 - np.argmax(occ[::-1], axis=0)
    return np.where(any_occ, spec.z_bottom + (top + 1) * spec.cell, spec.z_bottom).astype(float)


# ---------------------------------------------------------------------------------------------
# numba kernels (padded layout: one forbidden cell of border on every side, flat C order)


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
        fk = (order & 4) == 0
        fi = (order & 2) == 0
        fj = (order & 1) == 0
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


@numba.njit(cache=True)
def _push_sweeps(J, pol, active, node, rate, offs, mv, hlens, alpha, goal, shape, max_sweeps, first_order,
                 scan):
    """Deterministic Gauss-Seidel sweeps in push form: an active cell relaxes its 26 predecessors.

    Forbidden cells (and the padding) hold J = -inf so no relaxation can touch them. Each sweep
    only visits the bounding box of the cells activated by the previous one (a local repair
    stays local). Active cells must lie in ``scan`` = (k0, k1, i0, i1, j0, j1), padded indices,
    inclusive. Returns (sweeps, updates, n_active).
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
    order = first_order
    while n_active > 0 and sweeps < max_sweeps:
        fk = (order & 4) == 0
        fi = (order & 2) == 0
        fj = (order & 1) == 0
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
                                cand = b + hlens[m] * (rs + rate[t])
                                if cand < J[t] and t != goal:
                                    J[t] = cand
                                    pol[t] = 25 - m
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
        for m in range(26):
            t = s + offs[m]
            if node[t] != np.inf:
                active[t] = 1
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
        inc = a > b or ra > rb
        if not (inc or a < b or ra < rb):
            continue
        changed += 1
        if inc:
            seeds[ns] = s
            ns += 1
        if a == np.inf:
            J[s] = -np.inf
            pol[s] = -1
        elif b == np.inf and stochastic:
            J[s] = crash
        elif b == np.inf:
            J[s] = np.inf
        if a != np.inf:
            active[s] = 1
        for m in range(26):
            t = s + offs[m]
            if node[t] != np.inf:
                active[t] = 1
    return J, pol, active, seeds[:ns], changed


@numba.njit(cache=True)
def _diff_inplace(node, rate, node_p, rate_p, offs, J, pol, active, stochastic, crash, box):
    """:func:`_diff` without copies: write the new (nz, ny, nx) fields into the old padded ones.

    Only the cells inside ``box`` = (k0, k1, i0, i1, j0, j1) (half-open) are compared.
    Returns (seeds, number changed, min free node, min free rate, any bad value).
    """
    nz, ny, nx = node.shape
    nyp, nxp = ny + 2, nx + 2
    seeds = np.empty(1024, np.int64)
    ns = 0
    changed = 0
    mn = np.inf
    mr = np.inf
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
                inc = a > b or ra > rb
                if not (inc or a < b or ra < rb):
                    continue
                changed += 1
                node_p[s] = a
                rate_p[s] = ra
                if inc:
                    if ns == seeds.size:
                        grown = np.empty(2 * ns, np.int64)
                        grown[:ns] = seeds
                        seeds = grown
                    seeds[ns] = s
                    ns += 1
                if a == np.inf:
                    J[s] = -np.inf
                    pol[s] = -1
                elif b == np.inf and stochastic:
                    J[s] = crash
                elif b == np.inf:
                    J[s] = np.inf
                if a != np.inf:
                    active[s] = 1
                for m in range(26):
                    t = s + offs[m]
                    if node_p[t] != np.inf:
                        active[t] = 1
    return seeds[:ns], changed, mn, mr, bad


@numba.njit(cache=True)
def _pad_fields(node, rate):
    """Padded flat copies (border forbidden) and (min free node, min free rate, any bad value)."""
    nz, ny, nx = node.shape
    nyp, nxp = ny + 2, nx + 2
    n = (nz + 2) * nyp * nxp
    node_p = np.empty(n)
    rate_p = np.empty(n)
    node_p[:] = np.inf
    rate_p[:] = 0.0
    mn = np.inf
    mr = np.inf
    bad = False
    for k in range(nz):
        for i in range(ny):
            base = ((k + 1) * nyp + i + 1) * nxp + 1
            for j in range(nx):
                a = node[k, i, j]
                r = rate[k, i, j]
                node_p[base + j] = a
                rate_p[base + j] = r
                if np.isnan(a) or a == -np.inf or np.isnan(r):
                    bad = True
                elif a != np.inf:
                    mn = min(mn, a)
                    mr = min(mr, r)
    return node_p, rate_p, mn, mr, bad


# ---------------------------------------------------------------------------------------------
# solver


@dataclass
class Solution:
    """Cost-to-go field and greedy policy of one goal.

    ``J`` (cost units) and ``policy`` (index into :func:`moves`, -1 = none) are padded flat
    arrays; use :meth:`cost_to_go` / :meth:`policy_grid` for (nz, ny, nx) views.
    """

    spec_shape: tuple[int, int, int]
    cell: float
    goal: tuple[int, int, int]
    alpha: float
    slip: float
    crash_cost: float
    tol: float
    J: np.ndarray
    policy: np.ndarray
    node: np.ndarray
    rate: np.ndarray
    sweeps: int
    updates: int
    solve_time: float
    converged: bool
    reset_cells: int = 0
    stats: dict = field(default_factory=dict)

    @property
    def padded_shape(self) -> tuple[int, int, int]:
        nz, ny, nx = self.spec_shape
        return (nz + 2, ny + 2, nx + 2)

    def cost_to_go(self) -> np.ndarray:
        """(nz, ny, nx) float64 optimal expected cost to the goal (+inf: goal unreachable)."""
        J = self.J.reshape(self.padded_shape)[1:-1, 1:-1, 1:-1]
        return np.where(J == -INF, INF, J)  # forbidden cells are stored as -inf internally

    def policy_grid(self) -> np.ndarray:
        return self.policy.reshape(self.padded_shape)[1:-1, 1:-1, 1:-1]

    def flat(self, kij) -> int:
        k, i, j = (int(v) for v in kij)
        _, nyp, nxp = self.padded_shape
        return ((k + 1) * nyp + (i + 1)) * nxp + (j + 1)

    def path_from(self, start) -> np.ndarray:
        """Cells (n, 3) (k, i, j) from ``start`` to the goal following the commanded moves.

        Raises
        ------
        NoPathError
            If the start is forbidden, cannot reach the goal, or the policy cycles.
        """
        start = tuple(int(v) for v in start)
        s = self.flat(start)
        if self.node[s] == INF:
            raise NoPathError(f"start cell {start} is forbidden (risk above threshold)")
        if not np.isfinite(self.J[s]):
            raise NoPathError(f"no safe path from cell {start} to the goal cell {self.goal}: every "
                              "route crosses cells above the risk threshold")
        goal = self.flat(self.goal)
        cells = [start]
        cur = np.array(start)
        for _ in range(self.J.size):
            if s == goal:
                return np.array(cells, dtype=np.int64)
            m = self.policy[s]
            if m < 0:
                raise NoPathError(f"no policy at cell {tuple(cur)}")
            cur = cur + _MOVES[m]
            s = self.flat(cur)
            cells.append(tuple(cur))
        raise NoPathError("the greedy policy cycles (negative costs? lower --k-e or the discount)")


def _offsets(padded_shape) -> np.ndarray:
    _, nyp, nxp = padded_shape
    return (_MOVES[:, 0] * nyp * nxp + _MOVES[:, 1] * nxp + _MOVES[:, 2]).astype(np.int64)


def solve(fields: CostFields, cell: float, goal, *, alpha: float = 1.0, slip: float = 0.0,
          crash_cost: float | None = None, tol: float | None = None, max_sweeps: int = 100000,
          warm: Solution | None = None, inplace: bool = False,
          changed_box: tuple[slice, slice, slice] | None = None) -> Solution:
    """Value iteration (Gauss-Seidel, alternating orders) for the cost-to-go to ``goal``.

    Parameters
    ----------
    fields : CostFields
        ``node`` and ``rate`` (nz, ny, nx) from :meth:`WeightedSum.fields`.
    cell : float
        Cell size, metres (step lengths are ``cell * {1, sqrt 2, sqrt 3}``).
    goal : (k, i, j)
        Absorbing goal cell.
    alpha : float
        Discount, 0 < alpha <= 1.
    slip : float
        Probability 0 <= p < 1 that a move lands in a neighbour of its target.
    crash_cost : float, optional
        Terminal cost of slipping into a forbidden cell or off the grid (only with slip). Default:
        the larger of 2 x the largest finite deterministic cost-to-go and 10 x the cost of flying
        the grid's diagonal at the cheapest rate: more than any path, so the policy keeps a
        margin wherever one exists.
    tol : float, optional
        Residual tolerance in cost units (see module docstring). Default 0 (exact) without
        slip; with slip ``1e-4`` of the cheapest face move (``1e-4 * cell * min rate``).
    warm : Solution, optional
        A previous solution for the same goal, grid, alpha and slip; repaired instead of solved
        from scratch.
    inplace : bool
        With ``warm``: reuse (and overwrite) its arrays instead of copying them, so a local
        change costs one pass over the fields plus the repair. ``warm`` must not be used after.
    changed_box : (slice, slice, slice), optional
        With ``warm`` and ``inplace``: the caller's promise that the fields differ from
        ``warm``'s only inside this (k, i, j) box (e.g. the camera frustum's sub-block), so
        nothing outside it is even read.

    Returns
    -------
    Solution
    """
    node = np.asarray(fields.node, dtype=float)
    rate = np.asarray(fields.rate, dtype=float)
    shape = node.shape
    if rate.shape != shape or node.ndim != 3:
        raise InputError(f"cost fields must be (nz, ny, nx) of one shape, got {node.shape} and {rate.shape}")
    if not 0.0 < alpha <= 1.0:
        raise InputError(f"discount must be in (0, 1], got {alpha}")
    if not 0.0 <= slip < 1.0:
        raise InputError(f"slip probability must be in [0, 1), got {slip}")
    goal = tuple(int(v) for v in goal)
    if not all(0 <= g < n for g, n in zip(goal, shape, strict=True)):
        raise InputError(f"goal cell {goal} outside the grid {shape}")
    if not np.isfinite(node[goal]):
        raise NoPathError(f"goal cell {goal} lies in an obstacle (cost infinite: risk above threshold)")
    t0 = time.perf_counter()
    stochastic = slip > 0.0
    pshape = (shape[0] + 2, shape[1] + 2, shape[2] + 2)
    offs = _offsets(pshape)
    if warm is not None:
        if warm.spec_shape != shape or warm.goal != goal or warm.alpha != alpha or warm.slip != slip:
            raise InputError("warm start needs the same grid, goal, discount and slip")
    if warm is not None and inplace:
        node_p, rate_p, J, pol = warm.node, warm.rate, warm.J, warm.policy
        active = np.zeros(J.size, np.uint8)
        crash = warm.crash_cost
        if changed_box is None:
            box = np.array([0, shape[0], 0, shape[1], 0, shape[2]], np.int64)
        else:
            box = np.array([v for sl, n in zip(changed_box, shape, strict=True) for v in sl.indices(n)[:2]],
                           np.int64)
        seeds, nchanged, mn, mr, bad = _diff_inplace(node, rate, node_p, rate_p, offs, J, pol, active,
                                                     stochastic, float(crash), box)
        # padded, inclusive, one cell of margin: where the diff may have activated cells
        scan = np.array([box[0], box[1] + 1, box[2], box[3] + 1, box[4], box[5] + 1], np.int64)
        # unchanged cells were checked by the previous solve: combine with its minima
        mn = min(mn, warm.stats.get("min_node", mn))
        mr = min(mr, warm.stats.get("min_rate", mr))
    else:
        node_p, rate_p, mn, mr, bad = _pad_fields(node, rate)
    if bad:
        raise InputError("cost fields contain NaN or -inf")
    if alpha == 1.0:
        # cheapest conceivable move: the cheapest node plus the cheapest rate over a step
        if not mn + (cell if mr >= 0 else cell * np.sqrt(3.0)) * mr > 0:
            raise InputError("with discount 1 every move must cost > 0; the exploration gain (k_e) is "
                             "too strong for the other weights: lower k_e or use a discount < 1")
    if tol is None:
        # 1e-4 of the cheapest face move: far below the cost differences that pick a path
        scale = max(cell * abs(mr) if np.isfinite(mr) else 0.0, abs(mn) if np.isfinite(mn) else 0.0, 1e-9)
        tol = 1e-4 * scale if stochastic else 0.0
    lens = cell * np.sqrt((_MOVES**2).sum(axis=1)).astype(np.float64)
    gflat = ((goal[0] + 1) * pshape[1] + goal[1] + 1) * pshape[2] + goal[2] + 1
    if not (warm is not None and inplace):
        scan = np.array([0, pshape[0], 0, pshape[1], 0, pshape[2]], np.int64)
    reset = 0
    stats: dict = {"min_node": float(mn), "min_rate": float(mr)}
    if warm is not None:
        if not inplace:
            crash = warm.crash_cost
            J, pol, active, seeds, nchanged = _diff(node_p, rate_p, warm.node, warm.rate, offs, warm.J,
                                                    warm.policy, stochastic, float(crash))
        if not stochastic and seeds.size:
            # Values of cells whose greedy chain meets a dearer cell are no longer upper bounds.
            reset, rbox = _invalidate(seeds, pol, offs, J, np.zeros(J.size, np.uint8), active, node_p,
                                      np.array(pshape, np.int64))
            if changed_box is not None and inplace:
                scan = np.array([min(scan[0], rbox[0]), max(scan[1], rbox[1]), min(scan[2], rbox[2]),
                                 max(scan[3], rbox[3]), min(scan[4], rbox[4]), max(scan[5], rbox[5])])
        stats["changed_cells"] = int(nchanged)
    else:
        blocked = np.isposinf(node_p)
        J = np.where(blocked, -INF, INF)
        pol = np.full(node_p.size, -1, np.int8)
        crash = INF
        if stochastic:
            det = solve(fields, cell, goal, alpha=alpha, slip=0.0, max_sweeps=max_sweeps)
            finite = np.isfinite(det.J)
            jmax = float(det.J[finite].max()) if finite.any() else 0.0
            diag = cell * float(np.linalg.norm(shape)) * max(float(mr), 1e-9)
            crash = float(crash_cost) if crash_cost is not None else max(2.0 * jmax, 10.0 * diag)
            # start from above: value iteration then mostly lowers values, which the sweeps
            # propagate far faster than the slow climb up from the deterministic field
            J = np.full(node_p.size, crash)
            J[blocked] = -INF
            pol = det.policy.copy()
            active = (~blocked).astype(np.uint8)
            stats["deterministic_init_sweeps"] = det.sweeps
        else:
            active = np.zeros(node_p.size, np.uint8)
            active[gflat] = 1
    J[gflat] = 0.0
    pshape_a = np.array(pshape, np.int64)
    if stochastic:
        active[gflat] = 0
        acc = np.zeros(J.size)
        sweeps, updates, n_left = _sweeps(
            J, pol, active, acc, node_p, rate_p, offs, lens, float(alpha), float(tol), gflat, pshape_a,
            int(max_sweeps), 0, True, float(slip), float(crash), _SLIP_TABLE, _SLIP_COUNT)
    else:
        # forbidden cells hold J = -inf: no relaxation can ever improve on it
        sweeps, updates, n_left = _push_sweeps(J, pol, active, node_p, rate_p, offs, _MOVES, 0.5 * lens,
                                               float(alpha), gflat, pshape_a, int(max_sweeps), 0, scan)
    elapsed = time.perf_counter() - t0
    return Solution(spec_shape=shape, cell=float(cell), goal=goal, alpha=float(alpha), slip=float(slip),
                    crash_cost=float(crash), tol=float(tol), J=J, policy=pol, node=node_p, rate=rate_p,
                    sweeps=int(sweeps), updates=int(updates), solve_time=elapsed,
                    converged=n_left == 0, reset_cells=int(reset), stats=stats)


def bellman_residual(sol: Solution) -> float:
    """max_s |J(s) - (T J)(s)| over free non-goal cells (cost units), T the Bellman operator."""
    offs = _offsets(sol.padded_shape)
    lens = sol.cell * np.sqrt((_MOVES**2).sum(axis=1)).astype(np.float64)
    return float(_residual(sol.J, sol.node, sol.rate, offs, lens, sol.alpha, sol.flat(sol.goal),
                           sol.slip > 0, sol.slip, sol.crash_cost, _SLIP_TABLE, _SLIP_COUNT))


def path_cost(fields: CostFields, cell: float, cells: np.ndarray) -> float:
    """Deterministic (alpha = 1) cost of a cell path under ``fields`` (cost units)."""
    cells = np.asarray(cells, dtype=np.int64)
    if len(cells) < 2:
        return 0.0
    a, b = cells[:-1], cells[1:]
    step = cell * np.linalg.norm(b - a, axis=1)
    ra = fields.rate[tuple(a.T)]
    rb = fields.rate[tuple(b.T)]
    return float(np.sum(fields.node[tuple(b.T)] + step * 0.5 * (ra + rb)))


# ---------------------------------------------------------------------------------------------
# legs


@dataclass
class Leg:
    """One planning leg between two points of the route, clipped to the risk map (map x, y, z m)."""

    index: int
    start_xyz: np.ndarray
    goal_xyz: np.ndarray
    start_cell: tuple[int, int, int]
    goal_cell: tuple[int, int, int]
    notes: list[str] = field(default_factory=list)


def _clip_segment_2d(p0, p1, xmin, xmax, ymin, ymax):
    """Liang-Barsky: parameters (t0, t1) of the part of p0->p1 inside the box, or None."""
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for pv, qv in ((-d[0], p0[0] - xmin), (d[0], xmax - p0[0]), (-d[1], p0[1] - ymin), (d[1], ymax - p0[1])):
        if pv == 0:
            if qv < 0:
                return None
            continue
        r = qv / pv
        if pv < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return t0, t1


def point_to_cell(spec: GridSpec, xyz) -> tuple[int, int, int]:
    """Cell (k, i, j) containing map point ``xyz``, clamped into the grid."""
    kij = spec.world_to_index(np.asarray(xyz, float))
    kij = np.clip(kij, 0, np.array(spec.shape) - 1)
    return tuple(int(v) for v in kij)


def make_legs(spec: GridSpec, waypoints_xyz: np.ndarray, start_xyz=None) -> list[Leg]:
    """Legs between consecutive waypoints (map frame, metres), each clipped to the grid.

    The horizontal part is clipped to the map's footprint (shrunk by half a cell, so clipped
    ends are cell centres inside); altitudes outside the grid's vertical extent are clamped.
    Every clip is recorded in ``Leg.notes``.

    Raises
    ------
    InputError
        If no leg of the route crosses the risk map.
    """
    wp = np.asarray(waypoints_xyz, float).copy()
    if start_xyz is not None:
        wp[0] = np.asarray(start_xyz, float)
    h = 0.5 * spec.cell
    xmin, xmax, ymin, ymax = spec.west + h, spec.east - h, spec.south + h, spec.north - h
    zmin, zmax = spec.z_bottom + h, spec.z_top - h
    legs: list[Leg] = []
    for n in range(len(wp) - 1):
        a, b = wp[n], wp[n + 1]
        notes = []
        tt = _clip_segment_2d(a[:2], b[:2], xmin, xmax, ymin, ymax)
        if tt is None:
            notes.append(f"leg {n} (waypoint {n} -> {n + 1}) lies outside the risk map: skipped")
            legs.append(Leg(n, a, b, (-1, -1, -1), (-1, -1, -1), notes))
            continue
        sa = a + tt[0] * (b - a)
        sb = a + tt[1] * (b - a)
        if tt[0] > 0:
            notes.append(f"leg {n}: start clipped to the map edge, {tt[0] * np.linalg.norm(b - a):.0f} m "
                         f"after waypoint {n}")
        if tt[1] < 1:
            notes.append(f"leg {n}: end clipped to the map edge, {(1 - tt[1]) * np.linalg.norm(b - a):.0f} m "
                         f"before waypoint {n + 1}")
        for name, p in (("start", sa), ("end", sb)):
            if not zmin <= p[2] <= zmax:
                z = float(np.clip(p[2], zmin, zmax))
                notes.append(f"leg {n}: {name} altitude {p[2]:.1f} m AMSL outside the map's "
                             f"[{spec.z_bottom:.1f}, {spec.z_top:.1f}] m: clamped to {z:.1f} m")
                p[2] = z
        legs.append(Leg(n, sa, sb, point_to_cell(spec, sa), point_to_cell(spec, sb), notes))
    if not any(leg.start_cell[0] >= 0 for leg in legs):
        raise InputError(
            f"the route lies outside the risk map (x {spec.west:.0f}..{spec.east:.0f}, "
            f"y {spec.south:.0f}..{spec.north:.0f} in {spec.crs})")
    return legs


@dataclass
class LegPlan:
    """One solved leg: its cells, optimal cost and solver figures (the big arrays only on request)."""

    leg: Leg
    cells: np.ndarray  # (n, 3) int (k, i, j)
    cost: float
    sweeps: int
    updates: int
    solve_time: float
    converged: bool
    solution: Solution | None = None
    fields: CostFields | None = None


def plan_legs(ctx: PlanContext, legs: list[Leg], objective_for_leg, *, alpha: float = 1.0,
              slip: float = 0.0, tol: float | None = None, keep_solutions: bool = False,
              keep_fields: bool = False) -> list[LegPlan]:
    """Solve every leg inside the map; ``objective_for_leg(leg) -> WeightedSum``.

    ``keep_solutions`` / ``keep_fields`` keep each leg's cost-to-go field and cost fields
    (several arrays of the grid's size per leg) in the returned plans.

    Raises
    ------
    NoPathError
        Goal or start inside an obstacle, or no safe path for a leg.
    """
    plans = []
    for leg in legs:
        if leg.start_cell[0] < 0:
            continue
        fields = objective_for_leg(leg).fields(ctx)
        for name, c in (("goal", leg.goal_cell), ("start", leg.start_cell)):
            if not np.isfinite(fields.node[c]):
                x, y, z = leg.goal_xyz if name == "goal" else leg.start_xyz
                raise NoPathError(
                    f"leg {leg.index}: {name} ({x:.1f}, {y:.1f}, {z:.1f} m AMSL) lies inside an obstacle "
                    f"(risk {ctx.risk[c]:.2f} above the threshold)")
        sol = solve(fields, ctx.spec.cell, leg.goal_cell, alpha=alpha, slip=slip, tol=tol)
        try:
            cells = sol.path_from(leg.start_cell)
        except NoPathError as exc:
            raise NoPathError(f"leg {leg.index}: {exc}") from None
        plans.append(LegPlan(leg, cells, float(sol.cost_to_go()[leg.start_cell]), sol.sweeps, sol.updates,
                             sol.solve_time, sol.converged, sol if keep_solutions else None,
                             fields if keep_fields else None))
        del sol
    return plans


# ---------------------------------------------------------------------------------------------
# replanning (paper §4.3)


@dataclass
class ReplanEvent:
    """Result of replanning on one risk-map snapshot."""

    t: float
    leg: int
    start_cell: tuple[int, int, int]
    latency_s: float
    sweeps: int
    updates: int
    warm: bool
    changed: bool
    diverge_cell: tuple[int, int, int] | None
    diverge_xyz: np.ndarray | None
    cost: float
    cells: np.ndarray | None
    note: str = ""


class Replanner:
    """Replan from the vehicle's position on each new map, warm-started from the last cost-to-go.

    Parameters
    ----------
    legs : list of Leg
        From :func:`make_legs` on the snapshots' grid.
    objective_for_leg : callable
        ``leg -> WeightedSum``.
    ground : (ny, nx) array
        Terrain per column (m AMSL) for the altitude term.
    alpha, slip, tol
        As for :func:`solve`.
    """

    def __init__(self, legs: list[Leg], objective_for_leg, ground: np.ndarray, *, alpha: float = 1.0,
                 slip: float = 0.0, tol: float | None = None):
        self.legs = [leg for leg in legs if leg.start_cell[0] >= 0]
        if not self.legs:
            raise InputError("no leg of the route lies inside the risk map")
        self.objective_for_leg = objective_for_leg
        self.ground = ground
        self.alpha, self.slip, self.tol = alpha, slip, tol
        self.current = 0
        self.solution: Solution | None = None
        self.spec: GridSpec | None = None

    def _leg_for(self, spec: GridSpec, position) -> int:
        """Advance to the leg whose goal the vehicle has not reached (projection on the leg)."""
        while self.current < len(self.legs) - 1:
            leg = self.legs[self.current]
            d = leg.goal_xyz - leg.start_xyz
            dd = float(d @ d)
            t = 1.0 if dd == 0 else float((np.asarray(position) - leg.start_xyz) @ d / dd)
            if t < 1.0 and np.linalg.norm(np.asarray(position) - leg.goal_xyz) > spec.cell:
                break
            self.current += 1
            self.solution = None
        return self.current

    def step(self, t: float, risk: np.ndarray, spec: GridSpec, position) -> ReplanEvent:
        """Replan on snapshot (t s, risk (nz, ny, nx), spec, vehicle position (3,) map frame)."""
        t0 = time.perf_counter()
        if self.spec is not None and spec != self.spec:
            self.solution = None
        self.spec = spec
        li = self._leg_for(spec, position)
        leg = self.legs[li]
        ground = self.ground if self.ground.shape == spec.shape[1:] else ground_from_prior(risk, spec)
        ctx = PlanContext(risk=risk, spec=spec, ground=ground)
        fields = self.objective_for_leg(leg).fields(ctx)
        start = point_to_cell(spec, position)
        prev = self.solution
        old_cells = None
        if prev is not None:
            try:
                old_cells = prev.path_from(start)
            except NoPathError:
                old_cells = None
        warm = prev is not None
        try:
            # the previous solution is ours alone: repair it in place
            sol = solve(fields, spec.cell, leg.goal_cell, alpha=self.alpha, slip=self.slip, tol=self.tol,
                        warm=prev, inplace=True)
        except NoPathError as exc:
            return ReplanEvent(t, leg.index, start, time.perf_counter() - t0, 0, 0, warm, False, None, None,
                               INF, None, note=str(exc))
        self.solution = sol
        try:
            cells = sol.path_from(start)
        except NoPathError as exc:
            return ReplanEvent(t, leg.index, start, time.perf_counter() - t0, sol.sweeps, sol.updates, warm,
                               False, None, None, INF, None, note=str(exc))
        changed, where = False, None
        if old_cells is not None:
            n = min(len(old_cells), len(cells))
            diff = np.flatnonzero(np.any(old_cells[:n] != cells[:n], axis=1))
            if diff.size or len(old_cells) != len(cells):
                changed = True
                idx = int(diff[0]) - 1 if diff.size else n - 1
                where = tuple(int(v) for v in cells[max(idx, 0)])
        latency = time.perf_counter() - t0
        return ReplanEvent(t, leg.index, start, latency, sol.sweeps, sol.updates, warm, changed, where,
                           None if where is None else spec.index_to_world(where),
                           float(sol.cost_to_go()[start]), cells)
