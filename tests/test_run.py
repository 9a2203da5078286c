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


# Both drivers run one job per log: where an option keeps state from frame to frame (every_n's
# count, min_distance_m's last kept position), two logs that overlap in time are each
# subsampled on their own, alike in one process and in a fleet (docs/architecture.md).
@pytest.mark.parametrize("options", [{"every_n": 2}, {"min_distance_m": 0.3}], ids=["every_n", "min_distance"])
def test_single_run_and_fleet_subsample_overlapping_logs_alike(tmp_path: Path, options: dict) -> None:
    src = tmp_path / "logs"
    both = [write_log(src, "ros2-mcap", traversal(1, n=12), name="a"),
            write_log(src, "ros1-mcap", traversal(1, n=12, shift_s=0.05), name="b")]  # overlap in time
    stage = BuildMapStage(BuildMapConfig(method="thumbnail", **options))
    run(stage, both, tmp_path / "here.mcap")
    run(stage, both, tmp_path / "fleet.mcap", executor="local")
    assert dump_mcap(tmp_path / "fleet.mcap")["messages"] == dump_mcap(tmp_path / "here.mcap")["messages"]


def test_single_run_and_fleet_sequences_of_overlapping_logs_alike(tmp_path: Path) -> None:
    """A --sequence window never spans two query logs, in one process as in a fleet."""
    src = tmp_path / "logs"
    mp_log = write_log(src, "ros2-mcap", traversal(1, n=12), name="m")
    queries = [write_log(src, "ros2-mcap", traversal(1, n=12), name="a"),
               write_log(src, "ros1-mcap", traversal(1, n=12, shift_s=0.05), name="b")]
    run(BuildMapStage(BuildMapConfig(method="thumbnail")), [mp_log], tmp_path / "map.mcap")
    stage = LocalizeStage(LocalizeConfig(map_path=tmp_path / "map.mcap", sequence=3, two_sided=True,
                                         name_by="log", log_names={str(q): q.stem for q in queries}))
    here, there = tmp_path / "here", tmp_path / "fleet"
    run(stage, queries, Files(here.with_suffix(".mcap"), here.with_suffix(".txt")))
    run(stage, queries, Files(there.with_suffix(".mcap"), there.with_suffix(".txt")), executor="local")
    assert dump_mcap(there.with_suffix(".mcap"))["messages"] == dump_mcap(here.with_suffix(".mcap"))["messages"]
    assert there.with_suffix(".txt").read_bytes() == here.with_suffix(".txt").read_bytes()
