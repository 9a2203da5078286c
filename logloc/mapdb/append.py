"""Growing a map: what build-map's merge needs of the map it appends to (its records, its
messages as they are, its 3-D points) so that new traversals join it without the old ones
being described or triangulated again."""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from numpy.typing import NDArray

from logloc.errors import KIND_MISMATCH, MapError
from logloc.io.cdr import parse_pose_stamped
from logloc.io.mcap_copy import copy_chunks
from logloc.io.mcap_out import McapOut
from logloc.io.topics import LOGLOC_SEGMENT, logloc_topic
from logloc.mapdb.index import MapIndex
from logloc.mapdb.mapdb import (
    MAP_METADATA,
    METHOD_ATTACHMENT,
    load_map,
    open_stored_index,
    traversal_runs,
)
from logloc.refine.store import (
    LOCAL_FEATURES_LEAF,
    MAP_POINTS_LEAF,
    encode_local_features,
    encode_point_cloud,
    parse_local_features,
    parse_point_cloud_xyz,
)

log = logging.getLogger(__name__)

Msg = tuple[int, str, str, bytes]  # log_time_ns, topic, datatype, data
WriteRaw = Callable[[str, str, bytes, int], None]
_CLOUD_ROW = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("observations", "<u4")])


def _leaf_namespace(topic: str, leaf: str) -> str | None:
    suffix = f"/{LOGLOC_SEGMENT}/{leaf}"
    return (topic[: -len(suffix)] or "/") if topic.endswith(suffix) else None


@dataclass
class BaseMap:
    """The map being grown: its metadata record (as stored), method state, stored index and
    per camera its point cloud (x y z, observations) with the cloud message's stamp and frame."""

    path: Path
    meta: dict[str, str]
    state: bytes
    index: MapIndex | None
    clouds: dict[str, tuple[NDArray[np.float32], NDArray[np.int64], int, int, str]] = field(default_factory=dict)

    @property
    def sources(self) -> list[dict[str, Any]]:
        return list(json.loads(self.meta.get("sources", "[]")))

    @staticmethod
    def open(path: str | Path, *, with_index: bool = True) -> BaseMap:
        """Read the map's records (not its messages); its stored index too with ``with_index``.

        Raises:
            MapError: not a logloc map."""
        path = Path(path)

        if not path.is_file():
            raise MapError(f"{path}: no such map to append to", path=path)
        meta: dict[str, str] | None = None
        state: bytes | None = None
        clouds: dict[str, Any] = {}
        try:
            with path.open("rb") as f:
                reader = make_reader(f)
                for m in reader.iter_metadata():
                    if m.name == MAP_METADATA:
                        meta = dict(m.metadata)
                for a in reader.iter_attachments():
                    if a.name == METHOD_ATTACHMENT:
                        state = bytes(a.data)
                summary = reader.get_summary()
                topics = [c.topic for c in summary.channels.values()] if summary is not None else []
                clouds_topics = [t for t in topics if _leaf_namespace(t, MAP_POINTS_LEAF)]
                if meta is not None and clouds_topics:
                    for _s, channel, message in reader.iter_messages(topics=clouds_topics):
                        ns = _leaf_namespace(channel.topic, MAP_POINTS_LEAF)
                        xyz = parse_point_cloud_xyz(message.data)
                        n = xyz.shape[0]
                        obs = np.frombuffer(bytes(message.data)[-(16 * n + 1) : -1], _CLOUD_ROW)["observations"]
                        head = parse_pose_stamped(message.data)  # same header layout: stamp, frame
                        clouds[str(ns)] = (xyz, obs.astype(np.int64), message.log_time, head.stamp_ns, head.frame_id)
        except (McapError, ValueError, OSError, EOFError) as err:
            raise MapError(f"{path}: cannot read the map to append to: {err}", path=path) from err
        if meta is None or state is None:
            load_map(path)  # says what is wrong with it, in the loader's words
            raise MapError(f"{path}: not a logloc map", path=path)
        return BaseMap(path, meta, state, open_stored_index(path, meta) if with_index else None, clouds)

    def messages(self, topics: Callable[[str], bool] | None = None) -> Iterator[Msg]:
        """The map's messages in file order (only ``topics`` where given), its point clouds
        left out (the merge writes each camera's cloud once, old points first, then the new
        traversals')."""
        with self.path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            want = None if topics is None or summary is None else [
                c.topic for c in summary.channels.values() if topics(c.topic)]
            for schema, channel, message in reader.iter_messages(topics=want, log_time_order=False):
                if _leaf_namespace(channel.topic, MAP_POINTS_LEAF) is not None:
                    continue
                if topics is not None and not topics(channel.topic):
                    continue
                yield message.log_time, channel.topic, schema.name if schema is not None else "", bytes(message.data)

    def copy_into(self, mo: McapOut) -> Iterable[Msg]:
        """Write the map's messages into ``mo`` (opened, empty): its chunks copied as they are
        (no message decoded: appending costs little per old image), except those holding a
        point cloud. Returns the messages still to write (those chunks' other messages), or,
        where the file's chunks cannot be copied raw, every message (:meth:`messages`)."""
        copied = copy_chunks(mo, self.path, lambda t: _leaf_namespace(t, MAP_POINTS_LEAF) is not None)
        if copied is None:
            log.info("%s: chunks not copied as they are; re-writing the map message by message", self.path)
            return self.messages()
        return copied.rewritten

    def indexed_namespaces(self) -> set[str]:
        """Cameras whose rows the stored index holds (an append takes them from it)."""
        return set(self.index.cameras) if self.index is not None else set()

    def check_new(self, logs: list[Path], sha256: Callable[[Path], str], method_id: str | None = None) -> None:
        """Refuse logs the map holds already (by content) and a method other than the map's."""
        have = {s.get("sha256") for s in self.sources}
        for p in logs:
            if sha256(p) in have:
                raise MapError(f"{p}: already in the map {self.path} (same content); nothing to append",
                               path=p, kind=KIND_MISMATCH)
        if method_id is not None and method_id != self.meta.get("method_id"):
            raise MapError(f"{self.path}: map made with {self.meta.get('method_id')}, not {method_id}: "
                           "a map grows with its own method (leave --method out)", path=self.path, kind=KIND_MISMATCH)


class StructureAppender:
    """Wraps the write of the new traversals' structure: their point ids move past the old
    camera's points, and each camera's cloud is the old points followed by the new ones."""

    def __init__(self, base: BaseMap, write_raw: WriteRaw) -> None:
        self.base = base
        self.write_raw = write_raw
        self.written: set[str] = set()

    def __call__(self, topic: str, datatype: str, data: bytes, log_time_ns: int) -> None:
        ns = _leaf_namespace(topic, LOCAL_FEATURES_LEAF)
        old = self.base.clouds.get(ns) if ns is not None else None
        if ns is not None and old is not None:
            rec = parse_local_features(data)
            ids = rec.point_ids.copy()
            ids[ids >= 0] += old[0].shape[0]
            rec = dataclasses.replace(rec, point_ids=ids)
            data = encode_local_features(rec)
        ns = _leaf_namespace(topic, MAP_POINTS_LEAF)
        old = self.base.clouds.get(ns) if ns is not None else None
        if ns is not None and old is not None:
            xyz = parse_point_cloud_xyz(data)
            obs = np.frombuffer(data[-(16 * xyz.shape[0] + 1) : -1], _CLOUD_ROW)["observations"].astype(np.int64)
            data = encode_point_cloud(old[3], old[4], np.concatenate([old[0], xyz]), np.concatenate([old[1], obs]))
            log_time_ns = min(log_time_ns, old[2])
        if ns is not None:
            self.written.add(ns)
        self.write_raw(topic, datatype, data, log_time_ns)

    def finish(self, cloud_datatype: str) -> None:
        """The old clouds of cameras the new traversals gave no points."""
        for ns, (xyz, obs, log_time, stamp, frame) in sorted(self.base.clouds.items()):
            if ns not in self.written:
                self.write_raw(logloc_topic(ns, MAP_POINTS_LEAF), cloud_datatype,
                               encode_point_cloud(stamp, frame, xyz, obs), log_time)


def merge_runs(runs: list[list[int]] | None, stamps_ns: NDArray[np.int64], traversal: NDArray[np.int64]) -> list[list[int]]:
    """The traversal runs (mapdb.traversal_runs) of a map grown by images ``stamps_ns`` of
    ``traversal``, from its own ``runs`` alone: the old images' stamps are not needed (the
    old traversal resumes one nanosecond after each new image), so an append reads none of
    the old messages. An old image of the very stamp of a new one reads as the new one's."""
    st = np.asarray(stamps_ns, np.int64)
    tr = np.asarray(traversal, np.int64)
    if not runs:
        return traversal_runs(st, tr)
    starts = np.array([r[0] for r in runs], np.int64)
    ids = np.array([r[1] for r in runs], np.int64)
    events: dict[int, int] = {int(a): int(b) for a, b in zip(starts, ids, strict=True)}
    new = set(st.tolist())
    order = np.lexsort((tr, st))
    for s, t in zip(st[order].tolist(), tr[order].tolist(), strict=True):
        events[s] = t
        nxt = s + 1
        if nxt not in new and nxt not in events:
            at = int(np.searchsorted(starts, nxt, side="right")) - 1
            if at >= 0:  # the old traversal going on after this image
                events[nxt] = int(ids[at])
    out: list[list[int]] = []
    for s in sorted(events):
        if not out or out[-1][1] != events[s]:
            out.append([s, events[s]])
    return out
