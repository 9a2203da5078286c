"""The executor registry and LocalExecutor: setup once, one outcome per job, failures alone."""

from __future__ import annotations

from typing import Any

import pytest

from logloc.distributed import LocalExecutor, available_executors, create_executor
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
