"""The report's PNG figures (matplotlib, Agg canvas): trajectories, error curves, failures."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from numpy.typing import NDArray

from logloc.evaluation import Thresholds, threshold_column, thresholds_of
from logloc.evaluation.metrics import ALL
from logloc.mapdb.mapdb import MapDB
from logloc.report.data import (
    HELPED,
    HURT,
    RIGHT,
    WRONG,
    ImageKey,
    QueryRecord,
    RunData,
    SequenceEffect,
)

log = logging.getLogger(__name__)

DPI = 100
TRAJECTORY_PX = (800, 640)
CURVES_PX = (720, 480)
SEQUENCE_EFFECT_PX = (800, 720)
FAILURES_WIDTH_PX = 900
FAILURE_ROW_PX = 240
FAILURES_TITLE_PX = 40

# Error classes of the trajectory plot: the benchmark's position thresholds, then recall@N's
# 25 m radius (a place-recognition hit), then worse.
_FAILURES_LEFT = 0.2  # share of the strip's width for each row's caption
_ERROR_COLORS = ["#1a9850", "#91cf60", "#fdae61", "#f46d43", "#a50026"]
_CURVE_MIN_M = 0.01
_CURVE_MAX_M = 100.0


@dataclass(frozen=True)
class FigureFile:
    """A PNG written for the report, with its exact pixel size and alt text."""

    name: str
    width: int
    height: int
    alt: str


def _figure(size_px: tuple[int, int], *, constrained: bool = True) -> Figure:
    fig = Figure(
        figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI, layout="constrained" if constrained else None
    )
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path, alt: str) -> FigureFile:
    # No bbox_inches="tight": the PNG must be exactly the figure size the page declares.
    # zlib level 3 writes photo-heavy strips several times faster than the default for a
    # few percent more bytes.
    fig.savefig(path, dpi=DPI, format="png", pil_kwargs={"compress_level": 3})
    w, h = fig.canvas.get_width_height()
    return FigureFile(path.name, int(w), int(h), alt)


def plane_axes(points: NDArray[np.float64]) -> tuple[int, int]:
    """The two world axes with the largest extent: the ground plane, whichever axis is up."""
    if points.size == 0:
        return 0, 1
    extent = points.max(axis=0) - points.min(axis=0)
    a, b = sorted(np.argsort(extent)[-2:].tolist())
    return int(a), int(b)


def view_box(xy: NDArray[np.float64], margin: float = 0.1) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lower and upper corners of a top-down view of points (N, 2): their extent and a
    margin of ``margin`` of it (at least 0.5 m) on every side."""
    finite = xy[np.isfinite(xy).all(axis=1)]
    if finite.shape[0] == 0:
        return np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    pad = max(margin * float(np.max(hi - lo)), 0.5)
    return lo - pad, hi + pad


def _error_scale(thresholds: Thresholds) -> tuple[list[float], list[str]]:
    metres = sorted({m for m, _ in thresholds})
    bounds = [0.0, *metres]
    if bounds[-1] < 25.0:
        bounds.append(25.0)
    labels = [f"≤ {b:g} m" for b in bounds[1:]] + [f"> {bounds[-1]:g} m"]
    return bounds, labels


def save_trajectory(path: Path, run: RunData, mp: MapDB) -> FigureFile:
    """Top-down map trajectory, query ground truth and every estimate coloured by its error."""
    map_xyz = np.concatenate([c.positions for c in mp.cameras.values()])
    gt_xyz = np.stack([r.gt.world_from_camera.t_xyz for r in run.records])
    ax0, ax1 = plane_axes(np.concatenate([map_xyz, gt_xyz]))
    names = "xyz"
    fig = _figure(TRAJECTORY_PX)
    ax = fig.add_subplot()
    for cam in mp.cameras.values():
        ax.plot(cam.positions[:, ax0], cam.positions[:, ax1], "-", color="#b0b0b0", lw=4, alpha=0.6,
                solid_capstyle="round", zorder=1)
    ax.plot([], [], "-", color="#b0b0b0", lw=4, label=f"map ({mp.size} images)")
    by_log: dict[Path, list[QueryRecord]] = {}
    for r in run.records:
        by_log.setdefault(r.gt.log_path, []).append(r)
    for i, recs in enumerate(by_log.values()):
        xyz = np.stack([r.gt.world_from_camera.t_xyz for r in recs])
        ax.plot(xyz[:, ax0], xyz[:, ax1], "-", color="black", lw=0.8, zorder=2,
                label="query ground truth" if i == 0 else None)

    bounds, labels = _error_scale(thresholds_of(run.table))
    cmap = ListedColormap(_ERROR_COLORS[: len(labels)])
    norm = BoundaryNorm(np.arange(len(labels) + 1), cmap.N)
    done = [r for r in run.records if r.est_world_from_camera is not None]
    lo, hi = view_box(np.concatenate([map_xyz, gt_xyz])[:, [ax0, ax1]])
    if done:
        est = np.stack([r.est_world_from_camera.t_xyz for r in done if r.est_world_from_camera is not None])
        gt = np.stack([r.gt.world_from_camera.t_xyz for r in done])
        # Class i holds errors in (bounds[i], bounds[i + 1]]; the last class is open-ended.
        err_class = np.searchsorted(np.array(bounds[1:]), [r.sort_error for r in done], side="left")
        # An estimate far outside the map (a wrong pose, however absurd) is drawn at the
        # view's edge, so that the view stays on the map and the ground truth.
        shown = est[:, [ax0, ax1]]
        outside = ~np.all((shown >= lo) & (shown <= hi), axis=1)
        shown = np.clip(shown, lo, hi)
        for g, e in zip(gt, shown, strict=True):
            ax.plot([g[ax0], e[0]], [g[ax1], e[1]], "-", color="#555555", lw=0.5, alpha=0.35, zorder=3)
        sc = ax.scatter(shown[~outside, 0], shown[~outside, 1], c=err_class[~outside], cmap=cmap, norm=norm, s=22,
                        edgecolors="black", linewidths=0.3, zorder=4)
        if outside.any():
            ax.scatter(shown[outside, 0], shown[outside, 1], c=err_class[outside], cmap=cmap, norm=norm, s=40,
                       marker="D", edgecolors="black", linewidths=0.6, zorder=4,
                       label=f"estimate beyond the view, drawn at its edge ({int(outside.sum())})")
        ax.scatter([], [], color="#bbbbbb", edgecolors="black", linewidths=0.3, s=22,
                   label="estimate (colour: its error)")
        bar = fig.colorbar(sc, ax=ax, shrink=0.8, ticks=np.arange(len(labels)) + 0.5)
        bar.ax.set_yticklabels(labels)
        bar.set_label("position error of the estimate")
    missing = [r for r in run.records if r.est_world_from_camera is None]
    if missing:
        xyz = np.stack([r.gt.world_from_camera.t_xyz for r in missing])
        ax.scatter(xyz[:, ax0], xyz[:, ax1], marker="x", color="#a50026", s=30, zorder=5,
                   label=f"not localized ({len(missing)})")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{names[ax0]} (m)")
    ax.set_ylabel(f"{names[ax1]} (m)")
    ax.set_title(f"{run.label}: map, ground truth and estimates from above")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    return _save(fig, path, f"{run.label}: top-down trajectory coloured by position error")


def _cumulative(errors: Sequence[float], grid: NDArray[np.float64]) -> NDArray[np.float64]:
    e = np.sort(np.asarray(errors, dtype=np.float64))
    if e.size == 0:
        return np.zeros_like(grid)
    return np.searchsorted(e, grid, side="right") / e.size


def save_curves(path: Path, run: RunData) -> FigureFile:
    """Share of queries within a position error, one curve per condition, thresholds marked.

    Curves are position-only; the dots on each threshold line are the benchmark's
    (metres, degrees) shares from the table, so the gap to the curve is what rotation costs.
    """
    grid = np.geomspace(_CURVE_MIN_M, _CURVE_MAX_M, 400)
    by_condition: dict[str, list[float]] = {}
    for r in run.records:
        by_condition.setdefault(r.gt.condition, []).append(r.sort_error)
    everything = [r.sort_error for r in run.records]
    fig = _figure(CURVES_PX)
    ax = fig.add_subplot()
    colors = [f"C{i}" for i in range(10)]
    rows = {row["condition"]: row for row in run.table.iter_rows(named=True)}
    thresholds = thresholds_of(run.table)
    curves: list[tuple[str, list[float], str, str, float]] = [
        (c, by_condition[c], colors[i % len(colors)], "-", 1.6) for i, c in enumerate(sorted(by_condition))
    ]
    if len(by_condition) > 1:
        curves.append((ALL, everything, "black", "--", 2.2))
    retrieval_rows: dict[str, dict[str, Any]] = {}
    if run.retrieval is not None:
        # the same queries with their retrieval-only poses: what refinement changed
        curves.append((f"{ALL}, retrieval only", [r.sort_error for r in run.retrieval.records], "#888888", ":", 2.2))
        retrieval_rows = {f"{row['condition']}, retrieval only": row for row in run.retrieval.table.iter_rows(named=True)}
    for name, errs, color, style, lw in curves:
        ax.plot(grid, 100.0 * _cumulative(errs, grid), style, color=color, lw=lw, label=f"{name} ({len(errs)})")
        row = rows.get(name) or retrieval_rows.get(name)
        if row is not None:
            shares = [row[threshold_column(m, d)] for m, d in thresholds]
            ax.plot([m for m, _ in thresholds], [100.0 * (s or 0.0) for s in shares], "o",
                    color=color, ms=5, mec="white", mew=0.8)
    for m, d in thresholds:
        ax.axvline(m, color="#666666", lw=0.8, ls=":")
        # Vertical labels beside each line: the benchmark's 0.25 m and 0.5 m lines are too
        # close on a log axis for horizontal ones.
        ax.text(m, 50, f" {m:g} m, {d:g}° ", rotation=90, ha="right", va="center", fontsize=8,
                color="#444444", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 0.5})
    ax.set_xscale("log")
    ax.set_xlim(_CURVE_MIN_M, _CURVE_MAX_M)
    ax.set_ylim(0, 100)
    ax.set_xlabel("position error (m), log scale")
    ax.set_ylabel("queries within (%)")
    ax.set_title(f"{run.label}: cumulative position error per condition")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", fontsize=8, title="condition (queries)", title_fontsize=8)
    return _save(fig, path, f"{run.label}: cumulative error curves per condition")


def failures_size(rows: int) -> tuple[int, int]:
    """Pixel size of a failure strip of ``rows`` queries."""
    return FAILURES_WIDTH_PX, FAILURES_TITLE_PX + FAILURE_ROW_PX * max(1, rows)


def _tile(ax: object, image: NDArray[np.uint8] | None, empty_text: str) -> None:
    assert isinstance(ax, Axes)
    ax.set_xticks([])
    ax.set_yticks([])
    if image is None:
        ax.set_facecolor("#eeeeee")
        ax.text(0.5, 0.5, empty_text, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="#666666")
    else:
        ax.imshow(image, interpolation="bilinear")


def _fmt_error(r: QueryRecord) -> str:
    if r.pos_err_m is None or r.rot_err_deg is None:
        return "not localized"
    return f"error {r.pos_err_m:.1f} m, {r.rot_err_deg:.0f}°"


def save_failures(
    path: Path, run: RunData, records: Sequence[QueryRecord],
    images: Mapping[ImageKey, NDArray[np.uint8]], *, empty_text: str = "no failures",
) -> FigureFile:
    """One row per failed query: query image | matched map image | correct map image."""
    size = failures_size(len(records))
    # A fixed grid instead of constrained layout: every row is alike, and solving the
    # layout of many image axes costs more than drawing them.
    fig = _figure(size, constrained=False)
    fig.suptitle(f"{run.label}: worst failures", fontsize=11, y=1 - 8 / size[1], va="top")
    top = 1 - FAILURES_TITLE_PX / size[1]
    fig.subplots_adjust(left=_FAILURES_LEFT, right=0.99, bottom=24 / size[1], top=top, wspace=0.04,
                        hspace=36 / FAILURE_ROW_PX)
    grid = fig.subplots(max(1, len(records)), 3, squeeze=False)
    heads = ["query", "matched map image", "correct map image (nearest)"]
    for j, head in enumerate(heads):
        grid[0][j].set_title(head, fontsize=9)
    for i, r in enumerate(records):
        query_key = (r.gt.camera, r.gt.stamp_ns)
        _tile(grid[i][0], images.get(query_key), "query image not found")
        _tile(grid[i][1], images.get(r.matched) if r.matched else None,
              "not localized" if r.matched is None else "map image not available")
        _tile(grid[i][2], images.get(r.correct) if r.correct else None, "map image not available")
        camera, _, image = r.gt.name.rpartition("/")
        box = grid[i][0].get_position()
        fig.text(0.01, (box.y0 + box.y1) / 2, f"{r.gt.condition}\n{_fmt_error(r)}\n\n{camera}/\n{image}",
                 ha="left", va="center", fontsize=8)
        if r.matched is not None:
            grid[i][1].set_xlabel(f"{r.matched[0]} @ {r.matched[1] / 1e9:.3f} s", fontsize=7)
        if r.correct is not None:
            grid[i][2].set_xlabel(f"{r.correct[0]} @ {r.correct[1] / 1e9:.3f} s", fontsize=7)
    if not records:
        _tile(grid[0][0], None, empty_text)
        grid[0][1].set_axis_off()
        grid[0][2].set_axis_off()
    return _save(fig, path, f"{run.label}: worst failures, query | matched | correct map image")


_OUTCOME_STYLE = {  # outcome: (colour, marker size, label)
    HELPED: ("#1a9850", 30, "helped: right only with the sequence"),
    HURT: ("#d73027", 30, "hurt: right only single frame"),
    RIGHT: ("#9e9e9e", 8, "right either way"),
    WRONG: ("#252525", 8, "wrong either way"),
}


def save_sequence_effect(path: Path, effect: SequenceEffect, mp: MapDB) -> FigureFile:
    """Where a sequence run's place matches differ from the single-frame run's: the query
    ground truth from above and along each query log's time, coloured by outcome."""
    run = effect.run
    map_xyz = np.concatenate([c.positions for c in mp.cameras.values()])
    gt_xyz = np.stack([r.gt.world_from_camera.t_xyz for r in run.records])
    ax0, ax1 = plane_axes(np.concatenate([map_xyz, gt_xyz]))
    fig = _figure(SEQUENCE_EFFECT_PX)
    top, along = fig.subplots(2, 1, height_ratios=(3, 1))
    for cam in mp.cameras.values():
        top.plot(cam.positions[:, ax0], cam.positions[:, ax1], "-", color="#dcdcdc", lw=4,
                 solid_capstyle="round", zorder=1)
    # time along each query log, logs one after the other
    t = np.zeros(len(run.records))
    offset, first = 0.0, {}
    for i, r in enumerate(run.records):
        key = r.gt.log_path
        if key not in first:
            offset = float(t[:i].max()) + 1.0 if i else 0.0
            first[key] = (r.gt.stamp_ns, offset)
        t0, off = first[key]
        t[i] = off + (r.gt.stamp_ns - t0) / 1e9
    outcome = np.asarray(effect.outcome)
    counts = effect.counts()
    for row, name in enumerate((WRONG, RIGHT, HURT, HELPED)):  # the differences drawn last, on top
        colour, size, label = _OUTCOME_STYLE[name]
        sel = outcome == name
        top.scatter(gt_xyz[sel, ax0], gt_xyz[sel, ax1], color=colour, s=size, edgecolors="none",
                    zorder=2 + row, label=f"{label} ({counts[name]})")
        along.scatter(t[sel], np.full(int(sel.sum()), row), color=colour, s=120, marker="|", linewidths=1.2)
    names = "xyz"
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel(f"{names[ax0]} (m)")
    top.set_ylabel(f"{names[ax1]} (m)")
    net = 100.0 * (counts[HELPED] - counts[HURT]) / max(len(run.records), 1)
    top.set_title(f"{run.label} against {effect.base.label}: recall@1 {net:+.1f} points")
    top.grid(True, lw=0.3, alpha=0.5)
    top.legend(loc="best", fontsize=8, framealpha=0.85)
    along.set_yticks(range(4), [WRONG, RIGHT, HURT, HELPED])
    along.set_ylim(-0.7, 3.7)
    along.set_xlabel("query log time (s)" if len(first) == 1 else "query log time (s), logs one after the other")
    along.grid(True, axis="x", lw=0.3, alpha=0.5)
    return _save(fig, path, f"{run.label} against {effect.base.label}: where the sequence helped and hurt")
