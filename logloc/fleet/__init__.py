"""Fleet runs: any stage (logloc.stages) as one job per log, or per time segment of a long
log, through an Executor (this process, or Ray actors), with part files and a manifest,
resume, and the stage's own merge.

Each job runs the stage on one log, or on one time segment of it (``segment_s``: logs
whose cameras span more than that many seconds of log time are cut into windows of that
length, one job each), into its own part files in the run folder; a part under its final
name is always whole. ``manifest.json`` (rewritten atomically after every job) records each
job's input (size, mtime, sha256, content fingerprint), the run's config hash and the part
files with their sha256. ``resume=True`` skips jobs whose record, input and parts still
match. The stage's merge writes the final outputs atomically. A job that fails (a corrupt
log) fails alone: the others finish, the merged output holds what succeeded, and the summary
names the failures (exit code ``EXIT_PARTIAL`` from the CLI).

A method that needs a fit (DenseVLAD) is fitted once, up front, on all the logs (the stage's
``prepare``); its state bytes go to every worker, which rebuilds it once. So with
``every_n=1`` and no ``min_distance_m`` a fleet map equals, message for message, the map a
single-process run writes from the same logs, segmented or not. Subsampling (``every_n``,
``min_distance_m``) and sequence matching (``sequence``) restart at each log and each segment
here, where a single-process run carries them across logs merged by time. Poses come from
the whole log for every segment; a worker keeps its last pose pass (its RunContext), so the
segments of a log it runs one after another read the log's poses once.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc.distributed import DEFAULT_EXECUTOR, Executor
from logloc.errors import EXIT_PARTIAL
from logloc.fleet.errors import FleetError
from logloc.fleet.plan import Job
from logloc.fleet.run import FleetSummary, JobReport, failure_lines, run_fleet
from logloc.io.kapture_rig import finish_kapture, log_prefixes
from logloc.stages import (
    BuildMapConfig,
    BuildMapStage,
    DescribeConfig,
    DescribeStage,
    Files,
    LocalizeConfig,
    LocalizeStage,
    SegmentConfig,
    SegmentStage,
    Stage,
    config_of,
)
from logloc.stages.common import ProgressFn, no_progress

log = logging.getLogger(__name__)


def _fleet(stage: Stage[Any], inputs: Sequence[str | Path], outputs: Files, executor: str | Executor,
           address: str | None, resume: bool, run_dir: str | Path | None, progress: ProgressFn,
           segment_s: float | None) -> FleetSummary:
    return run_fleet(stage, inputs, outputs, executor=executor, address=address, resume=resume, run_dir=run_dir,
                     segment_s=segment_s, progress=progress)


def describe(logs: Sequence[str | Path], out: str | Path, *, executor: str | Executor = DEFAULT_EXECUTOR,
             address: str | None = None, resume: bool = False, run_dir: str | Path | None = None,
             progress: ProgressFn = no_progress, segment_s: float | None = None, **options: Any) -> FleetSummary:
    """logloc.pipeline.describe as a fleet run (options: DescribeConfig)."""
    return _fleet(DescribeStage(config_of(DescribeConfig, **options)), logs, Files(Path(out)), executor, address,
                  resume, run_dir, progress, segment_s)


def build_map(logs: Sequence[str | Path], out: str | Path, *, executor: str | Executor = DEFAULT_EXECUTOR,
              address: str | None = None, resume: bool = False, run_dir: str | Path | None = None,
              progress: ProgressFn = no_progress, segment_s: float | None = None, **options: Any) -> FleetSummary:
    """logloc.pipeline.build_map as a fleet run (options: BuildMapConfig)."""
    return _fleet(BuildMapStage(config_of(BuildMapConfig, **options)), logs, Files(Path(out)), executor, address,
                  resume, run_dir, progress, segment_s)


def localize(queries: Sequence[str | Path], map_path: str | Path, out: str | Path, poses_path: str | Path, *,
             executor: str | Executor = DEFAULT_EXECUTOR, address: str | None = None, resume: bool = False,
             run_dir: str | Path | None = None, progress: ProgressFn = no_progress, segment_s: float | None = None,
             retrieval_poses_path: str | Path | None = None, rig_file: str | Path | None = None,
             **options: Any) -> FleetSummary:
    """logloc.pipeline.localize as a fleet run (options: LocalizeConfig). Sequence matching
    restarts at each segment. Each worker loads the map once, by path, for all its jobs; on
    a cluster it must lie on shared storage."""
    config = config_of(LocalizeConfig, map_path=map_path, retrieval_poses=retrieval_poses_path is not None, **options)
    if segment_s and config.use_sequence:
        log.warning("--segment with --sequence: sequence matching restarts at each segment, so "
                    "the first frames of every segment are matched with a shorter sequence")
    outputs = Files(Path(out), Path(poses_path), Path(retrieval_poses_path) if retrieval_poses_path else None)
    summary = _fleet(LocalizeStage(config), queries, outputs, executor, address, resume, run_dir, progress, segment_s)
    if config.pose_format == "kapture":  # nanosecond stamps and rigs.txt, as pipeline.localize
        finish_kapture(poses_path, out, queries, rig_file=rig_file, log_prefixes=log_prefixes(queries, config.name_by))
    return summary


def segment(logs: Sequence[str | Path], out: str | Path, *, executor: str | Executor = DEFAULT_EXECUTOR,
            address: str | None = None, resume: bool = False, run_dir: str | Path | None = None,
            progress: ProgressFn = no_progress, segment_s: float | None = None, **options: Any) -> FleetSummary:
    """logloc.pipeline.segment as a fleet run (options: SegmentConfig)."""
    return _fleet(SegmentStage(config_of(SegmentConfig, **options)), logs, Files(Path(out)), executor, address,
                  resume, run_dir, progress, segment_s)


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
    "run_fleet",
    "segment",
]
