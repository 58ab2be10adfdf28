"""Stream the records of MCAP files, stopping cleanly at damage (behind :mod:`uavnav.io.flightlog`).

Every file is read with a non-seeking stream reader (``mcap.StreamReader``), so logs
without a summary or index, and truncated logs, are read up to the last complete record
(the library's seeking reader returns nothing for a truncated file). Messages are
decoded per channel with the ROS 2 (CDR) or protobuf decoder factories.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from uavnav.errors import InputError
from uavnav.io.logtopics import Damage


def log_files(path: Path) -> list[Path]:
    """The MCAP files of a log: the file itself, or a rosbag2 directory's ``*.mcap`` in split order."""
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=lambda p: [int(s) if s.isdigit() else s
                                                           for s in re.split(r"(\d+)", p.name)])
        if not files:
            raise InputError(f"{path}: directory holds no .mcap files")
        return files
    if not path.exists():
        raise InputError(f"{path}: no such file")
    return [path]


class Decoders:
    """Per-channel decoders (ROS 2 CDR and protobuf); None when undecodable.

    ``errors`` maps a topic to why its schema could not be read.
    """

    def __init__(self):
        from mcap_protobuf.decoder import DecoderFactory as PbFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        self._factories = [Ros2Factory(), PbFactory()]
        self._cache: dict[tuple[int, int], object] = {}
        self.errors: dict[str, str] = {}

    def get(self, channel, schema):
        """The decoder of a channel (bytes -> message object), or None."""
        key = (id(channel), id(schema))
        if key in self._cache:
            return self._cache[key]
        dec = None
        for fac in self._factories:
            try:
                dec = fac.decoder_for(channel.message_encoding, schema)
            except Exception as exc:  # bad schema text: refuse the channel, keep reading
                self.errors[channel.topic] = f"schema {schema.name if schema else '?'}: {exc}"
                dec = None
            if dec is not None:
                break
        self._cache[key] = dec
        return dec


@dataclass
class StreamState:
    """What a pass over the records saw besides the messages.

    channels : (file, channel id) -> (channel, schema), in the order first seen;
    summary : a footer or statistics record was read; index : a chunk or message index was read.
    """

    channels: dict[tuple[str, int], tuple] = field(default_factory=dict)
    summary: bool = False
    index: bool = False


def iter_records(files: list[Path], damage: list[Damage], state: StreamState) -> Iterator[tuple]:
    """Yield (channel, schema, message) over all files, stopping cleanly at damage.

    A file's break is appended to ``damage``; ``state`` collects the channels and
    whether the file had a summary.
    """
    from mcap.records import Channel, ChunkIndex, Footer, Message, MessageIndex, Schema, Statistics
    from mcap.stream_reader import StreamReader

    for f in files:
        size = f.stat().st_size
        schemas: dict[int, object] = {}
        channels: dict[int, object] = {}
        n = 0
        with open(f, "rb") as fh:
            reader = StreamReader(fh, record_size_limit=max(size, 1 << 20))
            stream = reader._stream
            good = 0
            it = reader.records
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    break
                except Exception as exc:  # truncation / corruption: keep what was read
                    reason = type(exc).__name__
                    if str(exc):
                        reason += f": {exc}"[:120]
                    if good == 0 and n == 0:
                        if type(exc).__name__ == "InvalidMagic":
                            raise InputError(f"{f}: not an MCAP file (its first bytes are not the "
                                             "MCAP magic)") from None
                        reason = f"not a readable MCAP file ({reason})"
                    damage.append(Damage(str(f), good, size, n, reason))
                    break
                good = stream.count
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    n += 1
                    yield ch, schemas.get(ch.schema_id), rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    state.channels[(str(f), rec.id)] = (rec, schemas.get(rec.schema_id))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, (Footer, Statistics)):
                    state.summary = True
                elif isinstance(rec, (ChunkIndex, MessageIndex)):
                    state.index = True
