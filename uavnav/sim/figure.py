"""The overview figure of a simulated flight (``uavnav simulate --png``)."""

from __future__ import annotations

import numpy as np

from uavnav.fileio import atomic_path
from uavnav.sim.truth import Truth
from uavnav.sim.world import Box


def write_overview(path, truth: Truth, images: np.ndarray, line: np.ndarray) -> None:
    """Write the overview PNG of a simulated flight (atomically).

    Left: the terrain around the track (m AMSL, hillshaded) with the planned line, the
    flown track, the start and end, and the obstacles' footprints. Right: the first and
    the middle camera frame, each above its true depth (m along the optical axis).

    Parameters
    ----------
    path : str or PathLike
        The PNG.
    truth : Truth
        The flight's ground truth (poses, world, depth on demand).
    images : (N, H, W) uint8
        The rendered frames.
    line : (M, 2)
        The planned flight line, map metres.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    hf = truth.world.terrain
    p = truth.T_map_base[:, :3, 3]
    m = 150.0
    x0, x1 = p[:, 0].min() - m, p[:, 0].max() + m
    y0, y1 = p[:, 1].min() - m, p[:, 1].max() + m
    j0, j1 = max(int((x0 - hf.west) / hf.dx), 0), min(int((x1 - hf.west) / hf.dx) + 1, hf.nx)
    i0, i1 = max(int((hf.north - y1) / hf.dy), 0), min(int((hf.north - y0) / hf.dy) + 1, hf.ny)
    z = hf.z[i0:i1, j0:j1].astype(float)
    gy, gx = np.gradient(z, hf.dy, hf.dx)
    az, el = np.radians(315.0), np.radians(45.0)
    shade = (np.clip(np.sin(el) + np.cos(el) * (-gx * np.sin(az) + gy * np.cos(az)), 0, None)
             / np.sqrt(1 + gx**2 + gy**2))
    ext = (hf.west + j0 * hf.dx, hf.west + j1 * hf.dx, hf.north - i1 * hf.dy, hf.north - i0 * hf.dy)
    fig = plt.figure(figsize=(12, 5.4), dpi=80)
    ax = fig.add_axes([0.04, 0.08, 0.42, 0.86])
    ax.imshow(z, extent=ext, cmap="terrain", alpha=0.9)
    ax.imshow(shade, extent=ext, cmap="gray", alpha=0.35)
    ax.plot(line[:, 0], line[:, 1], "w--", lw=1, label="planned line")
    ax.plot(p[:, 0], p[:, 1], "r-", lw=2, label="flown track")
    ax.plot(*p[0, :2], "go", label="start")
    ax.plot(*p[-1, :2], "bs", label="end")
    for o in truth.obstacles:
        if isinstance(o, Box):
            c, s_ = np.cos(o.yaw), np.sin(o.yaw)
            corners = np.array([[o.hx, o.hy], [-o.hx, o.hy], [-o.hx, -o.hy], [o.hx, -o.hy]])
            xy = corners @ np.array([[c, s_], [-s_, c]]) + [o.cx, o.cy]
            ax.add_patch(Polygon(xy, fc="saddlebrown", ec="k", lw=0.5))
        else:
            green = o.kind in ("tree", "crown")
            ax.add_patch(Circle((o.cx, o.cy), max(o.r, 1.0), fc="darkgreen" if green else "k",
                                ec="k", lw=0.5))
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_title(f"terrain (m AMSL, {truth.crs}) and obstacles", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="lower right")
    for col, k in enumerate((0, len(truth) // 2)):
        a = fig.add_axes([0.50 + 0.25 * col, 0.52, 0.23, 0.42])
        a.imshow(images[k], cmap="gray", vmin=0, vmax=255)
        a.set_title(f"frame {k} (t = {truth.stamps[k] - truth.stamps[0]:.1f} s)", fontsize=9)
        a.axis("off")
        b = fig.add_axes([0.50 + 0.25 * col, 0.06, 0.23, 0.42])
        d = truth.depth(k)
        vmax = float(np.percentile(d[np.isfinite(d)], 98)) if np.isfinite(d).any() else 1.0
        im = b.imshow(np.where(np.isfinite(d), d, np.nan), cmap="viridis", vmin=0, vmax=vmax)
        b.set_title("true depth (m along the optical axis)", fontsize=9)
        b.axis("off")
        fig.colorbar(im, ax=b, fraction=0.04, pad=0.02).ax.tick_params(labelsize=7)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
