"""The first pass over a flight log (behind :class:`uavnav.io.flightlog.FlightLog`).

One streaming pass keeps only the small messages (odometry ~150 bytes per sample, IMU,
fixes, one CameraInfo, tf, the origin) and counts every channel; images are decoded
later, one at a time. Out-of-order odometry and IMU samples are sorted by stamp.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavnav.io._mcapstream import Decoders, StreamState, iter_records
from uavnav.io.logmessages import fix_of, imu_sample, odom_sample, origin_of, stamp_of, transforms_of
from uavnav.io.logseries import ImuSeries, OdometrySeries, frozen_array
from uavnav.io.logtopics import (
    SMALL_ROLES,
    Damage,
    TopicInfo,
    normalize_type,
    role_for_topic,
    role_of,
    select_topics,
)


@dataclass(frozen=True)
class LogScan:
    """Everything the first pass read (see :class:`~uavnav.io.flightlog.FlightLog`)."""

    topics: list[TopicInfo]
    selected: dict[str, str | None]
    damage: list[Damage]
    has_summary: bool
    messages: int
    warnings: list[str]
    odometry: OdometrySeries
    imu: ImuSeries
    fixes: np.ndarray  # (K, 4) t s, lon deg, lat deg, ellipsoidal altitude m
    tfs: dict[tuple[str, str], np.ndarray]  # (parent, child) -> T_parent_child (4, 4)
    camera_info: object | None  # the first CameraInfo / CameraCalibration message
    origin: tuple[float, float, float] | None  # from the origin topic: lon, lat, h


class _Odometry:
    """Odometry samples as read, then sorted (:meth:`series`)."""

    def __init__(self):
        self.t: list[float] = []
        self.p: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.cov: list[np.ndarray | None] = []
        self.tw: list[np.ndarray] = []
        self.twcov: list[np.ndarray | None] = []
        self.frames = ("", "")

    def add(self, m, t: float) -> None:
        s = odom_sample(m)
        self.frames = (s.frame_id, self.frames[1] if s.child_frame_id is None else s.child_frame_id)
        if not s.valid:
            return
        self.t.append(t)
        self.p.append(s.p)
        self.q.append(s.q)
        self.cov.append(s.cov)
        if s.twist is not None:
            self.tw.append(s.twist)
            self.twcov.append(s.twist_var)

    def series(self, warnings: list[str]) -> OdometrySeries:
        if not self.t:
            return OdometrySeries.empty()
        t = np.asarray(self.t)
        order = np.argsort(t, kind="stable")
        t = t[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        cov = self.cov
        tw = self.tw
        twc = [c for c in self.twcov if c is not None]
        if np.any(np.diff(t) < 0) or np.any(np.diff(np.asarray(self.t)) < 0):
            warnings.append("odometry messages were out of order; sorted by stamp")
        return OdometrySeries(
            t=frozen_array(t[keep]),
            p=frozen_array(np.asarray(self.p)[order][keep]),
            q=frozen_array(np.asarray(self.q)[order][keep]),
            cov=(frozen_array(np.asarray(cov, dtype=np.float32)[order][keep])
                 if cov and all(c is not None for c in cov) else None),
            twist=(frozen_array(np.asarray(tw, float)[order][keep])
                   if tw and len(tw) == len(self.t) and np.any(tw) else None),
            twist_var=frozen_array(np.median(np.asarray(twc), axis=0)) if twc else None,
            frame_id=self.frames[0], child_frame_id=self.frames[1])


def _imu_series(rows: list[tuple], frame_id: str, base: str, tfs) -> ImuSeries:
    a = np.asarray(rows, dtype=float).reshape(-1, 9)
    a = a[np.argsort(a[:, 0], kind="stable")] if a.size else a
    T_bi = tfs.get((base, frame_id))
    if T_bi is None or not frame_id or frame_id == base:
        T_bi = None
    return ImuSeries(frozen_array(a[:, 0].copy()), frozen_array(a[:, 1:5].copy()),
                     frozen_array(a[:, 5].copy()), frozen_array(a[:, 6:9].copy()), frame_id,
                     None if T_bi is None else frozen_array(T_bi))


def scan_log(files: list[Path], overrides: Mapping[str, str | None]) -> LogScan:
    """One streaming pass over ``files``: inventory, odometry, IMU, fixes, tf, camera info, origin.

    ``overrides`` maps a role to the topic the user chose for it (None: by type).

    Raises
    ------
    InputError
        A file is not MCAP.
    ConfigError
        An override names a missing topic or one of another type.
    """
    state = StreamState()
    damage: list[Damage] = []
    warnings: list[str] = []
    counts: dict[str, int] = {}
    dec = Decoders()
    odom = _Odometry()
    fixes: list[tuple[float, float, float, float]] = []
    imu: list[tuple] = []  # t, quaternion (x, y, z, w), yaw variance, angular velocity (3)
    imu_frame = ""
    tfs: dict[tuple[str, str], np.ndarray] = {}
    camera_info = None
    origin = None
    topic_role: dict[str, str | None] = {}
    topic_type: dict[str, tuple[str, str]] = {}
    undecodable: set[str] = set()
    nmsg = 0
    for ch, schema, msg in iter_records(files, damage, state):
        nmsg += 1
        topic = ch.topic
        counts[topic] = counts.get(topic, 0) + 1
        if topic not in topic_type:
            tname = normalize_type(schema.name) if schema is not None else "(no schema)"
            topic_type[topic] = (tname, ch.message_encoding)
            topic_role[topic] = role_of(topic, tname)
        role = role_for_topic(overrides, topic, topic_role[topic])
        if role not in SMALL_ROLES:
            continue  # images are decoded when iterated; stamps come from the header there
        d = dec.get(ch, schema)
        if d is None:
            undecodable.add(topic)
            continue
        try:
            m = d(msg.data)
        except Exception as exc:
            warnings.append(f"{topic}: undecodable message skipped ({type(exc).__name__})")
            undecodable.add(topic)
            continue
        t = stamp_of(m, msg.log_time)
        if role == "odom":
            odom.add(m, t)
        elif role == "fix":
            fx = fix_of(m)
            if fx is not None:
                fixes.append((t, *fx))
        elif role == "imu":
            s = imu_sample(m)
            if s is not None:
                q, yaw_var, w = s
                imu.append((t, *q, yaw_var, *w))
                imu_frame = m.header.frame_id.lstrip("/")
        elif role == "origin":
            if origin is None:
                origin = origin_of(m)
        elif role == "camera_info":
            if camera_info is None:
                camera_info = m
        elif role == "tf":
            tfs.update(transforms_of(m))
    topics = []
    for (_f, _cid), (ch, schema) in state.channels.items():
        if ch.topic in {t.topic for t in topics}:
            continue
        tname = normalize_type(schema.name) if schema is not None else "(no schema)"
        enc_ok = ch.message_encoding in ("cdr", "protobuf")
        topics.append(TopicInfo(ch.topic, tname, ch.message_encoding, counts.get(ch.topic, 0),
                                role_of(ch.topic, tname), decodable=enc_ok and ch.topic not in undecodable))
    selected = select_topics(topics, overrides)
    odometry = odom.series(warnings)
    return LogScan(topics=topics, selected=selected, damage=damage, has_summary=state.summary,
                   messages=nmsg, warnings=warnings, odometry=odometry,
                   imu=_imu_series(imu, imu_frame, odometry.base_frame, tfs),
                   fixes=frozen_array(np.asarray(fixes, dtype=float).reshape(-1, 4)), tfs=tfs,
                   camera_info=camera_info, origin=origin)
