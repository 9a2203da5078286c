"""RayExecutor on a local Ray started here (one session for the module): same map as local."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from logloc import fleet, pipeline
from logloc.cli import main
from tests.distributed.test_executors import setup, task
from tests.logfactory import write_log
from tests.test_fleet import dump_mcap, traversal

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_session() -> Iterator[Any]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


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
