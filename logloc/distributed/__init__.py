"""Where fleet jobs and training's descriptor cache run: the Executor protocol and registry."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from logloc.distributed.base import (
    Executor,
    ExecutorSession,
    IgnoreShared,
    Outcome,
    SetupFn,
    SharedTaskFn,
    TaskFn,
    run_guarded,
    run_shared_guarded,
)
from logloc.distributed.local import LocalExecutor, LocalSession
from logloc.distributed.ray_executor import RayExecutor  # imports Ray itself only when one starts
from logloc.errors import UsageError

DEFAULT_EXECUTOR = "local"


def _ray(**options: Any) -> Executor:
    return RayExecutor(**options)


def _local(**options: Any) -> Executor:
    if options:
        raise UsageError(f"the local executor takes no options, got {', '.join(sorted(options))}")
    return LocalExecutor()


EXECUTORS: dict[str, Callable[..., Executor]] = {"local": _local, "ray": _ray}


def available_executors() -> list[str]:
    return sorted(EXECUTORS)


def resolve_executor(executor: str | Executor, address: str | None = None) -> tuple[Executor, bool]:
    """The executor a command asked for by name (``--executor``, ``--address``) or passed in,
    and whether the caller made it (and so must close it).

    Raises:
        UsageError: an unknown name, ``address`` with the local executor, or Ray missing.
    """
    if not isinstance(executor, str):
        return executor, False
    if address and executor == "local":
        raise UsageError("--address names a Ray cluster; use it with --executor ray")
    return create_executor(executor, **({"address": address} if address else {})), True


def create_executor(name: str, **options: Any) -> Executor:
    """The executor registered as ``name`` (``local`` or ``ray``).

    Raises:
        UsageError: an unknown name (the message lists the choices), or Ray missing.
    """
    factory = EXECUTORS.get(name)
    if factory is None:
        raise UsageError(f"unknown executor '{name}'; choose one of: {', '.join(available_executors())}")
    return factory(**options)


__all__ = [
    "DEFAULT_EXECUTOR",
    "EXECUTORS",
    "Executor",
    "ExecutorSession",
    "IgnoreShared",
    "LocalExecutor",
    "LocalSession",
    "Outcome",
    "SetupFn",
    "SharedTaskFn",
    "TaskFn",
    "available_executors",
    "create_executor",
    "resolve_executor",
    "run_guarded",
    "run_shared_guarded",
]
