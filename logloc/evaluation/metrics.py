"""Localization metrics: pose errors, threshold shares and recall@N per group of queries."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.geometry import quat_to_matrix, rotation_angle_deg
from logloc.types import Pose

log = logging.getLogger(__name__)

Thresholds = tuple[tuple[float, float], ...]
"""(max position error in metres, max rotation error in degrees) pairs, loosest last."""

DEFAULT_THRESHOLDS: Thresholds = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
DEFAULT_RECALL_AT: tuple[int, ...] = (1, 5, 10)
DEFAULT_RECALL_RADIUS_M = 25.0
ALL = "all"
GROUP_FIELDS = ("condition", "region", "log")


@dataclass(frozen=True, eq=False)
class QueryResult:
    """One query image: its ground truth, the estimate (None when not localized), retrieval.

    ``retrieved_positions`` holds the camera centres (world frame) of the top-k map images
    retrieved for this query, best first; None when the localizer did not report them.
    """

    name: str
    condition: str
    gt_world_from_camera: Pose
    est_world_from_camera: Pose | None
    retrieved_positions: NDArray[np.float64] | None
    region: str | None = None
    log: str | None = None  # the query log (robot) it came from, by id

    def __post_init__(self) -> None:
        if self.retrieved_positions is None:
            return
        arr = np.asarray(self.retrieved_positions, dtype=np.float64)
        if arr.size == 0:
            arr = arr.reshape(0, 3)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise UsageError(
                f"query {self.name!r}: retrieved_positions must have shape (k, 3), got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise UsageError(f"query {self.name!r}: retrieved_positions are not all finite")
        arr.setflags(write=False)
        object.__setattr__(self, "retrieved_positions", arr)


def pose_error(est_world_from_camera: Pose, gt_world_from_camera: Pose) -> tuple[float, float]:
    """Position error between camera centres (m) and angle of R_est·R_gtᵀ (degrees)."""
    pos_err_m = float(np.linalg.norm(est_world_from_camera.t_xyz - gt_world_from_camera.t_xyz))
    rot_err_deg = rotation_angle_deg(est_world_from_camera.rotation, gt_world_from_camera.rotation)
    return pos_err_m, rot_err_deg


def threshold_column(max_pos_m: float, max_rot_deg: float) -> str:
    """Column name for a threshold pair: (0.25, 2.0) -> '0.25m_2deg'."""
    return f"{max_pos_m:g}m_{max_rot_deg:g}deg"


def recall_column(n: int) -> str:
    return f"recall@{n}"


@dataclass(frozen=True)
class _Scored:
    """Per-query numbers every metric is computed from (inf errors when not localized)."""

    groups: tuple[str | None, ...]
    localized: bool
    pos_err_m: float
    rot_err_deg: float
    # Rank (0-based) of the first retrieved map image within the radius; None if no
    # retrieval was reported, -1 if reported but none is within the radius.
    first_hit_rank: int | None


def _first_hit_rank(result: QueryResult, radius_m: float) -> int | None:
    if result.retrieved_positions is None:
        return None
    d = np.linalg.norm(result.retrieved_positions - result.gt_world_from_camera.t_xyz, axis=1)
    hits = np.flatnonzero(d <= radius_m)
    return int(hits[0]) if hits.size else -1


def _pose_errors(
    est_world_from_camera: Sequence[Pose], gt_world_from_camera: Sequence[Pose]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``pose_error`` over many pairs at once (per-pose matrices cost ~100 µs a query)."""
    if not est_world_from_camera:
        return np.zeros(0), np.zeros(0)
    c_est = np.stack([p.t_xyz for p in est_world_from_camera])
    c_gt = np.stack([p.t_xyz for p in gt_world_from_camera])
    r_est = quat_to_matrix(np.stack([p.q_wxyz for p in est_world_from_camera]))
    r_gt = quat_to_matrix(np.stack([p.q_wxyz for p in gt_world_from_camera]))
    # trace(R_est · R_gtᵀ) = sum of the elementwise product, as in rotation_angle_deg.
    cos = (np.einsum("nij,nij->n", r_est, r_gt) - 1.0) / 2.0
    rot_err_deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.linalg.norm(c_est - c_gt, axis=1), rot_err_deg


def _score(results: Sequence[QueryResult], by: Sequence[str], radius_m: float) -> list[_Scored]:
    pairs = [
        (i, r.est_world_from_camera, r.gt_world_from_camera)
        for i, r in enumerate(results)
        if r.est_world_from_camera is not None
    ]
    localized = [i for i, _, _ in pairs]
    pos_err_m = np.full(len(results), math.inf)
    rot_err_deg = np.full(len(results), math.inf)
    pos_err_m[localized], rot_err_deg[localized] = _pose_errors(
        [est for _, est, _ in pairs], [gt for _, _, gt in pairs]
    )
    return [
        _Scored(
            groups=tuple(getattr(r, f) for f in by),
            localized=r.est_world_from_camera is not None,
            pos_err_m=float(pos_err_m[i]),
            rot_err_deg=float(rot_err_deg[i]),
            first_hit_rank=_first_hit_rank(r, radius_m),
        )
        for i, r in enumerate(results)
    ]


def _check_args(
    results: Sequence[QueryResult],
    thresholds: Thresholds,
    recall_at: Sequence[int],
    recall_radius_m: float,
    by: Sequence[str],
) -> None:
    if not thresholds:
        raise UsageError("evaluation needs at least one (metres, degrees) threshold")
    for pair in thresholds:
        if len(pair) != 2 or not all(math.isfinite(v) and v >= 0 for v in pair):
            raise UsageError(f"threshold {pair!r} is not a (metres, degrees) pair >= 0")
    if any(int(n) != n or n < 1 for n in recall_at):
        raise UsageError(f"recall_at must be positive integers, got {tuple(recall_at)}")
    if not (math.isfinite(recall_radius_m) and recall_radius_m >= 0):
        raise UsageError(f"recall_radius_m must be a finite distance >= 0, got {recall_radius_m}")
    unknown = [f for f in by if f not in GROUP_FIELDS]
    if unknown or len(set(by)) != len(by):
        raise UsageError(f"cannot group by {tuple(by)}: choose from {GROUP_FIELDS}, no repeats")
    seen: set[tuple[str, str]] = set()
    for r in results:
        key = (r.condition, r.name)
        if key in seen:
            # Counting a query twice silently skews every share; the caller has a bug.
            raise UsageError(f"query {r.name!r} appears twice in condition {r.condition!r}")
        seen.add(key)
        for f in by:
            if getattr(r, f) == ALL:
                raise UsageError(f"query {r.name!r}: {f} {ALL!r} is reserved for the overall row")


def _group_row(
    keys: dict[str, str | None],
    members: list[_Scored],
    thresholds: Thresholds,
    recall_at: Sequence[int],
) -> dict[str, Any]:
    n = len(members)
    row: dict[str, Any] = dict(keys)
    row["queries"] = n
    row["localized"] = sum(m.localized for m in members)
    for max_pos_m, max_rot_deg in thresholds:
        ok = sum(m.pos_err_m <= max_pos_m and m.rot_err_deg <= max_rot_deg for m in members)
        row[threshold_column(max_pos_m, max_rot_deg)] = ok / n if n else None
    # A query without a reported retrieval fails recall like a missing query does, but a
    # group where nobody reported retrieval has no recall to speak of.
    has_retrieval = any(m.first_hit_rank is not None for m in members)
    for k in recall_at:
        if not has_retrieval:
            row[recall_column(k)] = None
            continue
        hits = sum(m.first_hit_rank is not None and 0 <= m.first_hit_rank < k for m in members)
        row[recall_column(k)] = hits / n
    loc = [m for m in members if m.localized]
    row["median_pos_err_m"] = float(np.median([m.pos_err_m for m in loc])) if loc else None
    row["median_rot_err_deg"] = float(np.median([m.rot_err_deg for m in loc])) if loc else None
    return row


def _sort_key(groups: tuple[str | None, ...]) -> tuple[tuple[bool, str], ...]:
    return tuple((g is None, g or "") for g in groups)


def evaluate(
    results: Sequence[QueryResult],
    thresholds: Thresholds = DEFAULT_THRESHOLDS,
    recall_at: Sequence[int] = DEFAULT_RECALL_AT,
    recall_radius_m: float = DEFAULT_RECALL_RADIUS_M,
    by: Sequence[str] = ("condition",),
) -> pl.DataFrame:
    """Shares within each threshold, recall@N and median errors, per group and overall.

    One row per distinct value of the ``by`` fields (sorted; a missing region sorts last),
    then one row whose group values are all ``"all"``. A query without an estimate counts
    in ``queries`` and fails every threshold and recall; medians are over localized
    queries only. Recall@N is null in a group where no query reported retrieved positions.

    Raises:
        UsageError: bad thresholds, recall settings or grouping fields, a query listed
            twice, or a group value equal to "all".
    """
    by = tuple(by)
    _check_args(results, thresholds, recall_at, recall_radius_m, by)
    scored = _score(results, by, recall_radius_m)

    groups: dict[tuple[str | None, ...], list[_Scored]] = {}
    for s in scored:
        groups.setdefault(s.groups, []).append(s)
    rows = [
        _group_row(dict(zip(by, key, strict=True)), groups[key], thresholds, recall_at)
        for key in sorted(groups, key=_sort_key)
    ]
    rows.append(_group_row(dict.fromkeys(by, ALL), scored, thresholds, recall_at))

    schema: dict[str, pl.DataType] = {f: pl.String() for f in by}
    schema |= {"queries": pl.Int64(), "localized": pl.Int64()}
    schema |= {threshold_column(*t): pl.Float64() for t in thresholds}
    schema |= {recall_column(k): pl.Float64() for k in recall_at}
    schema |= {"median_pos_err_m": pl.Float64(), "median_rot_err_deg": pl.Float64()}
    log.debug("evaluated %d queries in %d groups", len(scored), len(groups))
    return pl.DataFrame(rows, schema=schema, orient="row")


def query_errors(
    results: Sequence[QueryResult], recall_radius_m: float = DEFAULT_RECALL_RADIUS_M
) -> pl.DataFrame:
    """One row per query: its errors (null when not localized) and first-hit rank.

    ``first_hit_rank`` is the 1-based rank of the first retrieved map image within
    ``recall_radius_m``; null when retrieval was not reported or nothing was within reach.
    """
    rows = []
    for r, s in zip(results, _score(results, GROUP_FIELDS, recall_radius_m), strict=True):
        rank = s.first_hit_rank
        rows.append(
            {
                "name": r.name,
                "condition": r.condition,
                "region": r.region,
                "localized": s.localized,
                "pos_err_m": s.pos_err_m if s.localized else None,
                "rot_err_deg": s.rot_err_deg if s.localized else None,
                "first_hit_rank": rank + 1 if rank is not None and rank >= 0 else None,
            }
        )
    schema = {
        "name": pl.String(),
        "condition": pl.String(),
        "region": pl.String(),
        "localized": pl.Boolean(),
        "pos_err_m": pl.Float64(),
        "rot_err_deg": pl.Float64(),
        "first_hit_rank": pl.Int64(),
    }
    return pl.DataFrame(rows, schema=schema, orient="row")


def cumulative_error_curve(
    results: Sequence[QueryResult],
    max_error_m: float = 5.0,
    n: int = 101,
    max_rot_deg: float | None = None,
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Share of queries with position error <= e, for e on a grid 0..max_error_m.

    Returns ``{condition: (errors_grid_m, share)}`` sorted by condition, plus ``"all"``
    last. Missing queries never count as within. With ``max_rot_deg`` a query also needs
    its rotation error within that bound to count.
    """
    if not (math.isfinite(max_error_m) and max_error_m > 0) or n < 2:
        raise UsageError(f"error curve needs max_error_m > 0 and n >= 2, got {max_error_m}, {n}")
    grid = np.linspace(0.0, max_error_m, n)
    by_condition: dict[str, list[float]] = {}
    everything: list[float] = []
    for r in results:
        err = math.inf
        if r.est_world_from_camera is not None:
            pos, rot = pose_error(r.est_world_from_camera, r.gt_world_from_camera)
            if max_rot_deg is None or rot <= max_rot_deg:
                err = pos
        by_condition.setdefault(r.condition, []).append(err)
        everything.append(err)

    def curve(errors: list[float]) -> NDArray[np.float64]:
        e = np.sort(np.asarray(errors, dtype=np.float64))
        if e.size == 0:
            return np.zeros_like(grid)
        return np.searchsorted(e, grid, side="right") / e.size

    out = {c: (grid.copy(), curve(by_condition[c])) for c in sorted(by_condition)}
    out[ALL] = (grid.copy(), curve(everything))
    return out
