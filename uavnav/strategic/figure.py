"""Figure of a strategic plan: hillshade of the DEM, coarse path, refined path, waypoints;
optionally the terrain at several levels of detail (like the paper's Figs 3-4)."""

from __future__ import annotations

import os

import numpy as np

from uavnav.fileio import atomic_path
from uavnav.strategic.wavelets import levels_of_detail


def hillshade(z: np.ndarray, dx: float, dy: float, azimuth: float = 315.0,
              altitude: float = 45.0) -> np.ndarray:
    """Lambertian hillshade in [0, 1] of heights ``z`` (H, W) metres with cell size dx, dy metres.

    Nodata (NaN) stays NaN; valid cells next to it are shaded as if the terrain went on level
    (nearest valid height), not as a cliff down to a fill value (the black rim along nodata).
    """
    from scipy import ndimage

    ok = np.isfinite(z)
    if not ok.any():
        return np.full(z.shape, np.nan)
    zf = z
    if not ok.all():
        idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
        zf = z[tuple(idx)]
    gy, gx = np.gradient(zf, dy, dx)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = np.radians(360.0 - azimuth + 90.0), np.radians(altitude)
    hs = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.where(ok, np.clip(hs, 0, 1), np.nan)


def _label_waypoints(ax, xy: np.ndarray, alt: np.ndarray, min_sep_px: float = 22.0) -> int:
    """Label waypoints "index / altitude" where the label does not overlap another; return how many.

    Greedy in route order: each label tries four offsets around its point and is skipped when all
    four fall within ``min_sep_px`` display pixels of a placed label (the start and goal are always
    labelled).
    """
    ax.figure.canvas.draw()  # the data -> display transform needs the final axes size
    to_px = ax.transData.transform
    placed: list[np.ndarray] = []
    n = 0
    order = [0, len(xy) - 1] + list(range(1, len(xy) - 1))
    for i in dict.fromkeys(order):
        p = to_px(xy[i])
        for off in ((4, 4), (4, -14), (-24, 4), (-24, -14)):
            q = p + np.array(off)
            if i in (0, len(xy) - 1) or all(np.hypot(*(q - r)) >= min_sep_px for r in placed):
                ax.annotate(f"{i}\n{alt[i]:.0f} m", xy[i], fontsize=6, xytext=off, textcoords="offset points")
                placed.append(q)
                n += 1
                break
    return n


def plot_plan(path: str | os.PathLike, dem, plan, lod_levels: list[int] | None = None,
              max_size: int = 1200) -> None:
    """Write the plan figure (PNG) atomically.

    ``dem`` is an open :class:`uavnav.dem.Dem` (read decimated to ``max_size`` cells);
    ``plan`` a :class:`uavnav.strategic.planner.Plan`. Axes are planning-CRS metres.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    z, f = dem.read_decimated(max_size)
    t = dem.transform
    extent = (t.c, t.c + t.a * dem.width, t.f + t.e * dem.height, t.f)
    n = 1 + (len(lod_levels) if lod_levels else 0)
    fig, axes = plt.subplots(1, n, figsize=(7.5 * n, 7), squeeze=False)
    ax = axes[0, 0]
    hs = hillshade(z, dem.dx * f, dem.dy * f)
    ax.imshow(hs, cmap="gray", extent=extent, interpolation="bilinear")
    im = ax.imshow(z, cmap="terrain", alpha=0.45, extent=extent, interpolation="bilinear")
    fig.colorbar(im, ax=ax, shrink=0.7, label="terrain height (m, DEM datum)")
    ax.plot(plan.coarse_xy[:, 0], plan.coarse_xy[:, 1], "-", color="tab:orange", lw=2.5, alpha=0.8,
            label=f"coarse path (level {plan.levels[0].level})")
    ax.plot(plan.path_xy[:, 0], plan.path_xy[:, 1], "-", color="tab:red", lw=1.3, zorder=3,
            label=f"refined path (level {plan.levels[-1].level})")
    wxy = plan.route.xy
    many = len(wxy) > 40
    ax.plot(wxy[:, 0], wxy[:, 1], "o", mfc="white", mec="k", ms=3 if many else 6, zorder=1,
            label=f"waypoints ({len(wxy)}, altitudes {plan.route.alt_amsl.min():.0f}-"
                  f"{plan.route.alt_amsl.max():.0f} m AMSL)")
    ax.plot(*wxy[0], "g^", ms=12, label="start")
    ax.plot(*wxy[-1], "rs", ms=10, label="goal")
    # Enough surrounding terrain to see why the route goes where it goes, even on short routes.
    span = max(np.ptp(plan.path_xy[:, 0]), np.ptp(plan.path_xy[:, 1]))
    pad = max(0.25 * span, 40 * abs(dem.dx))
    px, py = plan.path_xy[:, 0], plan.path_xy[:, 1]
    ax.set_xlim(max(extent[0], px.min() - pad), min(extent[1], px.max() + pad))
    ax.set_ylim(max(extent[2], py.min() - pad), min(extent[3], py.max() + pad))
    ax.set_aspect("equal")
    ax.set_xlabel(f"easting (m, {plan.route.crs if len(plan.route.crs) < 30 else 'planning CRS'})")
    ax.set_ylabel("northing (m)")
    st = plan.stats
    ax.set_title(f"plan-global: {st['planar_length_m'] / 1000:.2f} km, climb {st['climb_m']:.0f} m, "
                 f"{len(wxy)} waypoints, min clearance {st['min_clearance_m']:.0f} m", fontsize=9)
    ax.legend(loc="best", fontsize=7)
    ax.set_facecolor("0.85")  # nodata: light grey, named in the legend
    ax.plot([], [], "s", color="0.85", mec="0.6", label="nodata (impassable)")
    ax.legend(loc="best", fontsize=7)
    if not many:
        fig.tight_layout()
        _label_waypoints(ax, wxy, plan.route.alt_amsl)
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))  # 6-7 digit eastings do not overlap
    if lod_levels:
        lods = levels_of_detail(z, lod_levels)
        for k, (j, pj) in enumerate(zip(lod_levels, lods, strict=True)):
            a = axes[0, k + 1]
            pj = np.where(np.isfinite(z), pj, np.nan)
            a.imshow(hillshade(pj, dem.dx * f, dem.dy * f), cmap="gray", extent=extent)
            a.imshow(pj, cmap="terrain", alpha=0.45, extent=extent)
            a.plot(plan.path_xy[:, 0], plan.path_xy[:, 1], "r-", lw=1)
            a.set_title(f"pseudocoiflet approximation P_{j} of the displayed grid "
                        f"({f * 2**j:.0f} DEM cells)", fontsize=8)
            a.set_aspect("equal")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
