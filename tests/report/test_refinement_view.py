"""The report's refined vs retrieval-only view, read from the localized log's refinement fields."""

from __future__ import annotations

import json
import logging
import re
import statistics
from pathlib import Path

import pytest

from logloc.evaluation import to_json
from logloc.evaluation.ground_truth import read_ground_truth
from logloc.io.mcap_logloc import read_localizations
from logloc.mapdb import load_map
from logloc.pipeline import evaluate, localize
from logloc.report import write_report
from logloc.report.data import score_run
from tests.report.conftest import Run


def _section(page: str, title: str) -> str:
    start = page.index(f"<h2>{title}</h2>")
    return page[start: page.index("<h2>", start + 4)]


def test_retrieval_only_column_equals_the_retrieval_pose_file(run: Run, tmp_path: Path) -> None:
    """The retrieval-only poses the report derives from the localized log and the map are
    exactly the ones localize --retrieval-poses wrote for the same run."""
    mp = load_map(run.map)
    truth = read_ground_truth([run.query])
    data = score_run("r", run.poses, truth, mp, [run.localized])
    assert data.retrieval is not None and data.refinement_table is not None
    from_file = score_run("f", run.retrieval_poses, truth, mp)
    for derived, written in zip(data.retrieval.records, from_file.records, strict=True):
        assert derived.est_world_from_camera is not None and written.est_world_from_camera is not None
        assert derived.est_world_from_camera.allclose(written.est_world_from_camera, atol=1e-9)
    assert to_json(data.retrieval.table)["groups"] == to_json(evaluate(run.retrieval_poses, [run.query], localized=[run.localized]))["groups"]
    locs = read_localizations([run.localized])
    n_refined = sum(bool(v.refined) for v in locs.values())
    assert n_refined >= 1  # the fixture's map holds local features, so some queries are refined
    row = data.refinement_table.filter(data.refinement_table["condition"] == "all").to_dicts()[0]
    assert row["queries"] == len(truth) and row["refined"] == n_refined
    assert row["closer"] + row["farther"] <= n_refined
    assert row["median_inliers"] == pytest.approx(statistics.median(v.inliers for v in locs.values() if v.refined))
    # a refined query's record differs from its retrieval-only one; an unrefined one does not
    for r, q in zip(data.records, data.retrieval.records, strict=True):
        assert r.refinement is not None
        same = r.est_world_from_camera is not None and q.est_world_from_camera is not None and \
            r.est_world_from_camera.allclose(q.est_world_from_camera, atol=1e-9)
        assert same != r.refinement.refined


def test_page_shows_refined_and_retrieval_only_side_by_side(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    summary = write_report([run.poses], [run.query], run.map, out, localized=[run.localized], worst=0,
                           labels=["sift"])
    page = summary.path.read_text()
    section = _section(page, "Refined vs retrieval-only")
    side_by_side = section[: section.index("<h3>")]
    rows = [re.findall(r"<td>(.*?)</td>", r) for r in re.findall(r"<tr[^>]*>(.*?)</tr>", side_by_side, flags=re.S)]
    assert [r[1] for r in rows if r and r[0] == "all"] == ["sift"]
    assert [r[1] for r in rows if len(r) > 1 and r[0] in ("", "all")][-2:] == ["sift", "sift: retrieval only"]
    data = json.loads((out / "report.json").read_text())["runs"][0]
    assert data["retrieval_only"]["groups"] == to_json(evaluate(run.retrieval_poses, [run.query], localized=[run.localized]))["groups"]
    n_refined = sum(bool(v.refined) for v in read_localizations([run.localized]).values())
    assert data["refinement"][-1]["condition"] == "all" and data["refinement"][-1]["refined"] == n_refined
    outcome = section[section.index("<h3>Refinement outcome</h3>"):]
    assert f"<td>{n_refined}</td>" in outcome
    # without a localized log the report has no refinement outcome to read
    plain = write_report([run.poses], [run.query], run.map, tmp_path / "plain", worst=0)
    assert "<h2>Refined vs retrieval-only</h2>" not in plain.path.read_text()


def test_unrefined_run_has_retrieval_only_equal_to_it(run: Run, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    localize([run.query], run.map, tmp_path / "n.mcap", tmp_path / "n.txt", refine="none")
    truth = read_ground_truth([run.query])
    with caplog.at_level(logging.WARNING):
        data = score_run("n", tmp_path / "n.txt", truth, load_map(run.map), [tmp_path / "n.mcap"])
    assert data.retrieval is not None and data.refinement_table is not None
    assert to_json(data.retrieval.table)["groups"] == to_json(data.table)["groups"]
    assert data.refinement_table["refined"].to_list()[-1] == 0
    assert "pose-from" not in caplog.text  # unrefined poses are their best map image's: top1


def test_other_pose_from_is_said(run: Run, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    localize([run.query], run.map, tmp_path / "w.mcap", tmp_path / "w.txt", refine="none", pose_from="ewb")
    with caplog.at_level(logging.WARNING):
        score_run("w", tmp_path / "w.txt", read_ground_truth([run.query]), load_map(run.map), [tmp_path / "w.mcap"])
    assert "--pose-from other than top1" in caplog.text
