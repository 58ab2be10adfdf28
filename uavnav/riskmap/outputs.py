"""Risk-map outputs: the per-frame sink, the Foxglove time series and the figure.

:class:`RiskMapSink` receives every depth map of ``build-riskmap``'s per-frame loop,
updates a :class:`~uavnav.riskmap.RiskMap` and writes, in ``OUTDIR``:

* ``riskmap.mcap`` — the map over time for Foxglove (protobuf, ``foxglove.*`` schemas):

  ==========================  =========================  ===========================================
  topic                       schema                     content
  ==========================  =========================  ===========================================
  ``/riskmap/voxels``         foxglove.VoxelGrid         R per cell, field ``risk`` uint8 =
                                                         round(255 R), every ``snapshot_every`` s
                                                         of log time and at the last frame
  ``/riskmap/camera_pose``    foxglove.PoseInFrame       camera pose per frame (frame ``riskmap``)
  ``/riskmap/trajectory``     foxglove.PosesInFrame      camera positions so far, with each snapshot
  ``/tf``                     foxglove.FrameTransform    ``riskmap`` -> ``camera_optical`` per frame
  ``/tf_static``              foxglove.FrameTransform    ``map`` -> ``riskmap`` once
  ==========================  =========================  ===========================================

  Frame ``riskmap`` is the map frame shifted to the grid's south-west bottom corner
  (``west, south, z_bottom``), so Foxglove renders small coordinates; choose it as the
  display frame. The grid geometry (CRS, corner, cell, shape) is in the MCAP metadata
  record ``uavnav.riskmap``. Voxel layout in the message: slice = altitude layer
  (bottom first), row = northing (south first), column = easting (west first).
* ``riskmap.tif`` (+ ``riskmap_prior.tif``, ``riskmap_ground.tif``) at the end, via
  :func:`uavnav.grid.write_riskmap`.

:func:`iter_snapshots` reads the snapshots back (``plan-local --replay``);
:func:`plot_riskmap` draws the ``--png`` figure.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.fileio import AtomicSink, atomic_path
from uavnav.grid import GridSpec, write_riskmap
from uavnav.riskmap.map import RiskMap

VOXEL_TOPIC = "/riskmap/voxels"
POSE_TOPIC = "/riskmap/camera_pose"
TRAJ_TOPIC = "/riskmap/trajectory"
GRID_FRAME = "riskmap"
MAP_FRAME = "map"
CAMERA_FRAME = "camera_optical"
METADATA_NAME = "uavnav.riskmap"


@dataclass
class Snapshot:
    """One risk-map snapshot read from ``riskmap.mcap``."""

    t: float  # s, the log's time base
    risk: np.ndarray  # (nz, ny, nx) float32, posterior R (stored to 1/255)
    spec: GridSpec
    position: np.ndarray  # (3,) map frame (x, y m in the CRS, z m AMSL): camera at time t


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def _timestamp(t: float):
    from google.protobuf.timestamp_pb2 import Timestamp

    ns = _ns(t)
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _quat(R: np.ndarray):
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def grid_origin(spec: GridSpec) -> np.ndarray:
    """Map-frame position of the ``riskmap`` frame: the grid's (west, south, z_bottom) corner."""
    return np.array([spec.west, spec.south, spec.z_bottom], float)


def quantize_risk(risk: np.ndarray) -> np.ndarray:
    """R in [0, 1] -> uint8 round(255 R) (the snapshots' storage; resolution 0.002)."""
    return np.round(np.clip(np.asarray(risk, np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def voxel_grid_message(t: float, risk: np.ndarray, spec: GridSpec):
    """A ``foxglove.VoxelGrid`` of R in frame ``riskmap`` (rows south to north).

    One field ``risk``, uint8 = round(255 R): 16x smaller than float32 after zstd and
    plenty for display and replanning (colour range 0..255 in Foxglove).
    """
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from foxglove_schemas_protobuf.VoxelGrid_pb2 import VoxelGrid

    data = np.ascontiguousarray(quantize_risk(risk)[:, ::-1, :])
    return VoxelGrid(
        timestamp=_timestamp(t),
        frame_id=GRID_FRAME,
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0, y=0, z=0, w=1)),
        row_count=spec.ny,
        column_count=spec.nx,
        cell_size=Vector3(x=spec.cell, y=spec.cell, z=spec.cell),
        slice_stride=spec.nx * spec.ny,
        row_stride=spec.nx,
        cell_stride=1,
        fields=[PackedElementField(name="risk", offset=0, type=PackedElementField.UINT8)],
        data=data.tobytes(),
    )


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
        self.positions: list[np.ndarray] = []
        self.frames_used = 0
        self.snapshots = 0
        self.update_seconds = 0.0
        self._t_last_snap: float | None = None
        self._t_last: float | None = None
        self._writer = None
        self._origin = grid_origin(self.spec)
        if snapshot_every is not None:
            self._open_mcap()

    # -- mcap ----------------------------------------------------------------------------

    def _open_mcap(self) -> None:
        from mcap_protobuf.writer import Writer

        fh = self._open_output(self.outdir / "riskmap.mcap")
        self._writer = Writer(fh)
        self._stack.callback(self._writer.finish)  # runs before the file closes and is renamed
        sp = self.spec
        self._writer.add_metadata(
            METADATA_NAME,
            {
                "crs": sp.crs,
                "west": repr(sp.west),
                "north": repr(sp.north),
                "z_bottom": repr(sp.z_bottom),
                "cell": repr(sp.cell),
                "nx": str(sp.nx),
                "ny": str(sp.ny),
                "nz": str(sp.nz),
                "frame": GRID_FRAME,
                "frame_origin_map": json.dumps(self._origin.tolist()),
                "field": "risk: uint8 = round(255 R), R the posterior occupancy probability (eq. 4)",
                "layout": "slice = layer k (bottom first), row = northing (south first), column = easting",
                "vertical_datum": "orthometric, metres AMSL",
            },
        )

    def _write_static_tf(self, t: float) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        o = self._origin
        self._writer.write_message(
            "/tf_static",
            FrameTransform(
                timestamp=_timestamp(t),
                parent_frame_id=MAP_FRAME,
                child_frame_id=GRID_FRAME,
                translation=Vector3(x=o[0], y=o[1], z=o[2]),
                rotation=_quat(np.eye(3)),
            ),
            log_time=_ns(t),
            publish_time=_ns(t),
        )

    def _write_pose(self, t: float, T: np.ndarray) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        p = T[:3, 3] - self._origin
        q = _quat(T[:3, :3])
        ns = _ns(t)
        v = Vector3(x=p[0], y=p[1], z=p[2])
        self._writer.write_message(
            POSE_TOPIC,
            PoseInFrame(timestamp=_timestamp(t), frame_id=GRID_FRAME, pose=Pose(position=v, orientation=q)),
            log_time=ns,
            publish_time=ns,
        )
        self._writer.write_message(
            "/tf",
            FrameTransform(
                timestamp=_timestamp(t),
                parent_frame_id=GRID_FRAME,
                child_frame_id=CAMERA_FRAME,
                translation=v,
                rotation=q,
            ),
            log_time=ns,
            publish_time=ns,
        )

    def _write_snapshot(self, t: float) -> None:
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        ns = _ns(t)
        self._writer.write_message(
            VOXEL_TOPIC,
            voxel_grid_message(t, self.map.probability(), self.spec),
            log_time=ns,
            publish_time=ns,
        )
        ident = Quaternion(x=0, y=0, z=0, w=1)
        track = np.asarray(self.positions) - self._origin
        if len(track) > 1000:  # keep each message small on long flights: at most ~1000 poses
            track = np.concatenate([track[:: -(-len(track) // 1000)], track[-1:]])
        poses = [Pose(position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=ident) for p in track]
        self._writer.write_message(
            TRAJ_TOPIC,
            PosesInFrame(timestamp=_timestamp(t), frame_id=GRID_FRAME, poses=poses),
            log_time=ns,
            publish_time=ns,
        )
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
        """Fuse one depth map (see :meth:`uavnav.riskmap.RiskMap.update` for units/frames)."""
        if self._closed:
            raise RuntimeError("RiskMapSink is closed")
        T = np.asarray(T_map_cam, float)
        t0 = time.perf_counter()
        st = self.map.update(depth, var, K, T, 0.0 if pose_cov is None else pose_cov)
        self.update_seconds += time.perf_counter() - t0
        if st.cells_measured:
            self.frames_used += 1
        self.positions.append(T[:3, 3].copy())
        if self._writer is not None:
            if self._t_last is None:
                self._write_static_tf(stamp)
            self._write_pose(stamp, T)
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
            if self._writer is not None and self._t_last is not None and self._t_last_snap != self._t_last:
                self._write_snapshot(self._t_last)
            tags = {
                "UAVNAV_CONTENT": "posterior occupancy probability R per cell (Sinopoli et al. 2001, eq. 4)",
                "UAVNAV_SENSOR_MODEL": "eq. 5 corrected (REFERENCE.md section 3)",
                "UAVNAV_XI": f"{self.map.xi:g}",
                "UAVNAV_P_CLAMP": "{:g},{:g}".format(*self.map.p_clamp),
                "UAVNAV_R_CLAMP": "{:g},{:g}".format(*self.map.r_clamp),
                "UAVNAV_MAX_RANGE": f"{self.map.max_range:g}",
                "UAVNAV_FRAMES": str(self.map.frames),
                "UAVNAV_PRIOR_FILE": "riskmap_prior.tif (R0 per cell, same layout)",
                "UAVNAV_GROUND_FILE": "riskmap_ground.tif (terrain m AMSL per column, NaN without DEM)",
            }
            tags.update(self.tags)
            risk = self.map.probability()
            write_riskmap(self.outdir / "riskmap.tif", risk, self.map.prior, self.ground, self.spec, tags)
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


# ---------------------------------------------------------------------------------------
# Reading snapshots back
# ---------------------------------------------------------------------------------------


def read_grid_metadata(path) -> GridSpec:
    """The :class:`GridSpec` stored in a ``riskmap.mcap``'s metadata."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for rec in reader.iter_metadata():
            if rec.name == METADATA_NAME:
                m = rec.metadata
                return GridSpec(
                    crs=m["crs"],
                    west=float(m["west"]),
                    north=float(m["north"]),
                    z_bottom=float(m["z_bottom"]),
                    cell=float(m["cell"]),
                    nx=int(m["nx"]),
                    ny=int(m["ny"]),
                    nz=int(m["nz"]),
                )
    raise InputError(f"{path} is not a uavnav riskmap.mcap (no '{METADATA_NAME}' metadata)")


def iter_snapshots(path) -> Iterator[Snapshot]:
    """Yield the risk-map snapshots of a ``riskmap.mcap`` in time order.

    Each :class:`Snapshot` has ``t`` (s), ``risk`` (nz, ny, nx) float32 in the
    :mod:`uavnav.grid` layout (row 0 northernmost), ``spec`` and ``position``: the
    camera's map-frame position at (or just before) ``t``. One snapshot is in memory
    at a time.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = Path(path)
    if not path.exists():
        raise InputError(f"risk-map time series not found: {path}")
    try:
        spec = read_grid_metadata(path)
        origin = grid_origin(spec)
        position = np.full(3, np.nan)
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, _msg, pb in reader.iter_decoded_messages(
                topics=[VOXEL_TOPIC, POSE_TOPIC], log_time_order=True
            ):
                if channel.topic == POSE_TOPIC:
                    p = pb.pose.position
                    position = np.array([p.x, p.y, p.z]) + origin
                    continue
                if (pb.row_count, pb.column_count) != (spec.ny, spec.nx):
                    raise InputError(f"{path}: snapshot size does not match the grid metadata")
                a = np.frombuffer(pb.data, dtype=np.uint8).reshape(spec.nz, spec.ny, spec.nx)
                t = pb.timestamp.seconds + pb.timestamp.nanos * 1e-9
                risk = a[:, ::-1, :].astype(np.float32) / np.float32(255.0)
                yield Snapshot(t=t, risk=risk, spec=spec, position=position.copy())
    except (McapError, ValueError, OSError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from exc


# ---------------------------------------------------------------------------------------
# Figure
# ---------------------------------------------------------------------------------------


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
            img, extent=ext, origin="upper", cmap="RdYlGn_r", vmin=0, vmax=1, interpolation="nearest"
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
    for row in axes:
        row[0].set_ylabel(f"northing (m), {spec.crs}", fontsize=8)
    fig.colorbar(
        im, ax=axes.ravel().tolist(), shrink=0.8, label="risk R (occupancy probability); grey = unseen"
    )
    fig.suptitle(f"risk map, {spec.cell:g} m cells, {spec.nx}x{spec.ny}x{spec.nz}", fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
