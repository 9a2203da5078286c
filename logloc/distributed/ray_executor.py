"""RayExecutor: jobs spread over Ray actors, each of which runs ``setup`` (loads the model) once."""

from __future__ import annotations

import logging
import socket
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
from logloc.errors import UsageError

log = logging.getLogger(__name__)


class _Worker:
    """The body of a Ray actor: holds the context its setup made, runs jobs against it."""

    def __init__(self, setup: SetupFn, payload: Any) -> None:
        self._context = setup(payload)

    def run(self, task: SharedTaskFn, index: int, job: Any, shared: Any) -> Outcome:
        return run_shared_guarded(task, self._context, index, job, shared)


def _import_ray() -> Any:
    try:
        import ray  # deferred: an optional extra (logloc[fleet]), ~1.2 s to import
    except ImportError:
        raise UsageError(
            "--executor ray needs Ray, which is not installed; pip install 'logloc[fleet]'"
        ) from None
    return ray


class RaySession(ExecutorSession):
    """Ray actors that ran ``setup`` once each; they live until ``close``.

    The payload goes to the object store once per session, and a map call's shared object
    once per call; both are passed as top-level arguments, so Ray hands each actor the value
    (numpy arrays in them zero-copy, read-only). At most one job is in flight per actor. An
    actor that dies (killed, out of memory, setup raised) fails the job it had and is
    replaced by a fresh one (which runs setup again) for the jobs still to come.
    """

    def __init__(self, executor: RayExecutor, setup: SetupFn, payload: Any) -> None:
        self._executor = executor
        self._ray = executor._ray
        self._actor_cls = self._ray.remote(num_cpus=executor.cpus_per_worker)(_Worker)
        self._setup = setup
        self._payload = payload
        self._payload_ref: Any = None
        self._actors: list[Any] = []
        self._closed = False

    def _new_actor(self) -> Any:
        return self._actor_cls.remote(self._setup, self._payload_ref)

    def _grow(self, n_jobs: int) -> None:
        if self._payload_ref is None:
            self._payload_ref = self._ray.put(self._payload)
            self._payload = None
        while len(self._actors) < self._executor._worker_count(n_jobs):
            self._actors.append(self._new_actor())

    def map(
        self, task: SharedTaskFn, jobs: Sequence[Any], shared: Any = None
    ) -> Generator[Outcome, None, None]:
        if self._closed:
            raise RuntimeError("map on a closed executor session")
        if not jobs:
            return
        ray = self._ray
        self._grow(len(jobs))
        shared_arg = None if shared is None else ray.put(shared)
        log.info("ray: %d jobs on %d actors", len(jobs), len(self._actors))
        todo = list(enumerate(jobs))[::-1]
        in_flight: dict[Any, tuple[int, int]] = {}  # result ref -> (actor slot, job index)

        def submit(slot: int) -> None:
            i, job = todo.pop()
            in_flight[self._actors[slot].run.remote(task, i, job, shared_arg)] = (slot, i)

        try:
            for slot in range(len(self._actors)):
                if todo:
                    submit(slot)
            while in_flight:
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                ref = ready[0]
                slot, i = in_flight.pop(ref)
                try:
                    outcome: Outcome = ray.get(ref)
                except ray.exceptions.RayError as err:
                    outcome = Outcome(i, error=f"ray worker failed: {err}", error_type=type(err).__name__)
                    ray.kill(self._actors[slot])
                    self._actors[slot] = self._new_actor()
                yield outcome
                if todo:
                    submit(slot)
        finally:
            if in_flight and not self._closed:
                # Left early (the caller stopped reading): actors still busy with this call's
                # jobs go, so that the next call starts on idle actors.
                busy = {slot for slot, _ in in_flight.values()}
                for slot in busy:
                    ray.kill(self._actors[slot])
                self._actors = [a for s, a in enumerate(self._actors) if s not in busy]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._ray.is_initialized():
            for actor in self._actors:
                self._ray.kill(actor)
        self._actors = []
        self._payload = self._payload_ref = None


REACH_TIMEOUT_S = 5.0


def check_reachable(address: str, timeout_s: float = REACH_TIMEOUT_S) -> None:
    """Fail fast on a cluster address nothing answers at: ``ray.init`` itself retries for
    minutes. ``auto``/``local`` and addresses that are not ``[ray://]host:port`` are left
    to Ray.

    Raises:
        UsageError: no connection to ``host:port`` within ``timeout_s``.
    """
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if address in ("auto", "local") or not sep or not host or not port.isdigit():
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as err:
        raise UsageError(f"cannot reach Ray at {address}: {err.strerror or err}") from None


class RayExecutor:
    """Runs jobs on Ray actors, at most one job in flight per actor.

    Args:
        address: a Ray cluster to join (``ray.init(address=...)``, e.g. ``auto`` or
            ``ray://head:10001``). None starts a local Ray, unless one is already running
            in this process (then it is used and left running).
        num_workers: actors to start; default: the cluster's CPUs, at most one per job.
        cpus_per_worker: CPUs each actor reserves.

    Workers read inputs and write outputs by path, so on a cluster the logs and the run
    folder must lie on storage every node sees under the same path.
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, num_workers: int | None = None, cpus_per_worker: float = 1.0
    ) -> None:
        self._ray = _import_ray()
        self._started = False
        if address:
            check_reachable(address)
        if not self._ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:
                kwargs["address"] = address
            try:
                self._ray.init(**kwargs)
            except (ConnectionError, ValueError, RuntimeError) as err:
                raise UsageError(f"cannot start or join Ray at {address or 'a local cluster'}: {err}") from err
            self._started = True
        self.num_workers = num_workers
        self.cpus_per_worker = cpus_per_worker

    def _worker_count(self, n_jobs: int) -> int:
        if self.num_workers is not None:
            return max(1, min(self.num_workers, n_jobs))
        cpus = float(self._ray.cluster_resources().get("CPU", 1.0))
        return max(1, min(int(cpus // self.cpus_per_worker) or 1, n_jobs))

    def run(
        self, setup: SetupFn, payload: Any, task: TaskFn, jobs: Sequence[Any]
    ) -> Iterator[Outcome]:
        if not jobs:
            return
        with self.session(setup, payload) as session:
            yield from session.map(IgnoreShared(task), jobs)

    def session(self, setup: SetupFn, payload: Any) -> RaySession:
        """Actors (started on the first map call: as many as ``run`` would start for its
        jobs, more on a later call with more jobs) that keep their setup until ``close``."""
        return RaySession(self, setup, payload)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False
