"""The Executor protocol: run picklable tasks over jobs on workers that set up once each."""

from __future__ import annotations

import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from logloc.errors import LoglocError

# setup(payload) -> context, run once per worker (e.g. rebuild a descriptor model from bytes);
# task(context, job) -> result, run once per job. Both must be importable module-level
# functions so that Ray can ship them to other processes by reference.
SetupFn = Callable[[Any], Any]
TaskFn = Callable[[Any, Any], Any]


@dataclass(frozen=True)
class Outcome:
    """What one job came to: its result, or the error it raised (as text, so it pickles)."""

    index: int
    result: Any = None
    error: str | None = None
    error_type: str | None = None
    # A LoglocError is bad input (that job's log); anything else is a bug in logloc.
    bad_input: bool = False
    traceback: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def run_guarded(task: TaskFn, context: Any, index: int, job: Any) -> Outcome:
    """Run one job, turning an exception into a failed Outcome so one job fails alone."""
    try:
        return Outcome(index, result=task(context, job))
    except LoglocError as err:
        return Outcome(index, error=str(err), error_type=type(err).__name__, bad_input=True)
    except Exception as err:
        return Outcome(
            index, error=f"{type(err).__name__}: {err}", error_type=type(err).__name__,
            traceback=traceback.format_exc(),
        )


class Executor(Protocol):
    """Runs ``task`` over ``jobs``; each worker calls ``setup(payload)`` once first.

    ``run`` yields one Outcome per job as jobs finish (any order; ``Outcome.index`` is the
    job's position in ``jobs``). A job that raises yields a failed Outcome; the others go on.
    """

    name: str

    def run(
        self, setup: SetupFn, payload: Any, task: TaskFn, jobs: Sequence[Any]
    ) -> Iterator[Outcome]: ...

    def close(self) -> None: ...
