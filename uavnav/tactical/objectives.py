"""The tactical planner's cost terms, one objective per term (docs/method.md §4).

Every term is an :class:`uavnav.objectives.Objective` evaluated on a :class:`PlanContext`
(the risk map, its grid and the ground); it returns an unweighted *node* field (component
``"node"``: cost units charged on entering a cell; ``+inf`` = forbidden) and/or a *rate*
field (component ``"rate"``: cost units per metre flown through a cell, charged as the
mean of the two cells times the step length, the convention of scikit-image's
``MCP_Geometric``), both (nz, ny, nx). The shared :class:`uavnav.objectives.WeightedSum`
combines them and :func:`cost_fields` hands the sums to the solver as
:class:`~uavnav.tactical.solver.CostFields`. The move cost is then::

    c(s_i, s_j; u) = node(s_j) + ||s_j - s_i|| * (rate(s_i) + rate(s_j)) / 2

The paper's terms are:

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.errors import ConfigError, InputError
from uavnav.grid import GridSpec
from uavnav.objectives import Objective, WeightedSum
from uavnav.tactical.solver import CostFields


@dataclass
class PlanContext:
    """What the tactical objectives may look at.

    Attributes
    ----------
    risk : ndarray (nz, ny, nx) float
        Occupancy probability R of each cell (posterior of law (4), docs/method.md §3).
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


def cost_fields(objective: Objective, ctx: PlanContext) -> CostFields:
    """Evaluate ``objective`` (e.g. a :class:`WeightedSum`) on ``ctx`` into the solver's fields.

    A component no term gives is zero everywhere.
    """
    sums = objective.evaluate(ctx)
    unknown = set(sums) - {"node", "rate"}
    if unknown:
        raise ValueError(f"components {sorted(unknown)} have no meaning for the tactical planner")
    node = sums.get("node")
    rate = sums.get("rate")
    return CostFields(node=np.zeros(ctx.spec.shape) if node is None else node,
                      rate=np.zeros(ctx.spec.shape) if rate is None else rate)


def _check_per(per: str) -> str:
    if per not in ("metre", "cell"):
        raise ConfigError("per", f"cost form must be 'metre' or 'cell', got {per!r}")
    return per


class CellTerm(Objective):
    """A term given by a per-cell quantity ``value(ctx)`` (and optionally forbidden cells).

    ``per = "metre"`` (default): charged per metre flown, as the mean of the two cells times the
    step length (the line integral of the cell field between the centres; no bias between face
    and diagonal moves). ``per = "cell"``: charged once per cell entered, ``value(s_j)``, the
    paper's literal per-transition form (a diagonal move then buys up to 1.7 cells of progress for
    the price of one, so strong per-cell terms favour zig-zag diagonal paths).
    """

    def __init__(self, per: str = "metre"):
        self.per = _check_per(per)

    def value(self, ctx: PlanContext) -> np.ndarray:  # pragma: no cover - interface
        """(nz, ny, nx) the unweighted per-cell quantity."""
        raise NotImplementedError

    def forbidden(self, ctx: PlanContext) -> np.ndarray | None:
        """(nz, ny, nx) bool cells never to enter, or None."""
        return None

    def evaluate(self, ctx: PlanContext) -> dict[str, np.ndarray]:
        v = self.value(ctx)
        out = {"node": v} if self.per == "cell" else {"rate": v}
        bad = self.forbidden(ctx)
        if bad is not None:
            out["node"] = np.where(bad, np.inf, out.get("node", np.zeros(ctx.spec.shape)))
        return out


class RiskObjective(CellTerm):
    """(i) risk ``R(s)``; forbidden (+inf) where ``R > threshold`` (or not finite)."""

    def __init__(self, threshold: float = 0.8, per: str = "metre"):
        if not 0.0 < threshold <= 1.0:
            raise ConfigError("threshold", f"risk threshold must be in (0, 1], got {threshold}")
        super().__init__(per)
        self.threshold = threshold

    def value(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return np.where(np.isfinite(r), np.clip(r, 0.0, 1.0), 1.0)

    def forbidden(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return (r > self.threshold) | ~np.isfinite(r)


class LengthObjective(Objective):
    """(ii) path length: 1 cost unit per metre, i.e. ``||s_j - s_i||`` per move."""

    def evaluate(self, ctx: PlanContext) -> dict[str, np.ndarray]:
        return {"rate": np.ones(ctx.spec.shape)}


class AltitudeObjective(CellTerm):
    """(iii) ``|height above ground - agl|`` (metres) of the cell; zero at ``agl``."""

    def __init__(self, agl: float, per: str = "metre"):
        super().__init__(per)
        self.agl = float(agl)
        # the field depends on the grid and the ground only: kept for the next evaluation on
        # the same (a replanning loop evaluates the objective on every new map)
        self._memo: tuple[tuple, np.ndarray] | None = None

    def value(self, ctx):
        key = (ctx.spec, ctx.ground.shape, ctx.ground.tobytes())
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        hag = ctx.spec.z_centers()[:, None, None] - ctx.ground[None]
        dev = np.abs(hag - self.agl)
        out = np.where(np.isfinite(dev), dev, 0.0)
        out.flags.writeable = False
        self._memo = (key, out)
        return out


class ExplorationObjective(CellTerm):
    """(iv) gain on unexplored cells: ``-g(R)``, ``g = max(0, 1 - |R - 0.5| / band)``."""

    def __init__(self, band: float = 0.1, per: str = "metre"):
        super().__init__(per)
        self.band = float(band)

    def value(self, ctx):
        r = np.asarray(ctx.risk, dtype=float)
        return -np.clip(1.0 - np.abs(r - 0.5) / self.band, 0.0, 1.0)


class LegDistanceObjective(CellTerm):
    """(v) distance (metres) from the cell centre to the strategic leg segment ``a -> b`` (map x, y, z)."""

    def __init__(self, a, b, per: str = "metre"):
        super().__init__(per)
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float)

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

    def evaluate(self, ctx: PlanContext) -> dict[str, np.ndarray]:
        c = self.costs
        ok = np.isfinite(c) & (c >= 0)
        return {"node": np.where(~ok, np.inf, 0.0), "rate": np.where(ok, c, 0.0)}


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

    Parameters
    ----------
    prior : ndarray (nz, ny, nx)
        Prior occupancy probability R0 per cell.
    spec : GridSpec
        Its grid.

    Returns
    -------
    ndarray (ny, nx) float, metres AMSL.
    """
    occ = np.asarray(prior) > level
    any_occ = occ.any(axis=0)
    top = spec.nz - 1 - np.argmax(occ[::-1], axis=0)
    return np.where(any_occ, spec.z_bottom + (top + 1) * spec.cell, spec.z_bottom).astype(float)
