"""Where fleet jobs run: the Executor protocol, LocalExecutor, RayExecutor and their registry."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from logloc.distributed.base import Executor, Outcome, SetupFn, TaskFn, run_guarded
from logloc.distributed.local import LocalExecutor
from logloc.errors import UsageError

DEFAULT_EXECUTOR = "local"


def _ray(**options: Any) -> Executor:
    # Imported on use: Ray is an optional extra and slow to import.
    from logloc.distributed.ray_executor import RayExecutor

    return RayExecutor(**options)


def _local(**options: Any) -> Executor:
    if options:
        raise UsageError(f"the local executor takes no options, got {', '.join(sorted(options))}")
    return LocalExecutor()


EXECUTORS: dict[str, Callable[..., Executor]] = {"local": _local, "ray": _ray}


def available_executors() -> list[str]:
    return sorted(EXECUTORS)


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
    "LocalExecutor",
    "Outcome",
    "SetupFn",
    "TaskFn",
    "available_executors",
    "create_executor",
    "run_guarded",
]
