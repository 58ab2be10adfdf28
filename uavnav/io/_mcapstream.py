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
                    after = _Recovered()
                    yield from _records_after_damage(fh, size, good, schemas, channels, state, f, after)
                    lost = None if after.total is None else max(after.total - n - after.messages, 0)
                    damage.append(Damage(str(f), good, size, n, reason, after=after.messages, lost=lost,
                                         bad_chunks=after.bad_chunks))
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


@dataclass
class _Recovered:
    messages: int = 0
    bad_chunks: int = 0
    total: int | None = None  # the file's message count (Statistics), if the summary was readable


def _summary_records(fh, size: int) -> list:
    """The records of the file's summary section (via the footer), or [] when it is unreadable."""
    import io
    import struct

    from mcap.stream_reader import StreamReader
    from mcap.writer import MCAP0_MAGIC

    footer_len = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
    if size < 8 + footer_len + 8:
        return []
    fh.seek(size - 8 - footer_len)
    raw = fh.read(footer_len + 8)
    if raw[0] != 0x02 or raw[-8:] != MCAP0_MAGIC:
        return []
    summary_start = struct.unpack_from("<Q", raw, 9)[0]
    if not 0 < summary_start < size - 8 - footer_len:
        return []
    fh.seek(summary_start)
    body = fh.read(size - summary_start)  # summary, footer and the closing magic
    try:
        return list(StreamReader(io.BytesIO(body), skip_magic=True, record_size_limit=len(body) + 1).records)
    except Exception:  # noqa: BLE001 - a damaged summary is as good as none
        return []


def _chunk_records(data: bytes) -> list | None:
    """The records of one chunk record's bytes (CRC checked), or None when it is damaged."""
    import io

    from mcap.exceptions import EndOfFile
    from mcap.stream_reader import StreamReader

    reader = StreamReader(io.BytesIO(data), skip_magic=True, validate_crcs=True,
                          record_size_limit=len(data) + (1 << 20))
    out = []
    try:
        for rec in reader.records:
            out.append(rec)
    except EndOfFile:  # the chunk's bytes end where the next record would start
        pass
    except Exception:  # noqa: BLE001 - corrupt compression, CRC mismatch, bad lengths
        return None
    return out or None


def _records_after_damage(fh, size: int, damaged_at: int, schemas: dict, channels: dict, state: StreamState,
                          path: Path, out: _Recovered) -> Iterator[tuple]:
    """Yield the messages of the chunks after ``damaged_at`` that the summary's chunk index lists.

    A damaged chunk loses only its own messages: the summary (written at the end of the file
    by every MCAP writer that closes its file) indexes every chunk by offset, so reading
    resumes at the next intact one. Schemas and channels come from the summary too.
    """

    from mcap.records import Channel, ChunkIndex, Message, Schema, Statistics

    recs = _summary_records(fh, size)
    for rec in recs:
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Statistics):
            out.total = int(rec.message_count)
            state.summary = True
    for rec in recs:
        if isinstance(rec, Channel) and rec.id not in channels:
            channels[rec.id] = rec
            state.channels[(str(path), rec.id)] = (rec, schemas.get(rec.schema_id))
    chunks = sorted((r for r in recs if isinstance(r, ChunkIndex)), key=lambda r: r.chunk_start_offset)
    for ci in chunks:
        if ci.chunk_start_offset + ci.chunk_length <= damaged_at:
            continue  # read before the damage
        if ci.chunk_start_offset < damaged_at:
            out.bad_chunks += 1  # the damaged chunk itself
            continue
        fh.seek(ci.chunk_start_offset)
        data = fh.read(ci.chunk_length)
        records = _chunk_records(data)
        if records is None:  # another damaged chunk: skip it, keep going
            out.bad_chunks += 1
            continue
        for rec in records:
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    out.messages += 1
                    yield ch, schemas.get(ch.schema_id), rec
