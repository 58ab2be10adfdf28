"""The method of the risk map: the sensor model (5) and the updating law (4) (docs/method.md §3).

Each cell holds the probability R that it is occupied. One depth measurement d of the
cell gives P̂(occ | d) by the **sensor model (5)**, in its corrected form
(:func:`sensor_model`); the **updating law (4)** fuses it into the cell, most simply in
log-odds (:func:`update_logodds`; the paper's probability form is
:func:`update_probability`).

The settings of the model are members of the map, as OctoMap's hit/miss probabilities
and clamping thresholds are members of its tree: a :class:`~uavnav.riskmap.map.RiskMap`
owns its :class:`SensorModel` (ξ, the clamp of p, which depth it uses and how a cell's
footprint samples combine) and its map clamp ``r_clamp``.

Engineering additions the paper leaves out (docs/method.md §3): p is clamped to
``p_clamp`` so one frame cannot make a cell certain; the map's log-odds are clamped to
``r_clamp`` (OctoMap's 0.1192 / 0.971 by default) so a newly appeared obstacle is still
detected within a few frames; pixels without usable depth or with too large a σ are
skipped (as σ -> inf, (5) tends to R_0/2, a spurious "free" vote).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from uavnav.errors import ConfigError

__all__ = [
    "SensorModel",
    "logit",
    "probability_interval",
    "sensor_model",
    "sigmoid",
    "update_logodds",
    "update_probability",
]


# ---------------------------------------------------------------------------------------
# Sensor model (5), corrected
# ---------------------------------------------------------------------------------------


def sensor_model(s, sigma, xi, r0):
    """Sensor model (5), corrected: P̂(occ | d), the probability that a cell is occupied.

    The corrected form of the paper's formula (docs/method.md §3)::

        p = R0·Φ(s/σ) + (1−R0)·ξ/√(σ²+ξ²)·exp(−s²/(2(σ²+ξ²)))·Φ(ξ·s/(σ·√(σ²+ξ²)))

    derived with the surface depth D ~ N(d, σ²) along the ray and an obstacle thickness
    T Rayleigh-distributed with scale ξ (P(T ≥ u) = exp(−u²/2ξ²)); cells hidden behind
    the obstacle keep the prior.

    Parameters
    ----------
    s : array_like
        Signed distance (m) of the cell centre behind the measured surface: distance of
        the cell from the camera minus the measured depth at its projection, both along
        the optical axis. ``-inf`` (the ray saw nothing, e.g. sky) gives p = 0.
    sigma : array_like
        Standard deviation of ``s`` (m), > 0.
    xi : float or array_like
        Obstacle-depth (thickness) scale ξ (m), > 0.
    r0 : array_like
        Prior occupancy R_0 of the cell, in (0, 1).

    Returns
    -------
    ndarray
        p in [0, 1], broadcast shape of the inputs. Check values (σ=0.5, ξ=2, R_0=0.3):
        s=−1 → 0.022626, s=0 → 0.48955, s=1 → 0.8811, s=5 → 0.335859.
    """
    s = np.asarray(s)
    dtype = np.result_type(s, np.float32)
    s = s.astype(dtype, copy=False)
    sigma = np.asarray(sigma, dtype=dtype)
    r0 = np.asarray(r0, dtype=dtype)
    xi = np.asarray(xi, dtype=dtype)
    q2 = sigma * sigma + xi * xi
    q = np.sqrt(q2)
    with np.errstate(invalid="ignore", over="ignore"):
        a = r0 * ndtr(s / sigma)
        # exp(-s²/…)·Φ(…) -> 0·0 for s = -inf; the product is defined as 0 there
        b = (1 - r0) * (xi / q) * np.exp(-(s * s) / (2 * q2)) * ndtr(xi * s / (sigma * q))
    b = np.where(np.isfinite(b), b, 0).astype(dtype, copy=False)
    return a + b


# ---------------------------------------------------------------------------------------
# Updating law (4)
# ---------------------------------------------------------------------------------------


def logit(p):
    """Log-odds ln(p / (1 − p)) of a probability (array_like, in (0, 1))."""
    p = np.asarray(p)
    return np.log(p) - np.log1p(-p)


def sigmoid(l):
    """Probability 1 / (1 + exp(−l)) of a log-odds (the inverse of :func:`logit`)."""
    return 1.0 / (1.0 + np.exp(-l))


def update_logodds(l_prev, p, r0):
    """Updating law (4) in log-odds form: l_k = l_{k−1} + logit(p) − logit(R_0).

    Parameters
    ----------
    l_prev : array_like
        Log-odds of R_{k−1}.
    p : array_like
        Sensor model output P̂(occ | d_k), in (0, 1) (clamp it first).
    r0 : array_like
        Prior R_0, in (0, 1).

    Returns
    -------
    ndarray
        Log-odds of R_k. A measurement equal to the prior (p = R_0) changes nothing,
        and independent measurements commute (the increments add).
    """
    return np.asarray(l_prev) + logit(p) - logit(r0)


def update_probability(r_prev, p, r0):
    """Updating law (4) as printed in the paper, in probabilities (reference form).

    R_k = 1 − {1 + [p/(1−p)]·[R_{k−1}/(1−R_{k−1})]·[(1−R_0)/R_0]}⁻¹.
    Equivalent to :func:`update_logodds`; kept for checking it.
    """
    r_prev, p, r0 = (np.asarray(x, dtype=float) for x in (r_prev, p, r0))
    return 1.0 - 1.0 / (1.0 + (p / (1 - p)) * (r_prev / (1 - r_prev)) * ((1 - r0) / r0))


# ---------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------


def probability_interval(field: str, pair) -> tuple[float, float]:
    """A clamp (MIN, MAX) of probabilities, as floats.

    Raises :class:`~uavnav.errors.ConfigError` on ``field`` unless 0 < MIN < MAX < 1.
    """
    lo, hi = pair
    if not 0 < lo < hi < 1:
        raise ConfigError(field, f"need 0 < MIN < MAX < 1, got {lo},{hi}")
    return float(lo), float(hi)


@dataclass(frozen=True)
class SensorModel:
    """The measurement model of a cell: sensor model (5), which depth it takes and how.

    Attributes
    ----------
    xi : float
        Obstacle-depth (thickness) scale ξ of (5) (m), set off-line.
    p_clamp : (float, float)
        Clamp of the sensor model's output p per measurement, 0 < MIN < MAX < 1.
    sigma_max : float
        Measurements whose σ of s exceeds this (m) are skipped: the expected evidence
        (5) gives a cell truly holding the surface turns negative when σ grows too large
        (for ξ = 3 m near σ = 4.5 m at R_0 = 0.3, σ = 2.2 m at R_0 = 0.5), so about 4 m
        with the DEM prior (R_0 0.05-0.4 in the air), 2 m with a flat prior of 0.5.
    rel_sigma_max : float
        ... or whose σ exceeds this fraction of the measured depth (plus one cell).
    min_range, max_range : float
        Cells closer than ``min_range`` or farther than ``max_range`` (m along the
        optical axis) are not updated; ``max_range`` is the camera's useful range.
    footprint : bool
        True: compare the cell with the depth at 5 points of its image footprint widened
        by the lateral pose uncertainty (the centre and ±√3·σ_lat along both image axes:
        the unscented points of the projection's distribution). A cell is occupied if
        any part of it holds a surface, so the rays through it combine as an "or", not
        an average. False: the paper's centre pixel only, the lateral pose error then
        counted as depth error.
    footprint_rank : {0, 1, 2, 3}
        With ``footprint``, which of the footprint's values of (5) is the cell's p:
        1 the largest (as occupied as its most occupied ray), 2 the second largest (two
        rays must agree: one pixel of foreground depth bled across an occlusion edge
        cannot mark the free cell beside an obstacle), 3 the third; 0 their weighted
        mean (centre 1/3, the others 1/6: (5) marginalised over where the cell projects).
    """

    xi: float = 3.0
    p_clamp: tuple[float, float] = (0.02, 0.98)
    sigma_max: float = 4.0
    rel_sigma_max: float = 0.15
    min_range: float = 0.5
    max_range: float = 150.0
    footprint: bool = True
    footprint_rank: int = 2

    def __post_init__(self):
        checks = (
            ("xi", self.xi > 0, "must be > 0 m"),
            ("sigma_max", self.sigma_max > 0, "must be > 0 m"),
            ("rel_sigma_max", self.rel_sigma_max > 0, "must be > 0"),
            ("min_range", self.min_range >= 0, "must be >= 0 m"),
            ("max_range", self.max_range > self.min_range, f"must be > min_range ({self.min_range:g} m)"),
            ("footprint_rank", self.footprint_rank in (0, 1, 2, 3), "must be 0, 1, 2 or 3"),
        )
        for name, ok, reason in checks:
            if not ok:
                raise ConfigError(name, f"{reason}, got {getattr(self, name)}")
        values = dict(
            xi=float(self.xi),
            p_clamp=probability_interval("p_clamp", self.p_clamp),
            sigma_max=float(self.sigma_max),
            rel_sigma_max=float(self.rel_sigma_max),
            min_range=float(self.min_range),
            max_range=float(self.max_range),
            footprint=bool(self.footprint),
            footprint_rank=int(self.footprint_rank),
        )
        for name, v in values.items():  # normalised types (the kernels are compiled per type)
            object.__setattr__(self, name, v)

    def probability(self, s, sigma, r0) -> np.ndarray:
        """Sensor model (5) with this ξ, clamped to ``p_clamp`` (see :func:`sensor_model`)."""
        return np.clip(sensor_model(s, sigma, self.xi, r0), self.p_clamp[0], self.p_clamp[1])
