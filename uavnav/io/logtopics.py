"""The topics of a flight log: roles by message type, the topic chosen for each role, the inventory.

A log's channels are sorted into roles by their message type (ROS 2 or Foxglove
protobuf names); a user override names the topic of a role instead:

======================  ================================================================
role                    message types
======================  ================================================================
image                   ``sensor_msgs/msg/Image`` (mono8, rgb8, bgr8, rgba8, bgra8, mono16,
                        16UC1), ``sensor_msgs/msg/CompressedImage`` (JPEG, PNG),
                        ``foxglove.RawImage``, ``foxglove.CompressedImage``
camera_info             ``sensor_msgs/msg/CameraInfo``, ``foxglove.CameraCalibration``
odom                    ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/PoseWithCovarianceStamped``,
                        ``geometry_msgs/msg/PoseStamped``, ``foxglove.PoseInFrame``
fix                     ``sensor_msgs/msg/NavSatFix``, ``foxglove.LocationFix``
origin                  ``geographic_msgs/msg/GeoPointStamped``, or a fix type on a topic
                        whose name ends in ``origin`` (MAVROS ``gp_origin`` style)
imu                     ``sensor_msgs/msg/Imu``
tf                      ``tf2_msgs/msg/TFMessage``, ``foxglove.FrameTransform(s)``
======================  ================================================================

The override of role ``r`` is the reader's setting ``{r}_topic`` (``image_topic``,
``camera_info_topic``, ...); a bad one raises :class:`~uavnav.errors.ConfigError` naming it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from uavnav.errors import ConfigError

ROLES = ("image", "camera_info", "odom", "fix", "origin", "imu", "tf")

TYPES = {
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "foxglove.RawImage",
              "foxglove.CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration"),
    "odom": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped",
             "geometry_msgs/msg/PoseStamped", "foxglove.PoseInFrame"),
    "fix": ("sensor_msgs/msg/NavSatFix", "foxglove.LocationFix"),
    "origin": ("geographic_msgs/msg/GeoPointStamped",),
    "imu": ("sensor_msgs/msg/Imu",),
    "tf": ("tf2_msgs/msg/TFMessage", "foxglove.FrameTransform", "foxglove.FrameTransforms"),
}

#: The roles a first pass over the log reads (images are decoded only when iterated).
SMALL_ROLES = ("camera_info", "odom", "fix", "origin", "tf", "imu")


def normalize_type(name: str) -> str:
    """ROS 2 type names with the ``/msg/`` part (legacy ``pkg/Type`` -> ``pkg/msg/Type``)."""
    parts = name.split("/")
    if len(parts) == 2 and "." not in name:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def role_of(topic: str, type_name: str) -> str | None:
    """The role of a channel by its (normalized) message type, or None."""
    if type_name in ("sensor_msgs/msg/NavSatFix", "foxglove.LocationFix") and \
            topic.rstrip("/").endswith("origin"):
        return "origin"
    for role, types in TYPES.items():
        if type_name in types:
            return role
    return None


@dataclass(frozen=True)
class TopicInfo:
    """One channel of the log: its topic, type, encoding, message count and role."""

    topic: str
    type: str
    encoding: str
    count: int
    role: str | None
    decodable: bool = True


@dataclass(frozen=True)
class Damage:
    """Where a log stopped being readable (byte offset of the last complete record)."""

    file: str
    offset: int
    size: int
    messages: int
    reason: str
    after: int = 0  # messages recovered after the damage (from the chunks the summary indexes)
    lost: int | None = None  # messages lost, when the file's statistics give the total
    bad_chunks: int = 0  # chunks that could not be read

    def __str__(self) -> str:
        text = (f"{self.file}: damaged or truncated after byte {self.offset} of {self.size} "
                f"({self.reason}); recovered {self.messages} complete messages before the break")
        if self.after or self.bad_chunks:
            text += f" and {self.after} after it ({self.bad_chunks} unreadable chunk(s) skipped)"
        if self.lost is not None:
            text += f"; {self.lost} of {self.messages + self.after + self.lost} messages lost"
        return text


@dataclass(frozen=True)
class Inventory:
    """What a log holds: its channels, the topic selected per role, the damage found."""

    topics: list[TopicInfo]
    selected: dict[str, str | None]
    damage: list[Damage] = field(default_factory=list)
    has_summary: bool = False
    messages: int = 0

    def format(self) -> str:
        """A table of the channels (topic, type, encoding, count, role) and the damage."""
        lines = [f"{'topic':<40} {'type':<44} {'enc':<9} {'count':>7}  role"]
        for t in sorted(self.topics, key=lambda t: t.topic):
            role = t.role or "-"
            if t.role and self.selected.get(t.role) == t.topic:
                role += " (selected)"
            if not t.decodable:
                role += " [cannot decode]"
            lines.append(f"{t.topic:<40} {t.type:<44} {t.encoding:<9} {t.count:>7}  {role}")
        lines.append(f"{self.messages} messages; summary section: {'yes' if self.has_summary else 'no'}")
        for d in self.damage:
            lines.append(f"WARNING: {d}")
        return "\n".join(lines)

    def listing(self) -> str:
        """One line naming what is in the log (for error messages)."""
        return listing(self.topics)


def listing(topics: list[TopicInfo]) -> str:
    """One line naming the channels (for error messages)."""
    if not topics:
        return "the log holds no channels"
    return "the log holds: " + ", ".join(f"{t.topic} [{t.type}, {t.count}]"
                                         for t in sorted(topics, key=lambda t: t.topic))


def role_for_topic(overrides: Mapping[str, str | None], topic: str, type_role: str | None) -> str | None:
    """The role a topic is read for, given the overrides (None: not read).

    ``type_role`` is the role of the topic's message type (:func:`role_of`). A topic named
    by an override is read for that role when its type fits (else it is refused by
    :func:`select_topics`); a topic whose role another override claims is not read.
    """
    for role, name in overrides.items():
        if name is not None and name == topic:
            ok = type_role in (None, role) or {type_role, role} == {"fix", "origin"}
            return role if ok else None
    if type_role is not None and overrides.get(type_role) is not None:
        return None  # the user chose another topic for this role
    return type_role


def select_topics(topics: list[TopicInfo], overrides: Mapping[str, str | None]) -> dict[str, str | None]:
    """The topic of each role: the override, else the best candidate by type.

    Images: raw before compressed, then the busiest; tf: static first; others: the busiest.

    Raises
    ------
    ConfigError
        ``{role}_topic`` names a topic the log does not hold, or one of another type.
    """
    names = {t.topic for t in topics}
    sel: dict[str, str | None] = {}
    for role in ROLES:
        over = overrides.get(role)
        if over is not None:
            if over not in names:
                raise ConfigError(f"{role}_topic", f"{over}: no such topic; " + listing(topics))
            t = next(t for t in topics if t.topic == over)
            if t.role is not None and t.role != role and not (role == "fix" and t.role == "origin"):
                raise ConfigError(f"{role}_topic", f"{over}: type {t.type} is not a {role} type "
                                  f"({', '.join(TYPES[role])})")
            sel[role] = over
            continue
        cands = [t for t in topics if t.role == role and t.count > 0 and t.decodable]
        if role == "tf":
            cands.sort(key=lambda t: ("static" not in t.topic, t.topic))
        elif role == "image":
            # raw before compressed; then the busiest
            cands.sort(key=lambda t: ("Compressed" in t.type, "compressed" in t.topic, -t.count))
        else:
            cands.sort(key=lambda t: -t.count)
        sel[role] = cands[0].topic if cands else None
    return sel
