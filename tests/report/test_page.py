"""The report page: figures referenced, the table, several runs, atomic folder, CLI errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from logloc.cli import main
from logloc.errors import MapError, UsageError
from logloc.io.posefile import PoseFileError
from logloc.report import ReportSummary, write_report
from logloc.report.data import run_labels
from logloc.report.page import MARKER_NAME
from tests.report.conftest import Run


def _srcs(page: str) -> list[str]:
    return re.findall(r'<img [^>]*src="([^"]+)"', page)


def test_page_references_every_figure_and_holds_the_table(report: ReportSummary) -> None:
    out = report.folder
    assert report.path == out / "index.html"
    page = report.path.read_text()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert sorted(_srcs(page)) == pngs and len(pngs) == 3
    for f in report.figures:
        assert f'src="{f.name}" width="{f.width}" height="{f.height}"' in page
    # Self-contained: nothing is fetched from elsewhere.
    assert "http://" not in page and "https://" not in page and "<script" not in page
    table = page[page.index('<table class="eval">') : page.index("</table>")]
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", table, flags=re.S)
    cells = [re.findall(r"<t[dh]>(.*?)</t[dh]>", r) for r in rows]
    assert cells[0][:3] == ["condition", "queries", "localized"]
    assert [c[0] for c in cells[1:]] == ["sunny", "all"]
    assert cells[-1][1] == "12" and cells[-1][2] == "12"
    data = json.loads((out / "report.json").read_text())
    recall = data["runs"][0]["evaluation"]["groups"][-1]["recall@10"]
    assert recall is not None
    assert f"{100 * recall:.1f}" in cells[-1]  # the table shows the same numbers


def test_several_runs_side_by_side(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    summary = write_report(
        [run.poses, run.half_poses], [run.query], run.map, out, labels=["full", "half <b>"], worst=1,
    )
    page = summary.path.read_text()
    assert summary.runs == ["full", "half <b>"]
    assert len(_srcs(page)) == 6 and page.count('<table class="eval">') == 1
    assert "<td>half &lt;b&gt;</td>" in page  # one combined table, a row per run
    assert "half &lt;b&gt;" in page and "half <b>" not in page  # labels are escaped
    groups = [r["evaluation"]["groups"][-1] for r in json.loads((out / "report.json").read_text())["runs"]]
    assert groups[0]["localized"] == 12 and groups[1]["localized"] == 6


def test_default_labels_are_file_stems_made_unique(tmp_path: Path) -> None:
    assert run_labels(["a/poses.txt", "b/lambda.txt"], None) == ["poses", "lambda"]
    assert run_labels(["a/poses.txt", "b/poses.txt"], None) == ["a/poses", "b/poses"]
    assert run_labels(["poses.txt", "poses.txt"], None) == ["1: poses", "2: poses"]
    with pytest.raises(UsageError, match="--label"):
        run_labels(["a.txt"], ["x", "y"])


def test_rewrites_an_earlier_report_but_refuses_other_folders(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    write_report([run.poses], [run.query], run.map, out, worst=0)
    (out / "stale.png").write_bytes(b"old")
    write_report([run.poses], [run.query], run.map, out, worst=0)
    assert not (out / "stale.png").exists() and (out / MARKER_NAME).is_file()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(UsageError, match="not a logloc report"):
        write_report([run.poses], [run.query], run.map, other)
    assert [p.name for p in other.iterdir()] == ["notes.txt"]
    with pytest.raises(UsageError, match="input"):
        write_report([run.poses], [run.query], run.map, run.folder)


def test_bad_input_leaves_nothing_behind(run: Run, tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("cam0/1.jpg 1 0 0\n")
    with pytest.raises(PoseFileError):
        write_report([bad], [run.query], run.map, tmp_path / "rep")
    with pytest.raises(MapError):
        write_report([run.poses], [run.query], run.query, tmp_path / "rep")
    with pytest.raises(UsageError, match="--localized"):
        write_report([run.poses, run.half_poses], [run.query], run.map, tmp_path / "rep", localized=[run.localized])
    assert list(tmp_path.iterdir()) == [bad]


def test_cli_report_prints_the_page_and_fails_in_one_line(
    run: Run, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rep"
    args = ["report", str(run.poses), "--gt", str(run.query), "--map", str(run.map), "-o", str(out)]
    assert main([*args, "--localized", str(run.localized), "--worst", "1"]) == 0
    assert capsys.readouterr().out.strip() == str(out / "index.html")
    assert main(["report", str(run.poses), "--gt", str(run.query), "--map", str(tmp_path / "no.mcap"), "-o", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no.mcap" in err[0]
    assert not (tmp_path / "r2").exists()
