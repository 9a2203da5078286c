"""RayExecutor: jobs spread over Ray actors, each of which runs ``setup`` (loads the model) once."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from typing import Any

from logloc.distributed.base import Outcome, SetupFn, TaskFn, run_guarded
from logloc.errors import UsageError

log = logging.getLogger(__name__)


class _Worker:
    """The body of a Ray actor: holds the context its setup made, runs jobs against it."""

    def __init__(self, setup: SetupFn, payload: Any) -> None:
        self._context = setup(payload)

    def run(self, task: TaskFn, index: int, job: Any) -> Outcome:
        return run_guarded(task, self._context, index, job)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError(
            "--executor ray needs Ray, which is not installed; pip install 'logloc[fleet]'"
        ) from None
    return ray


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
        ray = self._ray
        actor_cls = ray.remote(num_cpus=self.cpus_per_worker)(_Worker)
        # The payload (e.g. method state bytes) goes to the object store once, not per actor.
        payload_ref = ray.put(payload)
        actors = [actor_cls.remote(setup, payload_ref) for _ in range(self._worker_count(len(jobs)))]
        log.info("ray: %d jobs on %d actors", len(jobs), len(actors))
        todo = list(enumerate(jobs))[::-1]
        in_flight: dict[Any, tuple[Any, int]] = {}
        try:
            for actor in actors:
                if todo:
                    i, job = todo.pop()
                    in_flight[actor.run.remote(task, i, job)] = (actor, i)
            while in_flight:
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                ref = ready[0]
                actor, i = in_flight.pop(ref)
                try:
                    outcome: Outcome = ray.get(ref)
                except ray.exceptions.RayError as err:
                    # The actor died (killed, out of memory) or setup failed: the job fails,
                    # and a fresh actor takes the dead one's place for the jobs still to come.
                    outcome = Outcome(i, error=f"ray worker failed: {err}", error_type=type(err).__name__)
                    ray.kill(actor)
                    actor = actor_cls.remote(setup, payload_ref)
                yield outcome
                if todo:
                    j, job = todo.pop()
                    in_flight[actor.run.remote(task, j, job)] = (actor, j)
        finally:
            for actor in actors:
                ray.kill(actor)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False
