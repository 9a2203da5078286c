"""MCAP backend: ROS 2 (cdr), ROS 1, Foxglove protobuf and JSON channels.

The indexed read and the chunk-by-chunk recovery (a chunk failing its CRC skipped, a damaged
summary falling back to a linear scan of the data section) over logloc.io.mcap_records' view
of the file's records; channels decode through logloc.io.mcap_decode.
"""

from __future__ import annotations

import heapq
import io
import logging
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, ChunkIndex, Message, Metadata, Schema
from mcap.summary import Summary

from logloc.errors import (
    KIND_NOT_A_LOG,
    KIND_NOT_FOUND,
    KIND_TRUNCATED,
    LogReadError,
)
from logloc.io._msg import canonical_type
from logloc.io.base import RawMessage, TopicInfo
from logloc.io.mcap_decode import ChannelDecoders, _type_name
from logloc.io.mcap_records import (
    _DAMAGE,
    _OP_CHANNEL,
    _OP_CHUNK,
    _OP_DATA_END,
    _OP_FOOTER,
    _OP_MESSAGE,
    _OP_MESSAGE_INDEX,
    _OP_METADATA,
    _OP_SCHEMA,
    _SUMMARY_DAMAGE,
    MAX_RECORD_BYTES,
    MCAP_MAGIC,
    _chunk_records,
    _DamageError,
    _describe,
    _FileView,
    _parse,
    index_times,
)

log = logging.getLogger(__name__)

class McapLog:
    """One MCAP file. Reads chunk by chunk through the index when the summary is intact, and
    by a linear scan of the data section when the recording was cut off or its summary is
    damaged; a damaged chunk is skipped with a warning either way."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            with path.open("rb") as f:
                head = f.read(len(MCAP_MAGIC))
                self._size = os.fstat(f.fileno()).st_size
                f.seek(max(0, self._size - len(MCAP_MAGIC)))
                tail = f.read(len(MCAP_MAGIC))
        except OSError as err:
            raise LogReadError(f"{path}: cannot open: {err.strerror}", path=path, kind=KIND_NOT_FOUND) from err
        if head != MCAP_MAGIC:
            raise LogReadError(f"{path}: not an MCAP file (bad magic bytes)", path=path, kind=KIND_NOT_A_LOG)
        self._summary: Summary | None = None
        self._scan: dict[int, list[int]] | None = None  # channel id -> [count, start, end]
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._metadata: dict[str, dict[str, str]] | None = None
        self._recovered: int | None = None
        self._warned: set[str] = set()
        # chunk offset -> (start_ns, end_ns, messages lost or None, why): what was skipped
        self.damaged_chunks: dict[int, tuple[int, int, int | None, str]] = {}
        # A file that ends in the magic bytes was closed properly; one that does not was cut.
        self.truncated = self._size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC
        self._stream: IO[bytes] = path.open("rb")
        if not self.truncated:
            try:
                self._summary = SeekingReader(self._stream, validate_crcs=True).get_summary()
                why = self._summary_damage()
                if why:
                    raise _DamageError(why)
            except _SUMMARY_DAMAGE as err:
                self._summary = None
                self._warn_once("summary", "%s: summary section is damaged (%s); reading the data "
                                "section record by record", path, _describe(err))
        if self._summary is not None:
            self._channels = dict(self._summary.channels)
            self._schemas = dict(self._summary.schemas)
        self._decoders = ChannelDecoders(path, self._schemas, self._warn_once)

    def _summary_damage(self) -> str:
        """Why the summary cannot be trusted ('' when it can): its CRC (mcap's reader does not
        check it), and each chunk index against the chunk record it points at."""
        summary = self._summary
        if summary is None:
            return ""
        view = self._map()
        if view is None:
            return ""
        try:
            footer_at = self._size - len(MCAP_MAGIC) - (1 + 8 + 20)
            if footer_at < len(MCAP_MAGIC) or view[footer_at] != _OP_FOOTER:
                return "no footer record before the closing magic"
            start, _offsets, crc = view.unpack("<QQI", footer_at + 9)
            if crc and start and start <= footer_at:
                got = zlib.crc32(view[footer_at : footer_at + 1 + 8 + 16], zlib.crc32(view[start:footer_at]))
                if got != crc:
                    return "fails its CRC"
            for ci in summary.chunk_indexes:
                pos = ci.chunk_start_offset
                if pos + 9 + 16 > footer_at or view[pos] != _OP_CHUNK:
                    return f"a chunk index points at offset {pos}, where no chunk is"
                length, t0, t1 = view.unpack("<QQQ", pos + 1)
                if (9 + length, t0, t1) != (ci.chunk_length, ci.message_start_time, ci.message_end_time):
                    return f"the chunk index of offset {pos} disagrees with its chunk"
            return ""
        finally:
            view.close()

    def _warn_once(self, key: str, fmt: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(fmt, *args)

    def _map(self) -> _FileView | None:
        """The file as positioned reads; None for an empty file."""
        if self._size == 0:
            return None
        return _FileView(self._stream.fileno(), self._size)

    # -- listing ---------------------------------------------------------------------------

    def _scan_index(self) -> dict[int, list[int]] | None:
        """Counts and log-time ranges per channel from the message index records, which sit
        uncompressed after each chunk: exact, and no chunk is decompressed. None when the
        file has no message indexes or they disagree with their chunks (then the records are
        scanned)."""
        summary = self._summary
        if summary is None or not summary.chunk_indexes:
            return None
        stats: dict[int, list[int]] = {}
        with self.path.open("rb") as f:
            for ci in summary.chunk_indexes:
                if not ci.message_index_offsets:
                    return None
                for cid, offset in ci.message_index_offsets.items():
                    times = index_times(f, offset, self._size)
                    if times is None:
                        self._warn_once("index", "%s: message index at offset %d is damaged; counting "
                                        "messages from the chunks themselves", self.path, offset)
                        return None
                    if times.size == 0:
                        continue
                    lo, hi = int(times.min()), int(times.max())
                    if lo < ci.message_start_time or hi > ci.message_end_time:
                        # A flipped index time would show a time range in another century.
                        self._warn_once("index", "%s: message index at offset %d has times outside its "
                                        "chunk's range %d..%d ns; counting messages from the chunks "
                                        "themselves", self.path, offset, ci.message_start_time,
                                        ci.message_end_time)
                        return None
                    entry = stats.get(cid)
                    if entry is None:
                        stats[cid] = [int(times.size), lo, hi]
                    else:
                        entry[0] += int(times.size)
                        entry[1] = min(entry[1], lo)
                        entry[2] = max(entry[2], hi)
        return stats

    def _scan_records(self) -> dict[int, list[int]]:
        """Counts and ranges per channel: from the index when there is one, else one pass
        over the message records (no payload decoding)."""
        if self._scan is None:
            self._scan = self._scan_index()
        if self._scan is None:
            stats: dict[int, list[int]] = {}
            for channel, message in self._iter_records(None, None, None):
                entry = stats.get(channel.id)
                t = message.log_time
                if entry is None:
                    stats[channel.id] = [1, t, t]
                else:
                    entry[0] += 1
                    if t < entry[1]:
                        entry[1] = t
                    if t > entry[2]:
                        entry[2] = t
            self._scan = stats
        return self._scan

    def topics(self) -> list[TopicInfo]:
        stats = self._scan_records()
        out = []
        for cid, channel in sorted(self._channels.items()):
            count, start, end = stats.get(cid, (0, None, None))
            schema = self._schemas.get(channel.schema_id)
            tname = _type_name(channel, schema)
            out.append(
                TopicInfo(
                    topic=channel.topic,
                    type=tname,
                    canonical_type=canonical_type(tname),
                    encoding=channel.message_encoding,
                    count=int(count or 0),
                    start_ns=start,
                    end_ns=end,
                    source=str(self.path),
                )
            )
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name; a damaged one is skipped with a warning (one rule for
        every command: what can be read is read)."""
        if self._metadata is None:
            meta: dict[str, dict[str, str]] = {}
            view = self._map()
            if view is not None:
                try:
                    for opcode, _pos, body in self._top_level(view):
                        if opcode != _OP_METADATA:
                            continue
                        try:
                            record = Metadata.read(ReadDataStream(io.BytesIO(body)))
                        except _DAMAGE as err:
                            self._warn_once("metadata", "%s: a metadata record is damaged (%s); skipping it",
                                            self.path, _describe(err))
                            continue
                        meta[record.name] = dict(record.metadata)
                finally:
                    view.close()
            self._metadata = meta
        return self._metadata

    # -- messages --------------------------------------------------------------------------

    def _top_level(self, view: _FileView) -> Iterator[tuple[int, int, memoryview]]:
        """(opcode, offset, body) of each record of the data section, in file order. Stops at
        the data end record or where the file was cut. A record whose length cannot be
        right (past the end of the file, beyond MAX_RECORD_BYTES) is damage: reading
        resumes at the next chunk that parses."""
        size = len(view)
        pos = len(MCAP_MAGIC)
        while pos + 9 <= size:
            opcode = view[pos]
            (length,) = view.unpack("<Q", pos + 1)
            if length > MAX_RECORD_BYTES or pos + 9 + length > size:
                nxt = self._resync(view, pos + 1)
                if nxt is None:
                    if not self.truncated:
                        self._warn_once(f"len{pos}", "%s: record at offset %d claims %d bytes, more than "
                                        "the file holds; nothing readable after it", self.path, pos, length)
                    return
                self._warn_once(f"len{pos}", "%s: record at offset %d claims %d bytes, more than the file "
                                "holds; skipping %d bytes to the next chunk", self.path, pos, length, nxt - pos)
                pos = nxt
                continue
            if opcode in (_OP_DATA_END, _OP_FOOTER):
                return
            yield opcode, pos, memoryview(view[pos + 9 : pos + 9 + length])
            pos += 9 + length

    def _resync(self, view: _FileView, start: int) -> int | None:
        """Offset of the next chunk record at or after ``start`` that parses, if any."""
        size = len(view)
        pos = start
        while True:
            pos = view.find(bytes([_OP_CHUNK]), pos)
            if pos < 0 or pos + 9 + 36 > size:
                return None
            (length,) = view.unpack("<Q", pos + 1)
            if length <= MAX_RECORD_BYTES and pos + 9 + length <= size:
                (clen,) = view.unpack("<I", pos + 9 + 28)
                name = bytes(view[pos + 9 + 32 : pos + 9 + 32 + clen]) if clen <= 8 else b"?"
                if name in (b"", b"zstd", b"lz4"):
                    try:
                        _chunk_records(memoryview(view[pos + 9 : pos + 9 + length]))
                        return pos
                    except _DamageError:
                        pass
            pos += 1

    def _chunk_damaged(self, offset: int, start: int, end: int, lost: int | None, why: str) -> None:
        if offset in self.damaged_chunks:
            return
        self.damaged_chunks[offset] = (start, end, lost, why)
        what = f"{lost} messages" if lost is not None else "its messages"
        log.warning("%s: chunk at offset %d (log time %d..%d ns) %s; skipping %s",
                    self.path, offset, start, end, why, what)

    def _iter_records(
        self,
        topics: Iterable[str] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[Channel, Message]]:
        topic_set = set(topics) if topics is not None else None
        if self._summary is not None and self._summary.chunk_indexes:
            yield from self._iter_indexed(topic_set, start_ns, end_ns)
        else:
            yield from self._iter_linear(topic_set, start_ns, end_ns)

    def _iter_indexed(
        self, topic_set: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, Message]]:
        """Messages in log-time order, chunk by chunk through the chunk indexes."""
        assert self._summary is not None
        wanted = None if topic_set is None else {c for c, ch in self._channels.items() if ch.topic in topic_set}
        heap: list[tuple[int, int, int, int, Any]] = []
        for i, ci in enumerate(self._summary.chunk_indexes):
            if start_ns is not None and ci.message_end_time < start_ns:
                continue
            if end_ns is not None and ci.message_start_time >= end_ns:
                continue
            if wanted is not None and ci.message_index_offsets and not wanted & ci.message_index_offsets.keys():
                continue
            heap.append((ci.message_start_time, 0, ci.chunk_start_offset, i, ci))
        heapq.heapify(heap)
        view = self._map()
        if view is None:
            return
        try:
            while heap:
                _t, kind, offset, _i, item = heapq.heappop(heap)
                if kind == 1:
                    yield item
                    continue
                for j, record in enumerate(self._indexed_chunk(view, item)):
                    if not isinstance(record, Message):
                        continue
                    channel = self._channels.get(record.channel_id)
                    if channel is None or (wanted is not None and record.channel_id not in wanted):
                        continue
                    if (start_ns is not None and record.log_time < start_ns) or (
                        end_ns is not None and record.log_time >= end_ns
                    ):
                        continue
                    heapq.heappush(heap, (record.log_time, 1, offset, j, (channel, record)))
        finally:
            view.close()

    def _indexed_chunk(self, view: _FileView, ci: ChunkIndex) -> list[Schema | Channel | Message]:
        pos = ci.chunk_start_offset
        try:
            if pos + 9 > len(view) or view[pos] != _OP_CHUNK:
                raise _DamageError("is not where the index says")
            (length,) = view.unpack("<Q", pos + 1)
            if length > MAX_RECORD_BYTES or pos + 9 + length > len(view):
                raise _DamageError(f"claims {length} bytes, more than the file holds")
            return _chunk_records(memoryview(view[pos + 9 : pos + 9 + length]))[1]
        except _DamageError as err:
            lost = 0
            with self.path.open("rb") as f:
                for off in ci.message_index_offsets.values():
                    times = index_times(f, off, self._size)
                    lost += 0 if times is None else int(times.size)
            self._chunk_damaged(pos, ci.message_start_time, ci.message_end_time,
                                lost if ci.message_index_offsets else None, str(err))
            return []

    def _iter_linear(
        self, topic_set: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, Message]]:
        """Record-by-record read of the data section in file order: a cut-off recording
        gives what is there up to the cut, a damaged chunk is skipped."""
        view = self._map()
        if view is None:
            return
        count = 0
        damaged: list[Any] | None = None  # [offset, start, end, lost, why] awaiting its indexes

        def settle() -> None:
            nonlocal damaged
            if damaged is not None:
                self._chunk_damaged(damaged[0], damaged[1], damaged[2], damaged[3] or None, damaged[4])
                damaged = None

        def keep(record: Schema | Channel | Message | None) -> Message | None:
            if isinstance(record, Schema):
                self._schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                self._channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                return record
            return None

        try:
            for opcode, pos, body in self._top_level(view):
                if opcode == _OP_MESSAGE_INDEX and damaged is not None:
                    if len(body) >= 6:
                        damaged[3] += struct.unpack_from("<I", body, 2)[0] // 16
                    continue
                settle()
                records: list[Schema | Channel | Message | None]
                if opcode == _OP_CHUNK:
                    try:
                        records = list(_chunk_records(body)[1])
                    except _DamageError as err:
                        start, end = struct.unpack_from("<QQ", body, 0) if len(body) >= 16 else (0, 0)
                        damaged = [pos, start, end, 0, str(err)]
                        continue
                elif opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                    try:
                        records = [_parse(opcode, body)]
                    except (_DamageError, struct.error, ValueError, UnicodeDecodeError, McapError, EndOfFile) as err:
                        self._warn_once(f"rec{pos}", "%s: record at offset %d is damaged (%s); skipping it",
                                        self.path, pos, err)
                        continue
                else:
                    continue
                for record in records:
                    message = keep(record)
                    if message is None:
                        continue
                    channel = self._channels.get(message.channel_id)
                    if channel is None:
                        continue
                    count += 1
                    if topic_set is not None and channel.topic not in topic_set:
                        continue
                    if (start_ns is not None and message.log_time < start_ns) or (
                        end_ns is not None and message.log_time >= end_ns
                    ):
                        continue
                    yield channel, message
            settle()
        finally:
            view.close()
        if self.truncated and topic_set is None and self._recovered is None:
            self._recovered = count
            log.warning(
                "%s: recording was cut off (no footer); recovered %d messages up to the cut",
                self.path,
                count,
            )
        if self.truncated and not self._channels:
            raise LogReadError(f"{self.path}: cut off before any channel was written",
                               path=self.path, kind=KIND_TRUNCATED)

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[RawMessage]:
        source = str(self.path)
        for channel, message in self._iter_records(topics, start_ns, end_ns):
            schema = self._schemas.get(channel.schema_id)
            ctype = canonical_type(_type_name(channel, schema))
            yield RawMessage(
                channel.topic,
                ctype,
                message.log_time,
                self._make_decode(channel, message.data),
                source,
            )

    def _make_decode(self, channel: Channel, data: bytes) -> Callable[[], Any]:
        def decode() -> Any:
            try:
                return self._decoders.decoder(channel)(data)
            except LogReadError:
                raise
            except Exception as err:
                raise LogReadError(
                    f"{self.path}: topic {channel.topic}: message does not decode: {_describe(err)}"
                ) from err

        return decode

    def close(self) -> None:
        self._stream.close()
