"""The public API: describe(), build_map(), localize(), evaluate(). The CLI calls these."""

from __future__ import annotations

import hashlib
import json
import logging
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc import __version__
from logloc.cameramap import check_sources as check_camera_map_sources
from logloc.cameramap import map_camera_for_queries, merged_camera
from logloc.descriptors import DEFAULT_METHOD, DescriptorMethod, create_method, save_state
from logloc.errors import KIND_EMPTY, LogReadError, MapError, UsageError
from logloc.evaluation.ground_truth import (
    Estimates,
    detect_name_by,
    read_ground_truth,
)
from logloc.io.atomic import check_output, output_group
from logloc.io.log import NO_POSES, FrameFilter, Log, PoseSpec, open_log
from logloc.io.mcap_logloc import read_localizations
from logloc.io.mcap_out import McapOut, ratio_confidence
from logloc.io.posefile import FORMATS as POSE_FORMATS
from logloc.io.posefile import NAME_BY, PoseFileEntry, log_ids, read_poses, write_poses
from logloc.io.topics import logloc_topic
from logloc.localize.pose_from_neighbours import POSE_METHODS, POSE_TOP1, pose_from_neighbours
from logloc.localize.search import BACKEND_EXACT, DEFAULT_TOP_K, NNIndex
from logloc.localize.sequence import CameraSequencer, SequenceConfig, SequencedFrame
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, MapDB, load_map
from logloc.mapdb.mapdb import MAP_FORMAT_VERSION, traversal_runs
from logloc.refine.localizer import (
    REFINE_AUTO,
    REFINE_CHOICES,
    REFINE_NONE,
    REFINE_PNP,
    QueryRefiner,
    RefineConfig,
    RefineOutcome,
)
from logloc.refine.mapping import (
    LOCAL_FEATURE_CHOICES,
    LOCAL_FEATURES_NONE,
    LOCAL_FEATURES_SIFT,
    MapFeatureExtractor,
)
from logloc.refine.store import (
    LOCAL_FEATURES,
    LOCAL_FEATURES_LEAF,
    MAP_POINTS_LEAF,
    POINT_CLOUD2,
    StructureBuilder,
    encode_local_features,
    encode_point_cloud,
)
from logloc.types import CameraInfo, ImageFrame, Pose

log = logging.getLogger(__name__)

ProgressFn = Callable[[int, int | None], None]
DEFAULT_BATCH = 16
DEFAULT_FIT_IMAGES = 200


def no_progress(done: int, total: int | None = None) -> None:
    return None


def describe_frames(method: DescriptorMethod, frames: Sequence[ImageFrame]) -> NDArray[np.float32]:
    """Descriptors of a batch of frames. A method with ``needs_labels`` also gets each
    frame's label image (None where the log has none: the method then predicts them)."""
    images = [f.image for f in frames]
    return method.describe(images, labels=[f.labels for f in frames] if method.needs_labels else None)


def _batched(frames: Iterable[ImageFrame], method: DescriptorMethod, batch_size: int) -> Iterator[tuple[ImageFrame, NDArray[np.float32]]]:
    """(frame, descriptor) pairs, computing descriptors a batch at a time."""
    batch: list[ImageFrame] = []
    for f in frames:
        batch.append(f)
        if len(batch) >= batch_size:
            yield from zip(batch, describe_frames(method, batch), strict=True)
            batch = []
    if batch:
        yield from zip(batch, describe_frames(method, batch), strict=True)


def fit_method(method: DescriptorMethod, lg: Log, cameras: Sequence[str] | None, n_images: int, poses: PoseSpec) -> int:
    """Fit the method on about ``n_images`` frames spread evenly over the log."""
    total = sum(c.count for c in lg.select_cameras(cameras))
    every = max(1, total // max(1, n_images))
    frames = list(lg.frames(cameras, FrameFilter(every_n=every), poses=poses, with_labels=method.needs_labels))
    if not frames:
        raise LogReadError(f"{lg.name}: no images to fit descriptor method '{method.name}' on", path=lg.path,
                           kind=KIND_EMPTY)
    log.info("fitting %s on %d images", method.name, len(frames))
    method.fit([f.image for f in frames])
    return len(frames)


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        with p.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()


def check_outputs(inputs: Sequence[str | Path], *outputs: str | Path | None) -> None:
    """Refuse, before any work, a log given twice, an output that would overwrite an input
    (inputs are never modified) or another output, and an output path that cannot be
    written (logloc.io.atomic.check_output)."""
    ins: dict[Path, str | Path] = {}
    for p in inputs:
        r = Path(p).resolve()
        if r in ins:
            raise UsageError(f"{p}: given twice as input ({ins[r]} and {p}); its frames would count twice")
        ins[r] = p
    outs: dict[Path, str | Path] = {}
    for o in outputs:
        if o is None:
            continue
        r = Path(o).resolve()
        if r in ins:
            raise UsageError(f"{o}: output would overwrite an input log; choose another name")
        if r in outs:
            raise UsageError(f"{o}: given as two outputs ({outs[r]} and {o}); choose different names")
        outs[r] = o
        check_output(o)


def _total(lg: Log, cameras: Sequence[str] | None, every_n: int = 1, start_ns: int | None = None,
           end_ns: int | None = None) -> int:
    """Frames to expect; within a time window, the camera's count times the window's share."""
    windowed = start_ns is not None or end_ns is not None
    ranges = {t.topic: (t.start_ns, t.end_ns) for t in lg.topics()} if windowed else {}
    total = 0
    for c in lg.select_cameras(cameras):
        n = c.count
        t0, t1 = ranges.get(c.topic, (None, None))
        if t0 is not None and t1 is not None:
            lo = t0 if start_ns is None else max(t0, start_ns)
            hi = t1 + 1 if end_ns is None else min(t1 + 1, end_ns)
            n = round(n * max(0, hi - lo) / (t1 + 1 - t0))
        total += (n + every_n - 1) // every_n
    return total


def _check_window(start_ns: int | None, end_ns: int | None) -> None:
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise UsageError(f"empty time window: end {end_ns} ns is not after start {start_ns} ns")


@dataclass
class BuildMapSummary:
    path: Path
    method_id: str
    frames: dict[str, int]
    without_pose: int
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images


def build_map(
    logs: Sequence[str | Path],
    out: str | Path,
    *,
    method: str | DescriptorMethod = DEFAULT_METHOD,
    method_options: dict[str, Any] | None = None,
    pose_topic: str | None = None,
    world_frame: str | None = None,
    cameras: Sequence[str] | None = None,
    every_n: int = 1,
    min_distance_m: float = 0.0,
    fit_images: int = DEFAULT_FIT_IMAGES,
    batch_size: int = DEFAULT_BATCH,
    progress: ProgressFn = no_progress,
    start_ns: int | None = None,
    end_ns: int | None = None,
    allow_empty: bool = False,
    strict: bool = False,
    local_features: str = LOCAL_FEATURES_SIFT,
    triangulate: bool = True,
    camera_map: Mapping[str, str] | None = None,
) -> BuildMapSummary:
    """Make a map log from logs whose images have poses (several logs = several traversals).

    ``start_ns``/``end_ns`` map only images of log time in [start_ns, end_ns) (a fitted
    method is still fitted on the whole logs). ``allow_empty`` writes a map with no image
    instead of failing when no image has a pose (a time segment of a fleet run). Damaged
    images are skipped and counted (``damaged``); ``strict`` fails on the first instead.
    ``local_features`` ``sift`` (default) stores local features and 3-D points for
    refinement (logloc.refine; from the depth stream where the log has one, else
    triangulated from the map's poses), ``none`` a retrieval-only map. ``triangulate=False``
    writes the raw features instead (a fleet part: the merge gives the map its structure).
    ``camera_map`` writes a log camera's images into a map camera of another name
    (``{"front": "cam0"}``: robots that name one kind of camera differently make one map camera;
    ``logloc.cameramap.check_logs`` refuses a pairing of no camera of the logs).

    Raises:
        LogReadError: a log cannot be read or has no images.
        MapError: no image has a pose.
    """
    if pose_topic and world_frame:
        raise UsageError("give --pose-topic or --world-frame, not both")
    _check_window(start_ns, end_ns)
    select = FrameFilter(start_ns, end_ns, every_n, min_distance_m=min_distance_m, require_pose=True)
    out = Path(out)
    check_outputs(logs, out)
    spec = PoseSpec(topic=pose_topic, world_frame=world_frame)
    if local_features not in LOCAL_FEATURE_CHOICES:
        raise UsageError(f"unknown --local-features '{local_features}'; choose one of: {', '.join(LOCAL_FEATURE_CHOICES)}")
    m = method if isinstance(method, DescriptorMethod) else create_method(method, **(method_options or {}))
    with open_log(logs) as lg:
        cams = lg.select_cameras(cameras)
        pairs = camera_map or {}
        # a fleet job sees one log of several: logloc.cameramap.check_logs checks them all
        check_camera_map_sources(pairs, [(c.name, c.namespace, c.topic) for c in cams], lg.name, strict=False)
        into = {c.name: merged_camera(pairs, (c.name, c.namespace, c.topic)) for c in cams}
        own_ns = {c.name: c.namespace for c in cams}
        map_ns = {t: own_ns.get(t, "/" + t) for t in into.values()}  # a map camera's channels
        if m.needs_fit and not m.fitted:
            fit_method(m, lg, cameras, fit_images, spec)
        counts: dict[str, int] = defaultdict(int)
        total = _total(lg, cameras, every_n, start_ns, end_ns)
        done = 0
        lf = (MapFeatureExtractor(lg, cams, start_ns=start_ns, end_ns=end_ns)
              if local_features != LOCAL_FEATURES_NONE else None)
        structure: StructureBuilder | None = None
        traversal_of = _traversal_ids(lg.paths)
        traversed: dict[str, list[tuple[int, int]]] = defaultdict(list)  # namespace -> (stamp, traversal)
        with McapOut(out) as mo:
            frames = lg.frames(cameras, select, poses=spec, with_labels=m.needs_labels, strict=strict)
            world_frames: dict[str, str] = {}
            for frame, vec in _batched(frames, m, batch_size):
                assert frame.world_from_camera is not None
                target = into.get(frame.camera, frame.camera)
                ns = map_ns.get(target, frame.namespace)
                wf = world_frame or "world"
                world_frames.setdefault(target, wf)
                mo.write_descriptor(
                    ns, log_time_ns=frame.log_time_ns, stamp_ns=frame.stamp_ns,
                    frame_id=frame.frame_id, source_topic=frame.topic, method=m.method_id,
                    metric=m.metric, vector=vec,
                )
                mo.write_pose(
                    logloc_topic(ns, "map_pose"), log_time_ns=frame.log_time_ns,
                    stamp_ns=frame.stamp_ns, frame_id=wf, world_from_camera=frame.world_from_camera,
                )
                rec = lf.record(frame) if lf is not None else None
                if rec is not None and triangulate:
                    if structure is None:
                        structure = StructureBuilder({})
                    structure.add_features(ns, frame.log_time_ns, rec)
                    structure.add_pose(ns, frame.stamp_ns, frame.world_from_camera, wf)
                elif rec is not None:
                    mo.write_raw(logloc_topic(ns, LOCAL_FEATURES_LEAF), LOCAL_FEATURES,
                                 encode_local_features(rec), frame.log_time_ns)
                counts[target] += 1
                traversed[ns].append((frame.stamp_ns, traversal_of(frame.source)))
                done += 1
                progress(done, total)
            stats = frames.stats
            if not counts and not allow_empty:
                raise MapError(
                    f"{lg.name}: no image has a pose, so there is nothing to map "
                    f"({stats.summary()}; pose sources: {', '.join(s.topic for s in lg.pose_sources()) or 'none'})",
                    path=lg.path, kind=KIND_EMPTY,
                )
            sources = [{"path": str(Path(p).resolve()), "sha256": _file_sha256(Path(p))} for p in lg.paths]
            if structure is not None and lf is not None:
                structure.cameras = {c.namespace: mdl for c in cams if (mdl := lf.model_of(c.name)) is not None}
                structure.write(mo.write_raw)
            mo.add_metadata(
                MAP_METADATA,
                {
                    "format_version": MAP_FORMAT_VERSION,
                    "logloc_version": __version__,
                    "method": m.name,
                    "method_id": m.method_id,
                    "metric": m.metric,
                    "dim": str(m.dim),
                    "cameras": json.dumps(_map_cameras_meta(cams, into, map_ns, counts, stats,
                                                            lf.camera_meta if lf is not None else None)),
                    "local_features": lf.extractor.name if lf is not None else LOCAL_FEATURES_NONE,
                    "sources": json.dumps(sources),
                    # each map image's traversal: an index into sources
                    "traversals": json.dumps({ns: traversal_runs(np.array([a for a, _ in v], np.int64),
                                                                 np.array([b for _, b in v], np.int64))
                                              for ns, v in sorted(traversed.items())}),
                    "frames": str(sum(counts.values())),
                    "without_pose": str(stats.without_pose),
                },
            )
            mo.add_attachment(METHOD_ATTACHMENT, save_state(m))
    log.info("map %s: %s", out, ", ".join(f"{k}: {v} images" for k, v in sorted(counts.items())))
    return BuildMapSummary(out, m.method_id, dict(counts), stats.without_pose, stats.damaged_by_camera())


def _map_cameras_meta(cams: Sequence[Any], into: Mapping[str, str], map_ns: Mapping[str, str],
                      counts: Mapping[str, int], stats: Any,
                      camera_meta: Callable[[str], dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The map's ``cameras`` record: one entry per map camera, naming the log cameras merged in.
    A merged map camera's intrinsics (``camera_meta``) are those of the log camera of its own
    name, else of the first one merged into it."""
    out: dict[str, dict[str, Any]] = {}
    for c in cams:
        target = into.get(c.name, c.name)
        first = target not in out
        entry = out.setdefault(target, {"name": target, "namespace": map_ns.get(target, c.namespace),
                                        "topic": c.topic, "frames": counts.get(target, 0), "without_pose": 0,
                                        "damaged": {}})
        if camera_meta is not None and (first or c.name == target):
            entry.update(camera_meta(c.name))
        entry["without_pose"] += stats.cameras[c.name].without_pose
        for reason, n in stats.cameras[c.name].damaged.items():  # per reason, as the io layer counts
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


@dataclass
class DescribeSummary:
    path: Path
    method_id: str
    frames: int
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images


def describe(
    logs: Sequence[str | Path],
    out: str | Path,
    *,
    method: str | DescriptorMethod = DEFAULT_METHOD,
    method_options: dict[str, Any] | None = None,
    map_path: str | Path | None = None,
    cameras: Sequence[str] | None = None,
    every_n: int = 1,
    fit_images: int = DEFAULT_FIT_IMAGES,
    batch_size: int = DEFAULT_BATCH,
    progress: ProgressFn = no_progress,
    start_ns: int | None = None,
    end_ns: int | None = None,
    strict: bool = False,
) -> DescribeSummary:
    """Write a descriptor channel per camera into a new MCAP file.

    A method that needs a fit takes its state from ``map_path`` (so descriptors compare with
    that map's) or else is fitted on the logs themselves. ``start_ns``/``end_ns`` describe
    only images of log time in [start_ns, end_ns).
    """
    _check_window(start_ns, end_ns)
    select = FrameFilter(start_ns, end_ns, every_n)
    check_outputs([*logs, *([map_path] if map_path else [])], out)
    if map_path is not None:
        mp = load_map(map_path)
        if not isinstance(method, DescriptorMethod) and method not in (DEFAULT_METHOD, mp.method.name):
            raise MapError(f"{map_path}: map was built with '{mp.method.name}', not '{method}'")
        m = mp.method
    else:
        m = method if isinstance(method, DescriptorMethod) else create_method(method, **(method_options or {}))
    n = 0
    with open_log(logs) as lg:
        if m.needs_fit and not m.fitted:
            fit_method(m, lg, cameras, fit_images, NO_POSES)
        total = _total(lg, cameras, every_n, start_ns, end_ns)
        with McapOut(out) as mo:
            frames = lg.frames(cameras, select, poses=NO_POSES, with_labels=m.needs_labels, strict=strict)
            for frame, vec in _batched(frames, m, batch_size):
                mo.write_descriptor(
                    frame.namespace, log_time_ns=frame.log_time_ns, stamp_ns=frame.stamp_ns,
                    frame_id=frame.frame_id, source_topic=frame.topic, method=m.method_id,
                    metric=m.metric, vector=vec,
                )
                n += 1
                progress(n, total)
            mo.add_attachment(METHOD_ATTACHMENT, save_state(m))
    return DescribeSummary(Path(out), m.method_id, n, frames.stats.damaged_by_camera())


@dataclass(frozen=True)
class _QueryRecord:
    """What localize() writes about a query frame, without its image (held for offline work)."""

    camera: str
    namespace: str
    topic: str
    frame_id: str
    log_time_ns: int
    stamp_ns: int
    log: str = ""  # the query log (as given) the frame came from
    key_camera: str = ""  # the pose file's camera part: the camera, or <log id>/<camera>
    out_namespace: str = ""  # where its channels go: the namespace, or /<log id><namespace>

    @staticmethod
    def of(f: ImageFrame, log: str = "", log_id: str = "") -> _QueryRecord:
        return _QueryRecord(f.camera, f.namespace, f.topic, f.frame_id, f.log_time_ns, f.stamp_ns, log,
                            f"{log_id}/{f.camera}" if log_id else f.camera,
                            f"/{log_id}{f.namespace}" if log_id else f.namespace)


LOCALIZED_METADATA = "logloc.localized"


def _query_log_of(queries: Sequence[str | Path]) -> Callable[[str], str]:
    """The query log (as given) a frame's source file belongs to (a file, or in a folder)."""
    given = [(str(q), Path(q).resolve()) for q in queries]
    cache: dict[str, str] = {}

    def find(source: str) -> str:
        if source not in cache:
            src = Path(source).resolve() if source else None
            cache[source] = next((q for q, r in given if src is not None and (src == r or r in src.parents)),
                                 given[0][0] if len(given) == 1 else source)
        return cache[source]

    return find


@dataclass
class LocalizeSummary:
    out: Path
    poses: list[Path]
    queries: dict[str, int] = field(default_factory=dict)
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images
    refined: dict[str, int] = field(default_factory=dict)


def localize(
    queries: Sequence[str | Path],
    map_path: str | Path,
    out: str | Path,
    poses_path: str | Path,
    *,
    pose_format: str = "vl",
    top_k: int = DEFAULT_TOP_K,
    method: str | None = None,
    cameras: Sequence[str] | None = None,
    batch_size: int = DEFAULT_BATCH,
    progress: ProgressFn = no_progress,
    sequence: int = 1,
    two_sided: bool = False,
    odometry_topic: str | None = None,
    pose_from: str = POSE_TOP1,
    pose_k: int = 3,
    index: str = BACKEND_EXACT,
    index_storage: str = "float32",
    start_ns: int | None = None,
    end_ns: int | None = None,
    allow_empty: bool = False,
    map_db: MapDB | None = None,
    strict: bool = False,
    refine: str = REFINE_AUTO,
    refine_config: RefineConfig | None = None,
    camera_map: Mapping[str, str] | None = None,
    name_by: str = "camera",
    log_names: Mapping[str, str] | None = None,
    retrieval_poses_path: str | Path | None = None,
) -> LocalizeSummary:
    """Give every query image the pose of its nearest map image; write pose channels,
    localization channels and the pose file.

    ``top_k`` map matches are kept per query (default 10, as the CLI's ``--top-k``).
    ``sequence`` > 1 matches each frame with the last ``sequence`` frames of its camera
    (logloc.localize.sequence; ``two_sided`` centres the window instead, offline);
    ``odometry_topic`` names a pose topic of the query logs (wheel or visual odometry)
    whose travelled distance constrains the sequences (never guessed).
    ``pose_from`` is ``top1`` or a weighting of the best ``pose_k`` matches (ewb, bdi, csi);
    ``index`` / ``index_storage`` choose the search backend (logloc.localize.search).
    ``start_ns``/``end_ns`` localize only images of log time in [start_ns, end_ns);
    ``allow_empty`` writes empty outputs instead of failing when there is no image to
    localize (a time segment of a fleet run). ``map_db`` is the map already loaded from
    ``map_path`` (fleet workers load it once for all their jobs). ``refine`` ``auto`` (the
    default) refines each retrieved pose to 6-DoF with local features and PnP when the map
    holds local features (logloc.refine), ``pnp`` asks for it (a map without says so once),
    ``none`` keeps retrieval poses. ``retrieval_poses_path`` also writes the retrieval-only
    poses (what ``--refine none`` would give), to compare with the refined ones. ``camera_map`` pairs a
    query camera with a map camera of another name (logloc.cameramap: ``{"front": "cam0"}``);
    a map of one camera serves every query camera. ``name_by="log"`` names images
    ``<log id>/<camera>/<stamp_us>.jpg`` (``log_names``: query path -> id, default
    ``logloc.io.posefile.log_ids(queries)``) and writes each log's channels under
    ``/<log id><namespace>``; with the default ``"camera"``, two query logs giving one name
    (same camera name and microsecond) is refused. Sequence matching runs per log and camera.

    Raises:
        MapError: the map is unreadable, made with another method, or lacks a query camera.
        LogReadError: a query log is unreadable or has no images.
    """
    if top_k < 1:
        raise UsageError(f"--top-k must be >= 1, got {top_k}")
    if pose_format not in POSE_FORMATS:
        raise UsageError(f"unknown pose format '{pose_format}'; choose one of: {', '.join(POSE_FORMATS)}")
    if pose_from not in POSE_METHODS:
        raise UsageError(f"unknown --pose-from '{pose_from}'; choose one of: {', '.join(POSE_METHODS)}")
    if pose_k < 1:
        raise UsageError(f"--pose-k must be >= 1, got {pose_k}")
    if refine not in (REFINE_AUTO, *REFINE_CHOICES):
        raise UsageError(f"unknown --refine '{refine}'; choose one of: {', '.join((REFINE_AUTO, *REFINE_CHOICES))}")
    if name_by not in NAME_BY:
        raise UsageError(f"unknown --name-by '{name_by}'; choose one of: {', '.join(NAME_BY)}")
    query_log_of = _query_log_of(queries)
    ids = dict(log_names) if log_names else log_ids(queries)
    named_from: dict[str, str] = {}  # pose-file name -> query log, to refuse collisions
    seq_config = SequenceConfig(length=sequence, two_sided=two_sided)
    seq_config.validate()
    _check_window(start_ns, end_ns)
    use_sequence = sequence > 1 or two_sided
    check_outputs([*queries, map_path], out, poses_path, retrieval_poses_path)
    retrieval_entries: list[PoseFileEntry] = []
    mp = map_db if map_db is not None else load_map(map_path)
    if method is not None and method != mp.method.name and method != mp.method_id:
        raise MapError(
            f"{map_path}: map was built with descriptor method '{mp.method_id}'; "
            f"it cannot be queried with '{method}'"
        )
    m = mp.method
    indexes: dict[str, NNIndex] = {}
    entries: list[PoseFileEntry] = []
    counts: dict[str, int] = defaultdict(int)
    refined_counts: dict[str, int] = defaultdict(int)
    has_local = any(c.local is not None for c in mp.cameras.values())
    if refine == REFINE_PNP and not has_local:
        log.warning("%s: map has no local features (built with --local-features none or before logloc "
                    "stored them), so poses are retrieval-only; rebuild the map to refine", map_path)
    querier = QueryRefiner(refine_config or RefineConfig()) if refine != REFINE_NONE and has_local else None
    intrinsics: dict[str, CameraInfo] = {}
    with open_log(queries) as lg:
        cams = lg.select_cameras(cameras)
        # MapError names a query camera without a map camera before any work
        pairing = map_camera_for_queries([(c.name, c.namespace, c.topic) for c in cams], list(mp.cameras),
                                         camera_map or {}, map_path)
        by_map_camera: dict[str, NNIndex] = {}
        for c in cams:
            target = pairing[c.name]
            if target not in by_map_camera:
                by_map_camera[target] = NNIndex(mp.cameras[target].descriptors, mp.metric, backend=index,
                                                storage=index_storage)
            indexes[c.name] = by_map_camera[target]
        sequencers: dict[tuple[str, str], CameraSequencer[_QueryRecord]] = {}  # per (camera, query log)

        def sequencer(stream: tuple[str, str]) -> CameraSequencer[_QueryRecord]:
            if stream not in sequencers:
                mc = mp.cameras[pairing[stream[0]]]
                sequencers[stream] = CameraSequencer(seq_config, mc.descriptors, mp.metric, mc.positions,
                                                     mc.stamps_ns, mc.traversal)
            return sequencers[stream]

        def record(f: ImageFrame) -> _QueryRecord:
            q = query_log_of(f.source)
            log_id = ids.get(q) or ids.get(str(Path(q).resolve())) or Path(q).stem
            return _QueryRecord.of(f, q, log_id if name_by == "log" else "")
        total = _total(lg, cameras, 1, start_ns, end_ns)
        # The pose files are renamed into place only with the complete MCAP (and neither
        # is left behind on a failure).
        with output_group(), McapOut(out) as mo:
            pending: list[ImageFrame] = []

            paths_written: set[str] = set()

            def emit(f: _QueryRecord, vec: NDArray[np.float32], d: NDArray[np.float32], idx: NDArray[np.int64],
                     seq_score: float | None = None) -> None:
                cam = mp.cameras[pairing[f.camera]]
                entry_name = PoseFileEntry(f.key_camera, f.stamp_ns, Pose.identity()).name
                first = named_from.setdefault(entry_name, f.log)
                if first != f.log:
                    raise UsageError(
                        f"{f.log}: image {entry_name} has the name of one in {first} (same camera name and "
                        "microsecond): pose-file names would collide; give --name-by log")
                if f.out_namespace not in paths_written:
                    # the map's whole trajectory, once, at the camera's first query time
                    paths_written.add(f.out_namespace)
                    mo.write_path(
                        logloc_topic(f.out_namespace, "map_path"), log_time_ns=f.log_time_ns,
                        stamp_ns=f.stamp_ns, frame_id=cam.world_frame, stamps_ns=cam.stamps_ns.tolist(),
                        positions=cam.positions, quats_wxyz=cam.quats_wxyz,
                    )
                    if cam.local is not None:  # and the map's 3-D points, for Foxglove's 3D panel
                        mo.write_raw(logloc_topic(f.out_namespace, MAP_POINTS_LEAF), POINT_CLOUD2,
                                     encode_point_cloud(f.stamp_ns, cam.world_frame, cam.local.points,
                                                        cam.local.observations()), f.log_time_ns)
                if pose_from == POSE_TOP1:
                    world_from_camera = cam.world_from_camera(int(idx[0]))
                else:
                    nb = idx[:pose_k]
                    world_from_camera = pose_from_neighbours(
                        pose_from, vec, cam.descriptors[nb], cam.positions[nb], cam.quats_wxyz[nb])
                retrieval_entries.append(PoseFileEntry(f.key_camera, f.stamp_ns, world_from_camera))
                outcome = querier.refine(f, cam, idx) if querier is not None else RefineOutcome(None)
                if outcome.world_from_camera is not None:
                    world_from_camera = outcome.world_from_camera
                    refined_counts[f.camera] += 1
                mo.write_pose(
                    logloc_topic(f.out_namespace, "pose"), log_time_ns=f.log_time_ns,
                    stamp_ns=f.stamp_ns, frame_id=cam.world_frame, world_from_camera=world_from_camera,
                )
                mo.write_localization(
                    f.out_namespace, log_time_ns=f.log_time_ns, stamp_ns=f.stamp_ns, frame_id=f.frame_id,
                    source_topic=f.topic, map_camera=cam.name,
                    matched_stamps_ns=[int(cam.stamps_ns[j]) for j in idx],
                    distances=d.astype(np.float32), matched_positions=cam.positions[idx],
                    confidence=ratio_confidence(d), method=mp.method_id, refined=outcome.refined,
                    inliers=outcome.inliers, correspondences=outcome.correspondences,
                    reprojection_error=outcome.reprojection_error_px,
                    sequence_length=seq_config.length if seq_score is not None else 0,
                    sequence_score=seq_score if seq_score is not None else 0.0,
                )
                entries.append(PoseFileEntry(f.key_camera, f.stamp_ns, world_from_camera))
                counts[f.key_camera] += 1  # by pose-file camera: <log>/<camera> with --name-by log

            def flush() -> None:
                vecs = describe_frames(m, pending)
                recs = [record(f) for f in pending]
                if querier is not None:
                    for f, rec in zip(pending, recs, strict=True):
                        querier.add(f, rec)
                # one stream per query log and camera: two robots' frames never share a sequence
                by_cam: dict[tuple[str, str], list[int]] = defaultdict(list)
                for i, rec in enumerate(recs):
                    by_cam[(rec.camera, rec.log)].append(i)
                results: dict[int, tuple[NDArray[np.float32], NDArray[np.int64]]] = {}
                ready: list[SequencedFrame[_QueryRecord]] = []
                for stream, rows in by_cam.items():
                    name = stream[0]
                    if not use_sequence:
                        d, idx = indexes[name].search(vecs[rows], top_k)
                        for j, r in enumerate(rows):
                            results[r] = (d[j], idx[j])
                        continue
                    # sequence matching sees each frame's distances to the whole map (only
                    # its window's rows are kept; two-sided results come half a window late)
                    _, _, full = indexes[name].search_rows(vecs[rows], 1)
                    for j, r in enumerate(rows):
                        f = pending[r]
                        odo = f.world_from_camera.t_xyz if f.world_from_camera is not None else None
                        ready += sequencer(stream).push(recs[r], vecs[r], full[j], f.stamp_ns, top_k, odo)
                for i, rec in enumerate(recs):
                    if i in results:
                        emit(rec, vecs[i], *results[i])
                for sf in ready:
                    emit(sf.token, sf.vec, sf.distances, sf.indices, sf.score)
                progress(len(entries), total)
                pending.clear()

            odometry = PoseSpec(topic=odometry_topic) if odometry_topic and use_sequence else NO_POSES
            frames = lg.frames(cameras, FrameFilter(start_ns, end_ns), poses=odometry,
                               with_labels=m.needs_labels, strict=strict)
            for frame in frames:
                key_camera = record(frame).key_camera
                if key_camera not in intrinsics:  # for pose formats that record the camera
                    intrinsics[key_camera] = frame.camera_info or CameraInfo(frame.width, frame.height, ())
                pending.append(frame)
                if len(pending) >= batch_size:
                    flush()
            if pending:
                flush()
            for sq in sequencers.values():
                for s in sq.finish(top_k):
                    emit(s.token, s.vec, s.distances, s.indices, s.score)
            if not entries and not allow_empty:
                raise LogReadError(f"{lg.name}: query log has no images to localize", path=lg.path, kind=KIND_EMPTY)
            if name_by == "log":
                mo.add_metadata(LOCALIZED_METADATA, {"name_by": name_by, "logs": json.dumps(
                    {ids.get(q) or Path(q).stem: q for q in map(str, queries)}, sort_keys=True)})
            written = write_poses(poses_path, entries, fmt=pose_format, cameras=intrinsics)
            if retrieval_poses_path is not None:
                write_poses(retrieval_poses_path, retrieval_entries, fmt=pose_format, cameras=intrinsics)
    if querier is not None:
        log.info("refined %d of %d query poses", sum(refined_counts.values()), sum(counts.values()))
    return LocalizeSummary(Path(out), list(written), dict(counts), frames.stats.damaged_by_camera(),
                           dict(refined_counts))


def evaluate(
    poses_path: str | Path,
    gt_logs: Sequence[str | Path],
    *,
    gt_topic: str | None = None,
    gt_world_frame: str | None = None,
    localized: Sequence[str | Path] = (),
    by: Sequence[str] = ("condition",),
    name_by: str | None = None,
) -> Any:
    """Score a pose file against the ground-truth poses of the query logs.

    Every posed image of the query logs is a query; one missing from the pose file counts
    as a failure. Pose-file lines match queries by logloc.evaluation.ground_truth's rules
    (the same as ``logloc report``'s). Returns the polars table of logloc.evaluation.evaluate;
    ``by`` may hold ``condition``, ``region`` and ``log`` (the query log's id,
    logloc.io.posefile.log_ids). ``name_by`` says how the pose file names images: ``camera``
    (``<camera>/<stamp_us>.jpg``), ``log`` (``<log id>/<camera>/<stamp_us>.jpg``, localize
    ``--name-by log``; give the same query logs) or None: whichever names more of its lines.
    """
    from logloc.evaluation import QueryResult
    from logloc.evaluation import evaluate as score

    if name_by is not None and name_by not in NAME_BY:
        raise UsageError(f"unknown --name-by '{name_by}'; choose one of: {', '.join(NAME_BY)}")
    entries = read_poses(poses_path)
    est = Estimates(entries)
    retrieved = {k: v.matched_positions for k, v in read_localizations(localized).items()} if localized else {}
    kw: dict[str, Any] = {"gt_topic": gt_topic, "gt_world_frame": gt_world_frame, "regions": "region" in by}
    truth = read_ground_truth(gt_logs, name_by=name_by or "camera", **kw)
    if name_by is None and detect_name_by(entries, truth) == "log":  # localize --name-by log
        truth = read_ground_truth(gt_logs, name_by="log", **kw)
    results = [
        QueryResult(
            name=g.name, condition=g.condition, gt_world_from_camera=g.world_from_camera,
            est_world_from_camera=est.get(g), retrieved_positions=retrieved.get(g.name), region=g.region,
            log=g.log,
        )
        for g in truth
    ]
    est.warn_unmatched(truth, poses_path)
    return score(results, by=tuple(by))
