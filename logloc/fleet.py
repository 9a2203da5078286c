"""Fleet runs: one job per log (or per time segment of a long log) through an Executor, part
files and a manifest, resume, merge.

Each job runs the pipeline function (build_map, describe, localize) on one log, or on one
time segment of it (``segment_s``: logs whose cameras span more than that many seconds of
log time are cut into windows of that length, one job each), into its own part file in the
run folder; the pipeline writes it under a temporary name and renames it
when complete, so a part under its final name is always whole. ``manifest.json`` (rewritten
atomically after every job) records each job's input (size, mtime, sha256), the run's
config hash and the part files with their sha256. ``resume=True`` skips jobs whose record,
input and parts still match. The parts are merged in log-time order into the final output,
itself written atomically. A job that fails (a corrupt log) fails alone: the others finish,
the merged output holds what succeeded, and the summary names the failures.

A method that needs a fit (DenseVLAD) is fitted once, up front, on all the logs exactly as
``pipeline.build_map`` fits it; its state bytes go to every worker, which rebuilds it once.
So with ``every_n=1`` and no ``min_distance_m`` a fleet map equals, message for message,
the map ``pipeline.build_map`` writes from the same logs, segmented or not. Subsampling
(``every_n``, ``min_distance_m``) and sequence matching (``sequence``) restart at each log
and each segment here, where the single-process functions carry them across logs merged by
time. A segment with no image to map or localize gives an empty part; a segmented log
whose every segment is empty fails as the whole log would. Poses come from the whole log
for every segment (interpolation and TF need samples beyond a segment's edges); a worker
keeps its last pose pass (logloc.io.log), so the segments of a log it runs one after
another read the log's poses once.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import heapq
import json
import logging
import math
import re
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from logloc import pipeline
from logloc.descriptors import (
    DEFAULT_METHOD,
    DescriptorMethod,
    create_method,
    load_method,
    save_state,
)
from logloc.distributed import DEFAULT_EXECUTOR, Executor, Outcome, resolve_executor
from logloc.errors import EXIT_PARTIAL, KIND_EMPTY, LoglocError, LogReadError, UsageError
from logloc.io.atomic import atomic_path
from logloc.io.log import NO_POSES, PoseSpec, content_fingerprint, log_files, open_log
from logloc.io.mcap_logloc import read_metadata
from logloc.io.mcap_out import McapOut
from logloc.io.posefile import pose_line_order, tum_paths
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, MapDB, load_map
from logloc.refine.camera import CameraModel
from logloc.refine.store import LOCAL_FEATURES_LEAF, MAP_POINTS_LEAF, StructureBuilder

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
PARTS = "parts"
# A log cut into more segments than this is a mistake (a --segment in ms, not s).
MAX_SEGMENTS = 10_000
# Beyond this many part files, merge in rounds so that open files stay bounded.
MAX_OPEN_PARTS = 64

BUILD_MAP = "build_map"
DESCRIBE = "describe"
LOCALIZE = "localize"

ProgressFn = Callable[[int, int | None], None]


class FleetError(LoglocError):
    """A fleet run could not produce any output: every job failed, or the run folder is busy."""


@dataclass(frozen=True)
class Job:
    """One log's work: what a worker needs, all plain data so it pickles cheaply."""

    key: str
    kind: str
    log: str
    part: str
    part_poses: str | None
    options: dict[str, Any]
    map_path: str | None = None
    # A time segment of the log: images of log time in [start_ns, end_ns); None: unbounded.
    start_ns: int | None = None
    end_ns: int | None = None
    segment: int = 0
    segments: int = 1

    def where(self) -> str:
        """The log, and the segment when the log is cut into several."""
        return self.log if self.segments == 1 else f"{self.log} (segment {self.segment + 1}/{self.segments})"


@dataclass
class JobReport:
    """How one log's job ended: ``done`` (ran now), ``skipped`` (resumed) or ``failed``."""

    log: Path
    status: str
    error: str | None = None
    internal: bool = False  # failed on a bug rather than on bad input
    traceback: str | None = None
    segment: int = 0  # which time segment of the log, when it was cut into several
    segments: int = 1
    whole_log: bool = False  # the failure is the log's as a whole (empty in every segment)
    error_path: Path | None = None  # the file the error named (LoglocError.path), when it named one
    error_kind: str | None = None  # LoglocError.kind


@dataclass
class FleetSummary:
    """The outcome of a fleet run: per-log reports, outputs, and the pipeline-like result."""

    command: str
    run_dir: Path
    jobs: list[JobReport]
    outputs: list[Path] = field(default_factory=list)
    result: Any = None

    @property
    def failed(self) -> list[JobReport]:
        return [j for j in self.jobs if j.status == "failed"]

    @property
    def partial(self) -> bool:
        return bool(self.failed)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = defaultdict(int)
        for j in self.jobs:
            out[j.status] += 1
        return dict(out)


# -- worker side ------------------------------------------------------------------------


@dataclass
class _Context:
    """What a worker sets up once: the descriptor method rebuilt from its state bytes, and
    the maps its localize jobs read (each loaded on first use, then kept for later jobs)."""

    method: DescriptorMethod | None
    maps: dict[str, MapDB] = field(default_factory=dict)

    def map(self, path: str) -> MapDB:
        if path not in self.maps:
            self.maps[path] = load_map(path)
        return self.maps[path]


def _setup(state: bytes | None) -> _Context:
    return _Context(load_method(state) if state is not None else None)


def _run_job(ctx: _Context, job: Job) -> dict[str, Any]:
    """Run one job; returns the input's sha256, the parts written with theirs, and counts."""
    # the log's hash, recorded once per log: by its only job, or by its first segment's
    input_sha = _sha256(Path(job.log)) if job.segment == 0 else None
    window: dict[str, Any] = {"start_ns": job.start_ns, "end_ns": job.end_ns}
    # One segment of several may hold no image to map or localize; the log as a whole is
    # judged when the run ends (_fail_empty_logs).
    empty_ok: dict[str, Any] = {"allow_empty": job.segments > 1}
    info: dict[str, Any]
    if job.kind == BUILD_MAP:
        assert ctx.method is not None
        s = pipeline.build_map([job.log], job.part, method=ctx.method, **job.options, **window, **empty_ok,
                               triangulate=False)
        written = [Path(job.part)]
        info = {"frames": dict(s.frames), "without_pose": s.without_pose, "count": sum(s.frames.values())}
    elif job.kind == DESCRIBE:
        assert ctx.method is not None
        d = pipeline.describe([job.log], job.part, method=ctx.method, **job.options, **window)
        written = [Path(job.part)]
        info = {"frames": d.frames, "count": d.frames}
    elif job.kind == LOCALIZE:
        assert job.map_path is not None and job.part_poses is not None
        loc = pipeline.localize([job.log], job.map_path, job.part, job.part_poses, **job.options,
                                **window, **empty_ok, map_db=ctx.map(job.map_path))
        written = [Path(job.part), *loc.poses]
        info = {"queries": dict(loc.queries), "refined": dict(loc.refined), "poses": [str(p) for p in loc.poses],
                "count": sum(loc.queries.values())}
    else:
        raise UsageError(f"unknown fleet job kind '{job.kind}'")
    return {
        "input_sha256": input_sha,
        "outputs": {str(p): _sha256(p) for p in written},
        "info": info,
    }


# -- files, hashes, manifest ------------------------------------------------------------


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    for p in log_files(path):
        with p.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()


def _stat(path: Path) -> dict[str, Any]:
    """Size and mtime of a file (or of every file of a rosbag2 folder): cheap change detection."""
    try:
        files = log_files(path)
        return {
            "size": sum(p.stat().st_size for p in files),
            "mtime_ns": max((p.stat().st_mtime_ns for p in files), default=0),
            "files": len(files),
        }
    except OSError as err:
        raise LogReadError(f"{path}: cannot stat: {err.strerror or err}") from err


def _hash_json(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _read_manifest(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        log.warning("%s: unreadable manifest (%s); starting over", path, err)
        return {}
    if not isinstance(data, dict) or data.get("version") != MANIFEST_VERSION:
        log.warning("%s: manifest of another version; starting over", path)
        return {}
    return data


def _write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True), encoding="utf-8")


@contextlib.contextmanager
def _locked(run_dir: Path) -> Iterator[None]:
    """Hold the run folder's lock; the kernel drops it when the process dies, even by SIGKILL."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / ".lock").open("w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FleetError(f"{run_dir}: another fleet run is using this run folder") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _remove_stale_temps(folder: Path, name_prefix: str = "") -> None:
    """Delete temporary files a killed run left (atomic_path's '.<name>.*.part')."""
    if not folder.is_dir():
        return
    for p in folder.glob(f".{name_prefix}*.part"):
        with contextlib.suppress(OSError):
            p.unlink()
            log.info("removed %s, left by an interrupted run", p)


def _part_stem(path: Path, key: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.name)[:60]
    return f"{stem}-{key}"


def _job_key(path: Path) -> str:
    return hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]


Window = tuple[int | None, int | None]


def _windows(path: Path, segment_ns: int | None, cameras: Sequence[str] | None) -> list[Window]:
    """The time segments of a log's jobs: [(None, None)] unless its cameras span more than
    ``segment_ns`` of log time. The first segment starts and the last ends unbounded, so
    every image falls in exactly one. A log that cannot be opened gets one job, which then
    fails with the reader's message."""
    whole: list[Window] = [(None, None)]
    if not segment_ns:
        return whole
    try:
        with open_log([path]) as lg:
            topics = {c.topic for c in lg.select_cameras(cameras)}
            spans = [(t.start_ns, t.end_ns) for t in lg.topics() if t.topic in topics]
    except LoglocError:
        return whole
    starts = [a for a, _ in spans if a is not None]
    ends = [b for _, b in spans if b is not None]
    if not starts or not ends:
        return whole  # no time range in the log's index (a recovered log): one job
    t0, t1 = min(starts), max(ends)
    n = (t1 - t0) // segment_ns + 1
    if n <= 1:
        return whole
    if n > MAX_SEGMENTS:
        raise UsageError(f"{path}: --segment {segment_ns / 1e9:g} s would cut its {(t1 - t0) / 1e9:.0f} s "
                         f"into {n} jobs (at most {MAX_SEGMENTS}); choose longer segments")
    cuts = [t0 + k * segment_ns for k in range(1, n)]
    return list(zip([None, *cuts], [*cuts, None], strict=True))


# -- the run ----------------------------------------------------------------------------


@dataclass
class _Plan:
    kind: str
    logs: list[Path]
    run_dir: Path
    config: dict[str, Any]
    options: dict[str, Any]
    finals: list[Path]
    map_path: str | None = None
    segment_ns: int | None = None


def _default_run_dir(out: Path) -> Path:
    return out.with_name(out.name + ".run")


def _run(
    plan: _Plan,
    state: bytes | None,
    executor: Executor,
    resume: bool,
    progress: ProgressFn,
) -> tuple[list[tuple[Job, dict[str, Any]]], list[JobReport]]:
    """Run (or skip) every job; returns the finished jobs in input order and all reports."""
    run_dir = plan.run_dir
    parts = run_dir / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(parts)
    for final in plan.finals:
        _remove_stale_temps(final.parent, final.name + ".")
    manifest_path = run_dir / MANIFEST
    old = _read_manifest(manifest_path) if resume else {}
    config_hash = _hash_json(plan.config)
    manifest: dict[str, Any] = {
        "version": MANIFEST_VERSION, "command": plan.kind, "config": plan.config,
        "config_hash": config_hash, "jobs": {}, "outputs": None,
    }
    old_jobs: dict[str, Any] = old.get("jobs", {}) if old.get("config_hash") == config_hash else {}
    if resume and old.get("config_hash") not in (None, config_hash):
        log.warning("%s: earlier run had another configuration; redoing every job", run_dir)

    jobs: list[Job] = []
    stats: list[dict[str, Any]] = []
    for p in plan.logs:
        stat = _stat(p) if p.exists() else {}
        windows = _windows(p, plan.segment_ns, plan.options.get("cameras"))
        for k, (start, end) in enumerate(windows):
            key = _job_key(p) + (f"-{k:05d}" if len(windows) > 1 else "")
            stem = _part_stem(p, key)
            part_poses = str(parts / f"{stem}.poses.txt") if plan.kind == LOCALIZE else None
            jobs.append(Job(key, plan.kind, str(p), str(parts / f"{stem}.mcap"), part_poses,
                            plan.options, plan.map_path, start, end, k, len(windows)))
            stats.append(stat)
    if len(jobs) > len(plan.logs):
        log.info("%d logs in %d jobs (segments of %.0f s)", len(plan.logs), len(jobs),
                 (plan.segment_ns or 0) / 1e9)

    done: dict[int, dict[str, Any]] = {}
    fingerprints: dict[str, str] = {}
    reports: dict[int, JobReport] = {}
    todo: list[int] = []
    for i, job in enumerate(jobs):
        rec = old_jobs.get(job.key)
        if rec is not None and _still_valid(rec, job, stats[i], fingerprints):
            done[i] = rec["result"]
            reports[i] = JobReport(Path(job.log), "skipped", segment=job.segment, segments=job.segments)
            manifest["jobs"][job.key] = rec
        else:
            todo.append(i)
    if reports:
        log.info("resume: %d of %d jobs already done", len(reports), len(jobs))
    _write_manifest(manifest_path, manifest)
    progress(len(done), len(jobs))

    todo_jobs = [jobs[i] for i in todo]
    outcome: Outcome
    for outcome in executor.run(_setup, state, _run_job, todo_jobs):
        i = todo[outcome.index]
        job = jobs[i]
        if outcome.ok:
            done[i] = outcome.result
            reports[i] = JobReport(Path(job.log), "done", segment=job.segment, segments=job.segments)
            manifest["jobs"][job.key] = {
                "log": job.log, "segment": [job.start_ns, job.end_ns],
                "input": {**stats[i], "sha256": outcome.result["input_sha256"],
                          "fingerprint": _fingerprint(Path(job.log), fingerprints)},
                "config_hash": config_hash, "outputs": outcome.result["outputs"],
                "result": outcome.result, "status": "done",
            }
        else:
            reports[i] = JobReport(Path(job.log), "failed", outcome.error,
                                   internal=not outcome.bad_input, traceback=outcome.traceback,
                                   segment=job.segment, segments=job.segments,
                                   error_path=Path(outcome.error_path) if outcome.error_path else None,
                                   error_kind=outcome.error_kind)
            manifest["jobs"][job.key] = {"log": job.log, "segment": [job.start_ns, job.end_ns],
                                         "status": "failed", "error": outcome.error,
                                         "config_hash": config_hash}
            log.warning("%s: job failed: %s", job.where(), outcome.error)
        _write_manifest(manifest_path, manifest)
        progress(len(done), len(jobs))
    _fail_empty_logs(plan.kind, jobs, done, reports)
    finished = [(jobs[i], done[i]) for i in sorted(done)]
    return finished, [reports[i] for i in range(len(jobs))]


def _fail_empty_logs(kind: str, jobs: Sequence[Job], done: dict[int, dict[str, Any]],
                     reports: dict[int, JobReport]) -> None:
    """A log cut into segments, all of which ran and none of which held an image to map or
    localize, fails as the log would have failed whole (build_map: MapError, localize:
    LogReadError): its empty parts are left out of the merge."""
    if kind == DESCRIBE:
        return
    by_log: dict[str, list[int]] = defaultdict(list)
    for i, job in enumerate(jobs):
        if job.segments > 1:
            by_log[job.log].append(i)
    for path, idx in by_log.items():
        if not all(i in done for i in idx) or any(done[i]["info"].get("count", 1) for i in idx):
            continue
        what = "no image has a pose, so there is nothing to map" if kind == BUILD_MAP else \
            "query log has no images to localize"
        error = f"{path}: {what} (in any of its {len(idx)} segments)"
        log.warning("%s", error)
        for i in idx:
            del done[i]
            reports[i] = JobReport(Path(path), "failed", error, segment=jobs[i].segment,
                                   segments=jobs[i].segments, whole_log=True, error_path=Path(path),
                                   error_kind=KIND_EMPTY)


def _fingerprint(path: Path, cache: dict[str, str]) -> str:
    """logloc.io.log.content_fingerprint, once per log of a run (its segments share it)."""
    key = str(path)
    if key not in cache:
        cache[key] = content_fingerprint(path)
    return cache[key]


def _still_valid(rec: dict[str, Any], job: Job, stat: dict[str, Any], fingerprints: dict[str, str]) -> bool:
    """A recorded job counts as done when its input is unchanged and its parts are intact."""
    if rec.get("status") != "done" or not stat:
        return False
    recorded = rec.get("input", {})
    if any(recorded.get(k) != v for k, v in stat.items()):
        return False
    # Size and mtime can survive a rewrite: the content must match too (CRCs where the log
    # has them, else its bytes).
    if recorded.get("fingerprint") != _fingerprint(Path(job.log), fingerprints):
        return False
    outputs: dict[str, str] = rec.get("outputs", {})
    if str(job.part) not in outputs:
        return False
    for path, sha in outputs.items():
        p = Path(path)
        if not p.is_file() or _sha256(p) != sha:
            return False
    return True


def _finish(plan: _Plan, summary: FleetSummary) -> None:
    manifest_path = plan.run_dir / MANIFEST
    manifest = _read_manifest(manifest_path)
    manifest["outputs"] = {str(p): _sha256(p) for p in summary.outputs}
    manifest["partial"] = summary.partial
    _write_manifest(manifest_path, manifest)


def failure_lines(reports: Sequence[JobReport]) -> list[str]:
    """One line per distinct failure, naming the log (and segment) it came from."""
    out: list[str] = []
    for r in reports:
        if r.status != "failed":
            continue
        msg = r.error or "failed"
        # an error that names the job's log says so itself; any other gets the log in front
        line = msg if r.error_path is not None and _same_file(r.error_path, r.log) else f"{r.log}: {msg}"
        if r.segments > 1 and not r.whole_log:
            line = f"{line} [segment {r.segment + 1}/{r.segments}]"
        if line not in out:
            out.append(line)
    return out


def _same_file(a: Path, b: Path) -> bool:
    return a == b or a.resolve() == b.resolve()


def _all_failed(kind: str, reports: Sequence[JobReport]) -> FleetError:
    return FleetError(f"{kind}: every log failed, nothing written: {'; '.join(failure_lines(reports))}")


# -- merging parts ----------------------------------------------------------------------


_Msg = tuple[int, str, str, bytes]  # log_time_ns, topic, datatype, data


def _part_messages(path: Path) -> Iterator[_Msg]:
    """Messages of a part file in file order (the order the pipeline wrote them)."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            datatype = schema.name if schema is not None else ""
            yield message.log_time, channel.topic, datatype, bytes(message.data)


def _part_metadata(path: Path, name: str) -> dict[str, str]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == name:
                return dict(m.metadata)
    raise FleetError(f"{path}: part file has no '{name}' metadata record")


def _write_raw(mo: McapOut, msg: _Msg) -> None:
    # McapOut registers schemas and channels the first time a topic is written, exactly as
    # the pipeline's typed writers do, so ids and order match a single-process output.
    log_time_ns, topic, datatype, data = msg
    mo.write_raw(topic, datatype, data, log_time_ns)


def _merged_messages(parts: Sequence[Path], scratch: Path) -> Iterator[_Msg]:
    """All parts' messages merged by log time; ties keep part order (as heapq.merge of logs)."""
    if len(parts) <= MAX_OPEN_PARTS:
        yield from heapq.merge(*(_part_messages(p) for p in parts), key=lambda m: m[0])
        return
    # Merge groups of consecutive parts into intermediate files first: groups keep the
    # parts' order, so ties still resolve as one merge would.
    scratch.mkdir(parents=True, exist_ok=True)
    groups = [parts[i:i + MAX_OPEN_PARTS] for i in range(0, len(parts), MAX_OPEN_PARTS)]
    merged: list[Path] = []
    try:
        for n, group in enumerate(groups):
            target = scratch / f"merge-{len(parts)}-{n}.mcap"
            with McapOut(target) as mo:
                for msg in _merged_messages(group, scratch):
                    _write_raw(mo, msg)
            merged.append(target)
        yield from _merged_messages(merged, scratch)
    finally:
        for p in merged:
            with contextlib.suppress(OSError):
                p.unlink()


def _merge_map(
    finished: Sequence[tuple[Job, dict[str, Any]]], out: Path, state: bytes, scratch: Path
) -> pipeline.BuildMapSummary:
    parts = [Path(j.part) for j, _ in finished]
    metas = [_part_metadata(p, MAP_METADATA) for p in parts]
    cameras: dict[str, dict[str, Any]] = {}
    sources: list[Any] = []
    frames: dict[str, int] = defaultdict(int)
    without_pose = 0
    for meta in metas:
        for c in json.loads(meta.get("cameras", "[]")):
            prev = cameras.get(c["namespace"])
            if prev is None:
                cameras[c["namespace"]] = dict(c)
            else:
                prev["frames"] += c.get("frames", 0)
                prev["without_pose"] += c.get("without_pose", 0)
        part_sources = json.loads(meta.get("sources", "[]"))
        for src in part_sources:
            if src not in sources:  # the segments of one log name it once
                sources.append(src)
        without_pose += int(meta.get("without_pose", "0"))
    traversals = _merged_traversals(parts, metas, sources)
    for c in cameras.values():
        if c.get("frames"):
            frames[c["name"]] += int(c["frames"])
    # Keys the pipeline writes that do not add up across logs are the same in every part.
    merged_meta = dict(metas[0])
    merged_meta.update({
        "cameras": json.dumps([cameras[ns] for ns in sorted(cameras)]),
        "sources": json.dumps(sources),
        "traversals": json.dumps(traversals),
        "frames": str(sum(frames.values())),
        "without_pose": str(without_pose),
    })
    # Triangulation needs the whole map: the parts' raw local features are collected here and
    # given their structure once, as a single-process build_map does.
    models = {ns: CameraModel.from_dict(c["intrinsics"]) for ns, c in cameras.items() if c.get("intrinsics")}
    structure = StructureBuilder(models) if merged_meta.get("local_features", "none") != "none" else None
    with McapOut(out) as mo:
        for msg in _merged_messages(parts, scratch):
            ns = _structure_namespace(msg[1]) if structure is not None else None
            if structure is not None and ns is not None and msg[1].endswith(f"/{LOCAL_FEATURES_LEAF}"):
                structure.add_features_message(ns, msg[0], msg[3])
                continue
            if structure is not None and ns is not None:
                structure.add_pose_message(ns, msg[3])
            _write_raw(mo, msg)
        if structure is not None:
            structure.write(mo.write_raw)
        mo.add_metadata(MAP_METADATA, merged_meta)
        mo.add_attachment(METHOD_ATTACHMENT, state)
    method_id = merged_meta.get("method_id", "")
    return pipeline.BuildMapSummary(out, method_id, dict(frames), without_pose)


def _structure_namespace(topic: str) -> str | None:
    """The camera namespace of a map part's local-feature or map-pose topic, else None."""
    for leaf in (LOCAL_FEATURES_LEAF, "map_pose"):
        suffix = f"/logloc/{leaf}"
        if topic.endswith(suffix):
            return topic[: -len(suffix)] or "/"
    return None


def _merged_traversals(parts: Sequence[Path], metas: Sequence[dict[str, str]],
                       sources: list[Any]) -> dict[str, list[list[int]]]:
    """Each map image's traversal in the merged map: a part's ids index its own sources,
    re-numbered as indices into the merged sources."""
    import numpy as np

    from logloc.io._cdr import parse_global_descriptor
    from logloc.mapdb.mapdb import traversal_runs, traversals_from_runs

    per_ns: dict[str, tuple[list[int], list[int]]] = defaultdict(lambda: ([], []))
    for part, meta in zip(parts, metas, strict=True):
        renumber = [sources.index(src) for src in json.loads(meta.get("sources", "[]"))]
        runs = json.loads(meta.get("traversals", "{}"))
        stamps: dict[str, list[int]] = defaultdict(list)
        for _t, topic, _dt, data in _part_messages(part):
            if topic.endswith("/logloc/descriptor"):
                stamps[topic[: -len("/logloc/descriptor")]].append(parse_global_descriptor(data).stamp_ns)
        for ns, st in stamps.items():
            arr = np.array(st, np.int64)
            ids = traversals_from_runs(runs.get(ns), arr)
            local = ids if ids is not None else np.zeros(arr.shape[0], np.int64)
            mapped = [renumber[i] if 0 <= i < len(renumber) else len(sources) + int(i) for i in local]
            per_ns[ns][0].extend(st)
            per_ns[ns][1].extend(mapped)
    return {ns: traversal_runs(np.array(a, np.int64), np.array(b, np.int64)) for ns, (a, b) in sorted(per_ns.items())}


def _merge_descriptors(
    finished: Sequence[tuple[Job, dict[str, Any]]], out: Path, state: bytes, method_id: str,
    scratch: Path,
) -> pipeline.DescribeSummary:
    parts = [Path(j.part) for j, _ in finished]
    with McapOut(out) as mo:
        for msg in _merged_messages(parts, scratch):
            _write_raw(mo, msg)
        mo.add_attachment(METHOD_ATTACHMENT, state)
    n = sum(int(r["info"]["frames"]) for _, r in finished)
    return pipeline.DescribeSummary(out, method_id, n)


def _lines(path: Path) -> Iterator[str]:
    with path.open(encoding="utf-8") as f:
        for line in f:
            if line.strip():
                yield line.rstrip("\n")


def _write_merged_lines(target: Path, streams: list[Iterator[str]], fmt: str) -> None:
    """Merge sorted pose-line streams of several jobs; two lines of one name (two query logs
    with the same camera name and microsecond, in different jobs) are refused, as the
    single-process localize refuses them, and nothing is left behind."""
    with atomic_path(target) as tmp, tmp.open("w", encoding="utf-8") as f:
        last: tuple[str, int] | None = None
        for line in heapq.merge(*streams, key=lambda s: pose_line_order(fmt, s)):
            key = pose_line_order(fmt, line)
            if key == last:
                raise UsageError(
                    f"{target}: two query images of different logs have the name of "
                    f"{line.split(maxsplit=1)[0]} (same camera name and microsecond): "
                    "pose-file names would collide; give --name-by log")
            last = key
            f.write(line + "\n")


def _merge_localized(
    finished: Sequence[tuple[Job, dict[str, Any]]], out: Path, poses_path: Path, fmt: str,
    scratch: Path,
) -> pipeline.LocalizeSummary:
    parts = [Path(j.part) for j, _ in finished]
    queries: dict[str, int] = defaultdict(int)
    refined: dict[str, int] = defaultdict(int)
    for _, r in finished:
        for cam, n in r["info"]["queries"].items():
            queries[cam] += int(n)
        for cam, n in r["info"].get("refined", {}).items():
            refined[cam] += int(n)
    # Pose lines are copied verbatim from the parts, so numbers are exactly the pipeline's.
    written: list[Path] = []
    if fmt == "vl":
        _write_merged_lines(poses_path, [_lines(Path(j.part_poses or "")) for j, _ in finished], fmt)
        written.append(poses_path)
    else:
        targets = tum_paths(poses_path, queries)
        for camera, target in targets.items():
            streams = []
            for job, r in finished:
                cams = r["info"]["queries"]
                if camera in cams:
                    streams.append(_lines(tum_paths(job.part_poses or "", cams)[camera]))
            _write_merged_lines(target, streams, fmt)
            written.append(target)
    with McapOut(out) as mo:
        paths_seen: set[str] = set()
        for msg in _merged_messages(parts, scratch):
            # every part carries the map trajectory once; the merged log, like localize's, once
            if msg[1].endswith(("/logloc/map_path", f"/logloc/{MAP_POINTS_LEAF}")):
                if msg[1] in paths_seen:
                    continue
                paths_seen.add(msg[1])
            _write_raw(mo, msg)
        for part in parts:  # localize --name-by log marks its output; the merged log keeps the mark
            marked = read_metadata(part, pipeline.LOCALIZED_METADATA)
            if marked:
                mo.add_metadata(pipeline.LOCALIZED_METADATA, marked)
                break
    return pipeline.LocalizeSummary(out, written, dict(queries), refined=dict(refined))


# -- public API -------------------------------------------------------------------------


def _fit_once(
    m: DescriptorMethod, logs: Sequence[Path], cameras: Sequence[str] | None, fit_images: int,
    spec: PoseSpec,
) -> None:
    """Fit ``m`` on the logs merged, as pipeline.build_map does, leaving out logs that fail."""
    good: list[Path] = []
    for p in logs:
        try:
            with open_log([p]) as lg:
                lg.select_cameras(cameras)
            good.append(p)
        except LoglocError as err:
            log.warning("%s: left out of the descriptor fit: %s", p, err)
    while good:
        try:
            with open_log(good) as lg:
                pipeline.fit_method(m, lg, cameras, fit_images, spec)
            return
        except LoglocError as err:
            bad = [p for p in good if err.path is not None and _same_file(err.path, p)]
            if len(bad) != 1 or len(good) == 1:
                raise
            log.warning("%s: left out of the descriptor fit: %s", bad[0], err)
            good.remove(bad[0])
    raise FleetError(f"no readable log to fit descriptor method '{m.name}' on")


def _fitted_state(
    method: str | DescriptorMethod, method_options: dict[str, Any] | None, logs: Sequence[Path],
    run_dir: Path, resume: bool, cameras: Sequence[str] | None, fit_images: int, spec: PoseSpec,
) -> tuple[DescriptorMethod, bytes]:
    """The method, fitted once on all logs when it needs a fit; state cached in the run folder."""
    m = method if isinstance(method, DescriptorMethod) else create_method(method, **(method_options or {}))
    if not m.needs_fit or m.fitted:
        return m, save_state(m)
    key = _hash_json({
        "method": m.name, "options": m.options(), "cameras": list(cameras or []),
        "fit_images": fit_images, "pose": [spec.topic, spec.world_frame, spec.enabled],
        "logs": [[str(p.resolve()), _stat(p)] for p in logs if p.exists()],
    })
    cache = run_dir / f"method-{key}.npz"
    if resume and cache.is_file():
        with contextlib.suppress(LoglocError):
            fitted = load_method(cache.read_bytes())
            log.info("resume: descriptor state from %s", cache)
            return fitted, cache.read_bytes()
    _fit_once(m, logs, cameras, fit_images, spec)
    state = save_state(m)
    with atomic_path(cache) as tmp:
        tmp.write_bytes(state)
    return m, state


def _segment_ns(segment_s: float | None) -> int | None:
    if segment_s is None:
        return None
    if not (segment_s > 0 and math.isfinite(segment_s)):
        raise UsageError(f"--segment must be a positive number of seconds, got {segment_s}")
    return int(round(segment_s * 1e9))


def _segment_config(seg_ns: int | None) -> dict[str, int]:
    # only when set, so that runs without segments keep the config hash they always had
    return {"segment_ns": seg_ns} if seg_ns else {}


def _check_logs(logs: Sequence[str | Path]) -> list[Path]:
    if not logs:
        raise UsageError("no log files given")
    paths = [Path(p) for p in logs]
    seen: dict[str, Path] = {}
    for p in paths:
        key = str(p.resolve())
        if key in seen:
            raise UsageError(f"{p}: log given twice")
        seen[key] = p
    return paths


def _execute(
    plan: _Plan, state: bytes | None, executor: str | Executor, address: str | None,
    resume: bool, progress: ProgressFn,
    merge: Callable[[Sequence[tuple[Job, dict[str, Any]]]], Any],
) -> FleetSummary:
    with _locked(plan.run_dir):
        ex, owned = resolve_executor(executor, address)
        try:
            finished, reports = _run(plan, state, ex, resume, progress)
        finally:
            if owned:
                ex.close()
        summary = FleetSummary(plan.kind, plan.run_dir, reports)
        if not finished:
            raise _all_failed(plan.kind, reports)
        summary.result = merge(finished)
        summary.outputs = list(plan.finals)
        if plan.kind == LOCALIZE:
            summary.outputs = [plan.finals[0], *summary.result.poses]
        _finish(plan, summary)
    return summary


def build_map(
    logs: Sequence[str | Path],
    out: str | Path,
    *,
    method: str | DescriptorMethod = DEFAULT_METHOD,
    method_options: dict[str, Any] | None = None,
    executor: str | Executor = DEFAULT_EXECUTOR,
    address: str | None = None,
    resume: bool = False,
    run_dir: str | Path | None = None,
    progress: ProgressFn = pipeline.no_progress,
    segment_s: float | None = None,
    **options: Any,
) -> FleetSummary:
    """pipeline.build_map, one job per log (per ``segment_s`` seconds of log time when
    given); ``options`` are build_map's keyword arguments.

    Raises:
        FleetError: every log failed (each named), or the run folder is in use.
        UsageError, DescriptorError: bad arguments.
    """
    paths = _check_logs(logs)
    seg_ns = _segment_ns(segment_s)
    out = Path(out)
    pipeline.check_outputs(paths, out)
    if options.get("pose_topic") and options.get("world_frame"):
        raise UsageError("give --pose-topic or --world-frame, not both")
    rd = Path(run_dir) if run_dir is not None else _default_run_dir(out)
    spec = PoseSpec(topic=options.get("pose_topic"), world_frame=options.get("world_frame"))
    rd.mkdir(parents=True, exist_ok=True)
    m, state = _fitted_state(
        method, method_options, paths, rd, resume, options.get("cameras"),
        int(options.get("fit_images", pipeline.DEFAULT_FIT_IMAGES)), spec,
    )
    job_options = {k: v for k, v in options.items() if k != "fit_images"}
    plan = _Plan(BUILD_MAP, paths, rd, {"kind": BUILD_MAP, "method_id": m.method_id, "options": job_options,
                                        **_segment_config(seg_ns)}, job_options, [out], segment_ns=seg_ns)
    return _execute(plan, state, executor, address, resume, progress,
                    lambda fin: _merge_map(fin, out, state, rd / "scratch"))


def describe(
    logs: Sequence[str | Path],
    out: str | Path,
    *,
    method: str | DescriptorMethod = DEFAULT_METHOD,
    method_options: dict[str, Any] | None = None,
    map_path: str | Path | None = None,
    executor: str | Executor = DEFAULT_EXECUTOR,
    address: str | None = None,
    resume: bool = False,
    run_dir: str | Path | None = None,
    progress: ProgressFn = pipeline.no_progress,
    segment_s: float | None = None,
    **options: Any,
) -> FleetSummary:
    """pipeline.describe, one job per log (per ``segment_s`` seconds of log time when
    given); ``options`` are describe's keyword arguments.

    The method comes from ``map_path`` when given (checked as describe checks it), else it
    is fitted once on all logs when it needs a fit.
    """
    paths = _check_logs(logs)
    seg_ns = _segment_ns(segment_s)
    out = Path(out)
    pipeline.check_outputs([*paths, *([map_path] if map_path else [])], out)
    rd = Path(run_dir) if run_dir is not None else _default_run_dir(out)
    rd.mkdir(parents=True, exist_ok=True)
    if map_path is not None:
        mp = load_map(map_path)
        if not isinstance(method, DescriptorMethod) and method not in (DEFAULT_METHOD, mp.method.name):
            from logloc.errors import MapError

            raise MapError(f"{map_path}: map was built with '{mp.method.name}', not '{method}'")
        m, state = mp.method, save_state(mp.method)
    else:
        m, state = _fitted_state(
            method, method_options, paths, rd, resume, options.get("cameras"),
            int(options.get("fit_images", pipeline.DEFAULT_FIT_IMAGES)), NO_POSES,
        )
    job_options = {k: v for k, v in options.items() if k != "fit_images"}
    plan = _Plan(DESCRIBE, paths, rd, {"kind": DESCRIBE, "method_id": m.method_id, "options": job_options,
                                       **_segment_config(seg_ns)}, job_options, [out], segment_ns=seg_ns)
    return _execute(plan, state, executor, address, resume, progress,
                    lambda fin: _merge_descriptors(fin, out, state, m.method_id, rd / "scratch"))


def localize(
    queries: Sequence[str | Path],
    map_path: str | Path,
    out: str | Path,
    poses_path: str | Path,
    *,
    executor: str | Executor = DEFAULT_EXECUTOR,
    address: str | None = None,
    resume: bool = False,
    run_dir: str | Path | None = None,
    progress: ProgressFn = pipeline.no_progress,
    segment_s: float | None = None,
    **options: Any,
) -> FleetSummary:
    """pipeline.localize, one job per query log (per ``segment_s`` seconds of log time when
    given); ``options`` are localize's keyword arguments. Sequence matching (``sequence``)
    restarts at each segment.

    Each worker loads the map once, by path, for all its jobs; on a cluster it must lie on shared storage.
    """
    paths = _check_logs(queries)
    seg_ns = _segment_ns(segment_s)
    if seg_ns and (int(options.get("sequence", 1)) > 1 or options.get("two_sided")):
        log.warning("--segment with --sequence: sequence matching restarts at each segment, so "
                    "the first frames of every segment are matched with a shorter sequence")
    out, poses_path = Path(out), Path(poses_path)
    if options.get("retrieval_poses_path") is not None:
        raise UsageError("--retrieval-poses is for single-process runs; in a fleet run localize again with --refine none")
    options.pop("retrieval_poses_path", None)
    pipeline.check_outputs([*paths, map_path], out, poses_path)
    fmt = str(options.get("pose_format", "vl"))
    if fmt == "kapture":
        raise UsageError("--pose-format kapture is for single-process runs (fleet runs write vl or tum); "
                         "run without --executor/--resume/--segment, or convert a vl file")
    if fmt not in ("vl", "tum"):
        raise UsageError(f"unknown pose format '{fmt}'; choose one of: vl, tum")
    mp = load_map(map_path)  # a bad map fails here, once, not in every job
    rd = Path(run_dir) if run_dir is not None else _default_run_dir(out)
    rd.mkdir(parents=True, exist_ok=True)
    config = {"kind": LOCALIZE, "map_sha256": _sha256(Path(map_path)), "method_id": mp.method_id,
              "options": options, **_segment_config(seg_ns)}
    plan = _Plan(LOCALIZE, paths, rd, config, dict(options), [out, poses_path],
                 str(Path(map_path).resolve()), segment_ns=seg_ns)
    return _execute(plan, None, executor, address, resume, progress,
                    lambda fin: _merge_localized(fin, out, poses_path, fmt, rd / "scratch"))


__all__ = [
    "EXIT_PARTIAL",
    "FleetError",
    "FleetSummary",
    "Job",
    "JobReport",
    "build_map",
    "describe",
    "failure_lines",
    "localize",
]
