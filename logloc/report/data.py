"""What a report shows, gathered from pose files, query logs, localized logs and the map."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import polars as pl
from numpy.typing import NDArray

from logloc.errors import LoglocError, UsageError
from logloc.evaluation import QueryResult, evaluate, query_errors
from logloc.evaluation.ground_truth import Estimates, GroundTruth
from logloc.evaluation.metrics import ALL
from logloc.io import msg as _msg
from logloc.io.images import decode_image
from logloc.io.log import open_log
from logloc.io.mcap_logloc import Localization, read_localizations
from logloc.io.posefile import read_poses
from logloc.mapdb.mapdb import MapCamera, MapDB
from logloc.types import Pose

log = logging.getLogger(__name__)

ImageKey = tuple[str, int]
"""(camera name, header stamp in ns) of one image."""


@dataclass(frozen=True)
class Refinement:
    """The 6-DoF refinement's outcome for one query, as its localized log records it, and the
    pose retrieval alone gave it (None where that is not known)."""

    refined: bool
    inliers: int
    correspondences: int
    reprojection_error_px: float
    retrieval_world_from_camera: Pose | None


@dataclass(frozen=True)
class QueryRecord:
    """One query of one run: its errors and the map images involved.

    ``matched`` is the map image the localizer took the pose from (from the localized log,
    else the map image nearest the estimate); ``correct`` the map image nearest the ground
    truth. Errors are None when the query has no estimate.
    """

    gt: GroundTruth
    est_world_from_camera: Pose | None
    pos_err_m: float | None
    rot_err_deg: float | None
    matched: ImageKey | None
    correct: ImageKey | None
    first_hit_rank: int | None = None  # rank of the first retrieved map image within reach
    refinement: Refinement | None = None

    @property
    def place_hit(self) -> bool:
        """Recall@1's rule: the best match lies within the recall radius of the ground truth."""
        return self.first_hit_rank == 1

    @property
    def sort_error(self) -> float:
        return math.inf if self.pos_err_m is None else self.pos_err_m


@dataclass
class RunData:
    """One pose file scored against the ground truth."""

    label: str
    poses_path: Path
    localized: list[Path]
    table: pl.DataFrame
    records: list[QueryRecord]
    results: list[QueryResult] = field(repr=False, default_factory=list)
    log_table: pl.DataFrame | None = None  # per query log, when there are several
    # the longest sequence of the localized log's matches (0: single frame; None: no localized log)
    sequence_length: int | None = None
    # From the localized log's refinement fields, when it has them: the same queries scored
    # with their retrieval-only poses, and the outcome per condition (refinement_table).
    retrieval: RunData | None = None
    refinement_table: pl.DataFrame | None = None


def _map_camera_for(mp: MapDB, camera: str) -> MapCamera:
    cam = mp.cameras.get(camera)
    return cam if cam is not None else next(iter(mp.cameras.values()))


def nearest_map_image(mp: MapDB, camera: str, world_from_camera: Pose) -> ImageKey:
    """The map image (of the same camera when the map has it) whose centre is nearest.

    Among images within 1 m of the nearest one, the one looking the most alike wins, so
    a map that passes a place twice in opposite directions gives the right view.
    """
    cam = _map_camera_for(mp, camera)
    d = np.linalg.norm(cam.positions - world_from_camera.t_xyz, axis=1)
    near = np.flatnonzero(d <= d.min() + 1.0)
    r_query = world_from_camera.rotation
    r_map = cam.rotations()[near]
    # trace(R_map · R_queryᵀ): larger means a smaller angle between the two views.
    alike = np.einsum("nij,ij->n", r_map, r_query)
    best = int(near[int(np.argmax(alike))])
    return cam.name, int(cam.stamps_ns[best])


def score_run(
    label: str,
    poses_path: str | Path,
    truth: Sequence[GroundTruth],
    mp: MapDB,
    localized: Sequence[str | Path] = (),
) -> RunData:
    """Score one pose file: the per-condition table and one record per query.

    When the localized logs record refinement outcomes (localize with a map that holds
    local features), the run also carries the same queries scored with their retrieval-only
    poses (``retrieval``) and the outcome per condition (``refinement_table``).

    Raises:
        PoseFileError: the pose file is missing or malformed.
        LogReadError: a localized log cannot be read.
    """
    est = Estimates(read_poses(poses_path))
    locs = read_localizations(localized) if localized else {}
    estimates = [est.get(g) for g in truth]
    est.warn_unmatched(truth, poses_path)
    refinements = _refinements(truth, estimates, locs, mp, localized)
    run = _score(label, Path(poses_path), [Path(p) for p in localized], truth, estimates, locs, mp, refinements)
    if any(r is not None for r in refinements):
        retrieval = [None if r is None else r.retrieval_world_from_camera for r in refinements]
        run.retrieval = _score(f"{label}: retrieval only", Path(poses_path), run.localized, truth, retrieval, locs, mp,
                               [None] * len(truth))
        run.refinement_table = refinement_table(run, run.retrieval)
    return run


def _score(label: str, poses_path: Path, localized: list[Path], truth: Sequence[GroundTruth],
           estimates: Sequence[Pose | None], locs: dict[str, Localization], mp: MapDB,
           refinements: Sequence[Refinement | None]) -> RunData:
    results = [
        QueryResult(
            name=g.name, condition=g.condition, gt_world_from_camera=g.world_from_camera,
            est_world_from_camera=e,
            retrieved_positions=locs[g.name].matched_positions if g.name in locs else None,
            log=g.log,
        )
        for g, e in zip(truth, estimates, strict=True)
    ]
    table = evaluate(results)
    log_table = evaluate(results, by=("log",)) if len({g.log for g in truth}) > 1 else None
    errors = query_errors(results)
    records: list[QueryRecord] = []
    for g, r, row, ref in zip(truth, results, errors.iter_rows(named=True), refinements, strict=True):
        matched: ImageKey | None = None
        loc = locs.get(g.name)
        if loc is not None and loc.matched_stamps_ns:
            matched = (loc.map_camera, loc.matched_stamps_ns[0])
        elif r.est_world_from_camera is not None:
            # The localizer gives a query the pose of its best map image, so that image
            # sits exactly at the estimate.
            matched = nearest_map_image(mp, g.camera, r.est_world_from_camera)
        records.append(
            QueryRecord(
                gt=g, est_world_from_camera=r.est_world_from_camera,
                pos_err_m=row["pos_err_m"], rot_err_deg=row["rot_err_deg"],
                matched=matched, correct=nearest_map_image(mp, g.camera, g.world_from_camera),
                first_hit_rank=row["first_hit_rank"], refinement=ref,
            )
        )
    seq = max((loc.sequence_length for loc in locs.values()), default=0) if localized else None
    return RunData(label, poses_path, localized, table, records, results, log_table, seq)


@dataclass(frozen=True)
class SequenceEffect:
    """Where a sequence run's place matches differ from a single-frame run's on the same
    queries, by recall@1's rule (the best match within the recall radius).

    ``outcome`` per query of ``run.records`` (the same queries in the same order as
    ``base.records``): ``helped`` (right only with sequences), ``hurt`` (right only single
    frame), ``right`` (both) or ``wrong`` (neither).
    """

    base: RunData
    run: RunData
    outcome: list[str]

    def counts(self, condition: str | None = None) -> dict[str, int]:
        """Queries per outcome, of one condition or (None) all of them."""
        out = dict.fromkeys(OUTCOMES, 0)
        for r, o in zip(self.run.records, self.outcome, strict=True):
            if condition is None or r.gt.condition == condition:
                out[o] += 1
        return out


HELPED, HURT, RIGHT, WRONG = "helped", "hurt", "right", "wrong"
OUTCOMES = (HELPED, HURT, RIGHT, WRONG)


def sequence_effects(runs: Sequence[RunData]) -> list[SequenceEffect]:
    """Each sequence run against the first single-frame run, when the report has both
    (known from their localized logs' ``sequence_length``); none otherwise."""
    base = next((r for r in runs if r.sequence_length is not None and r.sequence_length <= 1), None)
    if base is None:
        return []
    out: list[SequenceEffect] = []
    for run in runs:
        if run.sequence_length is None or run.sequence_length <= 1:
            continue
        if [r.gt.name for r in run.records] != [r.gt.name for r in base.records]:
            log.warning("%s and %s score different queries; their sequence effect is not shown", base.label, run.label)
            continue
        outcome = []
        for b, s in zip(base.records, run.records, strict=True):
            outcome.append(RIGHT if b.place_hit and s.place_hit else HELPED if s.place_hit else
                           HURT if b.place_hit else WRONG)
        out.append(SequenceEffect(base, run, outcome))
    return out


def _map_pose(mp: MapDB, camera: str, stamp_ns: int) -> Pose | None:
    cam = mp.cameras.get(camera)
    if cam is None:
        return None
    i = int(np.searchsorted(cam.stamps_ns, stamp_ns))
    if i >= len(cam) or int(cam.stamps_ns[i]) != stamp_ns:
        hits = np.flatnonzero(cam.stamps_ns == stamp_ns)  # stamps of several traversals need not be sorted
        if hits.size == 0:
            return None
        i = int(hits[0])
    return cam.world_from_camera(i)


def _refinements(truth: Sequence[GroundTruth], estimates: Sequence[Pose | None], locs: dict[str, Localization],
                 mp: MapDB, localized: Sequence[str | Path]) -> list[Refinement | None]:
    """Each query's refinement outcome from its Localization message; None where the log has
    none (or was written before refinement existed).

    The retrieval-only pose of a query that was not refined is the pose it was given; that
    of a refined query is the pose of its best-matched map image, which is what localize's
    default ``--pose-from top1`` gives. Where the unrefined queries show another
    ``--pose-from`` (their pose is not their best map image's), this is said once.
    """
    out: list[Refinement | None] = []
    off_top1 = 0
    missing = 0
    for g, e in zip(truth, estimates, strict=True):
        loc = locs.get(g.name)
        if loc is None or loc.refined is None:
            out.append(None)
            continue
        top1 = _map_pose(mp, loc.map_camera, loc.matched_stamps_ns[0]) if loc.matched_stamps_ns else None
        if loc.refined:
            retrieval = top1
            missing += top1 is None
        else:
            retrieval = e
            if e is not None and top1 is not None and (
                    np.linalg.norm(e.t_xyz - top1.t_xyz) > 1e-3 or abs(abs(float(e.q_wxyz @ top1.q_wxyz)) - 1.0) > 1e-8):
                off_top1 += 1
        out.append(Refinement(bool(loc.refined), loc.inliers, loc.correspondences, loc.reprojection_error, retrieval))
    where = ", ".join(map(str, localized))
    if off_top1:
        log.warning("%s: %d unrefined queries do not have their best map image's pose (localize --pose-from "
                    "other than top1?); the retrieval-only poses of refined queries are their best map image's",
                    where, off_top1)
    if missing:
        log.warning("%s: the best map image of %d refined queries is not in the map %s; their retrieval-only "
                    "pose is unknown and counts as not localized", where, missing, mp.path)
    return out


def refinement_table(run: RunData, retrieval: RunData) -> pl.DataFrame:
    """Per condition (and ``all``): queries with a recorded outcome, how many were refined,
    the refined queries' median inliers, correspondences and reprojection error (px), and how
    many of them moved closer to / farther from the ground truth than their retrieval pose."""
    rows: dict[str, list[tuple[QueryRecord, QueryRecord]]] = {}
    for r, q in zip(run.records, retrieval.records, strict=True):
        if r.refinement is not None:
            rows.setdefault(r.gt.condition, []).append((r, q))
            rows.setdefault(ALL, []).append((r, q))

    def med(v: list[float]) -> float | None:
        f = [x for x in v if math.isfinite(x)]
        return float(np.median(f)) if f else None

    out = []
    for cond in [*sorted(c for c in rows if c != ALL), ALL]:
        pairs = rows.get(cond, [])
        ref = [(r, q) for r, q in pairs if r.refinement is not None and r.refinement.refined]
        closer = sum(1 for r, q in ref if r.pos_err_m is not None and (q.pos_err_m is None or r.pos_err_m < q.pos_err_m))
        farther = sum(1 for r, q in ref if q.pos_err_m is not None and (r.pos_err_m is None or r.pos_err_m > q.pos_err_m))
        out.append({
            "condition": cond, "queries": len(pairs), "refined": len(ref),
            "refined_share": len(ref) / len(pairs) if pairs else None,
            "median_inliers": med([float(r.refinement.inliers) for r, _ in ref if r.refinement]),
            "median_correspondences": med([float(r.refinement.correspondences) for r, _ in ref if r.refinement]),
            "median_reprojection_error_px": med([r.refinement.reprojection_error_px for r, _ in ref if r.refinement]),
            "closer": closer, "farther": farther,
        })
    schema = {"condition": pl.Utf8, "queries": pl.Int64, "refined": pl.Int64, "refined_share": pl.Float64,
              "median_inliers": pl.Float64, "median_correspondences": pl.Float64,
              "median_reprojection_error_px": pl.Float64, "closer": pl.Int64, "farther": pl.Int64}
    return pl.DataFrame(out, schema=schema)


def worst_failures(
    run: RunData, n: int, max_pos_m: float, max_rot_deg: float
) -> list[QueryRecord]:
    """Up to ``n`` queries outside (max_pos_m, max_rot_deg), largest error first.

    Queries without an estimate come first: they are the worst failures of all.
    """
    failed = [
        r for r in run.records
        if r.pos_err_m is None or r.rot_err_deg is None
        or r.pos_err_m > max_pos_m or r.rot_err_deg > max_rot_deg
    ]
    failed.sort(key=lambda r: (-r.sort_error, r.gt.name))
    return failed[:n]


def map_source_logs(mp: MapDB) -> list[Path]:
    """The logs the map was built from, as its ``sources`` metadata records them.

    A recorded path is tried as written (absolute, or relative to the working folder),
    then relative to the map's folder, then as a file name in the map's folder; sources
    not found are left out with a warning.
    """
    out: list[Path] = []
    for src in mp.meta.get("sources") or []:
        text = str(src.get("path") or "") if isinstance(src, dict) else str(src)
        if not text:
            continue
        recorded = Path(text)
        candidates = [recorded, mp.path.parent / recorded, mp.path.parent / recorded.name]
        found = next((c for c in candidates if c.exists()), None)
        if found is None:
            log.warning("%s: map source log %s not found; give --map-log to show map images", mp.path, recorded)
        else:
            out.append(found)
    return out


def read_images(
    logs: Sequence[str | Path], wanted: Iterable[ImageKey], *, max_side: int = 320
) -> dict[ImageKey, NDArray[np.uint8]]:
    """The images with the given (camera, header stamp) keys, downscaled to ``max_side``.

    Only the wanted messages are decoded as images. Keys not found are absent from the
    result; a log that cannot be read is skipped with a warning (the report shows the
    image as unavailable rather than failing).
    """

    todo = set(wanted)
    out: dict[ImageKey, NDArray[np.uint8]] = {}
    if not todo or not logs:
        return out
    cameras = {c for c, _ in todo}
    for path in logs:
        if not todo:
            break
        try:
            with open_log([path]) as lg:
                cams = [c for c in lg.cameras(probe_size=False) if c.name in cameras]
                chosen = {c.topic: c.name for c in lg.select_cameras([c.name for c in cams])} if cams else {}
                if not chosen:
                    continue
                for raw in lg.messages(list(chosen)):
                    msg = raw.decoded
                    key = (chosen[raw.topic], _msg.header_stamp_ns(msg) or raw.log_time_ns)
                    if key not in todo:
                        continue
                    image = decode_image(raw.canonical_type, msg)
                    h, w = image.shape[:2]
                    scale = max_side / max(h, w)
                    if scale < 1.0:
                        size = (max(1, round(w * scale)), max(1, round(h * scale)))
                        image = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
                    out[key] = np.ascontiguousarray(image)
                    todo.discard(key)
                    if not todo:
                        break
        except LoglocError as err:
            log.warning("cannot read images from %s: %s", path, err)
    if todo:
        log.warning("%d images not found in %s", len(todo), ", ".join(map(str, logs)))
    return out


def run_labels(poses: Sequence[str | Path], labels: Sequence[str] | None) -> list[str]:
    """A label per run: the given ones, else the pose file stems (made unique)."""
    if labels:
        if len(labels) != len(poses):
            raise UsageError(f"give one --label per pose file: {len(labels)} labels for {len(poses)} pose files")
        return list(labels)
    stems = [Path(p).stem for p in poses]
    if len(set(stems)) == len(stems):
        return stems
    named = [f"{Path(p).parent.name}/{Path(p).stem}" for p in poses]
    if len(set(named)) == len(named):
        return named
    return [f"{i + 1}: {s}" for i, s in enumerate(stems)]


def localized_per_run(n_runs: int, localized: Sequence[str | Path]) -> list[list[Path]]:
    """Assign --localized logs to runs: all to a single run, else one per run in order."""
    paths = [Path(p) for p in localized]
    if n_runs == 1:
        return [paths]
    if not paths:
        return [[] for _ in range(n_runs)]
    if len(paths) != n_runs:
        raise UsageError(
            f"with {n_runs} pose files give one --localized per pose file, in the same order "
            f"(got {len(paths)})"
        )
    return [[p] for p in paths]
