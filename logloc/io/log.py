"""open_log: one or several log files as a single time-ordered stream of posed camera frames."""

from __future__ import annotations

import heapq
import logging
from collections import defaultdict
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import (
    KIND_CORRUPT,
    KIND_EMPTY,
    KIND_NOT_A_LOG,
    KIND_NOT_FOUND,
    ImageDecodeError,
    LoglocError,
    LogReadError,
    UsageError,
)
from logloc.io import _msg
from logloc.io._prefetch import prefetch
from logloc.io.base import LogBackend, RawMessage, TopicInfo
from logloc.io.camera_info import camera_info_from_message, fit_to_image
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
from logloc.io.pose_pass import PosePasses, _PoseResolver
from logloc.io.poses import PoseSource
from logloc.io.topics import (
    aux_role,
    camera_name,
    camera_namespace,
    depth_owner,
    info_namespace,
    registered_depth,
)
from logloc.types import CameraInfo, ImageFrame

log = logging.getLogger(__name__)

_BAG_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
# Labels are matched to their image by header stamp; an image waits at most this long (log
# time) for its label before it is given out without one.
_LABEL_WAIT_NS = 2_000_000_000
# Images looked at for a camera's size before giving up (a damaged first image is skipped).
_PROBE_TRIES = 20
LOG_SUFFIXES = (".mcap", ".bag", ".db3")


def _sniff(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(16)
    except OSError as err:
        raise LogReadError(f"{path}: cannot open: {err.strerror}", path=path, kind=KIND_NOT_FOUND) from err


def _rosbag2_storage_files(folder: Path) -> tuple[str, list[Path]]:
    from ruamel.yaml import YAML  # rosbags' own YAML library, so always installed

    where = folder / "metadata.yaml"
    try:
        text = where.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        why = err.strerror if isinstance(err, OSError) else "not UTF-8 text"
        raise LogReadError(f"{where}: cannot read: {why}", path=where, kind=KIND_NOT_FOUND) from err
    try:
        meta = YAML(typ="safe").load(text)
    except Exception as err:
        raise LogReadError(f"{where}: not valid YAML: {str(err).splitlines()[0] if str(err) else err}",
                           path=where, kind=KIND_CORRUPT) from err
    info = meta.get("rosbag2_bagfile_information") if isinstance(meta, dict) else None
    if not isinstance(info, dict):
        got = type(meta).__name__ if not isinstance(meta, dict) else "a mapping without it"
        raise LogReadError(f"{where}: not rosbag2 metadata (expected a mapping with "
                           f"rosbag2_bagfile_information, got {got})", path=where, kind=KIND_CORRUPT)
    storage = str(info.get("storage_identifier", "") or "")
    rel = info.get("relative_file_paths") or []
    if not isinstance(rel, list) or not all(isinstance(p, str) for p in rel):
        raise LogReadError(f"{where}: relative_file_paths is not a list of file names",
                           path=where, kind=KIND_CORRUPT)
    files = [folder / p for p in rel]
    missing = [f for f in files if not f.exists()]
    if missing:
        raise LogReadError(f"{missing[0]}: storage file listed in {where} is missing",
                           path=missing[0], kind=KIND_NOT_FOUND)
    return storage, files


def _open_backends(path: Path) -> list[LogBackend]:
    from logloc.io.bag_reader import BagLog
    from logloc.io.mcap_reader import McapLog

    if not path.exists():
        raise LogReadError(f"{path}: no such file or folder", path=path, kind=KIND_NOT_FOUND)
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            storage, files = _rosbag2_storage_files(path)
            if storage == "mcap" or (not storage and any(path.glob("*.mcap"))):
                # rosbags reads only ros2-profile MCAP; the mcap library reads every profile.
                files = files or sorted(path.glob("*.mcap"))
                return [McapLog(f) for f in files]
            return [BagLog(path)]
        inner = sorted(p for p in path.iterdir() if p.suffix in LOG_SUFFIXES)
        if not inner:
            raise LogReadError(f"{path}: folder holds no log files ({', '.join(LOG_SUFFIXES)})", path=path,
                               kind=KIND_NOT_A_LOG)
        return [b for p in inner for b in _open_backends(p)]
    head = _sniff(path)
    if not head:
        raise LogReadError(f"{path}: file is empty", path=path, kind=KIND_EMPTY)
    if head.startswith(_MCAP_MAGIC):
        return [McapLog(path)]
    if head.startswith(_BAG_MAGIC):
        if path.suffix != ".bag":
            raise LogReadError(f"{path}: a ROS 1 bag must have the .bag suffix to be read")
        from logloc.io.bag1_recover import RecoveredBag, unindexed_chunks

        try:
            bag = BagLog(path)
        except LogReadError as err:
            # rosbags needs the index a bag gets when recording stops cleanly; a bag with
            # the right magic whose index cannot be read (cut off, damaged) is read record
            # by record instead. Only when that finds nothing is the bag unreadable.
            try:
                return [RecoveredBag(path)]
            except LogReadError:
                raise err from None
        missed = unindexed_chunks(path)
        if missed:  # chunks the index does not list (written after it): read them too
            bag.close()
            log.warning("%s: %d chunks are not in the bag's index (a recorder stopped while re-indexing?); "
                        "reading the bag record by record to use them", path, missed)
            return [RecoveredBag(path, quiet=True)]
        return [bag]
    if head.startswith(_SQLITE_MAGIC):
        if path.suffix != ".db3":
            raise LogReadError(f"{path}: a rosbag2 sqlite3 file must have the .db3 suffix")
        return [BagLog(path)]
    if path.suffix in LOG_SUFFIXES:
        raise LogReadError(f"{path}: not a valid {path.suffix} log (unrecognised file header)")
    raise LogReadError(
        f"{path}: not a log file (expected MCAP, ROS 1 bag or rosbag2 .db3 / folder)"
    )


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
                    self._backends.extend(_open_backends(p))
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
            topics = self.topics()
            image_topics = [t for t in topics if t.canonical_type in _msg.IMAGE_TYPES and t.count]
            aux: dict[tuple[str, str], str] = {}
            primary: dict[str, list[TopicInfo]] = defaultdict(list)
            for t in image_topics:
                role = aux_role(t.topic)
                if role is None:
                    primary[camera_namespace(t.topic)].append(t)
                elif role[0] != "logloc":
                    key = (role[1], role[0])
                    # depth registered to the colour camera wins over raw depth beside it
                    if key not in aux or (role[0] == "depth" and registered_depth(t.topic)
                                          and not registered_depth(aux[key])):
                        aux[key] = t.topic
            for (parent, role_name), topic in sorted(aux.items()):
                # '/camera/depth_registered/...' beside the only camera '/camera/rgb' is that
                # camera's registered depth (an RGB-D driver's layout); raw depth there is in
                # the depth sensor's own frame, and with several cameras it is no one's
                if parent in primary or not registered_depth(topic):
                    continue
                owner = depth_owner(parent, list(primary))
                if owner is not None:
                    aux.setdefault((owner, role_name), topic)
            info_by_ns: dict[str, str] = {}
            for t in topics:
                if t.canonical_type in _msg.CAMERA_INFO_TYPES and t.count:
                    info_by_ns.setdefault(info_namespace(t.topic, list(primary)), t.topic)
            cams: list[CameraStream] = []
            names: dict[str, int] = defaultdict(int)
            for ns in primary:
                names[camera_name(ns)] += 1
            for ns, cands in sorted(primary.items()):
                # One camera per namespace; with raw and compressed transports of the same
                # stream, take the one with more messages, raw (lossless) on a tie.
                cands.sort(key=lambda t: (-t.count, t.canonical_type != _msg.IMAGE, t.topic))
                chosen = cands[0]
                for other in cands[1:]:
                    log.info("%s: camera %s: using %s, ignoring %s", self.name, ns, chosen.topic, other.topic)
                name = camera_name(ns)
                if names[name] > 1:
                    name = ns.strip("/").replace("/", "_") or name
                cams.append(
                    CameraStream(
                        name=name,
                        namespace=ns,
                        topic=chosen.topic,
                        type=chosen.canonical_type,
                        count=chosen.count,
                        camera_info_topic=info_by_ns.get(ns),
                        labels_topic=aux.get((ns, "labels")),
                        depth_topic=aux.get((ns, "depth")),
                    )
                )
            if probe_size:
                cams = [self._probe(c) for c in cams]
            self._cameras = cams
        return self._cameras

    def _probe(self, cam: CameraStream) -> CameraStream:
        from dataclasses import replace

        from logloc.io.images import image_size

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
        distinct_stamps: bool = True,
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
        raise LogReadError naming the log, unless ``distinct_stamps`` is False (logloc.io.duplicates).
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
        from logloc.io.images import decode_image, decode_labels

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

        def accept(cam: CameraStream, raw: RawMessage, pre: _Decoded) -> ImageFrame | None:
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
            if guard.is_copy(cam.name, raw, msg, stamp):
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
                    image = pre if pre is not None else decode_image(raw.canonical_type, msg)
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
        pairs = (_decoding_ahead(stream, set(by_topic), start_ns, end_ns) if ahead
                 else ((raw, None) for raw in stream))
        for raw, pre in prefetch(pairs, depth=_DECODED_AHEAD if ahead else _RAW_AHEAD):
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


# Read-ahead depth in messages: raw ones are small (compressed payloads); decoded images
# of up to MAX_IMAGE_PIXELS are not, so fewer of them wait.
_RAW_AHEAD = 64
_DECODED_AHEAD = 8
_Decoded = NDArray[np.uint8] | LogReadError | None


def _decoding_ahead(stream: Iterator[RawMessage], image_topics: set[str], start_ns: int | None,
                    end_ns: int | None) -> Iterator[tuple[RawMessage, _Decoded]]:
    """Each message with its decoded image (or the error decoding gave; None for messages
    of other topics or outside [start_ns, end_ns)): the same calls ``accept`` makes."""
    from logloc.io.images import decode_image

    for raw in stream:
        now = raw.log_time_ns
        if raw.topic not in image_topics or (start_ns is not None and now < start_ns) \
                or (end_ns is not None and now >= end_ns):
            yield raw, None
            continue
        try:
            yield raw, decode_image(raw.canonical_type, raw.decoded)
        except LogReadError as err:
            yield raw, err


def _naming_path(stream: Iterator[RawMessage], path: Path) -> Iterator[RawMessage]:
    """``stream``, its errors naming the file they came from (``LoglocError.path``)."""
    try:
        yield from stream
    except LoglocError as err:
        err.with_path(path)
        raise


def _with_labels(frame: ImageFrame, labels: np.ndarray | None) -> ImageFrame:
    from dataclasses import replace

    return replace(frame, labels=labels)


__all__ = [  # the readers' API, wherever its parts live
    "ALL_FRAMES", "AUTO_POSES", "DEFAULT_MAX_GAP_NS", "NO_POSES", "CameraStats", "CameraStream", "FrameFilter",
    "FrameStats", "FrameStream", "Log", "PosePasses", "PoseSpec", "camera_info_from_message", "content_fingerprint",
    "file_stats", "log_files", "open_log",
]
