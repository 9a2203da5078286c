"""A small localized synthetic run shared by the report tests (built once per session)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from logloc.pipeline import build_map, localize
from logloc.report import ReportSummary, write_report
from logloc.synth import SynthConfig, generate


@dataclass(frozen=True)
class Run:
    """Synthetic logs, their thumbnail map, a localized log and its pose file."""

    folder: Path
    map_log: Path
    query: Path
    map: Path
    localized: Path
    poses: Path
    half_poses: Path  # the first half of the pose file: the rest count as not localized
    retrieval_poses: Path  # localize --retrieval-poses of the same run


@pytest.fixture(scope="session")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    folder = tmp_path_factory.mktemp("report_run")
    config = SynthConfig(frames=12, width=160, height=120, query_conditions=("sunny",))
    paths = generate(folder / "logs", config)
    map_log = next(p for p in paths if p.name.startswith("map_"))
    query = next(p for p in paths if p.name.startswith("query_"))
    build_map([map_log], folder / "map.mcap", method="thumbnail")
    localize([query], folder / "map.mcap", folder / "loc.mcap", folder / "poses.txt",
             retrieval_poses_path=folder / "retrieval.txt")
    lines = (folder / "poses.txt").read_text().splitlines()
    (folder / "half.txt").write_text("\n".join(lines[: len(lines) // 2]) + "\n")
    return Run(folder, map_log, query, folder / "map.mcap", folder / "loc.mcap", folder / "poses.txt", folder / "half.txt",
               folder / "retrieval.txt")


@pytest.fixture(scope="session")
def report(run: Run, tmp_path_factory: pytest.TempPathFactory) -> ReportSummary:
    """The report of ``run`` with its localized log, two failures shown (read-only)."""
    out = tmp_path_factory.mktemp("report") / "rep"
    return write_report([run.poses], [run.query], run.map, out, localized=[run.localized], worst=2)
