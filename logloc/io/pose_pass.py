"""A log's pose pass: each image's world_from_camera from the pose source a PoseSpec picks
(a pose topic, TF from a world frame, or the TF root), read once per pass."""

from __future__ import annotations

import logging
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

from logloc.errors import KIND_NOT_FOUND, LogReadError, PoseError
from logloc.io import msg as _msg
from logloc.io.base import RawMessage
from logloc.io.files import _file_stamps
from logloc.io.frames import CameraStream, PoseSpec
from logloc.io.poses import (
    PoseSample,
    PoseSource,
    PoseTrack,
    TfBuffer,
    is_static_tf_topic,
    pose_samples,
)
from logloc.types import Pose

log = logging.getLogger(__name__)


class Log(Protocol):
    """What a pose pass reads of a ``logloc.io.log.Log`` (a protocol, so that log.py, which
    runs pose passes, and this module do not import each other)."""

    paths: list[Path]

    @property
    def name(self) -> str: ...

    @property
    def path(self) -> Path | None: ...

    def pose_sources(self) -> list[PoseSource]: ...

    def _merged(self, topics: Iterable[str] | None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[RawMessage]: ...


class PosePasses:
    """The last pose pass, kept for the next ``frames()`` call on the same unchanged files,
    cameras and PoseSpec: the time segments of one long log (fleet jobs on one worker, one
    after another) then read its poses once, not once per segment. One entry, dropped
    before another is built, so memory stays that of one log's poses. A worker's
    ``logloc.stages.RunContext`` holds one; ``frames()`` without one reads poses afresh."""

    def __init__(self) -> None:
        self._key: tuple[Any, ...] | None = None
        self._resolver: _PoseResolver | None = None

    def resolver(self, log_: Log, cams: Sequence[CameraStream], spec: PoseSpec) -> _PoseResolver:
        files = _file_stamps(log_.paths)
        if not files:
            return _PoseResolver(log_, cams, spec)
        key = (files, tuple((c.name, c.namespace, c.topic) for c in cams), spec)
        if self._key != key or self._resolver is None:
            self._key, self._resolver = None, None  # drop the old pass before building the next
            self._resolver, self._key = _PoseResolver(log_, cams, spec), key
        return self._resolver


class _PoseResolver:
    """Gives each image its world_from_camera pose from the source the PoseSpec picks."""

    def __init__(self, log_: Log, cams: Sequence[CameraStream], spec: PoseSpec) -> None:
        self.spec = spec
        self.log_name = log_.name
        self._warned: set[str] = set()
        sources = {s.topic: s for s in log_.pose_sources()}
        pose_topics = [t for t, s in sources.items() if s.type_name in _msg.POSE_TYPES]
        tf_topics = [t for t, s in sources.items() if s.type_name in _msg.TF_TYPES]
        if spec.topic is not None and spec.topic not in sources:
            choices = ", ".join(sorted(sources)) or "none"
            raise PoseError(f"{log_.name}: no pose topic '{spec.topic}'; pose sources: {choices}", path=log_.path,
                            kind=KIND_NOT_FOUND)

        # Per camera: which pose topic (if any) to use.
        self.topic_for: dict[str, str | None] = {}
        for c in cams:
            chosen: str | None = None
            if spec.topic is not None:
                chosen = spec.topic
            elif spec.world_frame is None:
                local = [t for t in pose_topics if t.startswith(c.namespace.rstrip("/") + "/")]
                if local:
                    chosen = sorted(local)[0]
                elif not tf_topics and len(pose_topics) == 1:
                    chosen = pose_topics[0]
            self.topic_for[c.name] = chosen
        wanted_pose_topics = {t for t in self.topic_for.values() if t}
        # With a world frame or no pose topic, TF is needed; with a pose topic whose body
        # frame is not the camera frame, TF links the two.
        read = sorted(wanted_pose_topics | set(tf_topics))
        self.tracks: dict[str, PoseTrack] = {t: PoseTrack() for t in wanted_pose_topics}
        self.body_frame: dict[str, str] = {}
        self.world_frame_of_topic: dict[str, str] = {}
        self.tf = TfBuffer()
        edges: dict[tuple[str, str], list[tuple[bool, PoseSample]]] = defaultdict(list)
        # Unusable samples (zero or non-finite quaternions, messages that do not decode) are
        # counted per file and topic and reported in one line each, not one per sample.
        dropped: dict[tuple[str, str], Counter[str]] = defaultdict(Counter)
        undecodable: Counter[tuple[str, str]] = Counter()
        for raw in log_._merged(read):
            static = is_static_tf_topic(raw.topic)
            is_tf = raw.topic in tf_topics and raw.topic not in wanted_pose_topics
            try:
                msg = raw.decoded
            except LogReadError as err:
                if not undecodable[(raw.source, raw.topic)]:
                    log.debug("%s", err)
                undecodable[(raw.source, raw.topic)] += 1
                continue
            for sample in pose_samples(raw.canonical_type, msg, dropped[(raw.source, raw.topic)]):
                if is_tf:
                    edges[(sample.parent_frame, sample.child_frame)].append((static, sample))
                else:
                    self.tracks[raw.topic].add(sample.stamp_ns, sample.parent_from_child)
                    if sample.child_frame:
                        self.body_frame.setdefault(raw.topic, sample.child_frame)
                    if sample.parent_frame:
                        self.world_frame_of_topic.setdefault(raw.topic, sample.parent_frame)
        for (source, topic), counts in sorted(dropped.items()):
            if counts:
                log.warning("%s: topic %s: %d pose samples dropped (zero or non-finite values; %s)",
                            source, topic, sum(counts.values()),
                            ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
        for (source, topic), n in sorted(undecodable.items()):
            log.warning("%s: topic %s: %d pose messages do not decode; skipped", source, topic, n)
        for samples in edges.values():
            # Foxglove logs have no /tf_static: an edge sent once is taken as static.
            single = len(samples) == 1
            for static, sample in samples:
                self.tf.add(sample, static=static or single)
        if spec.world_frame is not None and not self.tf.has_frame(spec.world_frame):
            raise PoseError(f"{log_.name}: world frame '{spec.world_frame}' is not in the TF tree",
                            path=log_.path, kind=KIND_NOT_FOUND)

    def world_frame(self, cam: CameraStream) -> str:
        """The frame a camera's poses are in: its pose topic's header frame, the given world
        frame, else the root of the TF tree when it has one root ("" when unknown)."""
        t = self.topic_for.get(cam.name)
        if t:
            return self.world_frame_of_topic.get(t, "").lstrip("/")
        if self.spec.world_frame:
            return self.spec.world_frame.lstrip("/")
        roots = {f for f in self.tf.frames() if self.tf.parent(f) is None}
        return next(iter(roots)).lstrip("/") if len(roots) == 1 else ""

    def describe(self, cam: CameraStream) -> str:
        t = self.topic_for.get(cam.name)
        if t:
            return f"pose topic {t}"
        if self.spec.world_frame:
            return f"tf from {self.spec.world_frame}"
        if self.tf.frames():
            return "tf from the root of the image frame's tree"
        return "none"

    def pose(self, cam: CameraStream, frame_id: str, stamp_ns: int) -> Pose | None:
        gap = self.spec.max_gap_ns
        topic = self.topic_for.get(cam.name)
        fid = frame_id.lstrip("/")
        if topic is not None:
            world_from_body = self.tracks[topic].interpolate(stamp_ns, gap)
            if world_from_body is None:
                return None
            body = self.body_frame.get(topic, "").lstrip("/")
            if not body or not fid or body == fid:
                return world_from_body
            body_from_camera = self.tf.lookup(body, fid, stamp_ns, gap)
            if body_from_camera is None:
                if topic not in self._warned:
                    self._warned.add(topic)
                    log.warning(
                        "%s: no transform from %s (pose of %s) to image frame %s; "
                        "using the body pose as the camera pose",
                        self.log_name, body, topic, fid,
                    )
                return world_from_body
            return world_from_body @ body_from_camera
        if not fid:
            return None
        world = self.spec.world_frame
        if world is None:
            if not self.tf.has_frame(fid):
                return None
            world = fid
            while (parent := self.tf.parent(world)) is not None:
                world = parent
        return self.tf.lookup(world.lstrip("/"), fid, stamp_ns, gap)
