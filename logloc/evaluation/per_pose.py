"""The per-pose error file (``logloc evaluate --errors FILE``): one CSV row per query image."""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from logloc.evaluation.metrics import QueryResult, _pose_errors
from logloc.io.atomic import atomic_path

COLUMNS = ("name", "stamp_ns", "condition", "log", "localized", "trans_err_m", "rot_err_deg", "refined")
"""name: the pose-file name; stamp_ns: the image header stamp; localized: the pose file has a
line for it; trans_err_m / rot_err_deg: empty when not localized; refined: true / false from
the localized log's refinement outcome, empty when unknown (no ``--localized``)."""


def per_pose_rows(results: Sequence[QueryResult], stamps_ns: Sequence[int],
                  refined: Mapping[str, bool | None]) -> list[dict[str, Any]]:
    """One row per query, in the order given (the ground truth's: log, then time)."""
    est = [i for i, r in enumerate(results) if r.est_world_from_camera is not None]
    trans, rot = _pose_errors([results[i].est_world_from_camera for i in est],  # type: ignore[misc]
                              [results[i].gt_world_from_camera for i in est])
    errors = {i: (float(t), float(r)) for i, t, r in zip(est, trans, rot, strict=True)}
    rows = []
    for i, (r, stamp) in enumerate(zip(results, stamps_ns, strict=True)):
        t, a = errors.get(i, (None, None))
        rows.append({"name": r.name, "stamp_ns": int(stamp), "condition": r.condition, "log": r.log or "",
                     "localized": i in errors, "trans_err_m": t, "rot_err_deg": a,
                     "refined": refined.get(r.name)})
    return rows


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_errors(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write the rows as CSV with a header line, atomically (a temporary name, then renamed)."""
    with atomic_path(path) as tmp, tmp.open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow([_cell(row[c]) for c in COLUMNS])
    return Path(path)
