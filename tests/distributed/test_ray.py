"""RayExecutor on a local Ray (tests/conftest.py ray_session): same map as local; sessions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from logloc import fleet, pipeline
from logloc.cli import main
from tests.distributed.test_executors import setup, shared_task, task, token_setup, values
from tests.logfactory import write_log
from tests.test_fleet import dump_mcap, traversal

ray = pytest.importorskip("ray")


def test_ray_executor_outcomes(ray_session: Any) -> None:
    from logloc.distributed import create_executor

    ex = create_executor("ray")
    outcomes = sorted(ex.run(setup, 10, task, [1, 2, 3, 4, 5]), key=lambda o: o.index)
    ex.close()  # a Ray it did not start is left running
    assert ray_session.is_initialized()
    assert [o.result for o in outcomes if o.ok] == [10, 20, 50]
    assert outcomes[2].bad_input and outcomes[2].error == "log3.mcap: corrupt"
    assert not outcomes[3].bad_input


def test_same_map_from_local_and_ray(ray_session: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "logs"
    logs = [write_log(src, "ros2-mcap", traversal(0), name="t0"),
            write_log(src, "ros1-bag", traversal(1), name="t1"),
            write_log(src, "ros1-mcap", traversal(1, shift_s=0.05), name="t2")]
    bad = src / "bad.mcap"
    bad.write_bytes(logs[0].read_bytes()[:1500])
    local = fleet.build_map(logs, tmp_path / "local.mcap", method="thumbnail", executor="local")
    assert not local.partial
    code = main(["build-map", *map(str, [logs[0], bad, *logs[1:]]), "-o", str(tmp_path / "ray.mcap"),
                 "--method", "thumbnail", "--executor", "ray"])
    assert code == fleet.EXIT_PARTIAL
    assert "bad.mcap" in capsys.readouterr().err
    pipeline.build_map(logs, tmp_path / "ref.mcap", method="thumbnail")
    ref = dump_mcap(tmp_path / "ref.mcap")
    assert dump_mcap(tmp_path / "local.mcap") == ref
    assert dump_mcap(tmp_path / "ray.mcap") == ref


def test_segmented_long_log_on_ray_equals_the_pipeline(ray_session: Any, tmp_path: Path) -> None:
    # one long log cut into time segments spreads over the actors; the map is unchanged
    logs = [write_log(tmp_path, "ros2-mcap", traversal(0, n=30), name="long"),
            write_log(tmp_path, "ros1-bag", traversal(0, n=30, shift_s=0.33), name="long2")]
    s = fleet.build_map(logs, tmp_path / "ray.mcap", method="thumbnail", executor="ray", segment_s=0.6)
    assert len(s.jobs) == 10 and s.counts() == {"done": 10}
    pipeline.build_map(logs, tmp_path / "ref.mcap", method="thumbnail")
    assert dump_mcap(tmp_path / "ray.mcap") == dump_mcap(tmp_path / "ref.mcap")


def test_segment_stage_on_ray_equals_the_pipeline(ray_session: Any, tmp_path: Path) -> None:
    # segment is a stage like the others: its fleet run on Ray actors (the checkpoint goes to
    # each actor by path) writes the single-process output message for message
    import torch

    from logloc.models.segmentation import PSPNet, Segmenter, preset
    from logloc.synth import CLASSES, PALETTE

    torch.manual_seed(0)
    ckpt = Segmenter(PSPNet(preset("cpu", len(CLASSES))), CLASSES, PALETTE, (48, 32)).save(tmp_path / "tiny.pt")
    logs = [write_log(tmp_path, "ros2-mcap", traversal(0, n=12), name="a"),
            write_log(tmp_path, "ros1-bag", traversal(1), name="b")]
    s = fleet.segment(logs, tmp_path / "ray.mcap", checkpoint=ckpt, threads=1, executor="ray", segment_s=0.5)
    assert s.counts() == {"done": 5} and s.result.frames == {"cam0": 20}
    pipeline.segment(logs, tmp_path / "ref.mcap", checkpoint=ckpt, threads=1)
    assert dump_mcap(tmp_path / "ray.mcap")["messages"] == dump_mcap(tmp_path / "ref.mcap")["messages"]


def test_ray_session_keeps_its_actors_across_maps(ray_session: Any) -> None:
    from logloc.distributed.ray_executor import RayExecutor

    ex = RayExecutor(num_workers=2)
    with ex.session(token_setup, 10) as session:
        first = list(session.map(shared_task, [1, 2, 3, 4], shared=5))
        second = list(session.map(shared_task, [5, 1], shared=7))
    ex.close()
    assert values(first) == [15, 25, None, None]
    assert values(second) == [57, 17]
    # Two actors, each set up once: a setup per map call would show up to four tokens.
    assert len({o.result[0] for o in first + second if o.ok}) == 2
    bad, bug = sorted(first, key=lambda o: o.index)[2:]
    assert bad.bad_input and bad.error == "log3.mcap: corrupt"
    assert not bug.bad_input and "ZeroDivisionError" in (bug.traceback or "")


def test_ray_session_replaces_a_dead_actor(ray_session: Any) -> None:
    from logloc.distributed.ray_executor import RayExecutor

    with RayExecutor(num_workers=1).session(token_setup, 10) as session:
        out = sorted(session.map(shared_task, [1, 99, 2], shared=0), key=lambda o: o.index)
        assert values(out) == [10, None, 20]
        assert out[1].error is not None and out[1].error.startswith("ray worker failed")
        assert not out[1].bad_input
        assert out[0].result[0] != out[2].result[0]  # the fresh actor ran setup again
        again = list(session.map(shared_task, [3, 1], shared=1))
        assert values(again) == [None, 11]
        assert again[-1].result[0] == out[2].result[0]  # and is kept for the next map
        # A caller that stops reading early leaves no busy actor behind.
        early = session.map(shared_task, [1, 2], shared=0)
        next(early)
        early.close()
        assert values(list(session.map(shared_task, [2], shared=0))) == [20]
