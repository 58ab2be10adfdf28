"""The risk-map sink of ``build-riskmap``: fuses each depth map and records the map.

:class:`RiskMapSink` receives every depth map of ``build-riskmap``'s per-frame loop,
updates a :class:`~uavnav.riskmap.map.RiskMap` and writes, in ``OUTDIR``:

* ``riskmap.mcap`` — the map over time for Foxglove (:mod:`uavnav.io.riskmap_mcap`): a
  snapshot every ``snapshot_every`` s of log time and at the last frame, the camera pose
  per frame;
* ``riskmap.tif`` (+ ``riskmap_prior.tif``, ``riskmap_ground.tif``, ``riskmap_max.tif`` below
  the highest camera altitude, the QGIS styles) at the end
  (:func:`uavnav.io.riskmap_tif.write_riskmap`), and optionally the figure
  (:func:`uavnav.riskmap.figure.plot_riskmap`).

:func:`format_summary` words its :meth:`~RiskMapSink.summary` for the command line.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import AtomicSink, check_output
from uavnav.io.riskmap_increment import increment_paths, write_increment
from uavnav.io.riskmap_mcap import RiskMapMcapWriter
from uavnav.io.riskmap_tif import riskmap_paths, write_riskmap
from uavnav.riskmap.figure import plot_riskmap
from uavnav.riskmap.map import RiskMap

__all__ = ["RiskMapSink", "format_summary"]


class RiskMapSink(AtomicSink):
    """Consumer of ``build-riskmap``'s per-frame depth maps: updates and records the risk map.

    Use as a context manager (or call :meth:`close`): on a normal exit the GeoTIFFs are
    written and ``riskmap.mcap`` is finalised; on an exception nothing is left behind
    (outputs are atomic).

    Parameters
    ----------
    riskmap : RiskMap
        The map to update (its prior and grid define the outputs).
    outdir : path
        Output directory (``riskmap.tif``, ``riskmap_prior.tif``, ``riskmap_ground.tif``,
        ``riskmap.mcap``).
    ground : ndarray (ny, nx), optional
        Terrain elevation per column (m AMSL) for ``riskmap_ground.tif``; NaN if unknown.
    snapshot_every : float
        Seconds (log time) between VoxelGrid snapshots; <= 0 writes only the final one.
        None disables ``riskmap.mcap``.
    tags : dict, optional
        Extra GeoTIFF tags (the prior model, options...).
    png : path, optional
        Write the figure of :func:`plot_riskmap` there at the end.
    """

    def __init__(
        self,
        riskmap: RiskMap,
        outdir,
        *,
        ground: np.ndarray | None = None,
        snapshot_every: float | None = 1.0,
        tags: dict | None = None,
        png=None,
    ):
        super().__init__()
        self.map = riskmap
        self.spec = riskmap.spec
        self.outdir = Path(outdir)
        self.ground = (
            np.full((self.spec.ny, self.spec.nx), np.nan, np.float32)
            if ground is None
            else np.asarray(ground, np.float32)
        )
        if self.ground.shape != (self.spec.ny, self.spec.nx):
            raise InputError(f"ground shape {self.ground.shape} does not match the grid")
        self.snapshot_every = snapshot_every
        self.tags = dict(tags or {})
        self.png = png
        # outputs written at close() are checked now, before the frames are processed
        for target in (*riskmap_paths(self.outdir / "riskmap.tif"), *increment_paths(self.outdir), png):
            if target is not None:
                check_output(target)
        self.positions: list[np.ndarray] = []
        self.frames_used = 0
        self.snapshots = 0
        self.update_seconds = 0.0
        self._t_last_snap: float | None = None
        self._t_last: float | None = None
        self._mcap: RiskMapMcapWriter | None = None
        if snapshot_every is not None:
            self._mcap = RiskMapMcapWriter(self._open_output(self.outdir / "riskmap.mcap"), self.spec)
            self._stack.callback(self._mcap.finish)  # runs before the file closes and is renamed

    def _write_snapshot(self, t: float) -> None:
        self._mcap.write_snapshot(t, self.map.probability(), np.asarray(self.positions))
        self.snapshots += 1
        self._t_last_snap = t

    # -- per frame -----------------------------------------------------------------------

    def update(
        self,
        stamp: float,
        depth: np.ndarray,
        var: np.ndarray,
        K: np.ndarray,
        T_map_cam: np.ndarray,
        pose_cov: np.ndarray | None = None,
    ) -> None:
        """Fuse one depth map (see :meth:`uavnav.riskmap.map.RiskMap.update` for units/frames)."""
        if self._closed:
            raise RuntimeError("RiskMapSink is closed")
        T = np.asarray(T_map_cam, float)
        t0 = time.perf_counter()
        st = self.map.update(depth, var, K, T, 0.0 if pose_cov is None else pose_cov)
        self.update_seconds += time.perf_counter() - t0
        if st.cells_measured:
            self.frames_used += 1
        self.positions.append(T[:3, 3].copy())
        if self._mcap is not None:
            self._mcap.write_pose(stamp, T)
            if self.snapshot_every > 0 and (
                self._t_last_snap is None or stamp - self._t_last_snap >= self.snapshot_every
            ):
                self._write_snapshot(stamp)
        self._t_last = stamp

    __call__ = update

    # -- end -----------------------------------------------------------------------------

    def close(self) -> dict:
        """Write the GeoTIFFs (and the figure), finalise the MCAP; return the summary."""
        if self._closed:
            return self.summary()
        try:
            if self._mcap is not None and self._t_last is not None and self._t_last_snap != self._t_last:
                self._write_snapshot(self._t_last)
            tags = {
                "UAVNAV_CONTENT": "posterior occupancy probability R per cell (Sinopoli et al. 2001, eq. 4)",
                "UAVNAV_SENSOR_MODEL": "eq. 5 corrected (docs/method.md section 3.2)",
                "UAVNAV_XI": f"{self.map.sensor.xi:g}",
                "UAVNAV_P_CLAMP": "{:g},{:g}".format(*self.map.sensor.p_clamp),
                "UAVNAV_R_CLAMP": "{:g},{:g}".format(*self.map.r_clamp),
                "UAVNAV_MAX_RANGE": f"{self.map.sensor.max_range:g}",
                "UAVNAV_FRAMES": str(self.map.frames),
                "UAVNAV_PRIOR_FILE": "riskmap_prior.tif (R0 per cell, same layout)",
                "UAVNAV_GROUND_FILE": "riskmap_ground.tif (terrain m AMSL per column, NaN without DEM)",
                "UAVNAV_MAX_FILE": "riskmap_max.tif (per column, max R between the terrain and the flight "
                                   "level; QGIS styles riskmap.qml, riskmap_max.qml)",
            }
            tags.update(self.tags)
            if self.map.summary().get("cells_observed", 0) == 0:
                # a map that saw nothing would replace a good one with the prior: refuse it
                raise InputError(f"the risk map observed no cell in {self.map.frames} frame(s): the camera "
                                 "never saw into the grid (check the camera intrinsics, the grid bounds and "
                                 "cell size, the camera range)")
            risk = self.map.probability()
            write_riskmap(self.outdir / "riskmap.tif", risk, self.map.prior, self.ground, self.spec, tags,
                          flight_level=self.flight_level())
            # what this flight added in log-odds, so that maps built separately merge (uavnav.fleet.merge)
            write_increment(self.outdir, self.map.logodds.astype(np.float64) - self.map.prior_logodds,
                            self.map.observations, self.spec, tags)
            if self.png:
                plot_riskmap(
                    self.png,
                    risk,
                    self.map.prior,
                    self.ground,
                    self.spec,
                    np.asarray(self.positions).reshape(-1, 3),
                    self.map.observations,
                )
        except BaseException as exc:
            self._closed = True
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._closed = True
        self._stack.close()
        return self.summary()

    def flight_level(self) -> float | None:
        """The highest camera altitude of the frames received (m AMSL), None before the first."""
        return float(np.max(np.asarray(self.positions)[:, 2])) if self.positions else None

    def summary(self) -> dict:
        """Frames received/used, cells updated, occupied cells, snapshots, update time."""
        s = self.map.summary()
        s.update(
            frames_used=self.frames_used,
            snapshots=self.snapshots,
            update_seconds=round(self.update_seconds, 3),
            update_ms_per_frame=round(1e3 * self.update_seconds / max(self.map.frames, 1), 2),
        )
        return s


def format_summary(s: dict) -> str:
    """One-paragraph human summary of :meth:`RiskMapSink.summary` for stderr."""
    return (
        f"risk map: {s['frames_used']}/{s['frames']} frames used, {s['cell_updates']} cell updates, "
        f"{s['cells_observed']} of {s['cells_total']} cells observed, "
        f"{s['occupied_observed']} observed cells occupied (R > 0.8), {s['snapshots']} snapshots, "
        f"map update {s['update_ms_per_frame']:.1f} ms/frame"
    )
