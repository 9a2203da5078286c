"""The report's PNGs: real images of the declared size, and the data they are drawn from."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from logloc.evaluation.ground_truth import read_ground_truth
from logloc.mapdb import load_map
from logloc.report import ReportSummary, write_report
from logloc.report.data import (
    map_source_logs,
    nearest_map_image,
    score_run,
    worst_failures,
)
from logloc.report.figures import (
    CURVES_PX,
    FAILURE_ROW_PX,
    FAILURES_TITLE_PX,
    TRAJECTORY_PX,
    failures_size,
    plane_axes,
)
from tests.report.conftest import Run


def _check_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    assert (img.shape[1], img.shape[0]) == size
    # A drawn figure, not a blank canvas: many distinct colours and real contrast.
    assert img.std() > 10
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    return img


def test_pngs_are_images_of_the_declared_size(report: ReportSummary) -> None:
    by_name = {f.name: f for f in report.figures}
    assert set(by_name) == {"run1_curves.png", "run1_trajectory.png", "run1_failures.png"}
    _check_png(report.folder / "run1_curves.png", CURVES_PX)
    _check_png(report.folder / "run1_trajectory.png", TRAJECTORY_PX)
    _check_png(report.folder / "run1_failures.png", failures_size(2))
    for f in report.figures:
        img = cv2.imread(str(report.folder / f.name))
        assert (img.shape[1], img.shape[0]) == (f.width, f.height)


def test_failure_strip_shows_the_query_and_map_images(report: ReportSummary) -> None:
    """Each tile holds a photo: its middle is far from the flat grey of a missing image."""
    img = _check_png(report.folder / "run1_failures.png", failures_size(2))
    w, _ = failures_size(2)
    top = FAILURES_TITLE_PX + 40
    for row in range(2):
        y = top + row * FAILURE_ROW_PX
        for col in range(3):
            x = int(w * (0.2 + 0.263 * (col + 0.5)))
            tile = img[y : y + 100, x - 40 : x + 40]
            assert tile.std() > 15, f"row {row} tile {col} looks empty"


def test_missing_map_logs_give_placeholders_and_a_warning(
    run: Run, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="logloc"):
        write_report(
            [run.poses], [run.query], run.map, tmp_path / "rep", map_logs=[tmp_path / "gone.mcap"], worst=1,
        )
    assert "gone.mcap" in caplog.text
    _check_png(tmp_path / "rep" / "run1_failures.png", failures_size(1))


def test_plane_axes_find_the_ground_plane() -> None:
    rng = np.random.default_rng(0)
    z_up = np.column_stack([rng.uniform(0, 100, 50), rng.uniform(0, 80, 50), rng.uniform(1.5, 1.7, 50)])
    assert plane_axes(z_up) == (0, 1)
    y_up = z_up[:, [0, 2, 1]]
    assert plane_axes(y_up) == (0, 2)


def test_worst_failures_put_missing_first_then_largest_error(run: Run) -> None:
    mp = load_map(run.map)
    truth = read_ground_truth([run.query])
    data = score_run("half", run.half_poses, truth, mp)
    worst = worst_failures(data, 100, 5.0, 10.0)
    missing = [r for r in worst if r.pos_err_m is None]
    assert len(missing) == len(truth) - len(truth) // 2
    assert worst[: len(missing)] == missing
    errors = [r.pos_err_m for r in worst[len(missing) :]]
    assert errors == sorted(errors, reverse=True)  # type: ignore[type-var]
    assert all(e is not None and (e > 5.0 or r.rot_err_deg > 10.0)  # type: ignore[operator]
               for e, r in zip(errors, worst[len(missing) :], strict=True))
    assert len(worst_failures(data, 2, 5.0, 10.0)) == 2


def test_matched_image_without_localized_log_is_the_map_image_at_the_estimate(run: Run) -> None:
    mp = load_map(run.map)
    truth = read_ground_truth([run.query])
    with_loc = score_run("a", run.poses, truth, mp, [run.localized])
    without = score_run("b", run.poses, truth, mp)
    assert [r.matched for r in with_loc.records] == [r.matched for r in without.records]
    cam = mp.cameras["cam0"]
    i = 3
    assert nearest_map_image(mp, "cam0", cam.world_from_camera(i)) == ("cam0", int(cam.stamps_ns[i]))


def test_map_sources_resolve_relative_to_the_map_folder(run: Run, tmp_path: Path) -> None:
    mp = load_map(run.map)
    assert map_source_logs(mp) == [run.map_log]
    moved = dataclasses.replace(
        mp, path=run.folder / "map.mcap", meta={**mp.meta, "sources": [{"path": "logs/" + run.map_log.name}]}
    )
    found = map_source_logs(moved)
    assert [p.resolve() for p in found] == [run.map_log.resolve()]
    lost = dataclasses.replace(mp, path=tmp_path / "map.mcap", meta={**mp.meta, "sources": [{"path": "nowhere.mcap"}]})
    assert map_source_logs(lost) == []


def test_trajectory_view_stays_on_the_map_with_an_absurd_estimate(run: Run, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from logloc.report import figures

    lines = run.poses.read_text().splitlines()
    name, *vals = lines[0].split()
    vals[4] = "4.5e14"  # tx of camera_from_world: the camera centre ~4.5e14 m away
    absurd = tmp_path / "absurd.txt"
    absurd.write_text("\n".join([" ".join([name, *vals]), *lines[1:]]) + "\n")
    mp = load_map(run.map)
    data = score_run("absurd", absurd, read_ground_truth([run.query]), mp)
    seen: list[object] = []
    monkeypatch.setattr(figures, "_save", lambda fig, path, alt: seen.append(fig))
    figures.save_trajectory(tmp_path / "t.png", data, mp)
    (ax, *_) = seen[0].axes  # type: ignore[attr-defined]
    span = max(abs(v) for v in (*ax.get_xlim(), *ax.get_ylim()))
    extent = float(np.abs(np.concatenate([c.positions for c in mp.cameras.values()])).max())
    assert span < 3 * extent + 10  # the map's scale, not the outlier's
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("beyond the view" in t and "(1)" in t for t in labels)
