"""Headless Chromium for the report tests: find it (skip without one, fail in CI), load a page."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest


def chromium() -> str:
    """The Chromium binary; the test skips where none is installed, except in CI (CI=true),
    where .ci/run installs Debian's ``chromium`` and a missing browser is a failure."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail("CI=true but chromium is not installed (.ci/run installs Debian's 'chromium')")
    pytest.skip("chromium is not installed (Debian package 'chromium')")


def run_probe(page: Path, probe: str, profile: Path, *, width: int = 1400, height: int = 1000) -> Any:
    """Load a copy of ``page`` with ``probe`` (a script that writes JSON into <pre id="probe">
    once the page has loaded) at ``width`` x ``height`` CSS px; the parsed JSON."""
    check = page.with_name(f"probe-{width}.html")
    check.write_text(page.read_text(encoding="utf-8").replace("</body>", probe + "</body>"), encoding="utf-8")
    cmd = [
        chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
        "--hide-scrollbars", f"--window-size={width},{height}", "--force-device-scale-factor=1",
        f"--user-data-dir={profile}", "--virtual-time-budget=10000", "--dump-dom", check.as_uri(),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    found = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, flags=re.S)
    assert found, f"probe did not run; DOM starts {done.stdout[:500]!r}"
    return json.loads(html.unescape(found[1]))
