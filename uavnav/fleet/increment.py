"""Log-odds increments of flights on blocks of a common grid, and their exact sum.

Law (4) in log-odds is ``l_k = l_{k-1} + logit(p_k) − logit(R0)`` (docs/method.md §3.1): a
flight adds ``Σ_k (logit p_k − logit R0)`` to each cell it measured, whatever the cell held
before — as long as the map is not clamped in between. Increments therefore combine by
addition, commutative and associative: a map-reduce.

**Clamping in fleet mode.** OctoMap clamps the log-odds after every update, which makes the
result depend on the order of the measurements (and of the flights). Fleet mode builds each
flight's increment *unclamped* (only the sensor model's per-measurement clamp of p, which is
additive, stays) and clamps the *final sum* once to ``r_clamp`` (widened per cell to include
R0, as :class:`~uavnav.riskmap.map.RiskMap` does). The merged map then equals the sequential
map over the same flights built the same way, to float32 rounding, in any order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The map clamp while a flight's increment is built: none in practice (log-odds ±16 in float32).
UNCLAMPED = (1e-7, 1.0 - 1e-7)


@dataclass
class Increment:
    """What one or more flights added to a block of the common grid.

    Attributes
    ----------
    i0, j0 : int
        Row and column of the block's north-west cell in the common grid (all layers).
    dl : ndarray (nz, h, w) float64
        Σ (logit p − logit R0) per cell.
    obs : ndarray (nz, h, w) uint32
        Frames in which each cell was observed.
    frames, flights : int
    seconds : float
        Wall time of the flights' tasks, summed (s).
    peak_rss_mb : float
        Largest resident memory of a task's process (MiB).
    """

    i0: int
    j0: int
    dl: np.ndarray
    obs: np.ndarray
    frames: int = 0
    flights: int = 1
    seconds: float = 0.0
    peak_rss_mb: float = 0.0

    @property
    def rows(self) -> slice:
        return slice(self.i0, self.i0 + self.dl.shape[1])

    @property
    def cols(self) -> slice:
        return slice(self.j0, self.j0 + self.dl.shape[2])

    def __add__(self, other: Increment) -> Increment:
        """The sum over the union of both blocks."""
        i0, j0 = min(self.i0, other.i0), min(self.j0, other.j0)
        i1 = max(self.rows.stop, other.rows.stop)
        j1 = max(self.cols.stop, other.cols.stop)
        nz = self.dl.shape[0]
        dl = np.zeros((nz, i1 - i0, j1 - j0), np.float64)
        obs = np.zeros((nz, i1 - i0, j1 - j0), np.uint32)
        for part in (self, other):
            r = slice(part.i0 - i0, part.i0 - i0 + part.dl.shape[1])
            c = slice(part.j0 - j0, part.j0 - j0 + part.dl.shape[2])
            dl[:, r, c] += part.dl
            obs[:, r, c] += part.obs
        return Increment(i0, j0, dl, obs, self.frames + other.frames, self.flights + other.flights,
                         self.seconds + other.seconds, max(self.peak_rss_mb, other.peak_rss_mb))

    def on_grid(self, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(dl, obs) on the whole common grid ``shape`` (zeros outside the block)."""
        dl = np.zeros(shape, np.float64)
        obs = np.zeros(shape, np.uint32)
        dl[:, self.rows, self.cols] = self.dl
        obs[:, self.rows, self.cols] = self.obs
        return dl, obs


def clamped_logodds(l0: np.ndarray, dl: np.ndarray, r_clamp: tuple[float, float]) -> np.ndarray:
    """``l0 + dl`` clamped once to ``r_clamp`` (bounds widened per cell to include the prior), float32."""
    lo, hi = np.log(np.array(r_clamp) / (1.0 - np.array(r_clamp)))
    l0 = np.asarray(l0, np.float64)
    lmin = np.minimum(lo, l0)
    lmax = np.maximum(hi, l0)
    return np.clip(l0 + dl, lmin, lmax).astype(np.float32)


def tree_sum(items: list, add) -> object:
    """Pairwise (tree) reduction of ``items`` with ``add(a, b)``: depth log2(n), order fixed."""
    if not items:
        raise ValueError("nothing to sum")
    level = list(items)
    while len(level) > 1:
        nxt = [add(level[i], level[i + 1]) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    return level[0]
