"""Numba kernel behind :mod:`uavnav.strategic.objectives`: edge weights of an 8-connected level."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _edge_weights(nbr, length, rate, edge, use_edge, planar, out):
    """out[u, n] = length L + edge[u, n] + L (rate_u + rate_v) / 2 (inf where no neighbour).

    ``out`` may be ``edge`` itself (each entry is read before it is written).
    """
    kn = nbr.shape[0]
    for u in range(kn):
        for n in range(8):
            v = nbr[u, n]
            if v < 0:
                out[u, n] = np.inf
                continue
            pl = planar[n]
            w = length * pl
            if use_edge:
                w = w + edge[u, n]
            out[u, n] = w + pl * 0.5 * (rate[u] + rate[v])
    return out
