"""The report page opened in headless Chromium: every figure loads at its size (slow)."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from logloc.report import ReportSummary
from tests.report.browser import chromium

# Written into a copy of the page: after load, lists each image's load state and size.
_PROBE = """<script>
window.addEventListener("load", () => {
  const seen = [...document.images].map(i => [i.getAttribute("src"), i.complete, i.naturalWidth, i.naturalHeight]);
  const pre = document.createElement("pre");
  pre.id = "imgcheck";
  pre.textContent = JSON.stringify(seen);
  document.body.appendChild(pre);
});
</script>"""


@pytest.mark.slow
def test_every_figure_renders_in_headless_chromium(report: ReportSummary, tmp_path: Path) -> None:
    browser = chromium()
    folder = tmp_path / "rep"
    shutil.copytree(report.folder, folder)
    page = (folder / "index.html").read_text()
    (folder / "check.html").write_text(page.replace("</body>", _PROBE + "</body>"))
    cmd = [
        browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
        f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
        (folder / "check.html").as_uri(),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    found = re.search(r'<pre id="imgcheck">(.*?)</pre>', done.stdout, flags=re.S)
    assert found, f"probe did not run; DOM starts {done.stdout[:500]!r}"
    seen = {src: (complete, w, h) for src, complete, w, h in json.loads(html.unescape(found[1]))}
    assert set(seen) == {f.name for f in report.figures}
    for f in report.figures:
        assert seen[f.name] == (True, f.width, f.height), f.name
    assert "<td>sunny</td>" in done.stdout  # the table is in the rendered DOM
