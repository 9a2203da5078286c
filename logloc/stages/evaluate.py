"""Scoring a pose file against the ground truth of the query logs (``logloc evaluate``).

Not a fleet stage: it reads one pose file and the query logs' poses, and writes nothing."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from logloc.errors import KIND_EMPTY, KIND_MISMATCH, LoglocError, UsageError
from logloc.evaluation import QueryResult
from logloc.evaluation import evaluate as score
from logloc.evaluation.ape import ape_table
from logloc.evaluation.ground_truth import Estimates, detect_name_by, read_ground_truth
from logloc.evaluation.per_pose import per_pose_rows
from logloc.io import msg as _msg
from logloc.io.kinds import check_log, check_pose_file
from logloc.io.mcap_logloc import read_localizations, read_logloc_messages
from logloc.io.posefile import NAME_BY, read_poses
from logloc.options import option

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluateConfig:
    """What a pose file is scored against (``logloc evaluate``'s options): the query logs'
    ground truth, where in them it is, and how the pose file names the images."""

    gt_logs: tuple[str, ...] = option(flag="--gt", help="query log with ground-truth poses (repeatable)",
                                      action="append", dest="gt")
    gt_topic: str | None = option(None, "--gt-topic", "pose topic with the ground truth")
    gt_world_frame: str | None = option(None, "--gt-world-frame", "ground truth from /tf in this frame")
    localized: tuple[str, ...] = option((), "--localized", "localized MCAP (adds recall@N)", action="append")
    by_region: bool = option(False, "--by-region", "also group by region (synthetic logs)")
    name_by: str | None = option(None, "--name-by", "how the pose file names images (localize --name-by); "
                                 "default: detected", choices=("auto", *NAME_BY), built="name_by")

    def score(self, poses_path: str | Path) -> Evaluation:
        """``score_poses`` of ``poses_path`` with these options."""
        return score_poses(poses_path, self.gt_logs, gt_topic=self.gt_topic, gt_world_frame=self.gt_world_frame,
                           localized=self.localized, name_by=self.name_by, regions=self.by_region)

    def groups(self) -> tuple[str, ...]:
        """The columns the tables group by: condition, and region with ``by_region``."""
        return ("condition", "region") if self.by_region else ("condition",)


@dataclass(frozen=True)
class Evaluation:
    """A pose file scored against the query logs: every query (its ground truth and the
    estimate, if any), its stamp, and the localized log's refinement outcome per name."""

    poses_path: Path
    results: list[QueryResult]
    stamps_ns: list[int]
    refined: dict[str, bool | None]
    estimates: int  # lines in the pose file

    @property
    def matched(self) -> int:
        return sum(r.est_world_from_camera is not None for r in self.results)

    def table(self, by: Sequence[str] = ("condition",)) -> pl.DataFrame:
        """Threshold shares and recall@N (logloc.evaluation.evaluate)."""
        return score(self.results, by=tuple(by))

    def ape(self, by: Sequence[str] = ("condition",)) -> pl.DataFrame:
        """evo-style APE statistics (logloc.evaluation.ape)."""
        return ape_table(self.results, by)

    def per_pose(self) -> list[dict[str, Any]]:
        """The rows of ``--errors FILE`` (logloc.evaluation.per_pose)."""
        return per_pose_rows(self.results, self.stamps_ns, self.refined)

    def require_matches(self) -> None:
        """Raise when no line of the pose file names an image of the query logs: the figures
        would all be 0 for a reason that is not the localization's.

        Raises:
            EvaluationError: the pose file is empty or shares no image with the query logs.
        """
        if self.matched:
            return
        p = self.poses_path
        if not self.estimates:
            raise EvaluationError(f"{p}: holds no poses", path=p, kind=KIND_EMPTY)
        gt = sorted(self.stamps_ns)
        raise EvaluationError(
            f"{p}: none of its {self.estimates} poses names an image of the query logs "
            f"(their images span {gt[0] / 1e9:.3f}..{gt[-1] / 1e9:.3f} s); was it made from these logs?",
            path=p, kind=KIND_MISMATCH)


class EvaluationError(LoglocError):
    """A pose file that cannot be scored against the query logs given."""


def score_poses(
    poses_path: str | Path,
    gt_logs: Sequence[str | Path],
    *,
    gt_topic: str | None = None,
    gt_world_frame: str | None = None,
    localized: Sequence[str | Path] = (),
    name_by: str | None = None,
    regions: bool = False,
) -> Evaluation:
    """Match a pose file's lines with the ground truth of the query logs (see ``evaluate``);
    ``regions`` also names each query's region of the synthetic world."""
    if name_by is not None and name_by not in NAME_BY:
        raise UsageError(f"unknown --name-by '{name_by}'; choose one of: {', '.join(NAME_BY)}")
    check_pose_file(poses_path)
    for g in gt_logs:
        check_log(g, "a query log with ground-truth poses (--gt)")
    entries = read_poses(poses_path)
    est = Estimates(entries)
    records = read_localizations(localized) if localized else {}
    kw: dict[str, Any] = {"gt_topic": gt_topic, "gt_world_frame": gt_world_frame, "regions": regions}
    gt_frames: set[str] = set()
    truth = read_ground_truth(gt_logs, name_by=name_by or "camera", frames_seen=gt_frames, **kw)
    if name_by is None and detect_name_by(entries, truth) == "log":  # localize --name-by log
        truth = read_ground_truth(gt_logs, name_by="log", **kw)
    results = [
        QueryResult(
            name=g.name, condition=g.condition, gt_world_from_camera=g.world_from_camera,
            est_world_from_camera=est.get(g),
            retrieved_positions=records[g.name].matched_positions if g.name in records else None,
            region=g.region, log=g.log,
        )
        for g in truth
    ]
    if any(r.est_world_from_camera is not None for r in results):  # else Evaluation.require_matches says it
        est.warn_unmatched(truth, poses_path)
    _warn_other_frame(gt_frames, localized, gt_logs)
    return Evaluation(Path(poses_path), results, [g.stamp_ns for g in truth],
                      {k: v.refined for k, v in records.items()}, len(est))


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
    ``score_poses`` gives the APE statistics and per-pose errors as well.
    """
    return score_poses(poses_path, gt_logs, gt_topic=gt_topic, gt_world_frame=gt_world_frame,
                       localized=localized, name_by=name_by, regions="region" in by).table(by)


def _warn_other_frame(gt_frames: set[str], localized: Sequence[str | Path], gt_logs: Sequence[str | Path]) -> None:
    """Warn when the ground truth's poses name another frame than the localized poses (the
    map's world frame): the scores then compare positions in two frames."""
    est_frames: set[str] = set()
    for p in localized:
        for _ns, _t, msg in read_logloc_messages(p, "pose"):
            if fid := (_msg.frame_id(msg) or "").lstrip("/"):
                est_frames.add(fid)
            break
    if gt_frames and est_frames and not gt_frames & est_frames:
        log.warning("%s: ground-truth poses are in frame %s, the localized poses in the map's frame %s: "
                    "the scores compare positions in two frames", ", ".join(map(str, gt_logs)),
                    ", ".join(sorted(gt_frames)), ", ".join(sorted(est_frames)))
