"""The build-map stage: a map log from logs whose images have poses (several logs = several
traversals). A run writes each image's descriptor, map pose and raw local features; the
merge gives the whole map its 3-D structure (triangulation needs every map image), its
``logloc.map`` metadata record (logloc.mapdb reads both) and, for a big map, its stored search
index (logloc.mapdb.index). With ``append_to`` the new traversals join an existing map: described
with its method, triangulated among themselves, its messages and index codes kept."""

from __future__ import annotations

import contextlib
import dataclasses
import heapq
import json
import logging
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from logloc import __version__
from logloc.cameramap import check_sources as check_camera_map_sources
from logloc.cameramap import merged_camera
from logloc.descriptors import DEFAULT_METHOD, DescriptorMethod
from logloc.errors import KIND_EMPTY, MapError, UsageError
from logloc.io.atomic import is_stream
from logloc.io.cdr import parse_global_descriptor, parse_pose_stamped
from logloc.io.log import FrameFilter, PoseSpec, open_log
from logloc.io.mcap_out import McapOut
from logloc.io.topics import logloc_topic
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT
from logloc.mapdb.append import BaseMap, StructureAppender, merge_runs
from logloc.mapdb.index import (
    INDEX_AUTO,
    INDEX_KINDS,
    INDEX_MIN_ROWS,
    INDEX_NONE,
    new_build_id,
    stale_index_files,
)
from logloc.mapdb.index_build import IndexBuilder
from logloc.mapdb.mapdb import MAP_FORMAT_VERSION, traversal_runs, traversals_from_runs
from logloc.options import (
    STRICT_HELP,
    cameras_option,
    distance,
    internal,
    method_options_option,
    option,
    positive_int,
)
from logloc.refine.camera import CameraModel
from logloc.refine.mapping import (
    DEFAULT_DEPTH_TOLERANCE_NS,
    LOCAL_FEATURE_CHOICES,
    LOCAL_FEATURES_NONE,
    LOCAL_FEATURES_SIFT,
    MapFeatureExtractor,
)
from logloc.refine.store import (
    LOCAL_FEATURES,
    LOCAL_FEATURES_LEAF,
    POINT_CLOUD2,
    StructureBuilder,
    encode_local_features,
)
from logloc.stages.base import Files, RunContext, Stage, Window
from logloc.stages.common import (
    DEFAULT_BATCH,
    DEFAULT_FIT_IMAGES,
    add_damaged,
    check_outputs,
    described,
    file_sha256,
    frame_total,
)
from logloc.stages.method import MethodPayload, hash_json, prepare_method
from logloc.stages.parts import Msg, merged_messages, part_messages, part_metadata, write_raw

log = logging.getLogger(__name__)

DEFAULT_WORLD_FRAME = "world"  # the map frame where the pose source names none (older maps: always)


@dataclass(frozen=True)
class BuildMapConfig:
    """What a map holds and where its poses come from.

    ``pose_topic`` / ``world_frame`` pick the pose source (neither: automatic, see
    logloc.io.log.PoseSpec); the map's world frame is that source's frame. ``every_n`` and
    ``min_distance_m`` subsample. ``local_features`` ``sift`` (default) stores local
    features and 3-D points for refinement (from the depth stream where the log has one,
    else triangulated from the map's poses), ``none`` a retrieval-only map. ``camera_map``
    writes a log camera's images into a map camera of another name (``{"front": "cam0"}``).
    Damaged images are skipped and counted; ``strict`` fails on the first instead.
    ``index_kind`` ``auto`` stores a search index for cameras of at least
    logloc.mapdb.index.INDEX_MIN_ROWS images (``ivfpq``: always, ``none``: never).
    ``append_to`` names a map the logs are added to (its method and fitted state are kept;
    the output may be that map itself, replaced atomically). ``depth_tolerance_ms``: a depth
    image pairs (one to one) with the colour image nearest it by stamp within this.
    """

    method: str | DescriptorMethod = option(DEFAULT_METHOD, "--method", f"descriptor method ({{methods}}); default {DEFAULT_METHOD}")
    method_options: Mapping[str, Any] = method_options_option()
    pose_topic: str | None = option(None, "--pose-topic", "topic giving camera poses", exclusive="pose source")
    world_frame: str | None = option(None, "--world-frame", "chain /tf from this frame to each image frame", exclusive="pose source")
    cameras: tuple[str, ...] | None = cameras_option()
    every_n: int = option(1, "--every-n", "use every N-th frame", type=positive_int)
    min_distance_m: float = option(0.0, "--min-distance", "skip frames closer than this (m)", type=distance)
    fit_images: int = internal(DEFAULT_FIT_IMAGES, "images the method is fitted on: a knob of the Python API")
    batch_size: int = internal(DEFAULT_BATCH, "images per describe call: a memory/speed knob of the Python API")
    strict: bool = option(False, "--strict", STRICT_HELP)
    local_features: str = option(LOCAL_FEATURES_SIFT, "--local-features", "local features + 3-D points for 6-DoF refinement (default sift); none: retrieval-only map", choices=LOCAL_FEATURE_CHOICES)
    camera_map: Mapping[str, str] = option(factory=dict, flag="--camera-map", help="write this log camera's images into the map camera of another name, e.g. front=cam0 (repeatable)", action="append", metavar="CAMERA=MAP_CAMERA", built="camera_map")
    index_kind: str = option(INDEX_AUTO, "--index-kind", f"stored search index: auto (cameras of >= {INDEX_MIN_ROWS} images, or the map has one), ivfpq, none", choices=INDEX_KINDS)
    append_to: str | Path | None = internal(None, "the map `logloc map add` grows (its MAP argument)")
    depth_tolerance_ms: float = option(DEFAULT_DEPTH_TOLERANCE_NS / 1e6, "--depth-tolerance", "a depth image pairs with the colour image nearest it by stamp within this (ms; default %(default)s)", metavar="MS")

    @property
    def poses(self) -> PoseSpec:
        return PoseSpec(topic=self.pose_topic, world_frame=self.world_frame)

    def validate(self) -> None:
        if self.pose_topic and self.world_frame:
            raise UsageError("give --pose-topic or --world-frame, not both")
        if self.local_features not in LOCAL_FEATURE_CHOICES:
            raise UsageError(f"unknown --local-features '{self.local_features}'; "
                             f"choose one of: {', '.join(LOCAL_FEATURE_CHOICES)}")
        if self.every_n < 1:
            raise UsageError(f"--every-n must be >= 1, got {self.every_n}")
        if not (self.min_distance_m >= 0 and np.isfinite(self.min_distance_m)):
            raise UsageError(f"--min-distance must be a finite distance >= 0 (m), got {self.min_distance_m}")
        if not (self.depth_tolerance_ms >= 0 and np.isfinite(self.depth_tolerance_ms)):
            raise UsageError(f"--depth-tolerance must be a finite time >= 0 (ms), got {self.depth_tolerance_ms}")
        if self.index_kind not in INDEX_KINDS:
            raise UsageError(f"unknown --index-kind '{self.index_kind}'; choose one of: {', '.join(INDEX_KINDS)}")


@dataclass
class BuildMapSummary:
    path: Path
    method_id: str
    frames: dict[str, int]
    without_pose: int
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images


class BuildMapStage(Stage[BuildMapConfig]):
    name = "build_map"
    empty_log_error = "no image has a pose, so there is nothing to map"

    def check(self, inputs: Sequence[Path], outputs: Files) -> None:
        self.config.validate()
        check_outputs(inputs, outputs.mcap)
        c = self.config
        if c.append_to is not None:
            method = c.method.method_id if isinstance(c.method, DescriptorMethod) else None
            BaseMap.open(c.append_to, with_index=False).check_new([Path(p) for p in inputs], file_sha256, method)

    def prepare(self, inputs: Sequence[Path], cache: Path | None = None, resume: bool = False) -> MethodPayload:
        c = self.config
        if c.append_to is not None:  # the map's own fitted method: no refit on the new logs
            return MethodPayload(BaseMap.open(c.append_to, with_index=False).state)
        return prepare_method(c.method, c.method_options, inputs, c.cameras, c.fit_images, c.poses, cache, resume)

    def for_workers(self) -> BuildMapStage:
        if isinstance(self.config.method, DescriptorMethod):
            return BuildMapStage(dataclasses.replace(self.config, method=self.config.method.name))
        return self

    def fleet_config(self, payload: Any) -> dict[str, Any]:
        c = self.config
        return {"method_id": payload.get().method_id, "pose": [c.pose_topic, c.world_frame], "cameras": list(c.cameras) if c.cameras else None,
                "every_n": c.every_n, "min_distance_m": c.min_distance_m, "strict": c.strict,
                "local_features": c.local_features, "camera_map": hash_json(dict(c.camera_map)),
                "index_kind": c.index_kind, "append_to": str(c.append_to) if c.append_to else None,
                "depth_tolerance_ms": c.depth_tolerance_ms}

    def run(self, ctx: RunContext, inputs: Sequence[Path], window: Window, part: Files) -> dict[str, Any]:
        c = self.config
        m: DescriptorMethod = ctx.payload.get()
        select = FrameFilter(window.start_ns, window.end_ns, c.every_n, min_distance_m=c.min_distance_m,
                             require_pose=True)
        with open_log(inputs) as lg:
            cams = lg.select_cameras(c.cameras)
            pairs = dict(c.camera_map)
            # a fleet job sees one log of several: logloc.cameramap.check_logs checks them all
            check_camera_map_sources(pairs, [(x.name, x.namespace, x.topic) for x in cams], lg.name, strict=False)
            into = {x.name: merged_camera(pairs, (x.name, x.namespace, x.topic)) for x in cams}
            own_ns = {x.name: x.namespace for x in cams}
            map_ns = {t: own_ns.get(t, "/" + t) for t in into.values()}  # a map camera's channels
            counts: dict[str, int] = defaultdict(int)
            total = frame_total(lg, c.cameras, c.every_n, window.start_ns, window.end_ns)
            lf = (MapFeatureExtractor(lg, cams, start_ns=window.start_ns, end_ns=window.end_ns,
                                      depth_tolerance_ns=round(c.depth_tolerance_ms * 1e6))
                  if c.local_features != LOCAL_FEATURES_NONE else None)
            traversal_of = _traversal_ids(lg.paths)
            traversed: dict[str, list[tuple[int, int]]] = defaultdict(list)  # namespace -> (stamp, traversal)
            done = 0
            with McapOut(part.mcap) as mo:
                frames = lg.frames(c.cameras, select, poses=c.poses, with_labels=m.needs_labels, strict=c.strict,
                                   pose_passes=ctx.pose_passes, distinct_stamps=True)  # a map keys images by stamp
                stats = frames.stats
                for frame, vec in described(frames, m, c.batch_size):
                    assert frame.world_from_camera is not None
                    target = into.get(frame.camera, frame.camera)
                    ns = map_ns.get(target, frame.namespace)
                    wf = stats.cameras[frame.camera].world_frame or DEFAULT_WORLD_FRAME
                    mo.write_descriptor(
                        ns, log_time_ns=frame.log_time_ns, stamp_ns=frame.stamp_ns, frame_id=frame.frame_id,
                        source_topic=frame.topic, method=m.method_id, metric=m.metric, vector=vec,
                    )
                    mo.write_pose(
                        logloc_topic(ns, "map_pose"), log_time_ns=frame.log_time_ns, stamp_ns=frame.stamp_ns,
                        frame_id=wf, world_from_camera=frame.world_from_camera,
                    )
                    rec = lf.record(frame) if lf is not None else None
                    if rec is not None:
                        mo.write_raw(logloc_topic(ns, LOCAL_FEATURES_LEAF), LOCAL_FEATURES,
                                     encode_local_features(rec), frame.log_time_ns)
                    counts[target] += 1
                    traversed[ns].append((frame.stamp_ns, traversal_of(frame.source)))
                    done += 1
                    ctx.progress(done, total)
                if not counts and not window.several:
                    raise MapError(
                        f"{lg.name}: {self.empty_log_error} ({stats.summary()}; pose sources: "
                        f"{', '.join(s.topic for s in lg.pose_sources()) or 'none'})",
                        path=lg.path, kind=KIND_EMPTY,
                    )
                sources = [{"path": str(Path(p).resolve()), "sha256": file_sha256(Path(p))} for p in lg.paths]
                mo.add_metadata(MAP_METADATA, {
                    "format_version": MAP_FORMAT_VERSION,
                    "logloc_version": __version__,
                    "method": m.name,
                    "method_id": m.method_id,
                    "metric": m.metric,
                    "dim": str(m.dim),
                    "cameras": json.dumps(_cameras_meta(cams, into, map_ns, counts, stats,
                                                        lf.camera_meta if lf is not None else None)),
                    "local_features": lf.extractor.name if lf is not None else LOCAL_FEATURES_NONE,
                    "sources": json.dumps(sources),
                    # each map image's traversal: an index into sources
                    "traversals": json.dumps({ns: traversal_runs(np.array([a for a, _ in v], np.int64),
                                                                 np.array([b for _, b in v], np.int64))
                                              for ns, v in sorted(traversed.items())}),
                    "frames": str(sum(counts.values())),
                    "without_pose": str(stats.without_pose),
                })
                mo.add_attachment(METHOD_ATTACHMENT, ctx.payload.state)
        log.info("map part %s: %s", part.mcap, ", ".join(f"{k}: {v} images" for k, v in sorted(counts.items())))
        return {"frames": dict(counts), "without_pose": stats.without_pose, "count": sum(counts.values()),
                "damaged": stats.damaged_by_camera()}

    def merge(self, payload: Any, parts: Sequence[tuple[Files, dict[str, Any]]], outputs: Files, *,
              scratch: Path, move: bool = False) -> BuildMapSummary:
        base = BaseMap.open(self.config.append_to) if self.config.append_to is not None else None
        paths = [p.mcap for p, _ in parts]
        metas = [part_metadata(p, MAP_METADATA) for p in paths]
        if base is not None:  # the grown map is read as the first part
            paths, metas = [base.path, *paths], [base.meta, *metas]
        cameras: dict[str, dict[str, Any]] = {}
        sources: list[Any] = []
        without_pose = 0
        merged_in: dict[str, list[dict[str, Any]]] = defaultdict(list)  # namespace -> log cameras
        for meta in metas:
            for cam in json.loads(meta.get("cameras", "[]")):
                for src in cam.get("merged") or [{k: cam[k] for k in ("name", "namespace", "topic")}]:
                    if src not in merged_in[cam["namespace"]]:  # a log's segments name it once
                        merged_in[cam["namespace"]].append(src)
                prev = cameras.get(cam["namespace"])
                if prev is None:
                    cameras[cam["namespace"]] = dict(cam)
                    continue
                prev["frames"] += cam.get("frames", 0)
                prev["without_pose"] += cam.get("without_pose", 0)
                for reason, n in cam.get("damaged", {}).items():
                    prev.setdefault("damaged", {})[reason] = prev.get("damaged", {}).get(reason, 0) + n
            for src in json.loads(meta.get("sources", "[]")):
                if src not in sources:  # the segments of one log name it once
                    sources.append(src)
            without_pose += int(meta.get("without_pose", "0"))
        for cam_ns, cam in cameras.items():  # log cameras of several parts in one map camera
            if len(merged_in[cam_ns]) > 1 or "merged" in cam:
                cam["merged"] = merged_in[cam_ns]
        frames: dict[str, int] = defaultdict(int)
        for cam in cameras.values():
            if cam.get("frames"):
                frames[cam["name"]] += int(cam["frames"])
        # Keys that do not add up across parts are the same in every part.
        merged_meta = dict(metas[0])
        merged_meta.update({
            "cameras": json.dumps([cameras[ns] for ns in sorted(cameras)]),
            "sources": json.dumps(sources),
            # one part (a single-process run) keeps its own record: runs of tied stamps in
            # several traversals cannot be read back image by image
            "traversals": metas[0].get("traversals", "{}") if len(paths) == 1 else
            json.dumps(_merged_traversals(paths, metas, sources, base is not None)),
            "frames": str(sum(frames.values())),
            "without_pose": str(without_pose),
        })
        # The whole-map step: the parts' raw local features get their 3-D structure here,
        # once, from every map image.
        models = {ns: CameraModel.from_dict(c["intrinsics"]) for ns, c in cameras.items() if c.get("intrinsics")}
        structure = StructureBuilder(models) if merged_meta.get("local_features", "none") != "none" else None
        builder = self._index_builder(payload, cameras, base, outputs, scratch)
        new_parts = paths[1:] if base is not None else paths
        # (message, whether it is new): an appended-to map's own messages go through as they
        # are (its local features have their 3-D structure already)
        streams: Iterable[tuple[Msg, bool]] = ((m, True) for m in merged_messages(new_parts, scratch))
        with McapOut(outputs.mcap) as mo:
            if base is not None:  # its chunks copied as they are; what is left merged by time
                streams = heapq.merge(((m, False) for m in base.copy_into(mo)), streams, key=lambda m: m[0][0])
                indexed = base.indexed_namespaces()
                if builder is not None:  # the index takes the old rows of its cameras from the old index
                    for msg in base.messages(lambda t: t.endswith(("/logloc/descriptor", "/logloc/map_pose"))
                                             and _structure_namespace(t) not in indexed):
                        builder.add_message(str(_structure_namespace(msg[1])), msg[1], msg[3])
            for msg, new in streams:
                ns = _structure_namespace(msg[1])
                if builder is not None and ns is not None and new:
                    builder.add_message(ns, msg[1], msg[3])
                if structure is not None and ns is not None and new:
                    if msg[1].endswith(f"/{LOCAL_FEATURES_LEAF}"):
                        structure.add_features_message(ns, msg[0], msg[3])
                        continue
                    if msg[1].endswith("/logloc/map_pose"):
                        structure.add_pose_message(ns, msg[3])
                write_raw(mo, msg)
            if structure is not None:
                if base is not None:
                    appender = StructureAppender(base, mo.write_raw)
                    structure.write(appender)
                    appender.finish(POINT_CLOUD2)
                else:
                    structure.write(mo.write_raw)
            build_id = new_build_id()
            index_meta = builder.finish(outputs.mcap, build_id) if builder is not None else None
            if index_meta is not None:
                merged_meta["index"] = json.dumps(index_meta)
            else:
                merged_meta.pop("index", None)
            mo.add_metadata(MAP_METADATA, merged_meta)
            mo.add_attachment(METHOD_ATTACHMENT, payload.state)
        if not is_stream(outputs.mcap):
            for stale in stale_index_files(outputs.mcap, index_meta["file"] if index_meta else None):
                with contextlib.suppress(OSError):
                    stale.unlink()
        damaged: dict[str, dict[str, int]] = {}
        for _, info in parts:
            add_damaged(damaged, info.get("damaged", {}))
        log.info("map %s: %s", outputs.mcap, ", ".join(f"{k}: {v} images" for k, v in sorted(frames.items())))
        return BuildMapSummary(outputs.mcap, merged_meta.get("method_id", ""), dict(frames), without_pose, damaged)


    def _index_builder(self, payload: Any, cameras: Mapping[str, Mapping[str, Any]], base: BaseMap | None,
                       outputs: Files, scratch: Path) -> _MapIndexFeed | None:
        """The stored index's builder, where some camera will want one."""
        kind = self.config.index_kind
        if kind == INDEX_NONE or is_stream(outputs.mcap):
            return None
        biggest = max((int(c.get("frames", 0)) for c in cameras.values()), default=0)
        if kind == INDEX_AUTO and biggest < INDEX_MIN_ROWS and (base is None or base.index is None):
            return None
        m: DescriptorMethod = payload.get()
        return _MapIndexFeed(IndexBuilder(scratch / "index", m.metric, m.dim, kind,
                                          base.index if base is not None else None))


class _MapIndexFeed:
    """Feeds the map's descriptor and pose messages, as the merge writes them, to the index."""

    def __init__(self, builder: IndexBuilder) -> None:
        self.builder = builder

    def add_message(self, ns: str, topic: str, data: bytes) -> None:
        if topic.endswith("/logloc/descriptor"):
            rec = parse_global_descriptor(data)
            self.builder.add_descriptor(ns, rec.stamp_ns, rec.vector)
        elif topic.endswith("/logloc/map_pose"):
            self.builder.add_pose(ns, parse_pose_stamped(data).stamp_ns)

    def finish(self, map_path: Path, build_id: str) -> dict[str, Any] | None:
        return self.builder.finish(map_path, build_id)


def _cameras_meta(cams: Sequence[Any], into: Mapping[str, str], map_ns: Mapping[str, str],
                  counts: Mapping[str, int], stats: Any,
                  camera_meta: Callable[[str], dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The map's ``cameras`` record: one entry per map camera, naming the log cameras merged
    in, with the frame its poses are in. A merged map camera's intrinsics (``camera_meta``)
    are those of the log camera of its own name, else of the first one merged into it."""
    out: dict[str, dict[str, Any]] = {}
    for c in cams:
        target = into.get(c.name, c.name)
        first = target not in out
        entry = out.setdefault(target, {"name": target, "namespace": map_ns.get(target, c.namespace),
                                        "topic": c.topic, "frames": counts.get(target, 0), "without_pose": 0,
                                        "damaged": {}})
        if camera_meta is not None and (first or c.name == target):
            entry.update(camera_meta(c.name))
        cs = stats.cameras[c.name]
        if cs.world_frame and "world_frame" not in entry:
            entry["world_frame"] = cs.world_frame
        entry["without_pose"] += cs.without_pose
        for reason, n in cs.damaged.items():  # per reason, as the io layer counts
            entry["damaged"][reason] = entry["damaged"].get(reason, 0) + n
        if list(into.values()).count(target) > 1 or target != c.name:
            entry.setdefault("merged", []).append({"name": c.name, "namespace": c.namespace, "topic": c.topic})
    return list(out.values())


def _traversal_ids(paths: Sequence[Path]) -> Callable[[str], int]:
    """A frame's traversal id from its source: the index of the input log it came from."""
    resolved = [Path(p).resolve() for p in paths]
    cache: dict[str, int] = {}

    def of(source: str) -> int:
        if source not in cache:
            src = Path(source).resolve() if source else None
            found = [i for i, p in enumerate(resolved) if src is not None and (src == p or p in src.parents)]
            cache[source] = found[0] if found else (0 if len(resolved) == 1 else len(resolved) + len(cache))
        return cache[source]

    return of


def _structure_namespace(topic: str) -> str | None:
    """The camera namespace of a map part's local-feature or map-pose topic, else None."""
    for leaf in (LOCAL_FEATURES_LEAF, "map_pose", "descriptor"):
        suffix = f"/logloc/{leaf}"
        if topic.endswith(suffix):
            return topic[: -len(suffix)] or "/"
    return None


def _merged_traversals(parts: Sequence[Path], metas: Sequence[dict[str, str]],
                       sources: list[Any], grown: bool = False) -> dict[str, list[list[int]]]:
    """Each map image's traversal in the merged map: a part's ids index its own sources,
    re-numbered as indices into the merged sources. ``grown``: the first part is the map
    appended to, whose runs are merged with the new images' (its messages are not read)."""
    per_ns: dict[str, tuple[list[int], list[int]]] = defaultdict(lambda: ([], []))
    base_runs: dict[str, list[list[int]]] = {}
    if grown:
        renumber = [sources.index(src) for src in json.loads(metas[0].get("sources", "[]"))]
        base_runs = {ns: [[a, renumber[b] if 0 <= b < len(renumber) else len(sources) + b] for a, b in runs]
                     for ns, runs in json.loads(metas[0].get("traversals", "{}")).items()}
        parts, metas = parts[1:], metas[1:]
    for part, meta in zip(parts, metas, strict=True):
        renumber = [sources.index(src) for src in json.loads(meta.get("sources", "[]"))]
        runs = json.loads(meta.get("traversals", "{}"))
        stamps: dict[str, list[int]] = defaultdict(list)
        for _t, topic, _dt, data in part_messages(part):
            if topic.endswith("/logloc/descriptor"):
                stamps[topic[: -len("/logloc/descriptor")]].append(parse_global_descriptor(data).stamp_ns)
        for ns, st in stamps.items():
            arr = np.array(st, np.int64)
            ids = traversals_from_runs(runs.get(ns), arr)
            local = ids if ids is not None else np.zeros(arr.shape[0], np.int64)
            mapped = [renumber[i] if 0 <= i < len(renumber) else len(sources) + int(i) for i in local]
            per_ns[ns][0].extend(st)
            per_ns[ns][1].extend(mapped)
    out = {ns: merge_runs(base_runs.get(ns), np.array(a, np.int64), np.array(b, np.int64))
           for ns, (a, b) in sorted(per_ns.items())}
    return {**base_runs, **out}
