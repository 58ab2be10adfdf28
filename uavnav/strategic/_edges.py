"""Array kernel behind :mod:`uavnav.strategic.objectives`: edge weights of an 8-connected level."""

from __future__ import annotations

import numpy as np


def _edge_weights(nbr, length, rate, edge, use_edge, planar, out):
    """out[u, n] = length L + edge[u, n] + L (rate_u + rate_v) / 2 (inf where no neighbour).

    ``out`` may be ``edge`` itself (each entry is read before it is written).
    """
    rate = np.asarray(rate, np.float64)
    missing = nbr < 0
    r = out if not use_edge else np.empty(nbr.shape)  # computed in place when there is no edge term
    # rate of the neighbour (int64 indices: numpy's take converts int32 ones element by element)
    np.take(rate, np.where(missing, 0, nbr).astype(np.int64), out=r)
    r += rate[:, None]
    r *= 0.5 * planar
    if length:
        r += length * planar
    if use_edge:
        if out is not edge:
            out[...] = edge
        out += r
    out[missing] = np.inf
    return out
