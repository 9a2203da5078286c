"""logloc.run.run: one entry for a stage object, in this process or as a fleet, same outputs."""

from __future__ import annotations

from pathlib import Path

import pytest

from logloc.errors import UsageError
from logloc.fleet import FleetSummary
from logloc.run import run
from logloc.stages import (
    BuildMapConfig,
    BuildMapStage,
    DescribeConfig,
    DescribeStage,
    DescribeSummary,
    Files,
    LocalizeConfig,
    LocalizeStage,
)
from tests.logfactory import write_log
from tests.test_fleet import dump_mcap, traversal


@pytest.fixture
def logs(tmp_path: Path) -> list[Path]:
    src = tmp_path / "logs"
    return [write_log(src, "ros2-mcap", traversal(0, n=12), name="t0"),
            write_log(src, "ros1-bag", traversal(1), name="t1")]


def test_one_stage_object_gives_the_same_outputs_in_process_and_as_a_fleet(
        tmp_path: Path, logs: list[Path]) -> None:
    stage = DescribeStage(DescribeConfig(method="thumbnail"))
    here = run(stage, logs, tmp_path / "here.mcap")
    assert isinstance(here, DescribeSummary)
    fleet = run(stage, logs, tmp_path / "fleet.mcap", executor="local")
    assert isinstance(fleet, FleetSummary) and fleet.counts() == {"done": 2}
    assert fleet.result.frames == here.frames
    assert dump_mcap(tmp_path / "fleet.mcap") == dump_mcap(tmp_path / "here.mcap")


def test_localize_through_run_with_several_outputs(tmp_path: Path, logs: list[Path]) -> None:
    run(BuildMapStage(BuildMapConfig(method="thumbnail")), logs[:1], tmp_path / "map.mcap")
    stage = LocalizeStage(LocalizeConfig(map_path=tmp_path / "map.mcap", top_k=3))
    here = Files(tmp_path / "l_here.mcap", tmp_path / "p_here.txt")
    run(stage, logs, here)
    fleet = Files(tmp_path / "l_fleet.mcap", tmp_path / "p_fleet.txt")
    summary = run(stage, logs, fleet, segment_s=0.5)  # a fleet run: jobs per 0.5 s of log
    assert len(summary.jobs) > len(logs)
    assert (tmp_path / "p_fleet.txt").read_bytes() == (tmp_path / "p_here.txt").read_bytes()


def test_bad_input_is_refused_before_any_output(tmp_path: Path, logs: list[Path]) -> None:
    stage = DescribeStage(DescribeConfig(method="thumbnail"))
    with pytest.raises(UsageError):
        run(stage, [logs[0], logs[0]], tmp_path / "twice.mcap")
    assert not (tmp_path / "twice.mcap").exists()


# The single-process run reads all its logs as one stream merged by log time; a fleet job reads
# one log. Where an option keeps state from frame to frame (every_n's count, min_distance_m's
# last kept position, a sequence's window), the two differ once logs overlap in time or the
# state reaches over a log's end (docs/architecture.md, "One process and the fleet"). Strict:
# when the single-process path runs per log, these pass and the marks must go.
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="run_once carries subsampling state across logs; a fleet job does not")
@pytest.mark.parametrize("options", [{"every_n": 2}, {"min_distance_m": 0.3}], ids=["every_n", "min_distance"])
def test_single_run_and_fleet_subsample_overlapping_logs_alike(tmp_path: Path, options: dict) -> None:
    src = tmp_path / "logs"
    both = [write_log(src, "ros2-mcap", traversal(1, n=12), name="a"),
            write_log(src, "ros1-mcap", traversal(1, n=12, shift_s=0.05), name="b")]  # overlap in time
    stage = BuildMapStage(BuildMapConfig(method="thumbnail", **options))
    run(stage, both, tmp_path / "here.mcap")
    run(stage, both, tmp_path / "fleet.mcap", executor="local")
    assert dump_mcap(tmp_path / "fleet.mcap")["messages"] == dump_mcap(tmp_path / "here.mcap")["messages"]
