"""Running a fleet plan: jobs through an Executor, the manifest after every job, resume,
a log whose every segment was empty, and the stage's merge at the end."""

from __future__ import annotations

import contextlib
import logging
import signal
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from logloc.distributed import Executor, Outcome, resolve_executor
from logloc.errors import KIND_EMPTY
from logloc.fleet.errors import FleetError
from logloc.fleet.manifest import (
    MANIFEST,
    MANIFEST_VERSION,
    PARTS,
    Fingerprints,
    locked,
    read_manifest,
    remove_stale_temps,
    sha256,
    still_valid,
    write_manifest,
)
from logloc.fleet.plan import Job, plan_jobs, segment_ns
from logloc.io.log import file_stats
from logloc.stages.base import Files, RunContext, Stage, config_record
from logloc.stages.common import ProgressFn, no_progress
from logloc.stages.method import hash_json

log = logging.getLogger(__name__)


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
    """The outcome of a fleet run: per-job reports, outputs, and the stage's own summary
    (``result``: what the single-process run returns, damaged-image counts included)."""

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


# -- worker side: importable module-level functions, so Ray ships them by reference -----


def setup_worker(payload: Any) -> RunContext:
    return RunContext(payload)


def run_job(ctx: RunContext, job: Job) -> dict[str, Any]:
    """Run one job; returns the input's sha256, the parts written with theirs, and counts."""
    # the log's hash, recorded once per log: by its only job, or by its first segment's
    input_sha = sha256(Path(job.log)) if job.segment == 0 else None
    info = job.stage.run(ctx, [Path(job.log)], job.window, job.part)
    written = [job.part.mcap, *(Path(p) for p in [*info.get("poses", []), *info.get("retrieval_poses", [])])]
    return {"input_sha256": input_sha, "outputs": {str(p): sha256(p) for p in written}, "info": info}


# -- the run ----------------------------------------------------------------------------


def default_run_dir(out: Path) -> Path:
    return out.with_name(out.name + ".run")


def _run_folder(rd: Path) -> Path:
    """``rd``, made if missing.

    Raises:
        FleetError: it exists and is not a folder, or it cannot be made.
    """
    if rd.exists() and not rd.is_dir():
        raise FleetError(f"{rd}: the run folder is not a folder (give --run-dir a folder, "
                         "new or from an earlier run)", path=rd)
    try:
        rd.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FleetError(f"{rd}: cannot make the run folder: {err.strerror or err}", path=rd) from err
    return rd


def run_fleet(stage: Stage[Any], inputs: Sequence[str | Path], outputs: Files, *,
              executor: str | Executor = "local", address: str | None = None, resume: bool = False,
              run_dir: str | Path | None = None, segment_s: float | None = None,
              progress: ProgressFn = no_progress) -> FleetSummary:
    """Run ``stage`` as one job per input log (per ``segment_s`` seconds of log time of a
    longer log), then merge the parts into ``outputs`` with the stage's own merge.

    Raises:
        FleetError: every log failed (each named), or the run folder is in use.
        UsageError and the stage's own errors: bad arguments, found before any job runs.
    """
    paths = [Path(p) for p in inputs]
    seg_ns = segment_ns(segment_s)
    stage.check(paths, outputs)
    rd = _run_folder(Path(run_dir) if run_dir is not None else default_run_dir(outputs.mcap))
    payload = stage.prepare(paths, cache=rd, resume=resume)
    config = {"stage": stage.name, "fields": config_record(stage.config), **stage.fleet_config(payload),
              **({"segment_ns": seg_ns} if seg_ns else {})}
    with locked(rd):
        parts = rd / PARTS
        parts.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(parts)
        for final in outputs.all():
            remove_stale_temps(final.parent, final.name + ".")
        jobs = plan_jobs(stage.for_workers(), paths, parts, seg_ns)
        if len(jobs) > len(paths):
            log.info("%d logs in %d jobs (segments of %.0f s)", len(paths), len(jobs), (seg_ns or 0) / 1e9)
        sigterm = _sigterm_handler()
        ex, owned = resolve_executor(executor, address)
        # ray.init puts its own SIGTERM handler (sys.exit) in place of the caller's; the CLI's
        # ends the run like Ctrl-C: actors killed, the manifest as after the last finished job
        _restore_sigterm(sigterm)
        try:
            finished, reports = _run_jobs(stage, jobs, rd, config, payload, ex, resume, progress)
        finally:
            if owned:
                ex.close()
        summary = FleetSummary(stage.name, rd, reports)
        if not finished:
            raise FleetError(f"{stage.name}: every log failed, nothing written: "
                             f"{'; '.join(failure_lines(reports))}")
        summary.result = stage.merge(payload, [(j.part, r["info"]) for j, r in finished], outputs,
                                     scratch=rd / "scratch")
        summary.outputs = [outputs.mcap, *getattr(summary.result, "poses", [])]
        if outputs.retrieval_poses is not None:
            summary.outputs.append(outputs.retrieval_poses)
        manifest = read_manifest(rd / MANIFEST)
        manifest["outputs"] = {str(p): sha256(p) for p in summary.outputs if p.exists()}
        manifest["partial"] = summary.partial
        write_manifest(rd / MANIFEST, manifest)
    return summary


def _report_progress(progress: ProgressFn, done: dict[int, dict[str, Any]], finished: int, n_jobs: int) -> None:
    """Images done across the jobs finished (their ``count``), of a total estimated from the
    images per job so far (exact once every job is done), so the bar has a rate and an ETA;
    a logloc.progress.Progress also shows the jobs."""
    images = sum(int(r.get("info", {}).get("count", 0)) for r in done.values())
    total = images if finished >= n_jobs else (round(images * n_jobs / finished) if finished and images else None)
    progress(images, total)
    if hasattr(progress, "jobs"):
        progress.jobs(finished, n_jobs)


def _sigterm_handler() -> Any:
    try:
        return signal.getsignal(signal.SIGTERM)
    except ValueError:
        return None


def _restore_sigterm(handler: Any) -> None:
    if handler is None or signal.getsignal(signal.SIGTERM) is handler:
        return
    with contextlib.suppress(ValueError):  # not the main thread: signals are not ours to set
        signal.signal(signal.SIGTERM, handler)


def _run_jobs(stage: Stage[Any], jobs: list[Job], run_dir: Path, config: dict[str, Any], payload: Any,
              executor: Executor, resume: bool,
              progress: ProgressFn) -> tuple[list[tuple[Job, dict[str, Any]]], list[JobReport]]:
    """Run (or skip) every job; returns the finished jobs in input order and all reports."""
    manifest_path = run_dir / MANIFEST
    old = read_manifest(manifest_path) if resume else {}
    config_hash = hash_json(config)
    manifest: dict[str, Any] = {"version": MANIFEST_VERSION, "command": stage.name, "config": config,
                                "config_hash": config_hash, "jobs": {}, "outputs": None}
    old_jobs: dict[str, Any] = old.get("jobs", {}) if old.get("config_hash") == config_hash else {}
    if resume and old.get("config_hash") not in (None, config_hash):
        log.warning("%s: earlier run had another configuration; redoing every job", run_dir)
    stats = {j.log: (file_stats(Path(j.log)) if Path(j.log).exists() else {}) for j in jobs}
    fingerprint = Fingerprints()
    done: dict[int, dict[str, Any]] = {}
    reports: dict[int, JobReport] = {}
    todo: list[int] = []
    for i, job in enumerate(jobs):
        rec = old_jobs.get(job.key)
        if rec is not None and still_valid(rec, Path(job.log), [str(job.part.mcap)], stats[job.log], fingerprint):
            done[i] = rec["result"]
            reports[i] = JobReport(Path(job.log), "skipped", segment=job.segment, segments=job.segments)
            manifest["jobs"][job.key] = rec
        else:
            todo.append(i)
    if reports:
        log.info("resume: %d of %d jobs already done", len(reports), len(jobs))
    write_manifest(manifest_path, manifest)
    _report_progress(progress, done, len(reports), len(jobs))
    outcome: Outcome
    for outcome in executor.run(setup_worker, payload, run_job, [jobs[i] for i in todo]):
        i = todo[outcome.index]
        job = jobs[i]
        where = {"log": job.log, "segment": [job.window.start_ns, job.window.end_ns], "config_hash": config_hash}
        if outcome.ok:
            done[i] = outcome.result
            reports[i] = JobReport(Path(job.log), "done", segment=job.segment, segments=job.segments)
            manifest["jobs"][job.key] = {
                **where, "input": {**stats[job.log], "sha256": outcome.result["input_sha256"],
                                   "fingerprint": fingerprint(Path(job.log))},
                "outputs": outcome.result["outputs"], "result": outcome.result, "status": "done",
            }
        else:
            reports[i] = JobReport(Path(job.log), "failed", outcome.error, internal=not outcome.bad_input,
                                   traceback=outcome.traceback, segment=job.segment, segments=job.segments,
                                   error_path=Path(outcome.error_path) if outcome.error_path else None,
                                   error_kind=outcome.error_kind)
            manifest["jobs"][job.key] = {**where, "status": "failed", "error": outcome.error}
            log.warning("%s: job failed: %s", job.where(), outcome.error)
        write_manifest(manifest_path, manifest)
        _report_progress(progress, done, len(reports), len(jobs))
    _fail_empty_logs(stage, jobs, done, reports)
    return [(jobs[i], done[i]) for i in sorted(done)], [reports[i] for i in range(len(jobs))]


def _fail_empty_logs(stage: Stage[Any], jobs: Sequence[Job], done: dict[int, dict[str, Any]],
                     reports: dict[int, JobReport]) -> None:
    """A log cut into segments, all of which ran and none of which held an image to work
    on, fails as the log would have failed whole (the stage's ``empty_log_error``): its
    empty parts are left out of the merge."""
    if stage.empty_log_error is None:
        return
    by_log: dict[str, list[int]] = defaultdict(list)
    for i, job in enumerate(jobs):
        if job.segments > 1:
            by_log[job.log].append(i)
    for path, idx in by_log.items():
        if not all(i in done for i in idx) or any(done[i]["info"].get("count", 1) for i in idx):
            continue
        error = f"{path}: {stage.empty_log_error} (in any of its {len(idx)} segments)"
        log.warning("%s", error)
        for i in idx:
            del done[i]
            reports[i] = JobReport(Path(path), "failed", error, segment=jobs[i].segment, segments=jobs[i].segments,
                                   whole_log=True, error_path=Path(path), error_kind=KIND_EMPTY)


def failure_lines(reports: Sequence[JobReport]) -> list[str]:
    """One line per distinct failure, naming the log (and segment) it came from."""
    out: list[str] = []
    for r in reports:
        if r.status != "failed":
            continue
        msg = r.error or "failed"
        # an error that names the job's log says so itself; any other gets the log in front
        named = r.error_path is not None and (r.error_path == r.log or r.error_path.resolve() == r.log.resolve())
        line = msg if named else f"{r.log}: {msg}"
        if r.segments > 1 and not r.whole_log:
            line = f"{line} [segment {r.segment + 1}/{r.segments}]"
        if line not in out:
            out.append(line)
    return out
