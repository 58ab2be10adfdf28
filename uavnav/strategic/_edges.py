"""Array kernel behind :mod:`uavnav.strategic.objectives`: edge weights of an 8-connected level."""

from __future__ import annotations

import numpy as np


def _edge_weights(nbr, length, rate, edge, use_edge, planar, out):
    """out[u, n] = length L + edge[u, n] + L (rate_u + rate_v) / 2 (inf where no neighbour).

    ``out`` may be ``edge`` itself (each entry is read before it is written).
    """
    rate = np.asarray(rate, np.float64)
    r = np.take(rate, np.maximum(nbr, 0))  # (K, 8) rate of the neighbour
    r += rate[:, None]
    r *= 0.5 * planar
    if length:
        r += length * planar
    if use_edge:
        r += edge
    r[nbr < 0] = np.inf
    out[...] = r
    return out
