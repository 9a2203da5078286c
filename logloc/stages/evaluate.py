"""Scoring a pose file against the ground truth of the query logs (``logloc evaluate``).

Not a fleet stage: it reads one pose file and the query logs' poses, and writes nothing."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc.errors import UsageError
from logloc.evaluation.ground_truth import Estimates, detect_name_by, read_ground_truth
from logloc.io.mcap_logloc import read_localizations
from logloc.io.posefile import NAME_BY, read_poses

log = logging.getLogger(__name__)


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
    records = read_localizations(localized) if localized else {}
    retrieved = {k: v.matched_positions for k, v in records.items()}
    kw: dict[str, Any] = {"gt_topic": gt_topic, "gt_world_frame": gt_world_frame, "regions": "region" in by}
    gt_frames: set[str] = set()
    truth = read_ground_truth(gt_logs, name_by=name_by or "camera", frames_seen=gt_frames, **kw)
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
    _warn_other_frame(gt_frames, localized, gt_logs)
    return score(results, by=tuple(by))


def _warn_other_frame(gt_frames: set[str], localized: Sequence[str | Path], gt_logs: Sequence[str | Path]) -> None:
    """Warn when the ground truth's poses name another frame than the localized poses (the
    map's world frame): the scores then compare positions in two frames."""
    from logloc.io import msg as _msg
    from logloc.io.mcap_logloc import read_logloc_messages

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
