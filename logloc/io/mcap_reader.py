"""MCAP backend: ROS 2 (cdr), ROS 1, Foxglove protobuf and JSON channels via mcap's readers.

One cohesive thing, kept in one module past the 600-line guideline: the indexed read, the
chunk-by-chunk recovery (a chunk failing its CRC skipped, a damaged summary falling back to a
linear scan of the data section) and the CRC fingerprint share one view of the file's records.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import json
import logging
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.decoder import DecoderFactory
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Metadata, Schema
from mcap.summary import Summary

from logloc.errors import (
    KIND_CORRUPT,
    KIND_NOT_A_LOG,
    KIND_NOT_FOUND,
    KIND_TRUNCATED,
    KIND_UNSUPPORTED,
    LogReadError,
)
from logloc.io import _cdr
from logloc.io._msg import canonical_type
from logloc.io.base import RawMessage, TopicInfo

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"

# Errors a damaged file raises from deep inside mcap and the compression libraries: a bad
# offset makes seek fail (OSError), a bad length a huge read (MemoryError, OverflowError).
_DAMAGE: tuple[type[BaseException], ...] = (
    McapError, EndOfFile, struct.error, ValueError, KeyError, IndexError, EOFError, RuntimeError,
    OSError, MemoryError, OverflowError,
)
try:
    from zstandard import ZstdError

    _DAMAGE = (*_DAMAGE, ZstdError)
except ImportError:  # pragma: no cover - zstandard is optional for mcap
    pass


# ROS 2 types whose CDR logloc parses itself on the hot path (zero-copy image bytes).
_FAST_CDR: dict[str, Callable[[bytes], Any]] = {
    "sensor_msgs/msg/CompressedImage": _cdr.parse_compressed_image,
}


class _JsonDecoderFactory(DecoderFactory):
    """Decodes channels with message encoding ``json`` into dicts (Foxglove JSON)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return lambda data: json.loads(bytes(data))


def _decoder_factories() -> list[DecoderFactory]:
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [Ros2Factory(), Ros1Factory(), ProtobufFactory(), _JsonDecoderFactory()]


def _type_name(channel: Channel, schema: Schema | None) -> str:
    if schema is not None and schema.name:
        return schema.name
    return channel.metadata.get("type", "") if channel.metadata else ""


# -- chunk-level reading -------------------------------------------------------------------
#
# logloc reads chunks itself rather than through mcap's readers so that one damaged chunk
# (fails its CRC, does not decompress, garbled records) costs only that chunk: it is
# skipped with a warning naming its log-time range and the messages lost, and reading goes
# on with the next. Every length read from the file is checked against the file's size and
# MAX_RECORD_BYTES before anything is allocated.

# Largest record or decompressed chunk logloc reads: a length beyond it is damage, not data.
MAX_RECORD_BYTES = 1 << 30

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_DATA_END, _OP_FOOTER, _OP_METADATA = 0x07, 0x0F, 0x02, 0x0C


class _FileView:
    """Reads of one open file by offset (``pread``: no shared file position, so the read-ahead
    thread and the caller never disturb each other; nothing is mapped, so memory stays that
    of the records read)."""

    def __init__(self, fd: int, size: int) -> None:
        self._fd = fd
        self._size = size

    def __len__(self) -> int:
        return self._size

    def __getitem__(self, key: int | slice) -> Any:
        if isinstance(key, int):
            b = os.pread(self._fd, 1, key)
            if not b:
                raise IndexError(key)
            return b[0]
        start = key.start or 0
        stop = self._size if key.stop is None else min(key.stop, self._size)
        return os.pread(self._fd, max(0, stop - start), start) if stop > start else b""

    def unpack(self, fmt: str, pos: int) -> tuple[Any, ...]:
        return struct.unpack(fmt, self[pos : pos + struct.calcsize(fmt)])

    def find(self, sub: bytes, start: int) -> int:
        block = 1 << 20
        pos = start
        while pos < self._size:
            data = self[pos : pos + block + len(sub) - 1]
            i = data.find(sub)
            if i >= 0:
                return pos + i
            pos += block
        return -1

    def close(self) -> None:
        """Nothing to release: the file belongs to its McapLog."""


class _DamageError(Exception):
    """A piece of the file that cannot be used, with why."""


_SUMMARY_DAMAGE: tuple[type[BaseException], ...] = (*_DAMAGE, _DamageError)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > MAX_RECORD_BYTES:
        raise _DamageError(f"claims {size} uncompressed bytes, more than the {MAX_RECORD_BYTES} logloc reads")
    if compression == "":
        out = data
    elif compression in ("zstd", "lz4"):
        try:
            if compression == "zstd":
                import zstandard

                with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
                    out = r.read(size + 1)
            else:
                import lz4.frame

                out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        except Exception as err:  # the decompressors raise their own types on bad data
            raise _DamageError(f"does not decompress ({compression}: {err})") from err
    else:
        raise _DamageError(f"unknown compression '{compression[:20]}'")
    if len(out) != size:
        raise _DamageError(f"decompresses to {len(out)} bytes, not the {size} it declares")
    return bytes(out)


def _record_stream(buf: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of each record in a buffer; a record running past its end is damage."""
    view = memoryview(buf)
    pos, n = 0, len(view)
    while pos < n:
        if pos + 9 > n:
            raise _DamageError(f"record header cut at byte {pos}")
        opcode = view[pos]
        (length,) = struct.unpack_from("<Q", view, pos + 1)
        if pos + 9 + length > n:
            raise _DamageError(f"record at byte {pos} claims {length} bytes, more than remain")
        yield opcode, view[pos + 9 : pos + 9 + length]
        pos += 9 + length


def _parse(opcode: int, body: memoryview) -> Schema | Channel | Message | None:
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == _OP_MESSAGE:
        if len(body) < 22:
            raise _DamageError("message record too short")
        return Message.read(stream, len(body))
    if opcode == _OP_CHANNEL:
        return Channel.read(stream)
    if opcode == _OP_SCHEMA:
        return Schema.read(stream)
    return None


def _chunk_records(body: memoryview) -> tuple[Chunk, list[Schema | Channel | Message]]:
    """The records inside one chunk record's body, after its CRC check."""
    if len(body) < 8 + 8 + 8 + 4 + 4:
        raise _DamageError("chunk header cut")
    start, end, size, crc, clen = struct.unpack_from("<QQQII", body, 0)
    pos = 32
    if pos + clen + 8 > len(body):
        raise _DamageError("chunk header garbled")
    compression = bytes(body[pos : pos + clen]).decode("utf-8", "replace")
    pos += clen
    (dlen,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if pos + dlen > len(body):
        raise _DamageError(f"chunk data claims {dlen} bytes, more than the record holds")
    data = bytes(body[pos : pos + dlen])
    chunk = Chunk(compression=compression, data=b"", message_end_time=end, message_start_time=start,
                  uncompressed_crc=crc, uncompressed_size=size)
    raw = _decompress(compression, data, size)
    if crc and zlib.crc32(raw) != crc:
        raise _DamageError("fails its CRC")
    records: list[Schema | Channel | Message] = []
    for opcode, rec in _record_stream(raw):
        try:
            parsed = _parse(opcode, rec)
        except (struct.error, ValueError, UnicodeDecodeError, McapError, EndOfFile) as err:
            raise _DamageError(f"garbled record inside ({err})") from err
        if parsed is not None:
            records.append(parsed)
    return chunk, records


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
        self._factories = _decoder_factories()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._decoder_errors: dict[int, LogReadError] = {}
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
                    times = self._index_times(f, offset)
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

    def _index_times(self, f: IO[bytes], offset: int) -> np.ndarray | None:
        """Log times of one message index record; None when it is not one."""
        if offset + 15 > self._size:
            return None
        f.seek(offset)
        head = f.read(1 + 8 + 2 + 4)
        if len(head) < 15 or head[0] != _OP_MESSAGE_INDEX:
            return None
        (nbytes,) = struct.unpack_from("<I", head, 11)
        if nbytes % 16 or offset + 15 + nbytes > self._size:
            return None
        arr = np.frombuffer(f.read(nbytes), dtype="<u8")
        return arr[0::2]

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
                    times = self._index_times(f, off)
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

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        dec = self._decoders.get(channel.id)
        if dec is None:
            failed = self._decoder_errors.get(channel.id)
            if failed is not None:  # the schema was tried once; every message says the same
                raise LogReadError(failed.message, path=failed.path, kind=failed.kind)
            try:
                dec = self._make_decoder(channel)
            except LogReadError as err:
                self._decoder_errors[channel.id] = err
                raise
            self._decoders[channel.id] = dec
        return dec

    def _make_decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        schema = self._schemas.get(channel.schema_id)
        if (
            channel.message_encoding == "cdr"
            and schema is not None
            and schema.name in _FAST_CDR
        ):
            return _FAST_CDR[schema.name]
        dec: Callable[[bytes], Any] | None = None
        for factory in self._factories:
            # The decoder libraries print what they dislike in a schema ("Error with:
            # ...") to stdout or stderr, where `logloc info --json` writes its JSON: keep
            # it off the terminal and say it once, as a warning naming the topic.
            said = io.StringIO()
            try:
                with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                    dec = factory.decoder_for(channel.message_encoding, schema)
            except Exception as err:  # a schema the decoder library cannot parse
                raise LogReadError(
                    f"{self.path}: topic {channel.topic}: cannot parse schema "
                    f"{schema.name if schema else '?'}: {err}",
                    path=self.path, kind=KIND_CORRUPT,
                ) from err
            finally:
                text = " ".join(said.getvalue().split())
                if text:
                    self._warn_once(f"said{channel.id}", "%s: topic %s: the %s decoder said: %s",
                                    self.path, channel.topic, type(factory).__module__.split(".")[0],
                                    text[:300])
            if dec is not None:
                break
        if dec is None:
            enc = channel.message_encoding
            sname = f"{schema.name} ({schema.encoding})" if schema else "no schema"
            raise LogReadError(
                f"{self.path}: topic {channel.topic}: no decoder for message encoding "
                f"'{enc}' with {sname}", path=self.path, kind=KIND_UNSUPPORTED,
            )
        return dec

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
                return self._decoder(channel)(data)
            except LogReadError:
                raise
            except Exception as err:
                raise LogReadError(
                    f"{self.path}: topic {channel.topic}: message does not decode: {_describe(err)}"
                ) from err

        return decode

    def close(self) -> None:
        self._stream.close()


def _describe(err: BaseException) -> str:
    """The reader's error as a phrase; a CRC failure (by its type, not its text) says so."""
    from mcap.stream_reader import CRCValidationError

    text = str(err) or type(err).__name__
    if isinstance(err, CRCValidationError):
        return f"a chunk fails its CRC ({text})"
    return text


def mcap_fingerprint(path: Path) -> bytes | None:
    """CRC-based content digest of a complete, indexed MCAP file (see
    logloc.io.log.content_fingerprint); None when the file does not carry the CRCs."""
    try:
        with path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            footer_len = 1 + 8 + 20
            if size < 2 * len(MCAP_MAGIC) + footer_len:
                return None
            f.seek(size - len(MCAP_MAGIC) - footer_len)
            footer = f.read(footer_len + len(MCAP_MAGIC))
            if footer[0] != _OP_FOOTER or footer[-len(MCAP_MAGIC):] != MCAP_MAGIC:
                return None
            summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
            if not summary_start or not summary_crc or summary_start > size:
                return None
            f.seek(summary_start)
            summary = f.read(size - summary_start)
            f.seek(0)
            summary_obj = SeekingReader(f).get_summary()
            # The data end record sits just before the summary: opcode, length 4, crc.
            f.seek(summary_start - 13)
            data_end = f.read(13)
            if len(data_end) == 13 and data_end[0] == _OP_DATA_END:
                (data_crc,) = struct.unpack_from("<I", data_end, 9)
                if data_crc:
                    return b"data:" + data_crc.to_bytes(4, "little") + summary
            if summary_obj is None or not summary_obj.chunk_indexes:
                return None
            crcs = []
            for ci in summary_obj.chunk_indexes:
                f.seek(ci.chunk_start_offset + 9 + 24)
                (crc,) = struct.unpack("<I", f.read(4))
                if not crc:
                    return None  # a chunk without its CRC: only the bytes tell
                crcs.append(crc.to_bytes(4, "little"))
            return b"chunks:" + b"".join(crcs) + summary
    except _SUMMARY_DAMAGE:
        return None
