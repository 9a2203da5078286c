"""Two runs side by side, rendered by headless Chromium at laptop and desktop widths: no table
box overlaps another table or a figure, no cell spills out of its table or off the page."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from logloc.report import ReportSummary, write_report
from tests.report.browser import run_probe
from tests.report.conftest import Run

# Every table, its cells (by row) and every figure, as page-coordinate boxes.
_PROBE = """<script>
window.addEventListener("load", () => {
  const box = e => { const r = e.getBoundingClientRect();
    return [r.left + scrollX, r.top + scrollY, r.right + scrollX, r.bottom + scrollY]; };
  const tables = [...document.querySelectorAll("table")].map(t => ({
    box: box(t), rows: [...t.rows].map(r => [...r.cells].map(c => ({box: box(c), text: c.textContent})))}));
  const out = {width: innerWidth, scrollWidth: document.documentElement.scrollWidth, tables,
               images: [...document.images].map(i => ({src: i.getAttribute("src"), box: box(i), done: i.complete}))};
  const pre = document.createElement("pre");
  pre.id = "probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""

Box = list[float]


def _overlap(a: Box, b: Box) -> float:
    """Area shared by two boxes (0 when they only touch)."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0.0, w) * max(0.0, h)


def _inside(inner: Box, outer: Box, tol: float = 1.0) -> bool:
    return (inner[0] >= outer[0] - tol and inner[1] >= outer[1] - tol
            and inner[2] <= outer[2] + tol and inner[3] <= outer[3] + tol)


def layout_problems(seen: dict[str, Any]) -> list[str]:
    """What is wrong with a rendered page's layout (empty when it reads well)."""
    problems = []
    width = seen["width"]
    if seen["scrollWidth"] > width + 1:
        problems.append(f"page scrolls sideways: {seen['scrollWidth']} px wide at {width} px")
    tables = seen["tables"]
    for i, t in enumerate(tables):
        if t["box"][2] > width + 1:
            problems.append(f"table {i} ends at {t['box'][2]:.0f} px, beyond the {width} px window")
        for j, u in enumerate(tables[i + 1:], start=i + 1):
            if _overlap(t["box"], u["box"]) > 0:
                problems.append(f"tables {i} and {j} overlap")
        for r, row in enumerate(t["rows"]):
            for c, cell in enumerate(row):
                if not _inside(cell["box"], t["box"]):
                    problems.append(f"table {i} row {r} cell {c} ({cell['text']!r}) spills out of its table")
                for d, other in enumerate(row[c + 1:], start=c + 1):
                    if _overlap(cell["box"], other["box"]) > 1.0:
                        problems.append(f"table {i} row {r}: cells {c} and {d} overlap")
        for img in seen["images"]:
            if _overlap(t["box"], img["box"]) > 0:
                problems.append(f"table {i} overlaps figure {img['src']}")
    images = seen["images"]
    for k, a in enumerate(images):
        if a["box"][2] > width + 1:
            problems.append(f"figure {a['src']} ends beyond the window")
        for b in images[k + 1:]:
            if _overlap(a["box"], b["box"]) > 0:
                problems.append(f"figures {a['src']} and {b['src']} overlap")
    return problems


def test_layout_check_sees_overlapping_tables() -> None:
    """The checker itself: two tables drawn over each other are reported."""
    cell = {"box": [0, 0, 50, 20], "text": "x"}
    seen = {"width": 1400, "scrollWidth": 1400, "images": [],
            "tables": [{"box": [0, 0, 700, 100], "rows": [[cell]]},
                       {"box": [650, 0, 1300, 100], "rows": [[{"box": [660, 0, 720, 20], "text": "y"}]]}]}
    assert layout_problems(seen) == ["tables 0 and 1 overlap"]
    seen["tables"][0]["rows"][0].append({"box": [680, 0, 760, 20], "text": "z"})
    assert "table 0 row 0 cell 1 ('z') spills out of its table" in layout_problems(seen)


@pytest.fixture(scope="module")
def comparison(run: Run, tmp_path_factory: pytest.TempPathFactory) -> ReportSummary:
    """The issue's reproduction: two pose files of one query set, --label single --label seq3."""
    out = tmp_path_factory.mktemp("compare") / "rep"
    return write_report([run.poses, run.half_poses], [run.query], run.map, out,
                        localized=[run.localized, run.localized], labels=["single", "seq3"], worst=2)


@pytest.mark.parametrize("width", [1400, 1920])
def test_two_runs_read_at_laptop_and_desktop_width(comparison: ReportSummary, tmp_path: Path, width: int) -> None:
    folder = tmp_path / "rep"
    shutil.copytree(comparison.folder, folder)
    seen = run_probe(folder / "index.html", _PROBE, tmp_path / "profile", width=width)
    assert seen["width"] == width
    assert seen["tables"], "no table rendered"
    assert all(img["done"] for img in seen["images"]) and len(seen["images"]) == len(comparison.figures)
    assert layout_problems(seen) == []
    # both runs' numbers are on the page, each row saying which run it is
    texts = [[c["text"] for c in row] for t in seen["tables"] for row in t["rows"]]
    assert any("single" in row for row in texts) and any("seq3" in row for row in texts)
