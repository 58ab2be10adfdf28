"""Terrain cost of eq. (1), one objective per term, combined by a weighted sum.

    C = a1 * c_d + a2 * c_e + a3 * c_h          (Sinopoli et al. 2001, eq. 1)

Each objective turns the cells of a level (:class:`CellFields`) and their 8-neighbour
edges into non-negative edge costs, all in *equivalent metres* so the weights are
dimensionless:

* :class:`Distance` ``c_d``: length travelled between cell centres, metres, with the
  climb included: ``sqrt(L**2 + (k * dz)**2)`` (``k`` = climb weight, 1 = true 3D length).
* :class:`Roughness` ``c_e``: ``L * mean(e_u, e_v) / e_ref``; ``e`` is the RMS wavelet
  approximation error |f - P_R f| under the cell (metres), ``e_ref`` its RMS over the
  whole raster, so a metre over terrain of average roughness costs one metre.
* :class:`Altitude` ``c_h``: ``L * mean(q_u, q_v)`` with ``q = max(0, z - z_min) / (z_max - z_min)``,
  so a metre over the highest terrain costs one metre more than over the lowest.

:class:`WeightedSum` gives the (K, 8) edge weights and a lower bound of the cost per
planar metre (for the A* heuristic); the search sees nothing else. With climb weight 0
an edge costs ``L * (C_u + C_v) / 2`` with the per-cell cost ``C = a1 + a2 e/e_ref + a3 q``,
exactly the model of scikit-image's ``MCP_Geometric``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from uavnav.errors import InputError
from uavnav.strategic.graphsearch import OFFSETS, GridGraph


@dataclass
class CellFields:
    """Per-cell terrain attributes of one level, aligned with a :class:`GridGraph`.

    Attributes
    ----------
    z : ndarray (K,)
        Terrain height of the level-j model (metres, mean of ``P_j f`` over the cell).
    rough : ndarray (K,)
        Roughness, RMS of ``f - P_L f`` over the cell (metres).
    dx, dy : float
        Cell size at this level (metres, east / north).
    """

    z: np.ndarray
    rough: np.ndarray
    dx: float
    dy: float


def _planar(fields: CellFields) -> np.ndarray:
    return np.hypot(OFFSETS[:, 0] * fields.dy, OFFSETS[:, 1] * fields.dx)  # (8,)


def _pairs(graph: GridGraph, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nb = graph.nbr
    return a[:, None], a[np.where(nb >= 0, nb, 0)]


class Objective:
    """One cost term: edge costs (equivalent metres) and their lower bound per planar metre."""

    def edge_costs(self, graph: GridGraph, fields: CellFields) -> np.ndarray:
        raise NotImplementedError

    def cell_rate(self, fields: CellFields) -> np.ndarray | None:
        """Per-cell cost per planar metre if the term has that form, else None."""
        return None

    def rate_bound(self) -> float:
        return 0.0


class Distance(Objective):
    """``c_d``: travelled length (metres), climb counted with weight ``climb_weight``."""

    def __init__(self, climb_weight: float = 1.0):
        self.k = float(climb_weight)

    def edge_costs(self, graph, fields):
        planar = _planar(fields)[None, :]
        if self.k == 0.0:
            return np.broadcast_to(planar, graph.nbr.shape).astype(np.float64)
        zu, zv = _pairs(graph, fields.z.astype(np.float64))
        return np.sqrt(planar**2 + (self.k * (zv - zu)) ** 2)

    def cell_rate(self, fields):
        return np.ones(len(fields.z)) if self.k == 0.0 else None

    def rate_bound(self):
        return 1.0


class _CellTerm(Objective):
    """Terms of the form L * (q_u + q_v) / 2 with a per-cell, per-metre value q >= 0."""

    def q(self, fields: CellFields) -> np.ndarray:
        raise NotImplementedError

    def edge_costs(self, graph, fields):
        qu, qv = _pairs(graph, self.q(fields))
        return _planar(fields)[None, :] * 0.5 * (qu + qv)

    def cell_rate(self, fields):
        return self.q(fields)


class Roughness(_CellTerm):
    """``c_e``: roughness per metre relative to ``e_ref`` (metres RMS)."""

    def __init__(self, e_ref: float):
        self.e_ref = max(float(e_ref), 1e-3)

    def q(self, fields):
        return np.nan_to_num(fields.rough.astype(np.float64), nan=0.0) / self.e_ref


class Altitude(_CellTerm):
    """``c_h``: terrain altitude per metre, 0 at ``z_min`` and 1 at ``z_min + z_range``."""

    def __init__(self, z_min: float, z_range: float):
        self.z_min = float(z_min)
        self.z_range = max(float(z_range), 1.0)

    def q(self, fields):
        return np.maximum(fields.z.astype(np.float64) - self.z_min, 0.0) / self.z_range


@nb.njit(cache=True)
def _eq1_edges(nbr, q, z, planar, a1, k):
    """w[u, n] = a1 sqrt(L^2 + (k dz)^2) + L (q_u + q_v) / 2 (inf where no neighbour)."""
    kn = nbr.shape[0]
    w = np.empty((kn, 8), np.float64)
    for u in range(kn):
        for n in range(8):
            v = nbr[u, n]
            if v < 0:
                w[u, n] = np.inf
                continue
            pl = planar[n]
            d = pl
            if k != 0.0:
                dz = k * (z[v] - z[u])
                d = np.sqrt(pl * pl + dz * dz)
            w[u, n] = a1 * d + pl * 0.5 * (q[u] + q[v])
    return w


class WeightedSum:
    """``sum_i a_i * objective_i``: the combined edge weights the search minimises."""

    def __init__(self, terms: list[tuple[float, Objective]]):
        for a, _ in terms:
            if not np.isfinite(a) or a < 0:
                raise InputError(f"cost weights must be finite and >= 0, got {a}")
        if not any(a > 0 for a, _ in terms):
            raise InputError("at least one cost weight must be > 0")
        self.terms = [(float(a), o) for a, o in terms if a > 0]

    def edge_weights(self, graph: GridGraph, fields: CellFields, fast: bool = True) -> np.ndarray:
        """(K, 8) float64 edge costs, ``inf`` where there is no neighbour.

        With ``fast`` (default) the eq. (1) terms are evaluated by one numba kernel; any
        other objective goes through the generic vectorised path (the same sums).
        """
        dist = [(a, o) for a, o in self.terms if isinstance(o, Distance)]
        if fast and all(isinstance(o, (Distance, _CellTerm)) for _, o in self.terms) and len(dist) <= 1:
            q = np.zeros(len(fields.z))
            for a, o in self.terms:
                if isinstance(o, _CellTerm):
                    q += a * o.q(fields)
            a1, k = (dist[0][0], dist[0][1].k) if dist else (0.0, 0.0)
            return _eq1_edges(graph.nbr, q, np.asarray(fields.z, np.float64), _planar(fields), a1, k)
        # Terms of the form L (q_u + q_v) / 2 are summed per cell first (same sum, fewer
        # (K, 8) temporaries: the coarse grids have ~250k cells).
        cell = [(a, o) for a, o in self.terms if isinstance(o, _CellTerm)]
        w = np.zeros(graph.nbr.shape, np.float64)
        if cell:
            q = sum(a * o.q(fields) for a, o in cell)
            np.take(q, np.maximum(graph.nbr, 0), out=w, mode="clip")  # unbuffered
            w += q[:, None]
            w *= 0.5 * _planar(fields)[None, :]
        for a, o in self.terms:
            if isinstance(o, Distance) and o.k == 0.0:
                w += a * _planar(fields)[None, :]
            elif not isinstance(o, _CellTerm):
                w += a * o.edge_costs(graph, fields)
        w[graph.nbr < 0] = np.inf
        return w

    def rate_bound(self) -> float:
        """Lower bound of the cost per metre of planar travel (admissible A* heuristic rate)."""
        return sum(a * o.rate_bound() for a, o in self.terms)

    def cell_cost(self, fields: CellFields) -> np.ndarray:
        """Per-cell cost per planar metre ``C`` (for MCP-style comparisons); needs climb weight 0."""
        out = np.zeros(len(fields.z))
        for a, o in self.terms:
            r = o.cell_rate(fields)
            if r is None:
                raise ValueError(f"{type(o).__name__} has no per-cell form (set climb weight 0)")
            out += a * r
        return out


def eq1_objective(weights: tuple[float, float, float], e_ref: float, z_min: float, z_range: float,
                  climb_weight: float = 1.0) -> WeightedSum:
    """The cost of eq. (1) with weights (a1, a2, a3) and the normalisations of this module."""
    if len(weights) != 3:
        raise InputError(f"--weights needs three values a1,a2,a3, got {len(weights)}")
    if not np.isfinite(climb_weight) or climb_weight < 0:
        raise InputError(f"climb weight must be >= 0, got {climb_weight}")
    a1, a2, a3 = weights
    return WeightedSum([(a1, Distance(climb_weight)), (a2, Roughness(e_ref)),
                        (a3, Altitude(z_min, z_range))])


def path_cost(w: np.ndarray, graph: GridGraph, nodes: np.ndarray) -> float:
    """Sum of the edge weights along consecutive nodes (must be 8-neighbours in ``graph``)."""
    nodes = np.asarray(nodes)
    if len(nodes) < 2:
        return 0.0
    u, v = nodes[:-1], nodes[1:]
    k = np.argmax(graph.nbr[u] == v[:, None], axis=1)
    if not np.all(graph.nbr[u, k] == v):
        raise ValueError("path has non-adjacent consecutive cells")
    return float(w[u, k].sum())
