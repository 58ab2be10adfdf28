"""Figure of a closed-loop flight: plan view and side view (``uavnav fly --png``)."""

from __future__ import annotations

import numpy as np

from uavnav.fileio import atomic_path
from uavnav.sim.world import Box

from .score import distance_to_obstacle


def _outline(o) -> np.ndarray:
    """(n, 2) footprint outline of an obstacle, map metres."""
    if isinstance(o, Box):
        c, s = np.cos(o.yaw), np.sin(o.yaw)
        u = np.array([-1, 1, 1, -1, -1]) * o.hx
        v = np.array([-1, -1, 1, 1, -1]) * o.hy
        return np.column_stack([o.cx + c * u - s * v, o.cy + s * u + c * v])
    a = np.linspace(0, 2 * np.pi, 33)
    return np.column_stack([o.cx + o.r * np.cos(a), o.cy + o.r * np.sin(a)])


def plot_flight(path, run, occupied: np.ndarray, sc: dict) -> None:
    """Plan view (map x, y) and side view (distance along the flight, altitude m AMSL).

    Shows the truly occupied cells near the flight altitude, the obstacles' outlines, the
    strategic route, the flown path (true), the last plan, the full-knowledge reference and
    the cells the final map holds above the threshold.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = run.planner.spec
    xyz = run.flown.positions
    route = run.world.route.xyz
    last = next((p.path for p in reversed(run.plans) if p.path is not None), None)
    ref = sc.get("reference_path")
    zc = spec.z_centers()
    band = (zc >= xyz[:, 2].min() - 4) & (zc <= xyz[:, 2].max() + 4)
    ext = (spec.west, spec.east, spec.south, spec.north)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(10, 9), gridspec_kw={"height_ratios": [3, 1.3]})
    occ = occupied[band].any(axis=0) if band.any() else np.zeros(spec.shape[1:], bool)
    seen = (run.risk[band] > run.planner.config.risk_threshold).any(axis=0) if band.any() else occ
    ax.imshow(
        np.where(seen, 1.0, np.nan),
        extent=ext,
        origin="upper",
        cmap="Reds",
        vmin=0,
        vmax=1.5,
        alpha=0.6,
        interpolation="nearest",
    )
    ax.imshow(
        np.where(occ, 1.0, np.nan),
        extent=ext,
        origin="upper",
        cmap="Greys",
        vmin=0,
        vmax=1.2,
        alpha=0.5,
        interpolation="nearest",
    )
    for o in run.world.world.obstacles:
        ol = _outline(o)
        ax.plot(ol[:, 0], ol[:, 1], "k-", lw=0.8)
    ax.plot(route[:, 0], route[:, 1], "b--", lw=1, label="strategic route")
    if ref is not None:
        ax.plot(ref[:, 0], ref[:, 1], "g:", lw=1.5, label="shortest safe path (full knowledge)")
    if last is not None:
        ax.plot(last[:, 0], last[:, 1], "c-", lw=1, label="last plan")
    ax.plot(xyz[:, 0], xyz[:, 1], "m-", lw=1.6, label="flown (true)")
    pad = 25.0
    ax.set_xlim(min(xyz[:, 0].min(), route[:, 0].min()) - pad, max(xyz[:, 0].max(), route[:, 0].max()) + pad)
    ax.set_ylim(min(xyz[:, 1].min(), route[:, 1].min()) - pad, max(xyz[:, 1].max(), route[:, 1].max()) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x (m, {spec.crs})")
    ax.set_ylabel("y (m)")
    c, p = sc["collisions"], sc["path"]
    ax.set_title(
        f"{run.world.name}: {c['occupied_cells_entered']} occupied cells entered, min clearance "
        f"{c['min_clearance_m']} m, path ratio {p['ratio']}; grey = truly occupied, red = mapped R > "
        f"{run.planner.config.risk_threshold:g} (flight altitudes)",
        fontsize=8,
    )
    ax.legend(fontsize=7, loc="best")

    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1))])
    g = run.world.world.terrain.height(xyz[:, 0], xyz[:, 1])
    bx.fill_between(s, g.min() - 5, g, color="0.8", label="terrain under the flight")
    for o in run.world.world.obstacles:
        d = distance_to_obstacle(o, xyz)
        i = int(np.argmin(d))
        if d[i] < 15.0:
            half = o.footprint_radius()
            bx.add_patch(plt.Rectangle((s[i] - half / 2, g[i]), half, o.z_top - g[i], color="k", alpha=0.35))
    bx.plot(s, xyz[:, 2], "m-", lw=1.5, label="flown altitude")
    if last is not None:
        k = np.argmin(np.linalg.norm(xyz[:, None, :2] - last[None, ::5, :2], axis=2), axis=0)
        bx.plot(s[k], last[::5, 2], "c.", ms=2, label="last plan")
    bx.set_xlabel("distance flown (m)")
    bx.set_ylabel("altitude (m AMSL)")
    bx.legend(fontsize=7, loc="best")
    bx.set_title("side view: obstacles within 15 m of the flight (grey bars, to their tops)", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
