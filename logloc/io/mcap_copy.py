"""Copying another MCAP file's chunks into an McapOut as they are (compressed bytes and message
indexes, no message decoded): what growing a map costs per old message."""

from __future__ import annotations

import contextlib
import logging
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import breakup_chunk, make_reader
from mcap.records import Chunk, ChunkIndex, Message
from mcap.stream_reader import ReadDataStream

from logloc.io.mcap_out import McapOut

log = logging.getLogger(__name__)

Msg = tuple[int, str, str, bytes]  # log_time_ns, topic, datatype, data
_MESSAGE_INDEX = 0x07
_COPY_BLOCK = 8 << 20


@dataclass
class ChunkCopy:
    """What :func:`copy_chunks` did: chunks and messages copied raw, and the messages of the
    chunks that held a skipped topic (decoded; the caller writes them, the skipped ones left
    out), in file order."""

    chunks: int = 0
    messages: int = 0
    rewritten: list[Msg] = field(default_factory=list)


def _writer_parts(writer: Any) -> tuple[Any, Any, list[Any], dict[int, Any]] | None:
    """The mcap Writer's stream, statistics, chunk indexes and channels (name-mangled private
    fields of mcap 1.x); None where this mcap version has other ones."""
    try:
        parts = (writer._Writer__stream, writer._Writer__statistics, writer._Writer__chunk_indices,
                 writer._Writer__channels)
        if writer._Writer__enable_data_crcs or writer._Writer__chunk_builder is None:
            return None
        if writer._Writer__chunk_builder.num_messages:
            return None
    except AttributeError:
        return None
    return parts


def _index_counts(buf: bytes) -> dict[int, int]:
    """Messages per channel in a chunk's message index records (16 bytes an entry)."""
    out: dict[int, int] = {}
    pos = 0
    while pos + 9 <= len(buf):
        op, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        if op == _MESSAGE_INDEX:
            channel, nbytes = struct.unpack_from("<HI", buf, pos + 9)
            out[channel] = out.get(channel, 0) + nbytes // 16
        pos += 9 + length
    return out


def copy_chunks(mo: McapOut, src: Path, skip: Callable[[str], bool]) -> ChunkCopy | None:
    """Copy every chunk of ``src`` into ``mo`` (opened, nothing written yet) as it is: its
    channels are registered first under the same ids, the chunk records and their message
    indexes are copied byte for byte, and the summary counts them. A chunk holding a topic
    for which ``skip`` is true is decoded instead: its other messages come back in
    :attr:`ChunkCopy.rewritten`. ``src``'s metadata and attachments are not copied.

    Returns None (nothing written) where a raw copy cannot be made: ``src`` without a summary
    or chunk indexes, chunks without message indexes, or an mcap writer of another layout;
    the caller then copies message by message."""
    writer = mo._require_writer()
    parts = _writer_parts(writer)
    if parts is None or mo.message_count:
        return None
    stream, stats, chunk_indexes, channels = parts
    with src.open("rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None or not summary.chunk_indexes or any(
                not ci.message_index_offsets for ci in summary.chunk_indexes):
            return None
        src_channels = dict(sorted(summary.channels.items()))
        if channels or list(src_channels) != list(range(1, len(src_channels) + 1)):
            return None  # ids this writer cannot give in the same order
        types: dict[int, str] = {}
        for cid, ch in src_channels.items():
            schema = summary.schemas.get(ch.schema_id)
            types[cid] = schema.name if schema is not None else ""
            if mo.register(ch.topic, types[cid]) != cid:
                raise RuntimeError(f"{mo.path}: channel ids of {src} could not be kept")  # registered in order
        skipped = {cid for cid, ch in src_channels.items() if skip(ch.topic)}
        out = ChunkCopy()
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if skipped & set(ci.message_index_offsets):
                f.seek(ci.chunk_start_offset + 1 + 8)
                for rec in breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=False):
                    if isinstance(rec, Message) and rec.channel_id not in skipped:
                        ch = src_channels[rec.channel_id]
                        out.rewritten.append((rec.log_time, ch.topic, types[rec.channel_id], bytes(rec.data)))
                continue
            stream.flush()
            at = stream.tell()
            f.seek(ci.chunk_start_offset + ci.chunk_length)
            index_bytes = f.read(ci.message_index_length)
            copy_range(f, ci.chunk_start_offset, ci.chunk_length + ci.message_index_length, stream)
            counts = _index_counts(index_bytes)
            n = sum(counts.values())
            if stats.message_count == 0:
                stats.message_start_time = ci.message_start_time
            stats.message_start_time = min(stats.message_start_time, ci.message_start_time)
            stats.message_end_time = max(stats.message_end_time, ci.message_end_time)
            stats.message_count += n
            for cid, k in counts.items():
                stats.channel_message_counts[cid] += k
            stats.chunk_count += 1
            chunk_indexes.append(ChunkIndex(
                message_start_time=ci.message_start_time, message_end_time=ci.message_end_time,
                chunk_start_offset=at, chunk_length=ci.chunk_length,
                message_index_offsets={c: o - ci.chunk_start_offset + at for c, o in ci.message_index_offsets.items()},
                message_index_length=ci.message_index_length, compression=ci.compression,
                compressed_size=ci.compressed_size, uncompressed_size=ci.uncompressed_size))
            out.chunks += 1
            out.messages += n
    mo.message_count += out.messages
    log.debug("%s: %d chunks (%d messages) of %s copied as they are, %d messages re-written", mo.path,
              out.chunks, out.messages, src, len(out.rewritten))
    return out


def copy_range(src: Any, offset: int, n: int, stream: Any) -> None:
    """Append bytes ``[offset, offset + n)`` of the open file ``src`` to the open binary
    ``stream`` (at its end): in the kernel (``os.copy_file_range``) where it can, else read
    and written in blocks.

    Raises:
        EOFError: ``src`` ends before ``offset + n``."""
    stream.flush()
    left, at = n, offset
    if hasattr(os, "copy_file_range"):
        with contextlib.suppress(OSError):
            while left > 0:
                got = os.copy_file_range(src.fileno(), stream.fileno(), min(left, 1 << 30), at)
                if got == 0:
                    raise EOFError(f"{getattr(src, 'name', src)}: cut off at byte {at}")
                left, at = left - got, at + got
        stream.seek(0, os.SEEK_END)  # the kernel moved the file offset: resync the buffered stream
    src.seek(at)
    while left > 0:
        buf = src.read(min(left, _COPY_BLOCK))
        if not buf:
            raise EOFError(f"{getattr(src, 'name', src)}: cut off at byte {at}")
        stream.write(buf)
        left, at = left - len(buf), at + len(buf)
