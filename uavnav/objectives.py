"""Cost objectives shared by both planners: one term per objective, combined by weights.

As in OMPL (``OptimizationObjective`` / ``MultiOptimizationObjective``), every cost term is
its own :class:`Objective` and a :class:`WeightedSum` combines them; the search only sees
the combined costs and never knows which terms made them.

A term is evaluated on the planner's *context* and returns its unweighted cost arrays by
*component* name; which components exist, and what they mean, is the planner's convention:

* strategic planner (:mod:`uavnav.strategic.objectives`, context: one level's 8-connected
  :class:`~uavnav.strategic.graphsearch.GridGraph` and its cell attributes): ``"length"``
  (0-d, cost per planar metre), ``"rate"`` (K,) per-cell cost per planar metre (mean of the
  two cells), ``"edge"`` (K, 8) explicit edge costs, ``"rate_bound"`` (0-d, lower bound of
  the cost per planar metre, for the A* heuristic); ``docs/method.md §1`` (eq. 1).
* tactical planner (:mod:`uavnav.tactical.objectives`, context: the risk map's
  :class:`~uavnav.tactical.objectives.PlanContext`): ``"node"`` (nz, ny, nx) cost on
  entering a cell and ``"rate"`` (nz, ny, nx) cost per metre flown; ``docs/method.md §4``.

:class:`WeightedSum` sums, component by component, ``weight * array`` over its terms; a
term's ``+inf`` entries stay ``+inf`` whatever its weight (a hard constraint is not a cost:
a forbidden cell stays forbidden even at weight 0).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from typing import Any

import numpy as np


class Objective(ABC):
    """One cost term of a planner."""

    @abstractmethod
    def evaluate(self, ctx: Any) -> dict[str, np.ndarray]:
        """The term's unweighted cost arrays on ``ctx``, by component name.

        Parameters
        ----------
        ctx : the planner's evaluation context (see the module docstring).

        Returns
        -------
        dict of str to ndarray
            Only the components the term has; shapes as the planner's convention says.
        """


def _accumulate(sums: dict[str, np.ndarray], name: str, weight: float, values) -> None:
    """``sums[name] += weight * values`` outside the +inf entries of ``values``, +inf on them."""
    values = np.asarray(values, dtype=np.float64)
    # one reduction finds the usual case, a term with no +inf (or NaN), without a mask
    hard = None if values.size == 0 or np.isfinite(values.max()) else np.isposinf(values)
    acc = sums.get(name)
    if acc is None:
        acc = np.zeros(values.shape)
        if weight != 0.0:
            np.multiply(values, weight, out=acc)
            acc += 0.0  # exactly 0 + weight * values (no negative zeros)
        sums[name] = acc
    else:
        if acc.shape != values.shape:
            raise ValueError(f"component {name!r}: shape {values.shape} does not match {acc.shape}")
        if weight != 0.0:
            with np.errstate(invalid="ignore"):  # inf - inf on hard entries, overwritten below
                acc += weight * values
    if hard is not None:
        acc[hard] = np.inf


class WeightedSum(Objective):
    """``sum_i w_i * objective_i``, component by component.

    Parameters
    ----------
    terms : iterable of (float, Objective)
        Weight and term; a weight multiplies every component of its term. A weight 0 keeps
        the term's hard constraints (+inf entries) and drops its costs.
    """

    def __init__(self, terms: Iterable[tuple[float, Objective]]):
        self.terms = [(float(w), term) for w, term in terms]

    def evaluate(self, ctx: Any) -> dict[str, np.ndarray]:
        """Weighted sums of the terms' components (only the components some term gives)."""
        sums: dict[str, np.ndarray] = {}
        for w, term in self.terms:
            for name, values in term.evaluate(ctx).items():
                _accumulate(sums, name, w, values)
        return sums
