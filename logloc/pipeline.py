"""The public API: describe(), build_map(), localize(), segment(), evaluate().

Each builds its stage's config (logloc.stages) and runs the stage once in this process:
one run over all the inputs, then the stage's merge. ``logloc.fleet`` runs the same stages
as jobs (one per log or time segment). Keyword arguments are the config fields.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc.io.kapture_rig import finish_kapture, log_prefixes
from logloc.stages import (
    BuildMapConfig,
    BuildMapStage,
    BuildMapSummary,
    DescribeConfig,
    DescribeStage,
    DescribeSummary,
    Files,
    LocalizeConfig,
    LocalizeStage,
    LocalizeSummary,
    SegmentConfig,
    SegmentStage,
    SegmentSummary,
    config_of,
    run_once,
)
from logloc.stages.common import (
    DEFAULT_BATCH,
    DEFAULT_FIT_IMAGES,
    ProgressFn,
    check_outputs,
    no_progress,
)
from logloc.stages.evaluate import evaluate
from logloc.stages.localize import LOCALIZED_METADATA


def describe(logs: Sequence[str | Path], out: str | Path, *, progress: ProgressFn = no_progress,
             **options: Any) -> DescribeSummary:
    """Write a descriptor channel per camera into a new MCAP file (options: DescribeConfig)."""
    stage = DescribeStage(config_of(DescribeConfig, **options))
    return run_once(stage, logs, Files(Path(out)), progress)


def build_map(logs: Sequence[str | Path], out: str | Path, *, progress: ProgressFn = no_progress,
              **options: Any) -> BuildMapSummary:
    """Make a map log from logs whose images have poses (options: BuildMapConfig).

    Raises:
        LogReadError: a log cannot be read or has no images.
        MapError: no image has a pose.
    """
    stage = BuildMapStage(config_of(BuildMapConfig, **options))
    return run_once(stage, logs, Files(Path(out)), progress)


def localize(queries: Sequence[str | Path], map_path: str | Path, out: str | Path, poses_path: str | Path, *,
             progress: ProgressFn = no_progress, retrieval_poses_path: str | Path | None = None,
             rig_file: str | Path | None = None, **options: Any) -> LocalizeSummary:
    """Give every query image the pose of its map match; write pose channels, localization
    channels and the pose file (options: LocalizeConfig; ``retrieval_poses_path`` also
    writes the retrieval-only poses). A kapture pose file gets nanosecond stamps and a
    rigs.txt (``rig_file``, else the query logs' /tf_static; logloc.io.kapture_rig).

    Raises:
        MapError: the map is unreadable, made with another method, or lacks a query camera.
        LogReadError: a query log is unreadable or has no images.
    """
    stage = LocalizeStage(config_of(LocalizeConfig, map_path=map_path, retrieval_poses=retrieval_poses_path is not None,
                                    **options))
    outputs = Files(Path(out), Path(poses_path), Path(retrieval_poses_path) if retrieval_poses_path else None)
    summary = run_once(stage, queries, outputs, progress)
    if stage.config.pose_format == "kapture":
        finish_kapture(poses_path, out, queries, rig_file=rig_file,
                       log_prefixes=log_prefixes(queries, stage.config.name_by))
    return summary


def segment(logs: Sequence[str | Path], out: str | Path, *, progress: ProgressFn = no_progress,
            **options: Any) -> SegmentSummary:
    """Semantic class-id (and colour) channels for every camera image (options: SegmentConfig)."""
    stage = SegmentStage(config_of(SegmentConfig, **options))
    return run_once(stage, logs, Files(Path(out)), progress)


__all__ = [
    "DEFAULT_BATCH",
    "DEFAULT_FIT_IMAGES",
    "LOCALIZED_METADATA",
    "BuildMapSummary",
    "DescribeSummary",
    "LocalizeSummary",
    "SegmentSummary",
    "build_map",
    "check_outputs",
    "config_of",
    "describe",
    "evaluate",
    "localize",
    "no_progress",
    "segment",
]
