"""The report and `logloc evaluate` read ground truth and match pose files by one rule."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from logloc.cli import main
from logloc.evaluation.ground_truth import Estimates, read_ground_truth
from logloc.io.posefile import read_poses
from logloc.mapdb import load_map
from logloc.pipeline import evaluate, localize
from logloc.report.data import score_run
from tests.report.conftest import Run


@pytest.mark.parametrize("fmt", ["vl", "tum"])
def test_report_scores_a_pose_file_as_evaluate_does(run: Run, tmp_path: Path, fmt: str) -> None:
    poses = tmp_path / f"poses_{fmt}.txt"
    localize([run.query], run.map, tmp_path / f"loc_{fmt}.mcap", poses, pose_format=fmt)
    if fmt == "tum":  # one camera: one TUM file, its lines name no camera
        assert [e.camera for e in read_poses(poses)] == [""] * 12
    truth = read_ground_truth([run.query])
    data = score_run(fmt, poses, truth, load_map(run.map))
    table = evaluate(poses, [run.query])
    # every query found its line (before the one reader, the report found none of a TUM file's)
    assert data.table.filter(data.table["condition"] == "all")["localized"].to_list() == [12]
    assert data.table.drop([c for c in data.table.columns if c.startswith("recall")]).equals(
        table.drop([c for c in table.columns if c.startswith("recall")]))
    assert sum(r.est_world_from_camera is not None for r in data.records) == 12


def test_cli_report_of_a_tum_file_shows_every_query_localized(run: Run, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    poses = tmp_path / "poses.tum"
    localize([run.query], run.map, tmp_path / "loc.mcap", poses, pose_format="tum")
    assert main(["-q", "evaluate", str(poses), "--gt", str(run.query), "--json"]) == 0
    ev = {g["condition"]: g for g in json.loads(capsys.readouterr().out)["groups"]}
    assert main(["-q", "report", str(poses), "--gt", str(run.query), "--map", str(run.map),
                 "-o", str(tmp_path / "rep")]) == 0
    html = (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")
    assert ev["all"]["localized"] == 12
    # the page's row for all queries: 12 queries, 12 localized (it said 0 before the one reader)
    assert '<tr class="all"><td>all</td><td>12</td><td>12</td>' in html


def test_estimates_match_by_camera_or_by_stamp_alone(run: Run) -> None:
    truth = read_ground_truth([run.query])
    g = truth[0]
    named = Estimates(e for e in read_poses(run.poses))
    assert named.get(g) is not None and named.unmatched(truth) == 0
    from logloc.io.posefile import PoseFileEntry

    anonymous = Estimates([PoseFileEntry("", g.stamp_ns, g.world_from_camera)])
    assert anonymous.get(g) is g.world_from_camera and anonymous.get(truth[1]) is None
    other_camera = Estimates([PoseFileEntry("cam9", g.stamp_ns, g.world_from_camera)])
    assert other_camera.get(g) is None and other_camera.unmatched(truth) == 1
