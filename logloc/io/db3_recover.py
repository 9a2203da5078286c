"""Reading a rosbag2 sqlite3 bag whose database has damaged pages: row by row, past the damage.

rosbags reads a .db3 with one query over all messages; a damaged page ("database disk image
is malformed") ends that query, and with it the log. sqlite still finds each row by its id
through the pages that are intact, so the messages are looked up one id at a time: a row on
a damaged page is counted as lost and the others are read. The file is opened read-only and
immutable, so sqlite writes nothing beside it (no journal, no lock file).
"""

from __future__ import annotations

import heapq
import logging
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from logloc.errors import KIND_CORRUPT, LogReadError
from logloc.io.base import RawMessage, TopicInfo
from logloc.io.msg import canonical_type

log = logging.getLogger(__name__)


# Row ids tried past the last one found, and past max(id), which a cut-off file can get wrong
# (its last pages are gone): a cut leaves no readable row after it.
_PROBE_PAST = 4096


def _connect(db: Path) -> sqlite3.Connection:
    con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    # a file shorter than its header says (cut off) is refused whole without this; read-only
    # and immutable, the connection writes nothing either way
    con.execute("PRAGMA writable_schema=ON")
    return con


class _Topic:
    __slots__ = ("msgtype", "name", "type_name")

    def __init__(self, name: str, type_name: str) -> None:
        self.name = name
        self.type_name = type_name  # ROS 2 style, pkg/msg/Name
        self.msgtype = canonical_type(type_name)


class RecoveredDb3:
    """The readable rows of the .db3 files of a rosbag2 bag (a folder or one .db3 file),
    streamed in log-time order; ``damaged_chunks`` says per file how many rows were lost."""

    def __init__(self, path: Path, files: list[Path] | None = None) -> None:
        self.path = path
        self.truncated = False
        self._files = files if files is not None else ([path] if path.is_file() else sorted(path.glob("*.db3")))
        # per file: topic id -> topic, and (timestamp, row id, topic id) of each readable row
        self._topics: list[dict[int, _Topic]] = []
        self._rows: list[list[tuple[int, int, int]]] = []
        self._defs: dict[str, tuple[str, str]] = {}  # type -> (encoding, definition)
        # as the MCAP reader's: key -> (first, last log time, rows lost, why)
        self.damaged_chunks: dict[int, tuple[int | None, int | None, int | None, str]] = {}
        lost_total = 0
        for i, db in enumerate(self._files):
            topics, rows, lost = self._scan(db)
            self._topics.append(topics)
            self._rows.append(rows)
            if lost:
                lost_total += lost
                times = [t for t, _, _ in rows]
                self.damaged_chunks[i] = (min(times, default=None), max(times, default=None), lost,
                                          f"{db.name}: {lost} message rows on damaged database pages")
        if not any(self._rows):
            raise LogReadError(f"{path}: no row of its database's 'messages' table can be read", path=path,
                               kind=KIND_CORRUPT)
        log.warning("%s: database is damaged; read %d message rows one by one past the damage, %d rows lost",
                    path, sum(len(r) for r in self._rows), lost_total)
        # deferred: rosbags costs ~0.3 s to import; only a .db3 log needs it
        from rosbags.typesys import Stores, get_typestore

        self._store: Any = get_typestore(Stores.ROS2_HUMBLE)
        self._registered: set[str] = set()

    def _scan(self, db: Path) -> tuple[dict[int, _Topic], list[tuple[int, int, int]], int]:
        """Topics, readable rows and rows lost of one .db3 file."""
        try:
            con = _connect(db)
        except sqlite3.Error as err:
            raise LogReadError(f"{db}: cannot open the database: {err}", path=db, kind=KIND_CORRUPT) from err
        try:
            try:
                topics = {int(i): _Topic(str(n), str(t)) for i, n, t in con.execute("SELECT id, name, type FROM topics")
                          if isinstance(i, int) and isinstance(n, str) and isinstance(t, str)}
            except sqlite3.Error as err:
                raise LogReadError(f"{db}: table 'topics' is damaged ({err}); no message can be named",
                                   path=db, kind=KIND_CORRUPT) from err
            try:
                for typ, enc, text in con.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"):
                    self._defs.setdefault(str(typ), (str(enc), str(text)))
            except sqlite3.Error:
                pass  # older bags have no definitions: the standard types decode without them
            try:
                (last,) = con.execute("SELECT max(id) FROM messages").fetchone()
                last = int(last or 0)
            except sqlite3.Error as err:  # its last page is gone: read on until rows stop
                log.debug("%s: no last row id (%s); reading row ids until they stop", db, err)
                last = 0
            rows: list[tuple[int, int, int]] = []
            failed: list[int] = []
            rid = found = misses = 0
            while rid < last or misses < _PROBE_PAST:
                rid += 1
                try:
                    row = con.execute("SELECT timestamp, topic_id FROM messages WHERE id = ?", (rid,)).fetchone()
                except sqlite3.Error:
                    failed.append(rid)
                    misses += 1
                    continue
                if row is None:
                    misses += 1
                    continue
                if not isinstance(row[0], int) or not isinstance(row[1], int):  # a garbled cell
                    failed.append(rid)
                    continue
                found, misses = rid, 0
                if int(row[1]) in topics:
                    rows.append((int(row[0]), rid, int(row[1])))
            # ids that fail past both the last row found and max(id) may be no rows at all
            lost = sum(1 for r in failed if r <= max(last, found))
            if found and (found < last or (failed and failed[-1] > max(last, found))):
                log.warning("%s: the database looks cut off after row %d", db, found)
            rows.sort()
            return topics, rows, lost
        finally:
            con.close()

    def topics(self) -> list[TopicInfo]:
        stats: dict[str, list[Any]] = {}
        for topics, rows in zip(self._topics, self._rows, strict=True):
            for t, _rid, tid in rows:
                name = topics[tid].name
                st = stats.setdefault(name, [topics[tid], 0, t, t])
                st[1] += 1
                st[2] = min(st[2], t)
                st[3] = max(st[3], t)
            for topic in topics.values():
                stats.setdefault(topic.name, [topic, 0, None, None])
        return [TopicInfo(topic=name, type=st[0].type_name, canonical_type=st[0].msgtype, encoding="cdr",
                          count=st[1], start_ns=st[2], end_ns=st[3], source=str(self.path))
                for name, st in sorted(stats.items())]

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        wanted = set(topics) if topics is not None else None
        streams = [self._file_messages(i, wanted, start_ns, end_ns) for i in range(len(self._files))]
        yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def _file_messages(self, i: int, wanted: set[str] | None, start_ns: int | None,
                       end_ns: int | None) -> Iterator[RawMessage]:
        db, topics = self._files[i], self._topics[i]
        con = _connect(db)
        try:
            for t, rid, tid in self._rows[i]:
                topic = topics[tid]
                if (wanted is not None and topic.name not in wanted) or (start_ns is not None and t < start_ns) \
                        or (end_ns is not None and t >= end_ns):
                    continue
                try:
                    row = con.execute("SELECT data FROM messages WHERE id = ?", (rid,)).fetchone()
                except sqlite3.Error as err:  # its data runs onto a damaged overflow page
                    log.debug("%s: row %d: data unreadable (%s)", db, rid, err)
                    row = None
                if row is None or not isinstance(row[0], bytes):
                    self._lost_data(i, t)
                    continue
                yield RawMessage(topic.name, topic.msgtype, t, self._make_decode(db, topic, bytes(row[0])), str(db))
        finally:
            con.close()

    def _lost_data(self, i: int, t: int) -> None:
        start, end, lost, why = self.damaged_chunks.get(i, (t, t, 0, f"{self._files[i].name}: message rows on "
                                                            "damaged database pages"))
        self.damaged_chunks[i] = (start, end, (lost or 0) + 1, why)

    def _make_decode(self, db: Path, topic: _Topic, raw: bytes) -> Any:
        def decode() -> Any:
            store = self._typestore_for(db, topic)
            try:
                return store.deserialize_cdr(raw, topic.type_name)
            except Exception as err:  # the deserializer raises many types on bad bytes
                raise LogReadError(f"{db}: topic {topic.name}: message does not decode: {err}", path=db) from err

        return decode

    def _typestore_for(self, db: Path, topic: _Topic) -> Any:
        name = topic.type_name
        if name not in self._registered and name not in self._store.types:
            from rosbags.typesys import get_types_from_idl, get_types_from_msg  # deferred: as above

            enc, text = self._defs.get(name, ("", ""))
            try:
                types = get_types_from_idl(text) if enc == "ros2idl" else get_types_from_msg(text, name)
                self._store.register(types)
            except Exception as err:  # a definition rosbags cannot parse
                raise LogReadError(f"{db}: topic {topic.name}: type {name} has no usable message definition "
                                   f"({err})", path=db, kind=KIND_CORRUPT) from err
        self._registered.add(name)
        return self._store

    def close(self) -> None:
        return None
