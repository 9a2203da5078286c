"""The localize stage: every query image gets the pose of its map match (refined to 6-DoF
where the map holds local features), as pose and localization channels in a new MCAP and
as a pose file (vl, tum or kapture; logloc.io.posefile)."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import logloc.options as opt
from logloc.cameramap import map_camera_for_queries
from logloc.errors import KIND_EMPTY, KIND_MISMATCH, LogReadError, MapError, UsageError
from logloc.io.atomic import atomic_path, output_group
from logloc.io.log import NO_POSES, FrameFilter, PoseSpec, open_log
from logloc.io.mcap_logloc import read_metadata
from logloc.io.mcap_out import McapOut, ratio_confidence
from logloc.io.posefile import FORMATS as POSE_FORMATS
from logloc.io.posefile import (
    NAME_BY,
    PoseFileEntry,
    check_camera_name,
    log_ids,
    read_poses,
    tum_paths,
    write_poses,
)
from logloc.io.refinement import REFINEMENT, REFINEMENT_LEAF, Refinement, encode_refinement
from logloc.io.topics import logloc_topic
from logloc.localize.matchers import Match, Matcher, Query, SequenceMatcher, SingleFrameMatcher
from logloc.localize.pose_from_neighbours import POSE_METHODS, POSE_TOP1, pose_from_neighbours
from logloc.localize.search import BACKEND_AUTO, BACKENDS, DEFAULT_TOP_K, STORAGES, NNIndex
from logloc.localize.sequence import SEARCH_FLEX, SEARCHES, SequenceConfig
from logloc.localize.sequence.camera import CameraSequencer
from logloc.mapdb import MapDB, load_map
from logloc.refine.localizer import (
    REFINE_AUTO,
    REFINE_CHOICES,
    REFINE_NONE,
    REFINE_PNP,
    QueryRefiner,
    RefineConfig,
    RefineOutcome,
)
from logloc.refine.store import MAP_POINTS_LEAF, POINT_CLOUD2, encode_point_cloud
from logloc.stages.base import Files, RunContext, Stage, Window
from logloc.stages.common import (
    DEFAULT_BATCH,
    add_damaged,
    batches,
    check_outputs,
    describe_frames,
    file_sha256,
    frame_total,
)
from logloc.stages.method import hash_json
from logloc.stages.parts import lines, merged_messages, name_clash, write_merged_lines, write_raw
from logloc.types import CameraInfo, ImageFrame, Pose, QueryKey

log = logging.getLogger(__name__)

LOCALIZED_METADATA = "logloc.localized"


@dataclass(frozen=True)
class LocalizeConfig:
    """How query images are matched and what is written.

    ``top_k`` map matches are kept per query (default 10, the CLI's ``--top-k``).
    ``sequence`` > 1 matches each frame with the last ``sequence`` frames of its camera
    (logloc.localize.sequence; ``two_sided`` centres the window, offline;
    ``sequence_search`` ``flex`` lets paths change speed, ``lines`` keeps them straight); ``odometry_topic``
    names a query pose topic (wheel or visual odometry) whose travelled distance constrains
    the sequences (never guessed). ``pose_from`` is ``top1`` or a weighting of the best
    ``pose_k`` matches (ewb, bdi, csi); ``index`` / ``index_storage`` choose the search
    backend (logloc.localize.search). ``refine`` ``auto`` refines each retrieved pose to 6-DoF
    with local features and PnP when the map holds local features (logloc.refine), ``pnp``
    asks for it (a map without says so), ``none`` keeps retrieval poses.
    ``retrieval_poses`` also writes the retrieval-only poses. ``camera_map`` pairs a query
    camera with a map camera of another name; a map of one camera serves every query camera.
    ``name_by="log"`` names images ``<log id>/<camera>/<stamp_us>.jpg`` (``log_names``: query
    path -> id) and writes each log's channels under ``/<log id><namespace>``; with
    ``camera``, two query logs giving one name is refused. ``method`` checks the map's.
    """

    map_path: str | Path = opt.option(flag="--map", help="the map (MCAP) to localize against")
    pose_format: str = opt.option("vl", "--pose-format", "vl (benchmark lines, default), tum (evo), kapture (--poses names a folder)", choices=POSE_FORMATS)
    top_k: int = opt.option(DEFAULT_TOP_K, "--top-k", "map matches kept per query (default %(default)s, as in the Python API)")
    method: str | None = opt.option(None, "--method", "check the map was built with this method")
    cameras: tuple[str, ...] | None = opt.cameras_option("query camera (repeatable)")
    batch_size: int = opt.internal(DEFAULT_BATCH, "images per describe call: a memory/speed knob of the Python API")
    sequence: int = opt.option(1, "--sequence", "match each frame with its camera's last N frames (SeqSLAM-style; default 1: single frame)", metavar="N")
    two_sided: bool = opt.option(False, "--two-sided", "offline: centre the --sequence window on each frame instead of ending it there")
    sequence_search: str = opt.option(SEARCH_FLEX, "--sequence-search", "--sequence paths: flex (default) may change speed, stop and restart at any frame; lines are SeqSLAM's straight paths", choices=SEARCHES)
    odometry_topic: str | None = opt.option(None, "--odometry-topic", "query pose topic of wheel/visual odometry: its travelled distance constrains --sequence paths (never guessed; drift of a few percent is tolerated)", metavar="T")
    pose_from: str = opt.option(POSE_TOP1, "--pose-from", "pose of the top-1 match, or a weighted average of the best --pose-k (ewb, bdi, csi)", choices=POSE_METHODS)
    pose_k: int = opt.option(3, "--pose-k", "matches averaged by --pose-from (default %(default)s)")
    index: str = opt.option(BACKEND_AUTO, "--index", "search backend: auto (default: the map's stored index, else exact for small maps, quantized, ivf by size), exact, faiss, quantized (uint8 + float32 rerank), ivf (approximate), stored", choices=BACKENDS)
    index_storage: str = opt.option("float32", "--index-storage", "map descriptor storage of the exact backend", choices=STORAGES)
    strict: bool = opt.option(False, "--strict", opt.STRICT_HELP)
    refine: str = opt.option(REFINE_AUTO, "--refine", "6-DoF refinement by local features + PnP: auto (default) when the map has local features, pnp (say so when it has none), none: retrieval poses", choices=(REFINE_AUTO, *REFINE_CHOICES))
    verify_k: int | None = opt.option(None, "--verify-k", "refinement: global candidates per query whose local features are matched and RANSAC-verified, the verified re-ranked first (default 30; fewer is faster; the --top-k retrieved are always among them)", type=int, metavar="K")
    refine_config: RefineConfig | None = opt.internal(None, "the refinement's tuning (logloc.refine.localizer.RefineConfig): a Python object")
    camera_map: Mapping[str, str] = opt.option(factory=dict, flag="--camera-map", help="match this query camera against the map camera of another name, e.g. front=cam0 (repeatable)", action="append", metavar="CAMERA=MAP_CAMERA", built="camera_map")
    name_by: str = opt.option("camera", "--name-by", "pose-file names <camera>/<stamp_us>.jpg (default; two logs giving one name is refused) or <log>/<camera>/<stamp_us>.jpg, which cannot collide", choices=NAME_BY)
    log_names: Mapping[str, str] = opt.internal(factory=dict, why="query path -> log id: the command derives it from the query logs with --name-by log", built="log_names")
    retrieval_poses: bool = opt.option(False, "--retrieval-poses", "also write the retrieval-only poses (as --refine none) to FILE, e.g. for report", metavar="FILE", built="retrieval_poses")

    @property
    def sequence_config(self) -> SequenceConfig:
        return SequenceConfig(length=self.sequence, two_sided=self.two_sided, search=self.sequence_search)

    @property
    def refine_settings(self) -> RefineConfig:
        rc = self.refine_config or RefineConfig()
        return rc if self.verify_k is None else dataclasses.replace(rc, verify_k=self.verify_k)

    @property
    def use_sequence(self) -> bool:
        return self.sequence > 1 or self.two_sided

    def validate(self) -> None:
        if self.top_k < 1:
            raise UsageError(f"--top-k must be >= 1, got {self.top_k}")
        if self.pose_k < 1:
            raise UsageError(f"--pose-k must be >= 1, got {self.pose_k}")
        for what, value, choices in (("pose format", self.pose_format, POSE_FORMATS), ("--pose-from", self.pose_from, POSE_METHODS),
                                     ("--refine", self.refine, (REFINE_AUTO, *REFINE_CHOICES)), ("--name-by", self.name_by, NAME_BY)):
            if value not in choices:
                raise UsageError(f"unknown {what} '{value}'; choose one of: {', '.join(choices)}")
        self.sequence_config.validate()
        self.refine_settings.validate()


@dataclass
class LocalizeSummary:
    out: Path
    poses: list[Path]
    queries: dict[str, int] = field(default_factory=dict)
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images
    refined: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)  # refined, not believed (refine.sanity)


@dataclass
class MapPayload:
    """The map workers localize against: its path (what pickles), here also the map loaded."""

    path: str
    loaded: MapDB | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "loaded": None}


@dataclass(frozen=True)
class _QueryRecord:
    """What localize writes about a query frame, without its image (held for offline work)."""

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

    @property
    def key(self) -> QueryKey:
        return QueryKey.of(self.key_camera, self.stamp_ns)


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


class LocalizeStage(Stage[LocalizeConfig]):
    name = "localize"
    empty_log_error = "query log has no images to localize"

    def part_format(self) -> str:
        """Parts hold vl or tum lines (merged line by line); a kapture output is made from vl."""
        return "vl" if self.config.pose_format == "kapture" else self.config.pose_format

    def check(self, inputs: Sequence[Path], outputs: Files) -> None:
        self.config.validate()
        check_outputs([*inputs, self.config.map_path], outputs.mcap, outputs.poses, outputs.retrieval_poses)

    def prepare(self, inputs: Sequence[Path], cache: Path | None = None, resume: bool = False) -> MapPayload:
        c = self.config
        mp = load_map(c.map_path)  # a bad map fails here, once, not in every job
        if c.method is not None and c.method not in (mp.method.name, mp.method_id):
            raise MapError(f"{c.map_path}: map was built with descriptor method '{mp.method_id}'; "
                           f"it cannot be queried with '{c.method}'", path=c.map_path, kind=KIND_MISMATCH)
        if c.refine == REFINE_PNP and not any(cam.local is not None for cam in mp.cameras.values()):
            log.warning("%s: map has no local features (built with --local-features none or before logloc "
                        "stored them), so poses are retrieval-only; rebuild the map to refine", c.map_path)
        return MapPayload(str(Path(c.map_path).resolve()), mp)

    def fleet_config(self, payload: Any) -> dict[str, Any]:
        c = self.config
        plain = {f.name: getattr(c, f.name) for f in dataclasses.fields(c)
                 if f.name not in ("map_path", "camera_map", "log_names", "refine_config", "batch_size")}
        plain["cameras"] = list(c.cameras) if c.cameras else None
        plain["camera_map"] = hash_json(dict(c.camera_map))
        plain["log_names"] = hash_json(dict(c.log_names))
        plain["refine_config"] = repr(c.refine_config)
        plain["map_sha256"] = file_sha256(Path(c.map_path))
        plain["method_id"] = payload.loaded.method_id if payload.loaded is not None else None
        return plain

    def part(self, folder: Path, stem: str) -> Files:
        return Files(folder / f"{stem}.mcap", folder / f"{stem}.poses.txt",
                     folder / f"{stem}.retrieval.txt" if self.config.retrieval_poses else None)

    def _map(self, ctx: RunContext) -> MapDB:
        payload: MapPayload = ctx.payload
        if payload.loaded is None:
            payload.loaded = ctx.once(f"map:{payload.path}", lambda: load_map(payload.path))
        return payload.loaded

    def run(self, ctx: RunContext, inputs: Sequence[Path], window: Window, part: Files) -> dict[str, Any]:
        c = self.config
        mp = self._map(ctx)
        m = mp.method
        query_log_of = _query_log_of(inputs)
        ids = dict(c.log_names) if c.log_names else log_ids(inputs)
        has_local = any(cam.local is not None for cam in mp.cameras.values())
        refiner = QueryRefiner(c.refine_settings) if c.refine != REFINE_NONE and has_local else None
        intrinsics: dict[str, CameraInfo] = {}

        def record(f: ImageFrame) -> _QueryRecord:
            q = query_log_of(f.source)
            log_id = ids.get(q) or ids.get(str(Path(q).resolve())) or Path(q).stem
            return _QueryRecord.of(f, q, log_id if c.name_by == "log" else "")

        with open_log(inputs) as lg:
            cams = lg.select_cameras(c.cameras)
            for x in cams:  # before any work: a name no pose-file line can hold, naming its log
                check_camera_name(x.name, f"{lg.name}: topic {x.topic!r}", lg.path)
            # MapError names a query camera without a map camera before any work
            pairing = map_camera_for_queries([(x.name, x.namespace, x.topic) for x in cams], list(mp.cameras),
                                             dict(c.camera_map), c.map_path, said=ctx.said)
            indexes: dict[str, NNIndex] = {}

            def index_of(camera: str) -> NNIndex:
                target = pairing[camera]
                if target not in indexes:
                    indexes[target] = NNIndex(mp.cameras[target].descriptors, mp.metric, backend=c.index,
                                              storage=c.index_storage, stored=mp.cameras[target].index)
                return indexes[target]

            def sequencer_for(camera: str) -> CameraSequencer[_QueryRecord]:
                mc = mp.cameras[pairing[camera]]
                return CameraSequencer(c.sequence_config, mc.descriptors, mp.metric, mc.positions, mc.stamps_ns,
                                       mc.traversal)

            matcher: Matcher[_QueryRecord] = (SequenceMatcher(index_of, sequencer_for, c.top_k) if c.use_sequence
                                              else SingleFrameMatcher(index_of, c.top_k))
            total = frame_total(lg, c.cameras, 1, window.start_ns, window.end_ns)
            # The pose files are renamed into place only with the complete MCAP (and neither
            # is left behind on a failure).
            with output_group(), McapOut(part.mcap) as mo:
                writer = _QueryWriter(c, mp, pairing, mo, refiner, index_of)
                odometry = PoseSpec(topic=c.odometry_topic) if c.odometry_topic and c.use_sequence else NO_POSES
                frames = lg.frames(c.cameras, FrameFilter(window.start_ns, window.end_ns), poses=odometry,
                                   with_labels=m.needs_labels, strict=c.strict, pose_passes=ctx.pose_passes,
                                   distinct_stamps=True)  # a pose file names images by camera and stamp
                for batch in batches(frames, c.batch_size):
                    vecs = describe_frames(m, batch)
                    recs = [record(f) for f in batch]
                    queries = []
                    for f, rec in zip(batch, recs, strict=True):
                        intrinsics.setdefault(rec.key_camera, f.camera_info or CameraInfo(f.width, f.height, ()))
                        if refiner is not None:
                            refiner.add(f, rec)
                        odo = f.world_from_camera.t_xyz if f.world_from_camera is not None else None
                        queries.append(Query(rec, (rec.camera, rec.log), rec.camera, f.stamp_ns, odo))
                    for match in matcher.push(queries, vecs):
                        writer.emit(match)
                    ctx.progress(len(writer.entries), total)
                for match in matcher.finish():
                    writer.emit(match)
                if not writer.entries and not window.several:
                    raise LogReadError(f"{lg.name}: {self.empty_log_error}", path=lg.path, kind=KIND_EMPTY)
                if c.name_by == "log":
                    mo.add_metadata(LOCALIZED_METADATA, {"name_by": c.name_by, "logs": json.dumps(
                        {ids.get(q) or Path(q).stem: q for q in map(str, inputs)}, sort_keys=True)})
                assert part.poses is not None
                fmt = self.part_format()
                written = write_poses(part.poses, writer.entries, fmt=fmt, cameras=intrinsics)
                retrieval = (write_poses(part.retrieval_poses, writer.retrieval_entries, fmt=fmt, cameras=intrinsics)
                             if part.retrieval_poses is not None else [])
        if refiner is not None:
            log.info("refined %d of %d query poses", sum(writer.refined.values()), sum(writer.counts.values()))
            if writer.rejected:
                log.warning("%d refined poses failed the sanity checks (retrieval poses kept, flagged in "
                            "<camera>/logloc/refinement)", sum(writer.rejected.values()))
        return {"queries": dict(writer.counts), "refined": dict(writer.refined),
                "rejected": dict(writer.rejected), "count": sum(writer.counts.values()), "logs": [str(p) for p in inputs],
                "poses": [str(p) for p in written], "retrieval_poses": [str(p) for p in retrieval], "damaged": frames.stats.damaged_by_camera(),
                "intrinsics": {k: dataclasses.asdict(v) for k, v in intrinsics.items()}}

    def merge(self, payload: Any, parts: Sequence[tuple[Files, dict[str, Any]]], outputs: Files, *,
              scratch: Path, move: bool = False) -> LocalizeSummary:
        assert outputs.poses is not None
        queries: dict[str, int] = defaultdict(int)
        refined: dict[str, int] = defaultdict(int)
        rejected: dict[str, int] = defaultdict(int)
        damaged: dict[str, dict[str, int]] = {}
        intrinsics: dict[str, CameraInfo] = {}
        for _, info in parts:
            for cam, n in info["queries"].items():
                queries[cam] += int(n)
            for cam, n in info.get("refined", {}).items():
                refined[cam] += int(n)
            for cam, n in info.get("rejected", {}).items():
                rejected[cam] += int(n)
            add_damaged(damaged, info.get("damaged", {}))
            for cam, d in info.get("intrinsics", {}).items():
                intrinsics.setdefault(cam, _camera_info(d))
        with output_group():
            written = self._merge_poses(parts, outputs.poses, lambda p: p.poses, intrinsics)
            if outputs.retrieval_poses is not None:
                self._merge_poses(parts, outputs.retrieval_poses, lambda p: p.retrieval_poses, intrinsics)
            if move and len(parts) == 1:
                with atomic_path(outputs.mcap) as tmp:
                    os.replace(parts[0][0].mcap, tmp)
            else:
                self._merge_mcap([p.mcap for p, _ in parts], outputs.mcap, scratch)
        return LocalizeSummary(outputs.mcap, written, dict(queries), damaged, dict(refined), dict(rejected))

    def _merge_poses(self, parts: Sequence[tuple[Files, dict[str, Any]]], target: Path,
                     file_of: Callable[[Files], Path | None], intrinsics: Mapping[str, CameraInfo]) -> list[Path]:
        """The parts' pose lines into ``target``, copied verbatim (numbers are exactly the
        runs'); a kapture output is written from the parts' vl lines."""
        fmt, labels = self.config.pose_format, [" ".join(info.get("logs", ())) for _, info in parts]
        if fmt == "kapture":
            entries: list[PoseFileEntry] = []
            seen: dict[str, str] = {}
            for (p, _), label in zip(parts, labels, strict=True):
                for e in read_poses(file_of(p) or "", fmt="vl"):
                    if e.name in seen:
                        raise name_clash(e.name, seen[e.name], label, target)
                    seen[e.name] = label
                    entries.append(e)
            return write_poses(target, entries, fmt="kapture", cameras=intrinsics)
        if fmt == "vl":
            write_merged_lines(target, [lines(file_of(p) or Path()) for p, _ in parts], fmt, labels)
            return [target]
        cameras = sorted({cam for _, info in parts for cam in info["queries"]})
        targets = tum_paths(target, cameras)
        if not targets:
            write_merged_lines(target, [], fmt)
            return [target]
        for camera, out in targets.items():
            mine = [(p, info, label) for (p, info), label in zip(parts, labels, strict=True) if camera in info["queries"]]
            write_merged_lines(out, [lines(tum_paths(file_of(p) or "", info["queries"])[camera]) for p, info, _ in mine],
                               fmt, [label for _, _, label in mine])
        return list(targets.values())

    def _merge_mcap(self, parts: Sequence[Path], out: Path, scratch: Path) -> None:
        with McapOut(out) as mo:
            once: set[str] = set()
            for msg in merged_messages(parts, scratch):
                # every part carries the map trajectory and points once; the output, once
                if msg[1].endswith(("/logloc/map_path", f"/logloc/{MAP_POINTS_LEAF}")):
                    if msg[1] in once:
                        continue
                    once.add(msg[1])
                write_raw(mo, msg)
            for part in parts:  # --name-by log marks its output; the merged log keeps the mark
                marked = read_metadata(part, LOCALIZED_METADATA)
                if marked:
                    mo.add_metadata(LOCALIZED_METADATA, marked)
                    break


def _camera_info(d: Mapping[str, Any]) -> CameraInfo:
    """A CameraInfo from its dataclasses.asdict record (a part's JSON)."""
    return CameraInfo(int(d["width"]), int(d["height"]), tuple(d.get("k", ())), tuple(d.get("d", ())),
                      str(d.get("distortion_model", "")), str(d.get("frame_id", "")))


class _QueryWriter:
    """Writes each match of a run: its pose (retrieval, then refined where supported), its
    localization record, the map's path and points once per output namespace, and the pose
    file entries; refuses two query logs giving one pose-file name."""

    def __init__(self, config: LocalizeConfig, mp: MapDB, pairing: Mapping[str, str], mo: McapOut,
                 refiner: QueryRefiner | None, index_of: Callable[[str], NNIndex] | None = None) -> None:
        self.config, self.mp, self.pairing, self.mo, self.refiner = config, mp, pairing, mo, refiner
        self.index_of = index_of
        self.entries: list[PoseFileEntry] = []
        self.retrieval_entries: list[PoseFileEntry] = []
        self.counts: dict[str, int] = defaultdict(int)  # by pose-file camera (<log>/<camera> by log)
        self.refined: dict[str, int] = defaultdict(int)
        self.rejected: dict[str, int] = defaultdict(int)  # refined poses not believed (retrieval kept)
        self._named_from: dict[QueryKey, str] = {}
        self._paths_written: set[str] = set()

    def emit(self, match: Match[_QueryRecord]) -> None:
        f, vec, d, idx = match.token, match.vec, match.distances, match.indices
        c, cam = self.config, self.mp.cameras[self.pairing[match.token.camera]]
        first = self._named_from.get(f.key)
        if first is not None:
            raise UsageError(
                f"{f.log}: image {f.key.name} has the name of one in {first} (same camera name and "
                "microsecond): pose-file names would collide; give --name-by log" if first != f.log else
                f"{f.log}: two images of camera {f.camera} within one microsecond have the name "
                f"{f.key.name}: pose-file names would collide")
        self._named_from[f.key] = f.log
        if f.out_namespace not in self._paths_written:
            # the map's whole trajectory, once, at the camera's first query time
            self._paths_written.add(f.out_namespace)
            self.mo.write_path(
                logloc_topic(f.out_namespace, "map_path"), log_time_ns=f.log_time_ns, stamp_ns=f.stamp_ns,
                frame_id=cam.world_frame, stamps_ns=cam.stamps_ns.tolist(), positions=cam.positions,
                quats_wxyz=cam.quats_wxyz,
            )
            if cam.local is not None:  # and the map's 3-D points, for Foxglove's 3D panel
                self.mo.write_raw(logloc_topic(f.out_namespace, MAP_POINTS_LEAF), POINT_CLOUD2,
                                  encode_point_cloud(f.stamp_ns, cam.world_frame, cam.local.points,
                                                     cam.local.observations()), f.log_time_ns)
        world_from_camera = self._retrieval_pose(vec, cam, idx)
        self.retrieval_entries.append(PoseFileEntry(f.key_camera, f.stamp_ns, world_from_camera))
        outcome = (self.refiner.refine(f, cam, idx, self._candidates(f.camera, vec, len(idx)))
                   if self.refiner is not None else RefineOutcome(None))
        if outcome.world_from_camera is not None:
            world_from_camera = outcome.world_from_camera
            self.refined[f.camera] += 1
        if outcome.rejected:
            self.rejected[f.camera] += 1
        if outcome.refined or outcome.rejected:
            best = int(cam.stamps_ns[outcome.best_candidate]) if outcome.best_candidate >= 0 else 0
            rec = Refinement(outcome.refined, outcome.reason, outcome.inliers, outcome.correspondences,
                             outcome.reprojection_error_px, outcome.verified, best, outcome.distance_m)
            self.mo.write_raw(logloc_topic(f.out_namespace, REFINEMENT_LEAF), REFINEMENT,
                              encode_refinement(f.stamp_ns, f.frame_id, rec), f.log_time_ns)
        self.mo.write_pose(
            logloc_topic(f.out_namespace, "pose"), log_time_ns=f.log_time_ns, stamp_ns=f.stamp_ns,
            frame_id=cam.world_frame, world_from_camera=world_from_camera,
        )
        seq = match.score
        self.mo.write_localization(
            f.out_namespace, log_time_ns=f.log_time_ns, stamp_ns=f.stamp_ns, frame_id=f.frame_id,
            source_topic=f.topic, map_camera=cam.name, matched_stamps_ns=[int(cam.stamps_ns[j]) for j in idx],
            distances=d.astype(np.float32), matched_positions=cam.positions[idx], confidence=ratio_confidence(d),
            method=self.mp.method_id, refined=outcome.refined, inliers=outcome.inliers,
            correspondences=outcome.correspondences, reprojection_error=outcome.reprojection_error_px,
            sequence_length=c.sequence_config.length if seq is not None else 0,
            sequence_score=seq if seq is not None else 0.0,
        )
        self.entries.append(PoseFileEntry(f.key_camera, f.stamp_ns, world_from_camera))
        self.counts[f.key_camera] += 1

    def _candidates(self, camera: str, vec: NDArray[np.float32], retrieved: int) -> NDArray[np.int64] | None:
        """Global candidates beyond the retrieved ones for verification by local features."""
        assert self.refiner is not None
        k = self.refiner.config.verify_k
        if self.index_of is None or k <= retrieved:
            return None
        return self.index_of(camera).search(vec.reshape(1, -1).astype(np.float32), k)[1][0]

    def _retrieval_pose(self, vec: NDArray[np.float32], cam: Any, idx: NDArray[np.int64]) -> Pose:
        c = self.config
        if c.pose_from == POSE_TOP1:
            return cam.world_from_camera(int(idx[0]))
        nb = idx[: c.pose_k]
        return pose_from_neighbours(c.pose_from, vec, cam.descriptors[nb], cam.positions[nb], cam.quats_wxyz[nb])

