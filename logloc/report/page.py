"""The evaluation report: a self-contained HTML page and its PNGs, written to a folder at once."""

from __future__ import annotations

import datetime as dt
import html
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from logloc import __version__
from logloc.errors import UsageError
from logloc.evaluation import threshold_column, thresholds_of, to_json
from logloc.evaluation.ground_truth import detect_name_by, read_ground_truth
from logloc.evaluation.metrics import ALL
from logloc.io.atomic import atomic_folder
from logloc.io.posefile import read_poses
from logloc.mapdb import load_map
from logloc.mapdb.mapdb import MapDB
from logloc.report.data import (
    HELPED,
    HURT,
    OUTCOMES,
    ImageKey,
    QueryRecord,
    RunData,
    SequenceEffect,
    localized_per_run,
    map_source_logs,
    read_images,
    run_labels,
    score_run,
    sequence_effects,
    worst_failures,
)
from logloc.report.figures import (
    FigureFile,
    save_curves,
    save_failures,
    save_sequence_effect,
    save_trajectory,
)

log = logging.getLogger(__name__)

INDEX_NAME = "index.html"
JSON_NAME = "report.json"
MARKER_NAME = ".logloc-report"
DEFAULT_WORST = 6


@dataclass
class RunFigures:
    label: str
    curves: FigureFile
    trajectory: FigureFile
    failures: FigureFile
    shown: int  # failures in the strip
    failed: int  # queries outside the loosest threshold


@dataclass
class ReportSummary:
    """What write_report wrote: the page, its figures and the runs it compares."""

    path: Path  # the HTML page
    folder: Path
    figures: list[FigureFile] = field(default_factory=list)
    runs: list[str] = field(default_factory=list)


def _check_out_dir(out_dir: Path, inputs: Sequence[Path]) -> None:
    """Refuse a folder that holds anything but an earlier report: replacing it deletes it."""
    resolved = out_dir.resolve()
    for p in inputs:
        rp = p.resolve()
        if rp == resolved or resolved in rp.parents:
            raise UsageError(f"{out_dir}: report folder would hold or replace the input {p}; choose another")
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise UsageError(f"{out_dir}: exists and is not a folder; choose a folder for the report")
    if any(out_dir.iterdir()) and not (out_dir / MARKER_NAME).is_file():
        raise UsageError(
            f"{out_dir}: folder is not empty and is not a logloc report; choose a new or empty folder"
        )


def write_report(
    poses: Sequence[str | Path],
    gt_logs: Sequence[str | Path],
    map_path: str | Path,
    out_dir: str | Path,
    *,
    localized: Sequence[str | Path] = (),
    map_logs: Sequence[str | Path] | None = None,
    labels: Sequence[str] | None = None,
    gt_topic: str | None = None,
    gt_world_frame: str | None = None,
    worst: int = DEFAULT_WORST,
    title: str | None = None,
    name_by: str | None = None,
) -> ReportSummary:
    """Score one or several pose files and write an HTML report with its figures to ``out_dir``.

    Each pose file is a run (a method, a setting, a sequence); the page shows per run the
    per-condition table, cumulative error curves, the trajectory from above coloured by
    error and a strip of its ``worst`` failures. With several runs, ``localized`` holds one
    localized log per run in the same order (or none); with one run, any number.

    Map images for the failure strip come from ``map_logs`` when given, else from the
    logs recorded in the map's ``sources`` metadata (see ``map_source_logs``); an image
    that cannot be found is drawn as "not available" with a warning.

    ``name_by`` says how the pose files name images (camera or log, localize --name-by);
    None detects it from the first pose file. With several query logs the page also breaks
    the results down per query log (robot).

    The folder is written under a temporary name and renamed when complete; an existing
    folder is replaced only when it is empty or an earlier logloc report.

    Raises:
        UsageError: bad arguments or output folder.
        MapError, LogReadError, PoseFileError: unreadable inputs.
    """
    if not poses:
        raise UsageError("report needs at least one pose file")
    if not gt_logs:
        raise UsageError("report needs at least one --gt query log with ground-truth poses")
    if worst < 0:
        raise UsageError(f"--worst must be >= 0, got {worst}")
    out = Path(out_dir)
    inputs = [Path(p) for p in [*poses, *gt_logs, map_path, *localized, *(map_logs or [])]]
    _check_out_dir(out, inputs)
    run_names = run_labels(poses, labels)
    per_run_localized = localized_per_run(len(poses), localized)

    mp = load_map(map_path)
    truth = read_ground_truth(gt_logs, gt_topic=gt_topic, gt_world_frame=gt_world_frame)
    if (name_by or detect_name_by(read_poses(poses[0]), truth)) == "log":  # localize --name-by log
        truth = read_ground_truth(gt_logs, gt_topic=gt_topic, gt_world_frame=gt_world_frame, name_by="log")
    runs = [
        score_run(name, p, truth, mp, loc)
        for name, p, loc in zip(run_names, poses, per_run_localized, strict=True)
    ]
    effects = sequence_effects(runs)
    failures: list[list[QueryRecord]] = []
    failed_counts: list[int] = []
    for run in runs:
        failed = worst_failures(run, len(run.records), *max(thresholds_of(run.table)))
        failures.append(failed[:worst])
        failed_counts.append(len(failed))
    query_keys: set[ImageKey] = {(r.gt.camera, r.gt.stamp_ns) for fs in failures for r in fs}
    map_keys: set[ImageKey] = {k for fs in failures for r in fs for k in (r.matched, r.correct) if k}
    sources = [Path(p) for p in map_logs] if map_logs else map_source_logs(mp)
    images = read_images(gt_logs, query_keys)
    if map_keys:
        if sources:
            images.update(read_images(sources, map_keys))
        else:
            log.warning("%s: no map source log found; map images are not shown (give --map-log)", mp.path)

    with atomic_folder(out) as tmp:
        figs: list[RunFigures] = []
        for i, (run, fs, n_failed) in enumerate(zip(runs, failures, failed_counts, strict=True), start=1):
            empty = "no failures" if not n_failed else "failures not shown (--worst 0)"
            figs.append(
                RunFigures(
                    label=run.label,
                    curves=save_curves(tmp / f"run{i}_curves.png", run),
                    trajectory=save_trajectory(tmp / f"run{i}_trajectory.png", run, mp),
                    failures=save_failures(tmp / f"run{i}_failures.png", run, fs, images, empty_text=empty),
                    shown=len(fs),
                    failed=n_failed,
                )
            )
        number = {id(r): i for i, r in enumerate(runs, start=1)}
        effect_figs = [save_sequence_effect(tmp / f"run{number[id(e.run)]}_sequence_effect.png", e, mp)
                       for e in effects]
        page = render_page(runs, figs, mp, gt_logs, title=title, map_sources=sources,
                           effects=list(zip(effects, effect_figs, strict=True)))
        (tmp / INDEX_NAME).write_text(page, encoding="utf-8")
        (tmp / JSON_NAME).write_text(json.dumps(_report_json(runs, mp, effects), indent=2) + "\n", encoding="utf-8")
        (tmp / MARKER_NAME).write_text(f"logloc {__version__} report\n", encoding="utf-8")
    all_figs = [f for rf in figs for f in (rf.curves, rf.trajectory, rf.failures)] + effect_figs
    log.info("report %s: %d runs, %d figures", out, len(runs), len(all_figs))
    return ReportSummary(out / INDEX_NAME, out, all_figs, run_names)


def _effect_json(e: SequenceEffect) -> dict[str, Any]:
    conditions = sorted({r.gt.condition for r in e.run.records})
    return {"run": e.run.label, "single_frame": e.base.label, "sequence_length": e.run.sequence_length,
            "counts": {**{c: e.counts(c) for c in conditions}, ALL: e.counts()}}


def _report_json(runs: Sequence[RunData], mp: MapDB, effects: Sequence[SequenceEffect] = ()) -> dict[str, Any]:
    out: dict[str, Any] = {
        "logloc_version": __version__,
        "map": {"path": str(mp.path), "method_id": mp.method_id, "images": mp.size},
        "runs": [
            {"label": r.label, "poses": str(r.poses_path), "localized": [str(p) for p in r.localized],
             "evaluation": to_json(r.table),
             **({"per_log": to_json(r.log_table)["groups"]} if r.log_table is not None else {}),
             **({"retrieval_only": to_json(r.retrieval.table), "refinement": r.refinement_table.to_dicts()}
                if r.retrieval is not None and r.refinement_table is not None else {})}
            for r in runs
        ],
    }
    if effects:
        out["sequence_effects"] = [_effect_json(e) for e in effects]
    return out


def sequence_effect_table_html(effects: Sequence[SequenceEffect]) -> str:
    """Per condition and sequence run: queries whose place match the sequence made right
    (helped) or wrong (hurt) against single frames, the net change of recall@1, and the rest."""
    conditions = sorted({r.gt.condition for e in effects for r in e.run.records})
    rows = []
    for c in [*conditions, ALL]:
        for i, e in enumerate(effects):
            n = e.counts(None if c == ALL else c)
            total = sum(n.values())
            if not total:
                continue
            net = 100.0 * (n[HELPED] - n[HURT]) / total
            cls = " ".join(x for x in ("all" if c == ALL else "", "first" if i == 0 else "") if x)
            rows.append((cls, [_e(c) if i == 0 else "", _e(e.run.label), _e(e.base.label), str(total),
                               *(str(n[o]) for o in OUTCOMES), f"{net:+.1f}"]))
    head = ["condition", "sequence run", "single frame", "queries", "helped", "hurt", "right both",
            "wrong both", "R@1 net points"]
    return _table(head, rows)


def _e(v: object) -> str:
    return html.escape(str(v), quote=True)


def _pct(v: float | None) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100.0 * v:.1f}"


def _num(v: float | None, digits: int) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def _columns(tables: Sequence[pl.DataFrame]) -> tuple[list[tuple[float, float]], list[str], list[str]]:
    """Thresholds, the recall columns worth showing (some run has them) and the header cells."""
    thresholds = [(float(m), float(d)) for m, d in to_json(tables[0])["thresholds"]]
    recall_cols = [c for c in tables[0].columns if c.startswith("recall@")]
    has_recall = any(v is not None for t in tables for c in recall_cols if c in t.columns for v in t[c])
    shown_recall = recall_cols if has_recall else []
    head = ["queries", "localized", *(f"{m:g} m, {d:g}° %" for m, d in thresholds)]
    head += [c.replace("recall@", "R@") + " %" for c in shown_recall]
    head += ["median m", "median °"]
    return thresholds, shown_recall, head


def _number_cells(r: dict[str, Any], thresholds: Sequence[tuple[float, float]], recall_cols: Sequence[str]) -> list[str]:
    cells = [str(r["queries"]), str(r["localized"])]
    cells += [_pct(r.get(threshold_column(m, d))) for m, d in thresholds]
    cells += [_pct(r.get(c)) for c in recall_cols]
    cells += [_num(r.get("median_pos_err_m"), 2), _num(r.get("median_rot_err_deg"), 1)]
    return cells


def _table(head: Sequence[str], rows: Sequence[tuple[str, Sequence[str]]]) -> str:
    """A table in a box of its own width that scrolls rather than spill over its neighbours."""
    parts = ['<div class="table-box"><table class="eval">',
             "<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr></thead>", "<tbody>"]
    for cls, cells in rows:
        attr = f' class="{cls}"' if cls else ""
        parts.append(f"<tr{attr}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    parts.append("</tbody></table></div>")
    return "\n".join(parts)


def table_html(table: pl.DataFrame, group: str = "condition") -> str:
    """One run's table per ``group`` (condition or log): thresholds (benchmark style), recall@N, medians."""
    thresholds, recall_cols, head = _columns([table])
    rows = []
    for r in to_json(table)["groups"]:
        cells = [_e(r.get(group)), *_number_cells(r, thresholds, recall_cols)]
        rows.append(("all" if r.get(group) == ALL else "", cells))
    return _table([group, *head], rows)


def comparison_table_html(runs: Sequence[RunData], group: str = "condition", tables: Sequence[pl.DataFrame] | None = None) -> str:
    """Several runs in one table: per ``group`` value, one row per run (a run column), so the
    runs' numbers sit one under the other and the table stays as narrow as one run's."""
    tables = list(tables) if tables is not None else [r.table for r in runs]
    thresholds, recall_cols, head = _columns(tables)
    per_run = [{r.get(group): r for r in to_json(t)["groups"]} for t in tables]
    rows = _rows_by_group(runs, per_run, True, lambda v, i, run, r: [
        _e(v) if i == 0 else "", _e(run.label), *_number_cells(r, thresholds, recall_cols)])
    return _table([group, "run", *head], rows)


def _rows_by_group(runs: Sequence[RunData], per_run: Sequence[dict[Any, Any]], several: bool,
                   cells: Callable[[Any, int, RunData, Any], list[str]]) -> list[tuple[str, list[str]]]:
    """Table rows per group value (the groups in first-seen order, "all" last), one per run
    that has the group; the first run's row of a group is marked to start the block."""
    values = [v for v in dict.fromkeys(v for g in per_run for v in g) if v != ALL]
    rows = []
    for v in [*values, ALL]:
        for i, (run, groups) in enumerate(zip(runs, per_run, strict=True)):
            r = groups.get(v)
            if r is None:
                continue
            cls = " ".join(c for c in ("all" if v == ALL else "", "first" if several and i == 0 else "") if c)
            rows.append((cls, cells(v, i, run, r)))
    return rows


def refinement_table_html(runs: Sequence[RunData]) -> str:
    """The refinement outcome per condition (a run column with several runs): queries,
    refined share, the refined queries' median inliers / correspondences / reprojection error,
    and how many refined poses moved closer to or farther from the truth than retrieval's."""
    several = len(runs) > 1
    head = ["condition", *(["run"] if several else []), "queries", "refined", "refined %", "median inliers",
            "median correspondences", "median reproj. px", "closer", "farther"]
    per_run = [{r["condition"]: r for r in run.refinement_table.to_dicts()} if run.refinement_table is not None else {}
               for run in runs]
    rows = _rows_by_group(runs, per_run, several, lambda v, i, run, r: [
        _e(v) if i == 0 or not several else "", *([_e(run.label)] if several else []),
        str(r["queries"]), str(r["refined"]), _pct(r["refined_share"]), _num(r["median_inliers"], 0),
        _num(r["median_correspondences"], 0), _num(r["median_reprojection_error_px"], 2),
        str(r["closer"]), str(r["farther"])])
    return _table(head, rows)


def _img(f: FigureFile) -> str:
    return (
        f'<img class="figure" src="{_e(f.name)}" width="{f.width}" height="{f.height}" '
        f'alt="{_e(f.alt)}">'
    )


_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; max-width: 1800px; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
h3 { font-size: 1.05em; margin: 0.4em 0; }
.meta { color: #555; font-size: 0.9em; }
code { font-size: 0.95em; overflow-wrap: anywhere; }
.figs { display: grid; gap: 1.2em; grid-template-columns: repeat(auto-fit, minmax(min(100%, 560px), 1fr)); }
.figs > section { min-width: 0; }
img.figure { display: block; max-width: 100%; height: auto; border: 1px solid #ddd; }
.table-box { max-width: 100%; overflow-x: auto; margin: 0.5em 0 1em 0; }
table.eval { border-collapse: collapse; font-size: 0.9em; }
table.eval th, table.eval td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; white-space: nowrap; }
table.eval th { background: #fafafa; }
table.eval th:first-child, table.eval td:first-child,
table.eval td:nth-child(2) { text-align: left; }
table.eval tr.first td { border-top: 2px solid #999; }
table.eval tr.all td { font-weight: bold; background: #f4f4f4; }
ul.runs { margin: 0.3em 0; padding-left: 1.2em; }
.notes { color: #555; font-size: 0.85em; margin-top: 2em; }
"""


def render_page(
    runs: Sequence[RunData],
    figs: Sequence[RunFigures],
    mp: MapDB,
    gt_logs: Sequence[str | Path],
    *,
    title: str | None = None,
    map_sources: Sequence[Path] = (),
    effects: Sequence[tuple[SequenceEffect, FigureFile]] = (),
) -> str:
    """The HTML page; figures are referenced by file name, so the folder is self-contained."""
    title = title or ("logloc evaluation: " + ", ".join(r.label for r in runs))
    n = len(runs)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    conditions = sorted({rec.gt.condition for rec in runs[0].records})
    logs = ", ".join(f"<code>{_e(p)}</code>" for p in gt_logs)
    sources = ", ".join(f"<code>{_e(p)}</code>" for p in map_sources) or "not found"
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title>",
        f"<style>{_CSS}</style>",
        f'</head><body data-runs="{n}">',
        f"<h1>{_e(title)}</h1>",
        '<p class="meta">',
        f"map <code>{_e(mp.path)}</code> ({_e(mp.method_id)}, {mp.size} images; images from {sources})<br>",
        f"queries: {logs} — conditions {_e(', '.join(conditions))}, {len(runs[0].records)} images<br>",
        f"written by logloc {_e(__version__)} on {when}",
        "</p>",
        '<ul class="runs meta">',
    ]
    for run in runs:
        loc = ", ".join(f"<code>{_e(p)}</code>" for p in run.localized) or "none (no recall@N)"
        out.append(f"<li><b>{_e(run.label)}</b>: poses <code>{_e(run.poses_path)}</code>; localized log {loc}</li>")
    out += ["</ul>", "<h2>Results per condition</h2>"]
    out.append(table_html(runs[0].table) if n == 1 else comparison_table_html(runs))
    refined = [r for r in runs if r.retrieval is not None]
    if refined:
        out.append("<h2>Refined vs retrieval-only</h2>")
        out.append('<p class="meta">The same queries with the pose retrieval alone gave them, from the '
                   "refinement outcome each localized log records: a query marked as not refined kept its "
                   "retrieval pose, which is its estimate; a refined query's retrieval pose is the pose of "
                   "its best-matched map image (localize's default --pose-from top1). Closer / farther "
                   "count the refined queries whose position error is smaller / larger than with their "
                   "retrieval pose.</p>")
        pairs = [x for r in refined for x in (r, r.retrieval) if x is not None]
        out.append(comparison_table_html(pairs))
        out.append("<h3>Refinement outcome</h3>")
        out.append(refinement_table_html(refined))
    log_tables = [r.log_table for r in runs]
    if all(t is not None for t in log_tables):
        out.append("<h2>Results per query log</h2>")
        tables = [t for t in log_tables if t is not None]
        out.append(table_html(tables[0], group="log") if n == 1 else
                   comparison_table_html(runs, group="log", tables=tables))
    out += ["<h2>Cumulative position error</h2>", '<div class="figs">']
    out += [f"<section><h3>{_e(f.label)}</h3>{_img(f.curves)}</section>" for f in figs]
    out += ["</div>", "<h2>Where on the route</h2>", '<div class="figs">']
    out += [f"<section><h3>{_e(f.label)}</h3>{_img(f.trajectory)}</section>" for f in figs]
    if effects:
        out += ["</div>", "<h2>Where sequences helped and where they hurt</h2>",
                '<p class="meta">Each sequence run against the single-frame run, query by query, by '
                "recall@1's rule (the best map match within 25 m of the ground truth).</p>",
                sequence_effect_table_html([e for e, _ in effects]), '<div class="figs">']
        out += [f"<section><h3>{_e(e.run.label)}</h3>{_img(f)}</section>" for e, f in effects]
    out += ["</div>", "<h2>Worst failures</h2>", '<div class="figs">']
    for f in figs:
        caption = (
            f"the {f.shown} worst of {f.failed} queries outside the loosest threshold"
            if f.failed else "every query is within the loosest threshold"
        )
        out.append(f'<section><h3>{_e(f.label)}</h3><p class="meta">{_e(caption)}</p>{_img(f.failures)}</section>')
    out += [
        "</div>",
        '<p class="notes">Shares are of all query images with a ground-truth pose; one missing '
        "from the pose file counts as a failure. Position error is between camera centres, "
        "rotation error the angle of R_est·R_gtᵀ. Curves are position-only; the dots on the "
        "threshold lines are the (metres, degrees) shares of the table. Recall@N counts a "
        "query when one of its N best map matches lies within 25 m. The matched map image is "
        "the best match recorded in the localized log (else the map image at the estimate); "
        "the correct one is the map image nearest the ground truth.</p>",
        "</body></html>",
    ]
    return "\n".join(out) + "\n"
