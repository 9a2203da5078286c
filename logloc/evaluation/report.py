"""Render evaluation tables: a terminal table in the benchmark's style and a JSON dict."""

from __future__ import annotations

import math
import re
from typing import Any

import polars as pl

from logloc.errors import UsageError
from logloc.evaluation.metrics import DEFAULT_RECALL_RADIUS_M, Thresholds
from logloc.evaluation.tables import DEFAULT_WIDTH, render

_THRESHOLD_RE = re.compile(r"^(?P<m>[0-9.e+-]+)m_(?P<deg>[0-9.e+-]+)deg$")
_RECALL_RE = re.compile(r"^recall@\d+$")


def _split_columns(df: pl.DataFrame) -> tuple[list[str], list[str], list[str]]:
    """Group columns, threshold columns and recall columns of an ``evaluate`` table."""
    if "queries" not in df.columns:
        raise UsageError(f"not an evaluation table (no 'queries' column): {df.columns}")
    groups = df.columns[: df.columns.index("queries")]
    thresholds = [c for c in df.columns if _THRESHOLD_RE.match(c)]
    recalls = [c for c in df.columns if _RECALL_RE.match(c)]
    return groups, thresholds, recalls


def thresholds_of(df: pl.DataFrame) -> Thresholds:
    """The (metres, degrees) thresholds an ``evaluate`` table was computed with."""
    _, cols, _ = _split_columns(df)
    out = []
    for c in cols:
        m = _THRESHOLD_RE.match(c)
        assert m is not None  # _split_columns only keeps matching names
        out.append((float(m["m"]), float(m["deg"])))
    return tuple(out)


def _pct(v: float | None) -> str:
    return "-" if v is None or math.isnan(v) else f"{100.0 * v:.1f}"


def format_table(df: pl.DataFrame, width: int = DEFAULT_WIDTH) -> str:
    """A plain-text table of an ``evaluate`` result, shares in percent with one decimal,
    that fits in ``width`` columns.

    The thresholds' column reads like visuallocalization.net ("52.3 / 71.0 / 88.6" for the
    thresholds in order), then one column per recall@N. Median errors are in the APE table
    (logloc.evaluation.ape) and, with every share on its own, in ``to_json``.
    """
    groups, thr_cols, rec_cols = _split_columns(df)
    combined = " / ".join(f"({m:g}m,{d:g}°)" for m, d in thresholds_of(df))
    header = [*groups, "queries", "localized"]
    if thr_cols:
        header.append(combined)
    header += [c.replace("recall", "R") + " %" for c in rec_cols]
    body: list[list[str]] = []
    for row in df.iter_rows(named=True):
        cells = ["-" if row[g] is None else str(row[g]) for g in groups]
        cells += [str(row["queries"]), str(row.get("localized", "-"))]
        if thr_cols:
            cells.append(" / ".join(_pct(row[c]) for c in thr_cols))
        cells += [_pct(row[c]) for c in rec_cols]
        body.append(cells)
    return render(header, body, len(groups), width=width)


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_json(df: pl.DataFrame, recall_radius_m: float = DEFAULT_RECALL_RADIUS_M) -> dict[str, Any]:
    """``{"thresholds": [[m, deg], ...], "recall_radius_m": r, "groups": [row, ...]}``.

    Thresholds are read back from the table's column names; the recall radius is not in
    the table, so pass the one given to ``evaluate`` when it was not the default.
    Non-finite numbers become None so the dict dumps as strict JSON.
    """
    return {
        "thresholds": [[m, d] for m, d in thresholds_of(df)],
        "recall_radius_m": float(recall_radius_m),
        "groups": [{k: _clean(v) for k, v in row.items()} for row in df.iter_rows(named=True)],
    }
