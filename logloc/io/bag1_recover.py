"""Reading a ROS 1 bag that was cut off (no index at the end): record by record, up to the cut.

rosbags needs the index section a bag gets when recording stops cleanly; a robot that lost
power leaves none. The record layout (header length, ``name=value`` fields, data length,
data) is simple enough to walk: connection records give topics and message definitions,
chunk records hold the messages. Whole chunks before the cut are recovered; an uncompressed
chunk is recovered message by message up to the cut.
"""

from __future__ import annotations

import bz2
import logging
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lz4.frame

from logloc.errors import LogReadError
from logloc.io._msg import canonical_type
from logloc.io.base import RawMessage, TopicInfo

log = logging.getLogger(__name__)

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA = 0x02
OP_BAG_HEADER = 0x03
OP_CHUNK = 0x05
OP_CONNECTION = 0x07
# The bag header record is padded so that the first record after it starts here (the ROS
# bag format's 4096-byte header): where its own lengths are damaged, reading resumes there.
FIRST_RECORD_AT = len(MAGIC) + 4096
# Largest record logloc reads (as for MCAP): a longer one is damage, not data.
MAX_RECORD_BYTES = 1 << 30


def _fields(buf: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(buf):
        (n,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if pos + n > len(buf):
            raise ValueError("header field runs past the header")
        name, _, value = buf[pos : pos + n].partition(b"=")
        out[name.decode("ascii", "replace")] = value
        pos += n
    return out


def _records(buf: bytes | memoryview, start: int = 0) -> Iterator[tuple[dict[str, bytes], memoryview]]:
    """(header fields, data) of each complete record in a buffer; stops quietly at a cut."""
    view = memoryview(buf)
    pos = start
    end = len(view)
    while pos + 4 <= end:
        (hlen,) = struct.unpack_from("<I", view, pos)
        if pos + 4 + hlen + 4 > end:
            return
        header = _fields(bytes(view[pos + 4 : pos + 4 + hlen]))
        (dlen,) = struct.unpack_from("<I", view, pos + 4 + hlen)
        data_start = pos + 8 + hlen
        if data_start + dlen > end:
            return
        yield header, view[data_start : data_start + dlen]
        pos = data_start + dlen


def _file_records(f: Any) -> Iterator[tuple[int, dict[str, bytes], bytes]]:
    """(offset, header fields, data) of the top-level records, read from a file one at a
    time; the record the cut falls in is given with the data there is (its chunk may still
    hold whole messages)."""
    while True:
        at = f.tell()
        raw = f.read(4)
        if len(raw) < 4:
            return
        (hlen,) = struct.unpack("<I", raw)
        if hlen > MAX_RECORD_BYTES:
            log.warning("%s: record header at offset %d claims %d bytes; reading stops there",
                        getattr(f, "name", "bag"), f.tell() - 4, hlen)
            return
        hbuf = f.read(hlen)
        dl = f.read(4)
        if len(hbuf) < hlen or len(dl) < 4:
            return
        try:
            header = _fields(hbuf)
        except ValueError as err:  # a garbled header: its lengths still lead past the record
            log.debug("%s: skipping a record with a damaged header (%s)", getattr(f, "name", "bag"), err)
            header = {"op": b"\xff"}
        (dlen,) = struct.unpack("<I", dl)
        if dlen > MAX_RECORD_BYTES:
            log.warning("%s: record at offset %d claims %d bytes of data; reading stops there",
                        getattr(f, "name", "bag"), f.tell() - 4, dlen)
            return
        data = f.read(dlen)
        yield at, header, data
        if len(data) < dlen:
            return


def _past_bag_header(f: Any) -> None:
    """Position ``f`` after the bag header record: past its own lengths when they read as a
    bag header, else at FIRST_RECORD_AT (a damaged length must not cost every record)."""
    f.seek(len(MAGIC))
    try:
        _, header, _ = next(_file_records(f))
        if header.get("op", b"")[:1] == bytes([OP_BAG_HEADER]):
            return
    except (StopIteration, ValueError, struct.error):
        pass
    log.debug("%s: damaged bag header record; reading on from byte %d", getattr(f, "name", "bag"), FIRST_RECORD_AT)
    f.seek(FIRST_RECORD_AT)


def unindexed_chunks(path: Path) -> int:
    """Chunk records of a ROS 1 bag that come after its index (a recorder that stopped while
    re-indexing leaves them there), which the index therefore does not list. Walks only the
    records from the header's index position on, reading their headers and seeking over their
    data; 0 where the file cannot be walked (damage is the other readers' business)."""
    chunks: set[int] = set()
    indexed: set[int] = set()
    try:
        with path.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return 0
            size = os.fstat(f.fileno()).st_size
            (hlen,) = struct.unpack("<I", f.read(4))
            header = _fields(f.read(min(hlen, 4096)))
            if header.get("op", b"")[:1] != bytes([OP_BAG_HEADER]) or len(header.get("index_pos", b"")) != 8:
                return 0
            (pos,) = struct.unpack("<Q", header["index_pos"])
            if not len(MAGIC) < pos < size:
                return 0
            # the index section is small (a few records per chunk): read in 1 MB blocks, seeking
            # only over the data of a chunk found after it
            buf, base = b"", pos
            while pos + 8 <= size:
                off = pos - base
                if off + 8 > len(buf) or off + 8 + struct.unpack_from("<I", buf, off)[0] > len(buf):
                    f.seek(pos)
                    buf, base, off = f.read(1 << 20), pos, 0
                (hlen,) = struct.unpack_from("<I", buf, off)
                if hlen > MAX_RECORD_BYTES or pos + 8 + hlen > size or off + 8 + hlen > len(buf):
                    break  # garbage, or a header longer than a block: no index section walked
                head = buf[off + 4 : off + 4 + hlen]
                (dlen,) = struct.unpack_from("<I", buf, off + 4 + hlen)
                if b"op=\x05" in head:
                    chunks.add(pos)
                elif b"op=\x06" in head and (i := head.find(b"chunk_pos=")) >= 0 and i + 18 <= len(head):
                    indexed.add(struct.unpack_from("<Q", head, i + 10)[0])
                pos += 8 + hlen + dlen
    except (OSError, ValueError, struct.error):
        return 0
    return len(chunks - indexed)


@dataclass
class _Conn:
    topic: str
    msgtype: str  # ROS 2 style name, as rosbags' typestore wants it
    msgdef: str


def _decompress(kind: bytes, data: memoryview) -> bytes | None:
    if kind == b"none":
        return bytes(data)
    if kind == b"bz2":
        return bz2.decompress(data)
    if kind == b"lz4":
        return lz4.frame.decompress(bytes(data))
    return None


class RecoveredBag:
    """The messages of a cut-off ROS 1 bag, streamed record by record in file order (rosbag
    writes chunks in time order), one chunk in memory at a time."""

    def __init__(self, path: Path, *, quiet: bool = False) -> None:
        self.path = path
        self.truncated = True
        with path.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise LogReadError(f"{path}: not a ROS 1 bag (bad magic)")
        self._conns: dict[int, _Conn] = {}
        self._stats: dict[int, list[int]] = {}
        # offset -> (first, last log time kept, messages lost (unknown), why), as the MCAP reader's
        self.damaged_chunks: dict[int, tuple[int | None, int | None, int | None, str]] = {}
        count = 0
        for t, cid, _raw in self._walk():
            count += 1
            st = self._stats.setdefault(cid, [0, t, t])
            st[0] += 1
            st[1] = min(st[1], t)
            st[2] = max(st[2], t)
        # deferred: rosbags costs ~0.3 s to import; only a bag needs it
        from rosbags.typesys import Stores, get_typestore

        self._types_ready: set[str] = set()
        self._typestore: Any = get_typestore(Stores.ROS1_NOETIC)
        if not quiet:
            log.warning(
                "%s: bag index unreadable (recording cut off or index damaged); recovered %d messages "
                "by reading it record by record up to the cut", path, count
            )
        if not self._conns:
            raise LogReadError(f"{path}: cut off before any connection was written")

    def _walk(self) -> Iterator[tuple[int, int, bytes]]:
        try:
            yield from self._walk_records()
        except (ValueError, KeyError, struct.error, UnicodeDecodeError) as err:
            # Garbage where a record should be (not a clean cut): say so rather than guess.
            raise LogReadError(f"{self.path}: damaged record: {type(err).__name__}: {err}") from err

    def _walk_records(self) -> Iterator[tuple[int, int, bytes]]:
        with self.path.open("rb") as f:
            _past_bag_header(f)
            for at, header, payload in _file_records(f):
                op = header.get("op", b"\x00")[:1]
                if op == bytes([OP_CHUNK]):
                    kind = header.get("compression", b"none")
                    try:
                        inner = _decompress(kind, memoryview(payload))
                    except Exception:  # the compressed chunk the cut falls in
                        log.debug("%s: dropping the cut-off compressed chunk", self.path)
                        continue
                    if inner is None:
                        raise LogReadError(f"{self.path}: unsupported chunk compression {kind!r}")
                    # A garbled record inside a chunk costs the rest of that chunk only: the
                    # chunk's own length still leads to the next one.
                    got: list[tuple[int, int, bytes]] = []
                    try:
                        for h2, p2 in _records(inner):
                            got.extend(self._record(h2, p2))
                    except (ValueError, KeyError, struct.error, UnicodeDecodeError) as err:
                        times = [t for t, _, _ in got]
                        self.damaged_chunks[at] = (min(times, default=None), max(times, default=None), None,
                                                   f"a damaged record inside the chunk; {len(got)} messages "
                                                   "before it kept")
                        log.debug("%s: damaged record inside a chunk (%s); %d messages before it kept",
                                  self.path, err, len(got))
                    yield from got
                else:
                    yield from self._record(header, memoryview(payload))

    def _record(self, header: dict[str, bytes], payload: memoryview) -> Iterator[tuple[int, int, bytes]]:
        op = header.get("op", b"\x00")[:1]
        if op == bytes([OP_CONNECTION]):
            self._add_conn(header, payload)
        elif op == bytes([OP_MSG_DATA]):
            cid = struct.unpack("<I", header["conn"])[0]
            sec, nsec = struct.unpack("<II", header["time"])
            yield sec * 1_000_000_000 + nsec, cid, bytes(payload)

    def _add_conn(self, header: dict[str, bytes], payload: memoryview) -> None:
        cid = struct.unpack("<I", header["conn"])[0]
        if cid in self._conns:
            return
        fields = _fields(bytes(payload))
        rtype = fields.get("type", b"").decode()
        pkg, _, name = rtype.partition("/")
        self._conns[cid] = _Conn(
            topic=header.get("topic", fields.get("topic", b"")).decode(),
            msgtype=f"{pkg}/msg/{name}",
            msgdef=fields.get("message_definition", b"").decode(),
        )

    def topics(self) -> list[TopicInfo]:
        stats = self._stats
        by_topic: dict[str, TopicInfo] = {}
        for cid, conn in self._conns.items():
            count, start, end = stats.get(cid, (0, None, None))
            by_topic[conn.topic] = TopicInfo(
                topic=conn.topic, type=conn.msgtype, canonical_type=canonical_type(conn.msgtype),
                encoding="ros1", count=int(count or 0), start_ns=start, end_ns=end, source=str(self.path),
            )
        return sorted(by_topic.values(), key=lambda t: t.topic)

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def _decoder(self, conn: _Conn) -> Any:
        if conn.msgtype not in self._types_ready:
            from rosbags.typesys import get_types_from_msg  # deferred: as above

            if conn.msgtype not in self._typestore.types:
                try:
                    self._typestore.register(get_types_from_msg(conn.msgdef, conn.msgtype))
                except Exception as err:
                    raise LogReadError(f"{self.path}: topic {conn.topic}: cannot parse its message definition: {err}") from err
            self._types_ready.add(conn.msgtype)
        return self._typestore

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        wanted = set(topics) if topics is not None else None
        for t, cid, raw in self._walk():
            conn = self._conns.get(cid)
            if conn is None or (wanted is not None and conn.topic not in wanted):
                continue
            if (start_ns is not None and t < start_ns) or (end_ns is not None and t >= end_ns):
                continue
            yield RawMessage(conn.topic, canonical_type(conn.msgtype), t, self._make_decode(conn, raw), str(self.path))

    def _make_decode(self, conn: _Conn, raw: bytes) -> Any:
        def decode() -> Any:
            store = self._decoder(conn)
            try:
                return store.deserialize_ros1(raw, conn.msgtype)
            except Exception as err:
                raise LogReadError(f"{self.path}: topic {conn.topic}: message does not decode: {err}") from err

        return decode

    def close(self) -> None:
        return None
