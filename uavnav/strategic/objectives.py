"""Terrain cost of eq. (1), one objective per term, combined by a weighted sum.

    C = a1 * c_d + a2 * c_e + a3 * c_h          (Sinopoli et al. 2001, eq. 1; docs/method.md §1)

Each term is an :class:`uavnav.objectives.Objective` evaluated on one level of the terrain
model (:class:`LevelContext`: an 8-connected :class:`GridGraph` and its :class:`CellFields`);
the terms are combined by the shared :class:`uavnav.objectives.WeightedSum` and
:func:`edge_costs` turns the sums into the (K, 8) edge weights the search reads. All costs
are in *equivalent metres* so the weights are dimensionless:

* :class:`Distance` ``c_d``: length travelled between cell centres, metres, with the
  climb included: ``sqrt(L**2 + (k * dz)**2)`` (``k`` = climb weight, 1 = true 3D length).
* :class:`Roughness` ``c_e``: ``L * mean(e_u, e_v) / e_ref``; ``e`` is the RMS wavelet
  approximation error |f - P_R f| under the cell (metres), ``e_ref`` its RMS over the
  whole raster, so a metre over terrain of average roughness costs one metre.
* :class:`Altitude` ``c_h``: ``L * mean(q_u, q_v)`` with ``q = max(0, z - z_min) / (z_max - z_min)``,
  so a metre over the highest terrain costs one metre more than over the lowest.

Components a term returns on a :class:`LevelContext` (summed by the weighted sum):

* ``"length"`` (0-d): cost per planar metre, the same everywhere;
* ``"rate"`` (K,): per-cell cost per planar metre, an edge costs ``L * (rate_u + rate_v) / 2``;
* ``"edge"`` (K, 8): explicit edge costs (in :data:`OFFSETS` order);
* ``"rate_bound"`` (0-d): a lower bound of the term's cost per planar metre (A* heuristic).

An edge then costs ``length * L + edge + L * (rate_u + rate_v) / 2``. With climb weight 0
that is ``L * (C_u + C_v) / 2`` with the per-cell cost ``C = a1 + a2 e/e_ref + a3 q``,
exactly the model of scikit-image's ``MCP_Geometric`` (:attr:`EdgeCosts.cell_rate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.errors import ConfigError
from uavnav.objectives import Objective, WeightedSum
from uavnav.strategic._edges import _edge_weights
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


@dataclass(frozen=True)
class LevelContext:
    """What the strategic objectives look at: one level's graph and its cell attributes."""

    graph: GridGraph
    fields: CellFields

    @property
    def planar(self) -> np.ndarray:
        """(8,) planar length (metres) of the edge to each neighbour in :data:`OFFSETS` order."""
        return np.hypot(OFFSETS[:, 0] * self.fields.dy, OFFSETS[:, 1] * self.fields.dx)


class Distance(Objective):
    """``c_d``: travelled length (metres), climb counted with weight ``climb_weight``."""

    def __init__(self, climb_weight: float = 1.0):
        self.k = float(climb_weight)

    def evaluate(self, ctx: LevelContext) -> dict[str, np.ndarray]:
        if self.k == 0.0:
            return {"length": np.float64(1.0), "rate_bound": np.float64(1.0)}
        nbr = ctx.graph.nbr
        z = np.asarray(ctx.fields.z, np.float64)
        d = np.take(z, np.maximum(nbr, 0))  # (K, 8) z of the neighbour, in place from here on
        d -= z[:, None]
        d *= self.k
        d *= d
        d += ctx.planar**2
        np.sqrt(d, out=d)  # sqrt(L^2 + (k dz)^2)
        d[nbr < 0] = np.inf
        return {"edge": d, "rate_bound": np.float64(1.0)}


class _PlanarRateTerm(Objective):
    """Terms of the form ``L * (q_u + q_v) / 2`` with a per-cell, per-metre value ``q >= 0``."""

    def q(self, fields: CellFields) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def evaluate(self, ctx: LevelContext) -> dict[str, np.ndarray]:
        return {"rate": self.q(ctx.fields)}


class Roughness(_PlanarRateTerm):
    """``c_e``: roughness per metre relative to ``e_ref`` (metres RMS)."""

    def __init__(self, e_ref: float):
        self.e_ref = max(float(e_ref), 1e-3)

    def q(self, fields):
        return np.nan_to_num(fields.rough.astype(np.float64), nan=0.0) / self.e_ref


class Altitude(_PlanarRateTerm):
    """``c_h``: terrain altitude per metre, 0 at ``z_min`` and 1 at ``z_min + z_range``."""

    def __init__(self, z_min: float, z_range: float):
        self.z_min = float(z_min)
        self.z_range = max(float(z_range), 1.0)

    def q(self, fields):
        return np.maximum(fields.z.astype(np.float64) - self.z_min, 0.0) / self.z_range


@dataclass
class EdgeCosts:
    """What the search reads of an objective on one level.

    Attributes
    ----------
    weights : ndarray (K, 8) float64
        Edge costs (equivalent metres), ``inf`` where there is no neighbour.
    rate_bound : float
        Lower bound of the cost per metre of planar travel (admissible A* heuristic rate).
    cell_rate : ndarray (K,) or None
        Per-cell cost per planar metre ``C`` when every edge costs ``L (C_u + C_v) / 2``
        (no term gave explicit edge costs, e.g. climb weight 0), else None.
    """

    weights: np.ndarray
    rate_bound: float
    cell_rate: np.ndarray | None


def edge_costs(objective: Objective, graph: GridGraph, fields: CellFields) -> EdgeCosts:
    """Evaluate ``objective`` on a level and assemble its edge weights (see module docstring)."""
    ctx = LevelContext(graph, fields)
    sums = objective.evaluate(ctx)
    unknown = set(sums) - {"length", "rate", "edge", "rate_bound"}
    if unknown:
        raise ValueError(f"components {sorted(unknown)} have no meaning for the strategic planner")
    length = float(sums.get("length", 0.0))
    rate = sums.get("rate")
    rate = np.zeros(graph.size) if rate is None else rate
    edge = sums.get("edge")
    out = edge if edge is not None else np.empty(graph.nbr.shape, np.float64)
    w = _edge_weights(graph.nbr, length, rate, out, edge is not None, ctx.planar, out)
    cell_rate = None if edge is not None else length + rate
    return EdgeCosts(w, float(sums.get("rate_bound", 0.0)), cell_rate)


def eq1_objective(weights: tuple[float, float, float], e_ref: float, z_min: float, z_range: float,
                  climb_weight: float = 1.0) -> WeightedSum:
    """The cost of eq. (1) with weights (a1, a2, a3) and the normalisations of this module.

    Terms of weight 0 are left out (eq. (1) has no hard constraints).

    Raises
    ------
    ConfigError
        ``weights`` not three finite values >= 0 with one > 0, or ``climb_weight`` < 0.
    """
    if len(weights) != 3:
        raise ConfigError("weights", f"needs three values a1,a2,a3, got {len(weights)}")
    for a in weights:
        if not np.isfinite(a) or a < 0:
            raise ConfigError("weights", f"cost weights must be finite and >= 0, got {a}")
    if not any(a > 0 for a in weights):
        raise ConfigError("weights", "at least one cost weight must be > 0")
    if not np.isfinite(climb_weight) or climb_weight < 0:
        raise ConfigError("climb_weight", f"must be >= 0, got {climb_weight}")
    a1, a2, a3 = weights
    terms = [(a1, Distance(climb_weight)), (a2, Roughness(e_ref)), (a3, Altitude(z_min, z_range))]
    return WeightedSum([(a, t) for a, t in terms if a > 0])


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
