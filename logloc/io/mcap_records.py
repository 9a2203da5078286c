"""MCAP records read without mcap's readers, so that damage costs only the piece it is in:
one file's bytes by offset, a chunk's records after its CRC check, every length checked
against the file's size and MAX_RECORD_BYTES before anything is allocated."""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from typing import IO, Any

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError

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


# # logloc reads chunks itself rather than through mcap's readers so that one damaged chunk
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
                with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
                    out = r.read(size + 1)
            else:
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


def index_times(f: IO[bytes], offset: int, size: int) -> np.ndarray | None:
    """Log times of the message index record at ``offset`` of a file of ``size`` bytes; None
    when it is not one."""
    if offset + 15 > size:
        return None
    f.seek(offset)
    head = f.read(1 + 8 + 2 + 4)
    if len(head) < 15 or head[0] != _OP_MESSAGE_INDEX:
        return None
    (nbytes,) = struct.unpack_from("<I", head, 11)
    if nbytes % 16 or offset + 15 + nbytes > size:
        return None
    arr = np.frombuffer(f.read(nbytes), dtype="<u8")
    return arr[0::2]


def _describe(err: BaseException) -> str:
    """The reader's error as a phrase; a CRC failure (by its type, not its text) says so."""
    text = str(err) or type(err).__name__
    if isinstance(err, CRCValidationError):
        return f"a chunk fails its CRC ({text})"
    return text
