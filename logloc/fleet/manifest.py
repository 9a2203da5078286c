"""The run folder: its lock, ``manifest.json`` (rewritten atomically after every job) and
the checks that let ``--resume`` skip a job whose input and parts are unchanged."""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from logloc.fleet.errors import FleetError
from logloc.io.atomic import atomic_path
from logloc.io.files import content_fingerprint, content_sha256

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
MANIFEST_VERSION = 2  # 2: one config record per stage (logloc.stages); a version-1 run is redone
PARTS = "parts"


# sha256 of a file, or of every file of a rosbag2 folder in name order (logloc.io.files).
sha256 = content_sha256


def read_manifest(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        log.warning("%s: unreadable manifest (%s); starting over", path, err)
        return {}
    if not isinstance(data, dict) or data.get("version") != MANIFEST_VERSION:
        log.warning("%s: manifest of another version; starting over", path)
        return {}
    return data


def write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True), encoding="utf-8")


@contextlib.contextmanager
def locked(run_dir: Path) -> Iterator[None]:
    """Hold the run folder's lock; the kernel drops it when the process dies, even by SIGKILL."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / ".lock").open("w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FleetError(f"{run_dir}: another fleet run is using this run folder", path=run_dir) from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def remove_stale_temps(folder: Path, name_prefix: str = "") -> None:
    """Delete temporary files a killed run left (atomic_path's '.<name>.*.part')."""
    if not folder.is_dir():
        return
    for p in folder.glob(f".{name_prefix}*.part"):
        with contextlib.suppress(OSError):
            p.unlink()
            log.info("removed %s, left by an interrupted run", p)


class Fingerprints:
    """logloc.io.log.content_fingerprint, once per log of a run (its segments share it)."""

    def __init__(self) -> None:
        self._cache: dict[str, str] = {}

    def __call__(self, path: Path) -> str:
        key = str(path)
        if key not in self._cache:
            self._cache[key] = content_fingerprint(path)
        return self._cache[key]


def still_valid(rec: dict[str, Any], log_path: Path, part_files: list[str], stat: dict[str, Any],
                fingerprint: Fingerprints) -> bool:
    """A recorded job counts as done when its input is unchanged and its parts are intact."""
    if rec.get("status") != "done" or not stat:
        return False
    recorded = rec.get("input", {})
    if any(recorded.get(k) != v for k, v in stat.items()):
        return False
    # Size and mtime can survive a rewrite: the content must match too (CRCs where the log
    # has them, else its bytes).
    if recorded.get("fingerprint") != fingerprint(log_path):
        return False
    outputs: dict[str, str] = rec.get("outputs", {})
    if any(f not in outputs for f in part_files):
        return False
    for path, sha in outputs.items():
        p = Path(path)
        if not p.is_file() or sha256(p) != sha:
            return False
    return True
