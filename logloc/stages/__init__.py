"""logloc's stages: each one module that owns its work (see ``base`` for the shape).

- ``describe``  — global descriptors per camera image (DescribeStage)
- ``build_map`` — a map from logs whose images have poses (BuildMapStage)
- ``localize``  — query logs against a map: pose channels and pose file (LocalizeStage)
- ``segment``   — semantic class-id channels (SegmentStage)
- ``evaluate``  — a pose file against ground truth (a function; not run in parts)

``run_once`` drives a stage in this process; ``logloc.fleet`` drives any of them as jobs
on an Executor. Both end in the stage's own ``merge``.
"""

from __future__ import annotations

from logloc.stages.base import WHOLE, Files, RunContext, Stage, Window, config_of, run_once
from logloc.stages.build_map import BuildMapConfig, BuildMapStage, BuildMapSummary
from logloc.stages.describe import DescribeConfig, DescribeStage, DescribeSummary
from logloc.stages.evaluate import EvaluateConfig
from logloc.stages.localize import (
    LOCALIZED_METADATA,
    LocalizeConfig,
    LocalizeStage,
    LocalizeSummary,
)
from logloc.stages.segment import SegmentConfig, SegmentStage, SegmentSummary

STAGES: dict[str, type[Stage]] = {
    s.name: s for s in (DescribeStage, BuildMapStage, LocalizeStage, SegmentStage)
}

__all__ = [
    "LOCALIZED_METADATA",
    "STAGES",
    "WHOLE",
    "BuildMapConfig",
    "BuildMapStage",
    "BuildMapSummary",
    "DescribeConfig",
    "DescribeStage",
    "DescribeSummary",
    "EvaluateConfig",
    "Files",
    "LocalizeConfig",
    "LocalizeStage",
    "LocalizeSummary",
    "RunContext",
    "SegmentConfig",
    "SegmentStage",
    "SegmentSummary",
    "Stage",
    "Window",
    "config_of",
    "run_once",
]
