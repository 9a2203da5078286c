"""MCAP backend: ROS 2 (cdr), ROS 1, Foxglove protobuf and JSON channels via mcap's readers."""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from logloc.errors import LogReadError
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


class McapLog:
    """One MCAP file. Reads through the index when the file is complete, and streams
    record by record (recovering what is there) when the recording was cut off."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._stream: IO[bytes] = path.open("rb")
        except OSError as err:
            raise LogReadError(f"{path}: cannot open: {err.strerror}") from err
        head = self._stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            self._stream.close()
            raise LogReadError(f"{path}: not an MCAP file (bad magic bytes)")
        self._factories = _decoder_factories()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._summary: Summary | None = None
        self.truncated = False
        self._scan: dict[int, list[int]] | None = None  # channel id -> [count, start, end]
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._metadata: dict[str, dict[str, str]] | None = None
        self._recovered: int | None = None
        try:
            self._stream.seek(0)
            self._summary = SeekingReader(self._stream, validate_crcs=True).get_summary()
        except _DAMAGE as err:
            # No valid footer: a recording cut off (power loss, crash). Read what is there.
            self.truncated = True
            log.debug("%s: no readable summary (%s); streaming", path, err)
        if self._summary is not None:
            self._channels = dict(self._summary.channels)
            self._schemas = dict(self._summary.schemas)

    # -- listing ---------------------------------------------------------------------------

    def _scan_index(self) -> dict[int, list[int]] | None:
        """Counts and log-time ranges per channel from the message index records, which sit
        uncompressed after each chunk: exact, and no chunk is decompressed. None when the
        file has no message indexes (then the records are scanned)."""
        summary = self._summary
        if summary is None or not summary.chunk_indexes:
            return None
        stats: dict[int, list[int]] = {}
        with self.path.open("rb") as f:
            for ci in summary.chunk_indexes:
                if not ci.message_index_offsets:
                    return None
                for cid, offset in ci.message_index_offsets.items():
                    f.seek(offset)
                    head = f.read(1 + 8 + 2 + 4)
                    if len(head) < 15 or head[0] != 0x07:  # MessageIndex opcode
                        raise LogReadError(f"{self.path}: message index at offset {offset} is damaged")
                    (nbytes,) = struct.unpack_from("<I", head, 11)
                    arr = np.frombuffer(f.read(nbytes), dtype="<u8")
                    if arr.size == 0:
                        continue
                    times = arr[0::2]
                    lo, hi = int(times.min()), int(times.max())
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
        if self._scan is None and not self.truncated:
            try:
                self._scan = self._scan_index()
            except _DAMAGE as err:
                raise LogReadError(f"{self.path}: message index is damaged: {_describe(err)}") from err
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
        if self._metadata is None:
            meta: dict[str, dict[str, str]] = {}
            try:
                if self._summary is not None and self._summary.metadata_indexes:
                    reader = SeekingReader(self._stream, validate_crcs=True)
                    for record in reader.iter_metadata():
                        meta[record.name] = dict(record.metadata)
                elif self._summary is None:
                    self._stream.seek(0)
                    for record in NonSeekingReader(self._stream, validate_crcs=True).iter_metadata():
                        meta[record.name] = dict(record.metadata)
            except _DAMAGE as err:
                if not self.truncated:
                    raise LogReadError(f"{self.path}: cannot read metadata: {err}") from err
            self._metadata = meta
        return self._metadata

    # -- messages --------------------------------------------------------------------------

    def _iter_records(
        self,
        topics: Iterable[str] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[Channel, Message]]:
        topic_set = set(topics) if topics is not None else None
        if not self.truncated and self._summary is not None and self._summary.chunk_indexes:
            stream = self.path.open("rb")
            reader = SeekingReader(stream, validate_crcs=True)
            try:
                for _schema, channel, message in reader.iter_messages(
                    topics=sorted(topic_set) if topic_set is not None else None,
                    starting_at=start_ns,
                    ending_before=end_ns,
                    # log_time_order=False makes mcap read every chunk before the first
                    # message (its FIFO queue puts messages behind all chunk indexes).
                    log_time_order=True,
                ):
                    yield channel, message
            except _DAMAGE as err:
                raise LogReadError(f"{self.path}: corrupt data: {_describe(err)}") from err
            finally:
                stream.close()
            return
        yield from self._iter_stream(topic_set, start_ns, end_ns)

    def _iter_stream(
        self, topic_set: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, Message]]:
        """Record-by-record read; for a cut-off file, stop quietly at the cut."""
        stream = self.path.open("rb")
        try:
            yield from self._iter_stream_from(stream, topic_set, start_ns, end_ns)
        finally:
            stream.close()

    def _iter_stream_from(
        self,
        stream: IO[bytes],
        topic_set: set[str] | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[Channel, Message]]:
        reader = NonSeekingReader(stream, validate_crcs=True)
        count = 0
        it = reader.iter_messages(
            topics=sorted(topic_set) if topic_set is not None else None, log_time_order=False
        )
        while True:
            try:
                schema, channel, message = next(it)
            except StopIteration:
                break
            except _DAMAGE as err:
                if not self.truncated:
                    raise LogReadError(f"{self.path}: corrupt data: {_describe(err)}") from err
                break
            if schema is not None:
                self._schemas.setdefault(schema.id, schema)
            self._channels.setdefault(channel.id, channel)
            count += 1
            if start_ns is not None and message.log_time < start_ns:
                continue
            if end_ns is not None and message.log_time >= end_ns:
                continue
            yield channel, message
        if self.truncated and topic_set is None and self._recovered is None:
            self._recovered = count
            log.warning(
                "%s: recording was cut off (no footer); recovered %d messages up to the cut",
                self.path,
                count,
            )
        if self.truncated and not self._channels:
            raise LogReadError(f"{self.path}: cut off before any channel was written")

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        dec = self._decoders.get(channel.id)
        if dec is None:
            schema = self._schemas.get(channel.schema_id)
            if (
                channel.message_encoding == "cdr"
                and schema is not None
                and schema.name in _FAST_CDR
            ):
                dec = _FAST_CDR[schema.name]
                self._decoders[channel.id] = dec
                return dec
            for factory in self._factories:
                try:
                    dec = factory.decoder_for(channel.message_encoding, schema)
                except Exception as err:  # a schema the decoder library cannot parse
                    raise LogReadError(
                        f"{self.path}: topic {channel.topic}: cannot parse schema "
                        f"{schema.name if schema else '?'}: {err}"
                    ) from err
                if dec is not None:
                    break
            if dec is None:
                enc = channel.message_encoding
                sname = f"{schema.name} ({schema.encoding})" if schema else "no schema"
                raise LogReadError(
                    f"{self.path}: topic {channel.topic}: no decoder for message encoding "
                    f"'{enc}' with {sname}"
                )
            self._decoders[channel.id] = dec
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
    text = str(err) or type(err).__name__
    if "crc" in text.lower():
        return f"a chunk fails its CRC ({text})"
    return text
