"""The executor registry and LocalExecutor: setup once, one outcome per job, failures alone."""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import pytest

from logloc.distributed import LocalExecutor, Outcome, available_executors, create_executor
from logloc.errors import LogReadError, UsageError

SETUPS: list[Any] = []


def setup(payload: Any) -> dict[str, Any]:
    SETUPS.append(payload)
    return {"scale": payload}


def task(ctx: dict[str, Any], job: int) -> int:
    if job == 3:
        raise LogReadError("log3.mcap: corrupt")
    if job == 4:
        raise ZeroDivisionError("a bug")
    return int(ctx["scale"] * job)


def token_setup(payload: int) -> dict[str, Any]:
    """A context that names the setup call that made it (Ray actors run in other processes)."""
    return {"scale": payload, "token": uuid.uuid4().hex}


def shared_task(ctx: dict[str, Any], job: int, shared: int) -> tuple[str | None, int]:
    if job == 3:
        raise LogReadError("log3.mcap: corrupt")
    if job == 4:
        raise ZeroDivisionError("a bug")
    if job == 99:
        os._exit(1)  # the worker process dies (Ray tests only)
    return ctx.get("token"), int(ctx["scale"] * job + shared)


def values(outcomes: list[Outcome]) -> list[int | None]:
    """Each job's number (None where it failed), in job order."""
    return [o.result[1] if o.ok else None for o in sorted(outcomes, key=lambda o: o.index)]


def test_registry_lists_choices() -> None:
    assert available_executors() == ["local", "ray"]
    assert isinstance(create_executor("local"), LocalExecutor)
    with pytest.raises(UsageError, match="unknown executor 'spark'; choose one of: local, ray"):
        create_executor("spark")


def test_local_executor_sets_up_once_and_isolates_failures() -> None:
    SETUPS.clear()
    outcomes = list(LocalExecutor().run(setup, 10, task, [1, 2, 3, 4, 5]))
    assert SETUPS == [10]
    assert [o.index for o in outcomes] == [0, 1, 2, 3, 4]
    assert [o.result for o in outcomes if o.ok] == [10, 20, 50]
    bad, bug = outcomes[2], outcomes[3]
    assert bad.bad_input and bad.error == "log3.mcap: corrupt" and bad.error_type == "LogReadError"
    assert not bug.bad_input and "ZeroDivisionError" in (bug.traceback or "")


def test_no_jobs_no_setup() -> None:
    SETUPS.clear()
    assert list(LocalExecutor().run(setup, 1, task, [])) == []
    assert SETUPS == []


def test_local_session_sets_up_once_for_many_maps() -> None:
    SETUPS.clear()
    with LocalExecutor().session(setup, 10) as session:
        assert list(session.map(shared_task, [])) == []
        assert SETUPS == []  # workers set up on the first map with jobs
        first = list(session.map(shared_task, [1, 2, 3, 4], shared=5))
        second = list(session.map(shared_task, [5, 1], shared=7))
    assert SETUPS == [10]
    assert values(first) == [15, 25, None, None]
    assert values(second) == [57, 17]
    assert first[2].bad_input and first[2].error == "log3.mcap: corrupt"
    assert not first[3].bad_input and "ZeroDivisionError" in (first[3].traceback or "")
    with pytest.raises(RuntimeError, match="closed executor session"):
        list(session.map(shared_task, [1], shared=0))


def test_unreachable_ray_address_fails_fast(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray")
    import socket
    import time

    from logloc.cli import main
    from tests.logfactory import simple_spec, write_log

    with socket.socket() as s:  # a port nothing listens on once this socket is closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = write_log(tmp_path, "ros2-mcap", simple_spec(2))
    t0 = time.monotonic()
    code = main(["describe", str(log), "-o", str(tmp_path / "d.mcap"), "--method", "thumbnail",
                 "--address", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2 and time.monotonic() - t0 < 30
    assert f"cannot reach Ray at 127.0.0.1:{port}" in err and "Traceback" not in err
    assert not (tmp_path / "d.mcap").exists()
