"""LocalExecutor: jobs one after another in this process (the default; needs no Ray)."""

from __future__ import annotations

from collections.abc import Generator, Iterator, Sequence
from typing import Any

from logloc.distributed.base import (
    ExecutorSession,
    IgnoreShared,
    Outcome,
    SetupFn,
    SharedTaskFn,
    TaskFn,
    run_shared_guarded,
)


class LocalSession(ExecutorSession):
    """One worker: this process, whose context ``setup`` makes on the first map with jobs."""

    def __init__(self, setup: SetupFn, payload: Any) -> None:
        self._setup: SetupFn | None = setup
        self._payload = payload
        self._context: Any = None
        self._ready = False

    def map(
        self, task: SharedTaskFn, jobs: Sequence[Any], shared: Any = None
    ) -> Generator[Outcome, None, None]:
        if self._setup is None:
            raise RuntimeError("map on a closed executor session")
        if not jobs:
            return
        if not self._ready:
            self._context = self._setup(self._payload)
            self._ready = True
        for index, job in enumerate(jobs):
            yield run_shared_guarded(task, self._context, index, job, shared)

    def close(self) -> None:
        self._setup = None
        self._payload = self._context = None


class LocalExecutor:
    """Runs every job in the calling process, in order, after one ``setup``.

    Memory is that of one job at a time, so it does not grow with the number of logs.
    """

    name = "local"

    def run(
        self, setup: SetupFn, payload: Any, task: TaskFn, jobs: Sequence[Any]
    ) -> Iterator[Outcome]:
        with self.session(setup, payload) as session:
            yield from session.map(IgnoreShared(task), jobs)

    def session(self, setup: SetupFn, payload: Any) -> LocalSession:
        return LocalSession(setup, payload)

    def close(self) -> None:
        return None
