"""What every format backend provides: topic listings and lazily decoded messages."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class TopicInfo:
    """One topic of one log file."""

    topic: str
    type: str  # the type name as the log spells it
    canonical_type: str  # logloc.io._msg.canonical_type(type)
    encoding: str  # message encoding: cdr, ros1, protobuf, json
    count: int
    start_ns: int | None
    end_ns: int | None
    source: str  # file it came from


class RawMessage:
    """A message whose payload is decoded only when ``decoded`` is first read."""

    __slots__ = ("_decode", "_decoded", "canonical_type", "log_time_ns", "source", "topic")

    def __init__(
        self,
        topic: str,
        canonical_type: str,
        log_time_ns: int,
        decode: Callable[[], Any],
        source: str,
    ) -> None:
        self.topic = topic
        self.canonical_type = canonical_type
        self.log_time_ns = log_time_ns
        self.source = source
        self._decode: Callable[[], Any] | None = decode
        self._decoded: Any = None

    @property
    def decoded(self) -> Any:
        if self._decode is not None:
            self._decoded = self._decode()
            self._decode = None
        return self._decoded


class LogBackend(Protocol):
    """One log file (or rosbag2 folder) in one format."""

    path: Path

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type, encoding, count and log-time range."""
        ...

    def metadata(self) -> dict[str, dict[str, str]]:
        """Named metadata records (MCAP); empty for formats without them."""
        ...

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[RawMessage]:
        """Messages of the given topics in log-time order, [start_ns, end_ns)."""
        ...

    def close(self) -> None: ...
