"""open_log: one or several log files as a single time-ordered stream of posed camera frames."""

from __future__ import annotations

import heapq
import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from logloc.errors import (
    KIND_EMPTY,
    KIND_NOT_FOUND,
    ImageDecodeError,
    LoglocError,
    LogReadError,
    UsageError,
)
from logloc.io import _msg, images
from logloc.io._prefetch import DECODED_AHEAD, RAW_AHEAD, Decoded, decoding_ahead, prefetch
from logloc.io.base import LogBackend, RawMessage, TopicInfo
from logloc.io.camera_info import camera_info_from_message, fit_to_image
from logloc.io.cameras import find_cameras
from logloc.io.duplicates import StampGuard
from logloc.io.files import content_fingerprint, file_stats, log_files
from logloc.io.frames import (
    ALL_FRAMES,
    AUTO_POSES,
    DEFAULT_MAX_GAP_NS,
    NO_POSES,
    CameraStats,
    CameraStream,
    FrameFilter,
    FrameStats,
    FrameStream,
    PoseSpec,
)
from logloc.io.images import decode_labels, image_size
from logloc.io.open_backends import open_backends
from logloc.io.pose_pass import PosePasses, _PoseResolver
from logloc.io.poses import PoseSource
from logloc.types import CameraInfo, ImageFrame

log = logging.getLogger(__name__)

# Labels are matched to their image by header stamp; an image waits at most this long (log
# time) for its label before it is given out without one.
_LABEL_WAIT_NS = 2_000_000_000
# Images looked at for a camera's size before giving up (a damaged first image is skipped).
_PROBE_TRIES = 20


def open_log(paths: str | Path | Sequence[str | Path]) -> Log:
    """Open one or several log files (or rosbag2 folders) as one time-ordered log."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise UsageError("no log files given")
    return Log([Path(p) for p in paths])


class Log:
    """Several log files read as one: topics merged, messages merged by log time."""

    def __init__(self, paths: Sequence[Path]) -> None:
        self.paths = list(paths)
        self._backends: list[LogBackend] = []
        try:
            for p in self.paths:
                try:
                    self._backends.extend(open_backends(p))
                except LoglocError as err:
                    err.with_path(p)
                    raise
        except BaseException:
            self.close()
            raise
        self._topics: list[TopicInfo] | None = None
        self._cameras: list[CameraStream] | None = None

    def __enter__(self) -> Log:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for b in self._backends:
            b.close()
        self._backends = []

    @property
    def name(self) -> str:
        return ", ".join(str(p) for p in self.paths)

    @property
    def path(self) -> Path | None:
        """The log's file when it is one file (what its errors name as ``path``), else None."""
        return self.paths[0] if len(self.paths) == 1 else None

    def damaged_chunks(self) -> list[dict[str, Any]]:
        """Chunks skipped as damaged so far (MCAP): file, offset, log-time range, messages lost."""
        out = []
        for b in self._backends:
            for offset, (start, end, lost, why) in sorted(getattr(b, "damaged_chunks", {}).items()):
                out.append({"file": str(b.path), "offset": offset, "start_ns": start, "end_ns": end,
                            "messages_lost": lost, "why": why})
        return out

    @property
    def truncated(self) -> bool:
        return any(getattr(b, "truncated", False) for b in self._backends)

    # -- listing ---------------------------------------------------------------------------

    def topics(self) -> list[TopicInfo]:
        """Topics of all files, merged by name (counts summed, time ranges joined)."""
        if self._topics is None:
            merged: dict[str, TopicInfo] = {}
            for b in self._backends:
                try:
                    listed = b.topics()
                except LoglocError as err:
                    err.with_path(b.path)
                    raise
                for t in listed:
                    prev = merged.get(t.topic)
                    if prev is None:
                        merged[t.topic] = t
                        continue
                    starts = [x for x in (prev.start_ns, t.start_ns) if x is not None]
                    ends = [x for x in (prev.end_ns, t.end_ns) if x is not None]
                    merged[t.topic] = TopicInfo(
                        topic=t.topic,
                        type=prev.type,
                        canonical_type=prev.canonical_type,
                        encoding=prev.encoding,
                        count=prev.count + t.count,
                        start_ns=min(starts) if starts else None,
                        end_ns=max(ends) if ends else None,
                        source=f"{prev.source}, {t.source}",
                    )
            self._topics = sorted(merged.values(), key=lambda x: x.topic)
            if not any(t.count for t in self._topics):
                raise LogReadError(f"{self.name}: log is empty (no messages)", path=self.path, kind=KIND_EMPTY)
        return self._topics

    def metadata(self) -> dict[str, dict[str, str]]:
        """MCAP metadata records by name (later files override earlier ones)."""
        out: dict[str, dict[str, str]] = {}
        for b in self._backends:
            out.update(b.metadata())
        return out

    def cameras(self, *, probe_size: bool = True) -> list[CameraStream]:
        """Cameras, found by message type. Width/height come from each camera's first image."""
        if self._cameras is None:
            cams = find_cameras(self.topics(), self.name)
            if probe_size:
                cams = [self._probe(c) for c in cams]
            self._cameras = cams
        return self._cameras

    def _probe(self, cam: CameraStream) -> CameraStream:
        # A damaged first image must not cost the camera: the size comes from the first
        # image that tells it, within the first few.
        for i, raw in enumerate(self._merged([cam.topic])):
            if i >= _PROBE_TRIES:
                break
            try:
                w, h = image_size(raw.canonical_type, raw.decoded)
            except LogReadError as err:
                log.debug("%s: camera %s: image %d tells no size: %s", self.name, cam.name, i, err)
                continue
            return replace(cam, width=int(w), height=int(h))
        return cam

    def pose_sources(self) -> list[PoseSource]:
        """Pose topics and the TF tree, as sources of camera poses."""
        out: list[PoseSource] = []
        for t in self.topics():
            if t.count and (t.canonical_type in _msg.POSE_TYPES or t.canonical_type in _msg.TF_TYPES):
                out.append(PoseSource(t.topic, t.canonical_type, t.count))
        return out

    def require_cameras(self) -> list[CameraStream]:
        cams = self.cameras()
        if not cams:
            raise LogReadError(f"{self.name}: no image topics (sensor_msgs/Image, CompressedImage, foxglove.RawImage/CompressedImage)",
                               path=self.path, kind=KIND_EMPTY)
        return cams

    def select_cameras(self, wanted: Iterable[str] | None) -> list[CameraStream]:
        """Cameras by name, namespace or topic; all when ``wanted`` is None or empty."""
        cams = self.require_cameras()
        wanted = [w for w in (wanted or []) if w]
        if not wanted:
            return cams
        out: list[CameraStream] = []
        for w in wanted:
            match = [c for c in cams if w in (c.name, c.namespace, c.topic)]
            if not match:
                choices = ", ".join(c.name for c in cams)
                raise UsageError(f"{self.name}: no camera '{w}'; cameras: {choices}", path=self.path,
                                 kind=KIND_NOT_FOUND)
            out.extend(m for m in match if m not in out)
        return out

    # -- messages --------------------------------------------------------------------------

    def _merged(
        self, topics: Iterable[str] | None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        topic_list = list(topics) if topics is not None else None
        streams = [_naming_path(b.messages(topic_list, start_ns, end_ns), b.path) for b in self._backends]
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """Raw messages of all files merged by log time; payloads decode on first access."""
        return self._merged(topics, start_ns, end_ns)

    def frames(
        self,
        cameras: Iterable[str] | None = None,
        select: FrameFilter = ALL_FRAMES,
        *,
        poses: PoseSpec = AUTO_POSES,
        with_labels: bool = False,
        decode: bool = True,
        strict: bool = False,
        pose_passes: PosePasses | None = None,
        distinct_stamps: bool = False,
    ) -> FrameStream:
        """Decoded frames of the chosen cameras in log-time order, as a ``FrameStream``
        whose ``stats`` count what the pass kept, skipped and could not use.

        Memory stays bounded: poses and camera info (small) are read in a first pass, images
        stream one at a time. Frames without a pose are counted and still given out (with
        ``world_from_camera=None``) unless ``select.require_pose`` is set. An image that
        cannot be decoded (garbage, empty or cut-off bytes, a raw size that disagrees with
        its data, a decoder warning of damaged data) is skipped and counted per camera and
        reason; ``strict`` raises instead. ``decode=False`` gives frames with an empty image
        (for pose-only passes). ``pose_passes`` keeps the pose pass for a later call on the
        same log (``PosePasses``). An exact copy of an image already given at its camera and
        stamp (a doubled recorder) is dropped and counted; two different images at one stamp
        are both given and counted in a warning, or raise LogReadError naming the log with
        ``distinct_stamps`` (build-map, localize: a map and a pose file key images by stamp;
        logloc.io.duplicates).
        """
        cams = self.select_cameras(cameras)
        stats = FrameStats()
        resolver = (pose_passes or PosePasses()).resolver(self, cams, poses) if poses.enabled else None
        if resolver is not None:
            for c in cams:
                stats.cameras[c.name].pose_source = resolver.describe(c)
                stats.cameras[c.name].world_frame = resolver.world_frame(c)
        guard = StampGuard(refuse_clash=distinct_stamps)
        return FrameStream(stats, self._frames(cams, select, resolver, stats, with_labels, decode, strict, guard))

    def _frames(
        self,
        cams: Sequence[CameraStream],
        select: FrameFilter,
        resolver: _PoseResolver | None,
        stats: FrameStats,
        with_labels: bool,
        decode: bool,
        strict: bool,
        guard: StampGuard,
    ) -> Iterator[ImageFrame]:
        by_topic = {c.topic: c for c in cams}
        infos = self._camera_infos(cams)
        fitted: dict[tuple[str, int, int], CameraInfo | None] = {}

        def info_for(cam: CameraStream, raw: RawMessage, image: np.ndarray) -> CameraInfo | None:
            """The camera's calibration fitted to this image's size (logloc.io.camera_info)."""
            key = (cam.name, int(image.shape[1]), int(image.shape[0]))
            if key not in fitted:
                fitted[key], said = fit_to_image(infos.get(cam.name), key[1], key[2])
                if said:
                    log.warning("%s: camera %s: %s", raw.source, cam.name, said)
            return fitted[key]
        label_topics = {c.labels_topic: c for c in cams if with_labels and c.labels_topic}
        last: dict[str, tuple[int, np.ndarray | None]] = {}  # name -> (last stamp, last position)
        start_ns, end_ns = select.start_ns, select.end_ns

        def damaged(cam: CameraStream, raw: RawMessage, index: int, stamp: int | None, err: LogReadError) -> None:
            reason = (err.reason or "undecodable") if isinstance(err, ImageDecodeError) else "message"
            where = f"{raw.source}: topic {raw.topic}: image {index}" + (f" (stamp {stamp} ns)" if stamp else "")
            if strict and isinstance(err, ImageDecodeError):
                raise ImageDecodeError(f"{where}: {err}", path=raw.source, kind=err.kind, reason=reason) from err
            if strict:
                raise LogReadError(f"{where}: {err}", path=raw.source, kind=err.kind) from err
            counts = stats.cameras[cam.name].damaged
            if reason not in counts:
                log.warning("%s: %s; skipping it and counting such frames", where, err)
            counts[reason] = counts.get(reason, 0) + 1

        def accept(cam: CameraStream, raw: RawMessage, pre: Decoded) -> ImageFrame | None:
            st = stats.cameras[cam.name]
            index = st.messages
            st.messages += 1
            if index % select.every_n:
                st.subsampled_out += 1
                return None
            try:
                msg = raw.decoded
            except LogReadError as err:
                damaged(cam, raw, index, None, err)
                return None
            stamp = _msg.header_stamp_ns(msg) or raw.log_time_ns
            if decode and guard.is_copy(cam.name, raw, msg, stamp):  # pose-only passes need no CRCs
                st.duplicates += 1
                return None
            last_stamp, last_pos = last.get(cam.name, (-(2**62), None))
            if select.min_interval_ns and stamp - last_stamp < select.min_interval_ns:
                st.subsampled_out += 1
                return None
            fid = _msg.frame_id(msg)
            pose = resolver.pose(cam, fid, stamp) if resolver is not None else None
            if pose is None and resolver is not None:
                st.without_pose += 1
                if select.require_pose:
                    return None
            if (
                select.min_distance_m
                and pose is not None
                and last_pos is not None
                and float(np.linalg.norm(pose.t_xyz - last_pos)) < select.min_distance_m
            ):
                st.subsampled_out += 1
                return None
            if decode:
                try:
                    if isinstance(pre, LogReadError):
                        raise pre
                    image = pre if pre is not None else images.decode_image(raw.canonical_type, msg)  # by module: patchable
                except LogReadError as err:
                    damaged(cam, raw, index, stamp, err)
                    return None
            else:
                image = np.zeros((0, 0, 3), np.uint8)
            last[cam.name] = (stamp, pose.t_xyz if pose is not None else last_pos)
            st.yielded += 1
            return ImageFrame(
                camera=cam.name,
                namespace=cam.namespace,
                topic=cam.topic,
                stamp_ns=int(stamp),
                log_time_ns=raw.log_time_ns,
                frame_id=fid,
                image=image,
                source=raw.source,
                camera_info=info_for(cam, raw, image) if decode else infos.get(cam.name),
                world_from_camera=pose,
            )

        def label_of(cam: CameraStream, raw: RawMessage) -> tuple[int, np.ndarray | None]:
            try:
                msg = raw.decoded
                stamp = _msg.header_stamp_ns(msg) or raw.log_time_ns
            except LogReadError as err:
                log.debug("%s: topic %s: label message does not decode: %s", raw.source, raw.topic, err)
                return raw.log_time_ns, None
            try:
                return stamp, decode_labels(raw.canonical_type, msg)
            except LogReadError as err:
                if strict:
                    raise
                log.debug("%s: topic %s: label image at %d ns unusable: %s", raw.source, raw.topic, stamp, err)
                return stamp, None

        # One loop for every pass. With labels, each image is paired with the label image of
        # the same camera and header stamp: a time window reads labels a pairing wait beyond
        # its edges so an image at the edge keeps its label, and images outside the window
        # are passed over; an image waits at most _LABEL_WAIT_NS for its label.
        waiting: dict[tuple[str, int], ImageFrame] = {}
        labels: dict[tuple[str, int], tuple[int, np.ndarray | None]] = {}
        wait = _LABEL_WAIT_NS if label_topics else 0
        lo = start_ns - wait if start_ns is not None else None
        hi = end_ns + wait if end_ns is not None else None
        stream = self._merged([*by_topic, *label_topics], lo, hi)
        # Every image in the window is kept (no subsampling, no pose needed): decode it on
        # the read-ahead thread too, where cv2 runs without the GIL, overlapped with the
        # consumer's descriptor and output work. Subsampled passes decode here only what they
        # keep, so that no core is spent on images they drop (fleet workers fill all cores).
        ahead = decode and select.every_n == 1 and not select.min_interval_ns \
            and not select.min_distance_m and not (select.require_pose and resolver is not None)
        pairs = (decoding_ahead(stream, set(by_topic), start_ns, end_ns) if ahead
                 else ((raw, None) for raw in stream))
        for raw, pre in prefetch(pairs, depth=DECODED_AHEAD if ahead else RAW_AHEAD):
            now = raw.log_time_ns
            cam = label_topics.get(raw.topic)
            if cam is not None:
                stamp, lab = label_of(cam, raw)
                key = (cam.name, stamp)
                frame = waiting.pop(key, None)
                if frame is not None:
                    yield _with_labels(frame, lab)
                else:
                    labels[key] = (now, lab)
            elif (start_ns is None or now >= start_ns) and (end_ns is None or now < end_ns):
                frame = accept(by_topic[raw.topic], raw, pre)
                if frame is None:
                    pass
                elif not label_topics:
                    yield frame
                else:
                    key = (frame.camera, frame.stamp_ns)
                    if key in labels:
                        yield _with_labels(frame, labels.pop(key)[1])
                    else:
                        waiting[key] = frame
            if label_topics:
                for key in [k for k, f in waiting.items() if now - f.log_time_ns > _LABEL_WAIT_NS]:
                    yield waiting.pop(key)
                for key in [k for k, (t, _) in labels.items() if now - t > _LABEL_WAIT_NS]:
                    del labels[key]
        yield from sorted(waiting.values(), key=lambda f: f.log_time_ns)
        self._log_stats(stats)
        for camera, n in guard.clashes.items():
            log.warning("%s: camera %s: %d images share their stamp with a different image", self.name, camera, n)

    def _log_stats(self, stats: FrameStats) -> None:
        if stats.duplicates:
            log.warning("%s: %d exact copies of images already read dropped (%s)", self.name, stats.duplicates,
                        ", ".join(f"{n}: {c.duplicates}" for n, c in sorted(stats.cameras.items()) if c.duplicates))
        if stats.without_pose:
            log.warning("%s: %d frames without a pose (%s)", self.name, stats.without_pose, stats.summary())
        if stats.damaged:
            log.warning("%s: %d damaged images skipped (%s)", self.name, stats.damaged, stats.summary())

    def _camera_infos(self, cams: Sequence[CameraStream]) -> dict[str, CameraInfo]:
        """The first camera info message of each camera (they rarely change within a log)."""
        want = {c.camera_info_topic: c for c in cams if c.camera_info_topic}
        out: dict[str, CameraInfo] = {}
        if not want:
            return out
        for raw in self._merged(list(want)):
            cam = want[raw.topic]
            if cam.name not in out:
                try:
                    out[cam.name] = camera_info_from_message(raw.canonical_type, raw.decoded)
                except (LogReadError, TypeError, ValueError) as err:  # a damaged one: the next may do
                    log.warning("%s: topic %s: camera info at %d ns unusable (%s); trying the next",
                                raw.source, raw.topic, raw.log_time_ns, err)
                    continue
            if len(out) == len(want):
                break
        return out


def _naming_path(stream: Iterator[RawMessage], path: Path) -> Iterator[RawMessage]:
    """``stream``, its errors naming the file they came from (``LoglocError.path``)."""
    try:
        yield from stream
    except LoglocError as err:
        err.with_path(path)
        raise


def _with_labels(frame: ImageFrame, labels: np.ndarray | None) -> ImageFrame:
    return replace(frame, labels=labels)


__all__ = [  # the readers' API, wherever its parts live
    "ALL_FRAMES", "AUTO_POSES", "DEFAULT_MAX_GAP_NS", "NO_POSES", "CameraStats", "CameraStream", "FrameFilter",
    "FrameStats", "FrameStream", "Log", "PosePasses", "PoseSpec", "camera_info_from_message", "content_fingerprint",
    "file_stats", "log_files", "open_log",
]
