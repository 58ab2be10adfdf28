"""The ``plan-local --png`` figure: risk-map slices with the route and the local path, and a
side view of altitude along the path."""

from __future__ import annotations

import numpy as np

from uavnav.fileio import atomic_path
from uavnav.grid import GridSpec
from uavnav.io.riskmap_tif import risk_colormap


def _curtain(risk: np.ndarray, spec: GridSpec, xy: np.ndarray) -> np.ndarray:
    """Risk (nz, n) in the vertical curtain under the path's footprint ``xy`` (n, 2)."""
    j = np.clip(np.floor((xy[:, 0] - spec.west) / spec.cell).astype(int), 0, spec.nx - 1)
    i = np.clip(np.floor((spec.north - xy[:, 1]) / spec.cell).astype(int), 0, spec.ny - 1)
    return risk[:, i, j]


def plot_local(path, risk: np.ndarray, spec: GridSpec, ground: np.ndarray, threshold: float,
               route_xyz: np.ndarray, cells_xyz: np.ndarray, traj_xyz: np.ndarray, agl: float | None,
               title: str = "") -> None:
    """Write the figure (PNG) atomically.

    Parameters
    ----------
    risk : (nz, ny, nx) occupancy probability; spec : its grid; ground : (ny, nx) m AMSL.
    route_xyz : (N, 3) strategic waypoints; cells_xyz : (n, 3) discrete path (cell centres);
    traj_xyz : (m, 3) smoothed trajectory; all map frame (x, y in the CRS, z m AMSL).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    ext = [spec.west, spec.east, spec.south, spec.north]
    zc = spec.z_centers()
    k_lo = int(np.clip(np.floor((traj_xyz[:, 2].min() - spec.z_bottom) / spec.cell), 0, spec.nz - 1))
    k_hi = int(np.clip(np.floor((traj_xyz[:, 2].max() - spec.z_bottom) / spec.cell), 0, spec.nz - 1))
    k_med = int(np.clip(np.floor((np.median(traj_xyz[:, 2]) - spec.z_bottom) / spec.cell), 0, spec.nz - 1))
    fig = plt.figure(figsize=(15, 9.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 2, height_ratios=[1.5, 1])
    cmap = risk_colormap()  # the one risk colour map (riskmap.png, QGIS styles)
    red = ListedColormap([(0, 0, 0, 0), (0.1, 0.1, 0.6, 0.45)])  # above the threshold: blue shade
    panels = [
        (risk[k_med], f"risk R at layer {k_med} (z = {zc[k_med]:.0f} m AMSL, median path altitude)"),
        (risk[k_lo:k_hi + 1].max(axis=0),
         f"max R over the path's altitudes {zc[k_lo]:.0f}-{zc[k_hi]:.0f} m AMSL"),
    ]
    for n, (img, ttl) in enumerate(panels):
        ax = fig.add_subplot(gs[0, n])
        im = ax.imshow(img, extent=ext, origin="upper", cmap=cmap, vmin=0, vmax=1, interpolation="nearest")
        ax.imshow((img > threshold).astype(float), extent=ext, origin="upper", cmap=red, vmin=0, vmax=1,
                  interpolation="nearest")
        ax.plot(route_xyz[:, 0], route_xyz[:, 1], "o--", color="tab:cyan", lw=1.2, ms=5,
                label="strategic route")
        ax.plot(cells_xyz[:, 0], cells_xyz[:, 1], ".", color="tab:green", ms=2.5, label="DP cells")
        ax.plot(traj_xyz[:, 0], traj_xyz[:, 1], "-", color="tab:blue", lw=1.6, label="trajectory")
        ax.plot(*traj_xyz[0, :2], "^", color="white", mec="k", ms=9, label="start")
        ax.plot(*traj_xyz[-1, :2], "*", color="yellow", mec="k", ms=13, label="goal")
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_title(ttl, fontsize=10)
        ax.set_xlabel("easting (m)")
        ax.set_ylabel("northing (m)")
        ax.ticklabel_format(useOffset=False, style="plain")
        if n == 0:
            ax.legend(loc="best", fontsize=8, framealpha=0.8)
        fig.colorbar(im, ax=ax, shrink=0.8,
                     label=f"risk R (occupancy probability; blue shade: > {threshold:g}, never entered)")
    ax = fig.add_subplot(gs[1, :])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(traj_xyz[:, :2], axis=0), axis=1))])
    cur = _curtain(risk, spec, traj_xyz[:, :2])
    ax.pcolormesh(s, np.concatenate([zc - spec.cell / 2, [zc[-1] + spec.cell / 2]]),
                  cur[:, :-1] if cur.shape[1] > 1 else cur, cmap=cmap, vmin=0, vmax=1, shading="flat")
    j = np.clip(np.floor((traj_xyz[:, 0] - spec.west) / spec.cell).astype(int), 0, spec.nx - 1)
    i = np.clip(np.floor((spec.north - traj_xyz[:, 1]) / spec.cell).astype(int), 0, spec.ny - 1)
    g = ground[i, j]
    if np.isfinite(g).any():
        ax.plot(s, g, color="saddlebrown", lw=1.5, label="ground")
        if agl is not None:
            ax.plot(s, g + agl, ":", color="tab:green", lw=1.2, label=f"preferred {agl:g} m above ground")
    ax.plot(s, traj_xyz[:, 2], color="tab:blue", lw=2, label="trajectory altitude")
    ax.set_xlabel("distance along the path (m)")
    ax.set_ylabel("altitude (m AMSL)")
    ax.set_title("side view: risk in the curtain under the path, ground and altitude", fontsize=10)
    ax.set_ylim(spec.z_bottom, spec.z_top)
    ax.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
