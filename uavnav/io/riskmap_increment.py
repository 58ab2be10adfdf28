"""The risk map's increment files: what the flights added, in log-odds, so maps merge exactly.

Law (4) is additive in log-odds (docs/method.md §3.1): with l = logit R, a map is
``l = l0 + Σ (logit p − logit R0)`` over its measurements. Stored beside ``riskmap.tif``:

* ``riskmap_increment.tif`` — the log-odds increment Σ (logit p − logit R0) per cell (nz
  float32 bands, the risk map's layout), i.e. ``logit R − logit R0`` before the final clamp;
* ``riskmap_observations.tif`` — frames in which each cell was observed (nz float32 bands).

:func:`uavnav.fleet.merge.merge_riskmaps` adds the increments of maps built separately.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.grid import GridSpec
from uavnav.io.riskmap_tif import read_layers, write_layers

INCREMENT_NAME = "riskmap_increment.tif"
OBSERVATIONS_NAME = "riskmap_observations.tif"


@dataclass(frozen=True)
class StoredIncrement:
    """An increment read back: ``dl`` and ``obs`` (nz, ny, nx) on ``spec``, and the file tags."""

    dl: np.ndarray
    obs: np.ndarray
    spec: GridSpec
    tags: dict


def increment_paths(outdir) -> tuple[Path, Path]:
    d = Path(outdir)
    return d / INCREMENT_NAME, d / OBSERVATIONS_NAME


def write_increment(outdir, dl: np.ndarray, obs: np.ndarray, spec: GridSpec,
                    tags: dict | None = None) -> None:
    """Write the increment and observation counts beside a risk map (atomically, joins an OutputSet)."""
    p_inc, p_obs = increment_paths(outdir)
    base = dict(tags or {})
    write_layers(p_inc, np.asarray(dl, np.float32), spec,
                 {**base, "UAVNAV_CONTENT": "log-odds increment sum(logit p - logit R0) per cell (law 4), "
                                            "before the final clamp"}, name="log-odds increment")
    write_layers(p_obs, np.asarray(obs, np.float32), spec,
                 {**base, "UAVNAV_CONTENT": "frames in which each cell was observed"}, name="observations")


def read_increment(outdir) -> StoredIncrement:
    """Read the increment files of a risk-map output directory."""
    p_inc, p_obs = increment_paths(outdir)
    for p in (p_inc, p_obs):
        if not p.exists():
            raise InputError(f"{outdir}: no {p.name} (made by uavnav 0.1 build-riskmap; rebuild the map to "
                             "merge it)")
    dl, spec, tags = read_layers(p_inc)
    obs, spec_o, _ = read_layers(p_obs)
    if spec_o != spec:
        raise InputError(f"{outdir}: {p_inc.name} and {p_obs.name} are on different grids")
    return StoredIncrement(dl=dl, obs=obs, spec=spec, tags=tags)
