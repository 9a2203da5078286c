"""The generic fleet over every stage: segment runs, localize's kapture and retrieval-pose
outputs, damaged-image counts in fleet summaries, a missing log failing alone."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from logloc import fleet, pipeline
from logloc.distributed import LocalExecutor
from logloc.errors import EXIT_PARTIAL
from logloc.io.posefile import read_poses
from logloc.models.segmentation import PSPNet, Segmenter, preset
from logloc.synth import CLASSES, PALETTE
from tests.hostile.helpers import GARBAGE, run_cli, spec_with
from tests.logfactory import write_log
from tests.test_fleet import dump_mcap, traversal


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    seg = Segmenter(PSPNet(preset("cpu", len(CLASSES))), CLASSES, PALETTE, (48, 32))
    return seg.save(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


@pytest.fixture
def logs(tmp_path: Path) -> list[Path]:
    src = tmp_path / "logs"
    return [write_log(src, "ros2-mcap", traversal(0, n=12), name="t0"),
            write_log(src, "ros1-bag", traversal(1), name="t1")]


def test_fleet_segment_equals_the_pipeline_segmented_or_not(tmp_path: Path, logs: list[Path],
                                                            tiny_checkpoint: Path) -> None:
    ref = pipeline.segment(logs, tmp_path / "ref.mcap", checkpoint=tiny_checkpoint, threads=1)
    s = fleet.segment(logs, tmp_path / "fl.mcap", checkpoint=tiny_checkpoint, threads=1, executor=LocalExecutor())
    assert s.counts() == {"done": 2} and s.result.frames == ref.frames == {"cam0": 20}
    want = dump_mcap(tmp_path / "ref.mcap")
    got = dump_mcap(tmp_path / "fl.mcap")
    assert got["messages"] == want["messages"]
    # segments of 0.5 s: three jobs for the 1.1 s log, two for the 0.7 s one; resumable
    s = fleet.segment(logs, tmp_path / "seg.mcap", checkpoint=tiny_checkpoint, threads=1, segment_s=0.5)
    assert len(s.jobs) == 5 and dump_mcap(tmp_path / "seg.mcap")["messages"] == want["messages"]
    again = fleet.segment(logs, tmp_path / "seg.mcap", checkpoint=tiny_checkpoint, threads=1, segment_s=0.5,
                          resume=True)
    assert again.counts() == {"skipped": 5}
    assert dump_mcap(tmp_path / "seg.mcap")["messages"] == want["messages"]


def test_cli_segment_runs_as_a_fleet(tmp_path: Path, logs: list[Path], tiny_checkpoint: Path,
                                     capfd: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    r = run_cli(capfd, "segment", *logs, "-o", out, "--checkpoint", tiny_checkpoint, "--executor", "local")
    assert r.code == 0, r.err
    assert "segmented cam0: 20" in r.out
    assert (tmp_path / "cli.mcap.run" / "manifest.json").is_file()


def test_fleet_localize_writes_kapture_and_retrieval_poses_as_the_pipeline(tmp_path: Path, logs: list[Path]) -> None:
    pytest.importorskip("kapture")
    mp = tmp_path / "map.mcap"
    pipeline.build_map(logs[:1], mp, method="thumbnail")
    ref = pipeline.localize(logs, mp, tmp_path / "ref.mcap", tmp_path / "ref_kapture", pose_format="kapture",
                            retrieval_poses_path=tmp_path / "ref_retrieval.txt")
    s = fleet.localize(logs, mp, tmp_path / "fl.mcap", tmp_path / "fl_kapture", pose_format="kapture",
                       retrieval_poses_path=tmp_path / "fl_retrieval.txt", executor=LocalExecutor())
    assert s.result.queries == ref.queries
    assert dump_mcap(tmp_path / "fl.mcap") == dump_mcap(tmp_path / "ref.mcap")

    def poses(p: Path) -> dict[str, tuple[float, ...]]:
        return {e.name: (*e.world_from_camera.q_wxyz, *e.world_from_camera.t_xyz) for e in read_poses(p)}

    got, want = poses(tmp_path / "fl_kapture"), poses(tmp_path / "ref_kapture")
    assert got.keys() == want.keys() and len(got) == 20
    assert all(got[k] == pytest.approx(want[k], abs=1e-12) for k in got)
    # the retrieval-only poses, in the same format (a kapture folder)
    got, want = poses(tmp_path / "fl_retrieval.txt"), poses(tmp_path / "ref_retrieval.txt")
    assert got.keys() == want.keys() and all(got[k] == pytest.approx(want[k], abs=1e-12) for k in got)


def test_fleet_summary_counts_damaged_images_and_a_missing_log_fails_alone(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    a = write_log(tmp_path / "a", "ros2-mcap", spec_with(10, {3: GARBAGE}), name="a")
    b = write_log(tmp_path / "b", "ros1-bag", spec_with(10, {1: b"", 2: GARBAGE}), name="b")
    missing = tmp_path / "gone.mcap"
    out = tmp_path / "map.mcap"
    r = run_cli(capfd, "build-map", a, b, missing, "-o", out, "--method", "thumbnail", "--executor", "local")
    assert r.code == EXIT_PARTIAL, r.err
    # the merged summary adds the parts' damaged images, per camera and reason
    assert "3 damaged images skipped (cam0: empty 1, undecodable 2)" in r.out
    assert f"logloc: error: {missing}" in r.err and "2 logs done" in r.err and "1 failed" in r.err
    assert "Traceback" not in r.err and out.is_file()
    s = fleet.build_map([a, b], tmp_path / "m2.mcap", method="thumbnail")
    assert s.result.damaged == {"cam0": {"empty": 1, "undecodable": 2}}
