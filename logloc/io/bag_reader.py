"""rosbag backend: ROS 1 .bag files and rosbag2 sqlite3 storage, through rosbags."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from logloc.errors import KIND_CORRUPT, LogReadError
from logloc.io._msg import canonical_type
from logloc.io.bag1_recover import RecoveredBag
from logloc.io.base import RawMessage, TopicInfo
from logloc.io.db3_recover import RecoveredDb3

log = logging.getLogger(__name__)


class BagLog:
    """A ROS 1 bag, a bare rosbag2 .db3 file, or a rosbag2 folder of .db3 files."""

    def __init__(self, path: Path) -> None:
        # deferred: rosbags costs ~0.3 s to import; only a bag or .db3 log needs it
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        # rosbag2 recordings made before Iron carry no message definitions: fall back to
        # the standard ROS 2 types so sensor_msgs & co still decode.
        store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
        self.truncated = False
        self._recovery: Any = None
        try:
            self._reader: Any = AnyReader([path], default_typestore=get_typestore(store))
            self._reader.open()
        except Exception as err:  # rosbags raises several unrelated types for bad files
            failure = LogReadError(f"{path}: not a readable rosbag: {_describe(err)}")
            if path.suffix == ".bag" or not _sqlite_damage(err):
                raise failure from err
            self._reader = None
            self._recovered(failure)  # a damaged database: its rows one by one

    @property
    def damaged_chunks(self) -> dict[int, tuple[int | None, int | None, int | None, str]]:
        """What the record-by-record or row-by-row read lost (empty while rosbags reads it)."""
        return dict(getattr(self._recovery, "damaged_chunks", {}))

    def topics(self) -> list[TopicInfo]:
        if self._reader is None:
            return list(self._recovery.topics())
        out: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            prev = out.get(conn.topic)
            count = int(conn.msgcount) + (prev.count if prev else 0)
            out[conn.topic] = TopicInfo(
                topic=conn.topic,
                type=_ros1_spelling(conn.msgtype) if self.path.suffix == ".bag" else conn.msgtype,
                canonical_type=canonical_type(conn.msgtype),
                encoding="ros1" if self.path.suffix == ".bag" else "cdr",
                count=count,
                start_ns=None,
                end_ns=None,
                source=str(self.path),
            )
        # rosbags gives no per-topic time range; one pass over the index gives it.
        ranges: dict[str, list[int]] = {}
        try:
            for conn, t, _raw in self._reader.messages():
                r = ranges.get(conn.topic)
                if r is None:
                    ranges[conn.topic] = [t, t]
                else:
                    r[0] = min(r[0], t)
                    r[1] = max(r[1], t)
        except Exception as err:
            failure = LogReadError(f"{self.path}: corrupt data: {_describe(err)}", path=self.path,
                                   kind=KIND_CORRUPT)
            if self.path.suffix != ".bag" and not _sqlite_damage(err):
                raise failure from err
            # Counts and ranges of what a record-by-record read gives (the messages too).
            return self._recovered(failure).topics()
        return [
            TopicInfo(**{**ti.__dict__, "start_ns": ranges.get(ti.topic, [None, None])[0],
                         "end_ns": ranges.get(ti.topic, [None, None])[1]})
            for ti in sorted(out.values(), key=lambda x: x.topic)
        ]

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[RawMessage]:
        if self._reader is None:
            yield from self._recovery.messages(topics, start_ns, end_ns)
            return
        wanted = set(topics) if topics is not None else None
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        source = str(self.path)
        last_t: int | None = None
        try:
            for conn, t, raw in self._reader.messages(connections=conns, start=start_ns, stop=end_ns):
                yield RawMessage(
                    conn.topic, canonical_type(conn.msgtype), t, self._make_decode(conn, raw), source
                )
                last_t = t
        except LogReadError:
            raise
        except Exception as err:
            failure = LogReadError(f"{self.path}: corrupt data: {_describe(err)}", path=self.path,
                                   kind=KIND_CORRUPT)
            if self.path.suffix != ".bag" and not _sqlite_damage(err):
                raise failure from err
            yield from self._recover_after(failure, last_t, topics, start_ns, end_ns)

    def _recover_after(
        self, failure: LogReadError, last_t: int | None, topics: Iterable[str] | None,
        start_ns: int | None, end_ns: int | None,
    ) -> Iterator[RawMessage]:
        """The rest of a bag after damage rosbags stops at, read record by record (ROS 1) or
        row by row (sqlite3): a damaged chunk or page costs what it holds, not the log."""
        rest = self._recovered(failure)
        for m in rest.messages(topics, start_ns, end_ns):
            if last_t is None or m.log_time_ns > last_t:
                yield m

    def _recovered(self, failure: LogReadError) -> Any:
        """This bag read record by record (ROS 1, logloc.io.bag1_recover) or row by row
        (sqlite3, logloc.io.db3_recover), once; ``failure`` when that finds nothing either."""
        if self._recovery is None:
            try:
                if self.path.suffix == ".bag":
                    self._recovery = RecoveredBag(self.path, quiet=True)
                    log.warning("%s; reading the bag record by record instead (a damaged chunk costs that "
                                "chunk)", failure)
                else:
                    self._recovery = RecoveredDb3(self.path)
            except LogReadError as err:
                if self.path.suffix == ".bag":
                    raise failure from err
                raise LogReadError(f"{failure.message}; reading it row by row: {err.message}",
                                   path=failure.path or self.path, kind=KIND_CORRUPT) from err
        return self._recovery

    def _make_decode(self, conn: Any, raw: bytes) -> Any:
        def decode() -> Any:
            try:
                return self._reader.deserialize(raw, conn.msgtype)
            except Exception as err:
                raise LogReadError(
                    f"{self.path}: topic {conn.topic}: message does not decode: {_describe(err)}"
                ) from err

        return decode

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # closing a half-opened reader must not mask the real error
            log.debug("%s: error on close", self.path, exc_info=True)


def _ros1_spelling(msgtype: str) -> str:
    """The type as a ROS 1 bag spells it: rosbags reports ``pkg/msg/Name`` for ``pkg/Name``."""
    pkg, sep, name = msgtype.partition("/msg/")
    return f"{pkg}/{name}" if sep and "/" not in name else msgtype


def _describe(err: BaseException) -> str:
    return str(err) or type(err).__name__


def _sqlite_damage(err: BaseException) -> bool:
    """The error, or one it came from, is sqlite's (apsw's or sqlite3's) for a damaged database."""
    seen: BaseException | None = err
    for _ in range(8):
        if seen is None:
            return False
        name = type(seen).__name__
        text = str(seen).lower()
        if name in ("CorruptError", "NotADBError", "DatabaseError") or "malformed" in text or "not a database" in text:
            return True
        seen = seen.__cause__ or seen.__context__
    return False
