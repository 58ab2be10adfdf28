"""The ``build-riskmap --png`` figure: slices of the risk map and a top-down projection."""

from __future__ import annotations

import numpy as np

from uavnav.fileio import atomic_path
from uavnav.grid import GridSpec
from uavnav.io.riskmap_tif import risk_colormap

__all__ = ["plot_riskmap"]


def _agl_slice(arr: np.ndarray, spec: GridSpec, ground: np.ndarray, h: float) -> np.ndarray:
    """Values of ``arr`` at height ``h`` m above the ground of each column (NaN outside)."""
    k = np.floor((ground + h - spec.z_bottom) / spec.cell)
    ok = np.isfinite(k) & (k >= 0) & (k < spec.nz)
    ki = np.where(ok, k, 0).astype(int)
    out = np.take_along_axis(arr, ki[None], axis=0)[0].astype(float)
    out[~ok] = np.nan
    return out


def plot_riskmap(
    path,
    risk: np.ndarray,
    prior: np.ndarray,
    ground: np.ndarray,
    spec: GridSpec,
    trajectory: np.ndarray | None = None,
    observations: np.ndarray | None = None,
    heights=(3.0, 10.0, 20.0),
) -> None:
    """The ``--png`` figure: horizontal slices and a top-down max-projection, with the track.

    Slices follow the terrain (heights above ground) when the ground is known, else
    they are grid layers at fixed altitudes; the max-projection takes, per column, the
    largest R above the ground. Cells never observed are drawn faded.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    has_ground = np.isfinite(ground).any()
    zc = spec.z_centers()
    above = zc[:, None, None] > (ground[None] if has_ground else -np.inf)
    panels = []
    if has_ground:
        for h in heights:
            panels.append(
                (
                    f"{h:g} m above ground",
                    _agl_slice(risk, spec, ground, h),
                    None if observations is None else _agl_slice(observations, spec, ground, h),
                )
            )
    else:
        for k in np.linspace(0, spec.nz - 1, 3).round().astype(int):
            panels.append(
                (
                    f"z = {zc[k]:.0f} m AMSL",
                    risk[k].astype(float),
                    None if observations is None else observations[k].astype(float),
                )
            )
    if trajectory is not None and len(trajectory):
        kf = int(np.clip((np.median(trajectory[:, 2]) - spec.z_bottom) // spec.cell, 0, spec.nz - 1))
        panels.append(
            (
                f"flight level z = {zc[kf]:.0f} m AMSL",
                risk[kf].astype(float),
                None if observations is None else observations[kf].astype(float),
            )
        )
    # only cells entirely above the terrain (a cell cut by the surface carries the terrain prior)
    above = zc[:, None, None] - 0.5 * spec.cell >= (ground[None] if has_ground else -np.inf)
    mx = np.where(above, risk, np.nan)
    with np.errstate(all="ignore"):
        proj = np.nanmax(np.where(np.isnan(mx), -1, mx), axis=0).astype(float)
    proj[proj < 0] = np.nan
    seen_any = None if observations is None else np.where(above, observations, 0).max(axis=0).astype(float)
    panels.append(("max over the column above ground", proj, seen_any))

    n = len(panels)
    ncol = 3
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol + 1.2, 4.2 * nrow + 0.6), squeeze=False)
    ext = (spec.west, spec.east, spec.south, spec.north)
    # zoom on what was observed (and the track), with a margin
    view = None
    if observations is not None and observations.any():
        cols = observations.any(axis=0)
        ii, jj = np.nonzero(cols)
        xs = spec.west + (np.array([jj.min(), jj.max() + 1])) * spec.cell
        ys = spec.north - (np.array([ii.max() + 1, ii.min()])) * spec.cell
        if trajectory is not None and len(trajectory):
            xs = np.r_[xs, trajectory[:, 0]]
            ys = np.r_[ys, trajectory[:, 1]]
        m = 20.0
        view = (
            max(xs.min() - m, spec.west),
            min(xs.max() + m, spec.east),
            max(ys.min() - m, spec.south),
            min(ys.max() + m, spec.north),
        )
    im = None
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for ax, (title, img, obs) in zip(axes.ravel(), panels, strict=False):
        im = ax.imshow(
            img, extent=ext, origin="upper", cmap=risk_colormap(), vmin=0, vmax=1, interpolation="nearest"
        )
        if obs is not None:
            unseen = np.where(np.nan_to_num(obs) > 0, np.nan, 1.0)
            ax.imshow(
                unseen,
                extent=ext,
                origin="upper",
                cmap="Greys",
                vmin=0,
                vmax=2,
                alpha=0.55,
                interpolation="nearest",
            )
        if trajectory is not None and len(trajectory):
            ax.plot(trajectory[:, 0], trajectory[:, 1], "-", color="#2040ff", lw=1.2, label="flown")
            ax.plot(trajectory[0, 0], trajectory[0, 1], "o", color="#2040ff", ms=4)
        if view is not None:
            ax.set_xlim(view[0], view[1])
            ax.set_ylim(view[2], view[3])
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("easting (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.xaxis.set_major_locator(MaxNLocator(4))  # 7-digit eastings: few ticks, no overlap
        ax.yaxis.set_major_locator(MaxNLocator(5))
    for row in axes:
        row[0].set_ylabel(f"northing (m), {spec.crs}", fontsize=8)
    fig.colorbar(
        im, ax=axes.ravel().tolist(), shrink=0.8, label="risk R (occupancy probability); grey = unseen"
    )
    handles = [Patch(facecolor="0.6", alpha=0.55, label="never observed")]
    if trajectory is not None and len(trajectory):
        handles.insert(0, plt.Line2D([], [], color="#2040ff", marker="o", ms=4, lw=1.2,
                                     label="camera track (dot: start)"))
    fig.legend(handles=handles, loc="lower right", fontsize=8, frameon=True)
    fig.suptitle(f"risk map, {spec.cell:g} m cells, {spec.nx}x{spec.ny}x{spec.nz}", fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
