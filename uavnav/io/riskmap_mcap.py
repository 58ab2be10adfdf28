"""The risk map over time: ``riskmap.mcap`` for Foxglove (write and read back).

``riskmap.mcap`` holds protobuf messages with ``foxglove.*`` schemas:

==========================  =========================  ===========================================
topic                       schema                     content
==========================  =========================  ===========================================
``/riskmap/voxels``         foxglove.VoxelGrid         R per cell, field ``risk`` uint8 =
                                                       round(255 R), at each snapshot
``/riskmap/camera_pose``    foxglove.PoseInFrame       camera pose per frame (frame ``riskmap``)
``/riskmap/trajectory``     foxglove.PosesInFrame      camera positions so far, with each snapshot
``/riskmap/tf_static``      foxglove.FrameTransforms   ``map`` -> ``riskmap`` once
==========================  =========================  ===========================================

Frames, one tree with ``depth.mcap`` and the flight log (each frame one parent): ``map`` is
the map CRS translated by ``map_origin`` (the first camera position rounded down to whole
metres, the rule and value of ``depth.mcap``; metadata record ``uavnav.map``, keys
``map_crs``, ``map_origin`` = JSON [E, N, Z]); ``riskmap`` is ``map`` shifted to the grid's
south-west bottom corner (``west, south, z_bottom``). The camera's tf comes from
``depth.mcap`` (``map`` -> ``base_link`` -> camera), so this file names no camera frame
parent; its poses are messages in ``riskmap``. Stamps are the camera's, to the nanosecond.
The grid geometry (CRS, corner, cell, shape) is in the metadata record ``uavnav.riskmap``.
Voxel layout in the message: slice = altitude layer (bottom first), row = northing (south
first), column = easting (west first).

:class:`RiskMapMcapWriter` writes the file from arrays (R per cell, camera poses);
:func:`read_grid_metadata` and :func:`iter_snapshots` read it back (``plan-local --replay``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavnav.errors import InputError
from uavnav.grid import GridSpec
from uavnav.io.depth_mcap import map_origin
from uavnav.io.logmessages import stamp_ns

__all__ = ["RiskMapMcapWriter", "Snapshot", "grid_origin", "iter_snapshots", "quantize_risk",
           "read_grid_metadata", "voxel_grid_message"]

VOXEL_TOPIC = "/riskmap/voxels"
POSE_TOPIC = "/riskmap/camera_pose"
TRAJ_TOPIC = "/riskmap/trajectory"
TF_TOPIC = "/riskmap/tf_static"
GRID_FRAME = "riskmap"
MAP_FRAME = "map"
METADATA_NAME = "uavnav.riskmap"


@dataclass
class Snapshot:
    """One risk-map snapshot read from ``riskmap.mcap``."""

    t: float  # s, the log's time base
    risk: np.ndarray  # (nz, ny, nx) float32, posterior R (stored to 1/255)
    spec: GridSpec
    position: np.ndarray  # (3,) map frame (x, y m in the CRS, z m AMSL): camera at time t


def _ns(t: float) -> int:
    return stamp_ns(t)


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

class RiskMapMcapWriter:
    """Writer of ``riskmap.mcap`` on an open binary file (see the module docstring).

    Parameters
    ----------
    fh : binary file object
        Open for writing; the caller closes it after :meth:`finish`.
    spec : GridSpec
        The grid of every snapshot (stored in the metadata record ``uavnav.riskmap``).
    """

    def __init__(self, fh, spec: GridSpec):
        from mcap_protobuf.writer import Writer

        self.spec = spec
        self.origin = grid_origin(spec)
        self._writer = Writer(fh)
        self.map_origin: np.ndarray | None = None
        sp = spec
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
                "frame_origin_map": json.dumps(self.origin.tolist()),
                "field": "risk: uint8 = round(255 R), R the posterior occupancy probability (eq. 4)",
                "layout": "slice = layer k (bottom first), row = northing (south first), column = easting",
                "vertical_datum": "orthometric, metres AMSL",
            },
        )

    def finish(self) -> None:
        """Write the MCAP summary and footer (before the file is closed)."""
        self._writer.finish()

    def _write(self, topic: str, message, t: float) -> None:
        ns = _ns(t)
        self._writer.write_message(topic, message, log_time=ns, publish_time=ns)

    def _write_frames(self, t: float, T_map_cam: np.ndarray) -> None:
        """At the first pose: the ``map`` origin (metadata) and ``map`` -> ``riskmap`` (once)."""
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        self.map_origin = map_origin(T_map_cam[:3, 3])
        self._writer.add_metadata("uavnav.map", {
            "map_crs": self.spec.crs, "map_origin": json.dumps(self.map_origin.tolist()),
            "map_frame": "map: the map CRS translated by map_origin [E, N, Z] (m; z AMSL), as in depth.mcap"})
        o = self.origin - self.map_origin
        tf = FrameTransform(timestamp=_timestamp(t), parent_frame_id=MAP_FRAME, child_frame_id=GRID_FRAME,
                            translation=Vector3(x=o[0], y=o[1], z=o[2]), rotation=_quat(np.eye(3)))
        self._write(TF_TOPIC, FrameTransforms(transforms=[tf]), t)

    def write_pose(self, t: float, T_map_cam: np.ndarray) -> None:
        """The camera pose at ``t`` (s): ``/riskmap/camera_pose`` (the first also the frames).

        ``T_map_cam`` (4, 4): camera optical frame -> map CRS (x, y m in the CRS, z m AMSL).
        """
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        if self.map_origin is None:
            self._write_frames(t, T_map_cam)
        p = T_map_cam[:3, 3] - self.origin
        q = _quat(T_map_cam[:3, :3])
        v = Vector3(x=p[0], y=p[1], z=p[2])
        pose = PoseInFrame(timestamp=_timestamp(t), frame_id=GRID_FRAME, pose=Pose(position=v, orientation=q))
        self._write(POSE_TOPIC, pose, t)

    def write_snapshot(self, t: float, risk: np.ndarray, positions: np.ndarray) -> None:
        """One snapshot at ``t`` (s): R (nz, ny, nx) and the camera positions so far (M, 3), map frame."""
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        self._write(VOXEL_TOPIC, voxel_grid_message(t, risk, self.spec), t)
        ident = Quaternion(x=0, y=0, z=0, w=1)
        track = np.asarray(positions) - self.origin
        if len(track) > 1000:  # keep each message small on long flights: at most ~1000 poses
            track = np.concatenate([track[:: -(-len(track) // 1000)], track[-1:]])
        poses = [Pose(position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=ident) for p in track]
        self._write(TRAJ_TOPIC, PosesInFrame(timestamp=_timestamp(t), frame_id=GRID_FRAME, poses=poses), t)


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
