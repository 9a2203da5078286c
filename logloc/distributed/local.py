"""LocalExecutor: jobs one after another in this process (the default; needs no Ray)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from logloc.distributed.base import Outcome, SetupFn, TaskFn, run_guarded


class LocalExecutor:
    """Runs every job in the calling process, in order, after one ``setup``.

    Memory is that of one job at a time, so it does not grow with the number of logs.
    """

    name = "local"

    def run(
        self, setup: SetupFn, payload: Any, task: TaskFn, jobs: Sequence[Any]
    ) -> Iterator[Outcome]:
        if not jobs:
            return
        context = setup(payload)
        for index, job in enumerate(jobs):
            yield run_guarded(task, context, index, job)

    def close(self) -> None:
        return None
