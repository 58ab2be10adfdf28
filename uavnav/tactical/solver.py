"""Tactical planner: dynamic programming over the 26-connected risk map (paper §4, docs/method.md §4).

Problem (a Markov decision problem on the voxel grid of :mod:`uavnav.grid`):

* states: the cells ``s = (k, i, j)`` of the risk map, layout ``(nz, ny, nx)``;
* controls: the 26 neighbour moves ``u`` (faces, edges and corners);
* transition cost, read from two per-cell fields (:class:`CostFields`) whose terms the
  solver never knows (they are built by :mod:`uavnav.tactical.objectives`)::

      c(s_i, s_j; u) = node(s_j) + ||s_j - s_i|| * (rate(s_i) + rate(s_j)) / 2

  ``node``: cost units charged on entering a cell, ``+inf`` = forbidden; ``rate``: cost units
  per metre flown through a cell (the mean of the two cells times the step length, the
  convention of scikit-image's ``MCP_Geometric``);
* discount ``0 < alpha <= 1`` (``alpha = 1``: a stochastic shortest-path problem, which needs
  every transition cost positive); the goal cell is absorbing at zero cost.
* optional slip ``p``: the commanded move ``u`` lands on its target with probability ``1 - p``
  and, with probability ``p``, on one of the other neighbours of ``s_i`` adjacent to the target
  (uniformly). A commanded move into a forbidden cell is not allowed; a *slip* into a forbidden
  cell (or out of the grid) ends the episode with the terminal ``crash_cost``.

Bellman's equation ``J(s) = min_u sum_s' P(s'|s,u) [c(s,s';u) + alpha J(s')]`` is solved in
push form (a cell whose value dropped relaxes its 26 predecessors) or pull form, compiled with
numba, visiting only cells whose neighbourhood changed:

* deterministic moves, alpha = 1 (a shortest-path problem): exact label-setting / correcting
  methods, started from J = +inf except the goal, that stop when nothing changes, at the exact
  fixed point (Bellman residual 0 up to rounding; ``tol = 0``). Rough costs (optimal paths that
  bend at every cell) go to a Dijkstra over a monotone bucket queue (Dial's algorithm, FIFO
  buckets a few cheapest moves wide); smooth ones first get up to one cycle of Gauss-Seidel
  sweeps in the 8 alternating orders of (k, i, j) (fast sweeping: over the bounding box of the
  active cells, grown in the sweep direction so a front crosses the grid in one sweep), and
  the bucket queue finishes the cells still active. Same field either way (to rounding).
* deterministic moves, alpha < 1: the push sweeps alone, until nothing changes.
* slip: Gauss-Seidel sweeps in *pull* form, alternating orders (each dirty cell evaluates its 26
  expected move costs; slip sums are separable 3x3x3 box sums), started from above (J = crash
  cost), which converges much faster than climbing up from the deterministic field. Stopping
  rule (documented residual): every change of a cell's value is accumulated until it exceeds
  ``tol`` and only then propagated to the neighbours; the solver stops when no cell is dirty. At
  that point every cell's Bellman residual ``|J(s) - (T J)(s)|`` is at most ``alpha * tol`` (T
  is a max-norm non-expansion and each neighbour's unpropagated change is <= tol);
  :func:`bellman_residual` checks it.

The greedy policy (index into :func:`moves`) is stored with the field; the path is read off it.

Warm start (:func:`solve` with ``warm=``, optionally ``inplace=True`` and ``changed_box=``):
cells whose stored greedy chain crosses a cell whose cost went up are reset (their old value is
no longer achievable; found by a breadth-first walk of the reversed policy tree), cells next to
any change are activated, and the same method as a cold solve repairs only what changed — for
a local change a small fraction of a cold solve, with exactly the cold solve's field (see
``benchmarks/bench_tactical.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from uavnav.errors import ConfigError, InputError, NoPathError
from uavnav.tactical._dial import _dial
from uavnav.tactical._kernels import (
    _diff,
    _diff_inplace,
    _invalidate,
    _pad_fields,
    _push_sweeps,
    _residual,
    _sweeps,
)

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


@dataclass
class CostFields:
    """Per-cell cost fields read by the solver (which never knows which terms made them).

    node : (nz, ny, nx) float64, cost charged on entering a cell, +inf = forbidden.
    rate : (nz, ny, nx) float64, cost per metre flown through a cell (mean of both cells x step).
    """

    node: np.ndarray
    rate: np.ndarray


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
        raise NoPathError("the greedy policy cycles (negative costs? lower k_e or the discount)")


def _offsets(padded_shape) -> np.ndarray:
    _, nyp, nxp = padded_shape
    return (_MOVES[:, 0] * nyp * nxp + _MOVES[:, 1] * nxp + _MOVES[:, 2]).astype(np.int64)


_MAX_BUCKETS = 4096
_BUCKET_MOVES = 64
# Deterministic alpha = 1 (both exact; the choice is speed only, see benchmarks/bench_tactical.py):
# on smooth costs (roughness below _ROUGH_SWEEPS, see _pad_fields) up to _SWEEP_BUDGET fast
# sweeps (one cycle of the 8 orders settles most cells when optimal paths are nearly straight)
# then the bucket queue takes the cells still active; on rough costs the bucket queue alone.
# Measured on 256x256x48 (rates uniform in [1, 1 + a)) and the pipeline's risk map, in units
# of MCP's time: a = 0: sweeps alone 0.081, 8 sweeps + queue 0.077, queue alone 0.147;
# a = 0.2 (roughness 0.06): 0.172, 0.170, 0.190; a = 1 (0.22): 1.06, 0.79, 0.20; risk map
# (0.03, 75 % forbidden): 0.130, 0.109, 0.126.
_ROUGH_SWEEPS = 0.07
_SWEEP_BUDGET = 8
_SWEEP_STOP = 0.1


def _bucket_width(cheapest: float, dearest: float) -> tuple[float, int]:
    """Bucket width and ring size for :func:`_dial` from the cheapest and dearest move (cost units).

    ``_BUCKET_MOVES`` cheapest moves wide (at least the cheapest move less a relative 1e-9,
    so rounding never puts a successor in its predecessor's bucket when the width is one
    move: pure label setting), and wider when that would need more than ``_MAX_BUCKETS``
    buckets to span the dearest move. A bucket wider than the cheapest move lets a cell be
    taken again (label correcting, same fixed point); taken in FIFO order from a bucket of a
    few dozen moves, cells come out nearly in value order (measured: 1.002 takes per cell on
    ``--random-costs``, 1.02 with rates spread over 1..60) and neighbouring in memory, which
    is what makes it 1.4-1.9x faster than the one-move width.
    """
    width = cheapest * (1.0 - 1e-9) * _BUCKET_MOVES
    if not np.isfinite(dearest) or dearest <= 0:
        dearest = cheapest
    width = max(width, dearest / _MAX_BUCKETS)
    return width, int(dearest / width) + 3


def solve(fields: CostFields, cell: float, goal, *, alpha: float = 1.0, slip: float = 0.0,
          crash_cost: float | None = None, tol: float | None = None, max_sweeps: int = 100000,
          warm: Solution | None = None, inplace: bool = False,
          changed_box: tuple[slice, slice, slice] | None = None) -> Solution:
    """Value iteration (Gauss-Seidel, alternating orders) for the cost-to-go to ``goal``.

    Parameters
    ----------
    fields : CostFields
        ``node`` and ``rate`` (nz, ny, nx), e.g. from :func:`uavnav.tactical.objectives.cost_fields`.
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
        raise ConfigError("alpha", f"discount must be in (0, 1], got {alpha}")
    if not 0.0 <= slip < 1.0:
        raise ConfigError("slip", f"slip probability must be in [0, 1), got {slip}")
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
        seeds, nchanged, mn, mr, xn, xr, bad = _diff_inplace(node, rate, node_p, rate_p, offs, J, pol,
                                                             active, stochastic, float(crash), box)
        # padded, inclusive, one cell of margin: where the diff may have activated cells
        scan = np.array([box[0], box[1] + 1, box[2], box[3] + 1, box[4], box[5] + 1], np.int64)
        # unchanged cells were checked by the previous solve: combine with its minima
        # (and maxima: bounds on the dearest move, which only size the bucket queue)
        mn = min(mn, warm.stats.get("min_node", mn))
        mr = min(mr, warm.stats.get("min_rate", mr))
        xn = max(xn, warm.stats.get("max_node", xn))
        xr = max(xr, warm.stats.get("max_rate", xr))
    else:
        node_p, rate_p, J0, mn, mr, xn, xr, rough, bad = _pad_fields(node, rate, float(cell))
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
    stats: dict = {"min_node": float(mn), "min_rate": float(mr), "max_node": float(xn), "max_rate": float(xr)}
    if warm is None or not inplace:
        stats["roughness"] = float(rough)
    elif "roughness" in warm.stats:
        stats["roughness"] = warm.stats["roughness"]  # of the field before the (local) change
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
        J = J0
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
            blocked = J0 == -INF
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
    elif alpha == 1.0:
        rough = stats.get("roughness", 0.0)
        sweeps, updates, n_left = 0, 0, 1
        if rough < _ROUGH_SWEEPS:
            # smooth costs: nearly straight optimal paths, which a few fast sweeps mostly settle
            # while a sweep still sets a good part of what the busiest one did (the bulk of the
            # field); the bucket queue is cheaper for the remaining corrections
            left = np.empty(6, np.int64)
            sweeps, updates, n_left = _push_sweeps(J, pol, active, node_p, rate_p, offs, _MOVES, 0.5 * lens,
                                                   1.0, gflat, pshape_a, min(_SWEEP_BUDGET, int(max_sweeps)),
                                                   0, scan, _SWEEP_STOP, left)
            stats["method"] = "push sweeps"
            scan = left  # where the sweeps left cells active
        if n_left:
            # Dijkstra over a bucket queue (label correcting within a bucket: see _bucket_width)
            cheapest = mn + (cell if mr >= 0 else cell * np.sqrt(3.0)) * mr
            dearest = max(xn, 0.0) + cell * np.sqrt(3.0) * max(xr, 0.0)
            width, nring = _bucket_width(cheapest, dearest)
            pops, dial_updates = _dial(J, pol, active, node_p, rate_p, offs, 0.5 * lens, gflat, pshape_a,
                                       scan, width, nring)
            sweeps, updates, n_left = sweeps + 1, updates + dial_updates, 0
            stats["method"] = "dial" if sweeps == 1 else "push sweeps + dial"
            stats.update(pops=int(pops), bucket_width=float(width), buckets=int(nring))
    else:
        # forbidden cells hold J = -inf: no relaxation can ever improve on it
        sweeps, updates, n_left = _push_sweeps(J, pol, active, node_p, rate_p, offs, _MOVES, 0.5 * lens,
                                               float(alpha), gflat, pshape_a, int(max_sweeps), 0, scan, 0.0,
                                               np.empty(6, np.int64))
        stats["method"] = "push sweeps"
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
