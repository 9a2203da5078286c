"""The Executor protocol: run picklable tasks over jobs on workers that set up once each."""

from __future__ import annotations

import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, Self

from logloc.errors import KIND_NOT_FOUND, LoglocError

# setup(payload) -> context, run once per worker (e.g. rebuild a descriptor model from bytes);
# task(context, job) -> result, run once per job. Both must be importable module-level
# functions so that Ray can ship them to other processes by reference.
SetupFn = Callable[[Any], Any]
TaskFn = Callable[[Any, Any], Any]
# The task of ExecutorSession.map: task(context, job, shared) -> result, where ``shared`` is
# the one object that map call sent to every worker (None when it sent none).
SharedTaskFn = Callable[[Any, Any, Any], Any]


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
    # The LoglocError's fields: the file it named and its kind (logloc.errors.KIND_*).
    error_path: str | None = None
    error_kind: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def run_guarded(task: TaskFn, context: Any, index: int, job: Any) -> Outcome:
    """Run one job, turning an exception into a failed Outcome so one job fails alone."""
    try:
        return Outcome(index, result=task(context, job))
    except LoglocError as err:
        return Outcome(index, error=str(err), error_type=type(err).__name__, bad_input=True,
                       error_path=str(err.path) if err.path is not None else None, error_kind=err.kind)
    except OSError as err:
        if err.filename is not None:  # a file of that job cannot be read or written: bad input
            return Outcome(index, error=f"{err.filename}: {err.strerror or err}", error_type=type(err).__name__,
                           bad_input=True, error_path=str(err.filename), error_kind=KIND_NOT_FOUND)
        return Outcome(index, error=f"{type(err).__name__}: {err}", error_type=type(err).__name__,
                       traceback=traceback.format_exc())
    except Exception as err:
        return Outcome(
            index, error=f"{type(err).__name__}: {err}", error_type=type(err).__name__,
            traceback=traceback.format_exc(),
        )


def run_shared_guarded(task: SharedTaskFn, context: Any, index: int, job: Any, shared: Any) -> Outcome:
    """``run_guarded`` for a map task, which also takes the map call's shared object."""
    return run_guarded(lambda ctx, j: task(ctx, j, shared), context, index, job)


@dataclass(frozen=True)
class IgnoreShared:
    """A ``task(context, job)`` as a map task (which ``Executor.run`` uses); it pickles by
    reference to ``task``, so Ray can ship it."""

    task: TaskFn

    def __call__(self, context: Any, job: Any, shared: Any) -> Any:
        return self.task(context, job)


class ExecutorSession(ABC):
    """Workers that ran ``setup(payload)`` once each and stay up for many ``map`` calls.

    Use it as a context manager (or call ``close``): closing stops the workers and drops
    their contexts. Workers start, and run setup, on the first ``map`` call with jobs.
    """

    @abstractmethod
    def map(self, task: SharedTaskFn, jobs: Sequence[Any], shared: Any = None) -> Iterator[Outcome]:
        """Run ``task(context, job, shared)`` for each job; yield one Outcome per job.

        Outcomes come as jobs finish (any order; ``Outcome.index`` is the job's position in
        ``jobs``). ``shared`` is sent to the workers once for this call (not once per job)
        and handed to every task; it must not be changed until the call is read to its end.
        A job that raises yields a failed Outcome; the others go on.
        """

    @abstractmethod
    def close(self) -> None:
        """Stop the workers; a closed session runs no more map calls."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Executor(Protocol):
    """Runs ``task`` over ``jobs``; each worker calls ``setup(payload)`` once first.

    ``run`` yields one Outcome per job as jobs finish (any order; ``Outcome.index`` is the
    job's position in ``jobs``). A job that raises yields a failed Outcome; the others go on.
    ``session`` keeps the set-up workers for many map calls (e.g. one per refresh of a
    descriptor cache, each with new model weights as its shared object); ``run`` is one
    session with one map call.
    """

    name: str

    def run(
        self, setup: SetupFn, payload: Any, task: TaskFn, jobs: Sequence[Any]
    ) -> Iterator[Outcome]: ...

    def session(self, setup: SetupFn, payload: Any) -> ExecutorSession: ...

    def close(self) -> None: ...
