"""evo-style APE statistics of localized queries: translation and rotation error RMSE, mean,
median, std, min and max per group and overall, and their terminal table.

The errors are evo_ape's with no alignment (``evo_ape tum REF EST`` with
``--pose_relation trans_part`` and ``angle_deg``): the distance between camera centres, and
the angle of the relative rotation R_refᵀ·R_est. Statistics are evo's (numpy): RMSE
sqrt(mean(e²)), mean, median, population std (ddof 0), min, max — over the queries that have
an estimate (evo sees only the poses both files hold; a missing query counts in the
threshold table as a failure, not here).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.evaluation.metrics import ALL, GROUP_FIELDS, QueryResult, _pose_errors, _sort_key
from logloc.evaluation.tables import render

STATS = ("rmse", "mean", "median", "std", "min", "max")
TRANS = "trans"  # column prefix: translation error, metres
ROT = "rot"  # column prefix: rotation error, degrees


def column(kind: str, stat: str) -> str:
    """'trans_rmse_m', 'rot_median_deg', ..."""
    return f"{kind}_{stat}_{'m' if kind == TRANS else 'deg'}"


def statistics(errors: NDArray[np.float64]) -> dict[str, float | None]:
    """evo's statistics of an error array (all None when it is empty)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return dict.fromkeys(STATS)
    return {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(np.mean(e)),
            "median": float(np.median(e)), "std": float(np.std(e)),
            "min": float(np.min(e)), "max": float(np.max(e))}


def _row(keys: dict[str, str | None], trans: NDArray[np.float64], rot: NDArray[np.float64]) -> dict[str, Any]:
    row: dict[str, Any] = {**keys, "poses": int(trans.size)}
    for kind, errors in ((TRANS, trans), (ROT, rot)):
        for stat, value in statistics(errors).items():
            row[column(kind, stat)] = value
    return row


def ape_table(results: Sequence[QueryResult], by: Sequence[str] = ("condition",)) -> pl.DataFrame:
    """APE statistics per distinct value of the ``by`` fields (sorted as logloc.evaluation.evaluate
    sorts them), then an ``"all"`` row; ``poses`` counts the queries with an estimate.

    Raises:
        UsageError: ``by`` names a field a query does not have.
    """
    by = tuple(by)
    if any(f not in GROUP_FIELDS for f in by):
        raise UsageError(f"cannot group by {by}: choose from {GROUP_FIELDS}")
    pairs = [r for r in results if r.est_world_from_camera is not None]
    trans, rot = _pose_errors([r.est_world_from_camera for r in pairs],  # type: ignore[misc]
                              [r.gt_world_from_camera for r in pairs])
    groups: dict[tuple[str | None, ...], list[int]] = {}
    for r in results:  # every group of the threshold table has a row here, if with no poses
        groups.setdefault(tuple(getattr(r, f) for f in by), [])
    for i, r in enumerate(pairs):
        groups[tuple(getattr(r, f) for f in by)].append(i)
    rows = [_row(dict(zip(by, key, strict=True)), trans[groups[key]], rot[groups[key]])
            for key in sorted(groups, key=_sort_key)]
    rows.append(_row(dict.fromkeys(by, ALL), trans, rot))
    schema: dict[str, pl.DataType] = {f: pl.String() for f in by}
    schema |= {"poses": pl.Int64()}
    schema |= {column(k, s): pl.Float64() for k in (TRANS, ROT) for s in STATS}
    return pl.DataFrame(rows, schema=schema, orient="row")


def format_ape_table(df: pl.DataFrame, width: int = 100) -> str:
    """Two lines per group — translation error in metres, rotation error in degrees — with
    evo's statistics as columns; fits in ``width`` columns."""
    groups = df.columns[: df.columns.index("poses")]
    header = [*groups, "poses", "error", *STATS]
    body: list[list[str]] = []
    for row in df.iter_rows(named=True):
        for kind, unit, digits in ((TRANS, "t [m]", 3), (ROT, "R [°]", 2)):
            first = kind == TRANS
            cells = [("-" if row[g] is None else str(row[g])) if first else "" for g in groups]
            cells += [str(row["poses"]) if first else "", unit]
            cells += ["-" if row[column(kind, s)] is None else f"{row[column(kind, s)]:.{digits}f}" for s in STATS]
            body.append(cells)
    return render(header, body, len(groups), width=width, rows_per_entry=2)


def ape_json(df: pl.DataFrame) -> list[dict[str, Any]]:
    """The table's rows as JSON-ready dicts (None where a group has no poses)."""
    return [dict(row) for row in df.iter_rows(named=True)]
