"""``run(stage, inputs, outputs, executor=...)``: one Python entry to every stage, in this
process (``stages.run_once``) or as a fleet of jobs (``fleet.run_fleet``), with the stage
object carrying its whole config.

``logloc.pipeline`` and ``logloc.fleet`` build a stage from keyword options and call one of
the two drivers; ``run`` takes the stage itself, so a notebook that built a config once gets
the same outputs from either driver (the fleet's merged outputs equal the single-process
ones message for message, see ``logloc.fleet``) — except where an option keeps state from
frame to frame (``every_n``, ``min_distance_m``, a ``sequence`` window) over several logs that
overlap in time or meet end to start: one process reads its logs as one stream merged by log
time, a fleet job reads one log (docs/architecture.md, "One process and the fleet").
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc.distributed import DEFAULT_EXECUTOR, Executor
from logloc.fleet import FleetSummary, run_fleet
from logloc.stages import Files, Stage, run_once
from logloc.stages.common import ProgressFn, no_progress

__all__ = ["run"]


def run(stage: Stage[Any], inputs: Sequence[str | Path], outputs: Files | str | Path, *,
        executor: str | Executor | None = None, address: str | None = None, resume: bool = False,
        run_dir: str | Path | None = None, segment_s: float | None = None,
        progress: ProgressFn = no_progress) -> Any:
    """Run ``stage`` over ``inputs`` into ``outputs`` (a ``Files``, or the output MCAP path).

    With no ``executor``, ``resume``, ``run_dir`` or ``segment_s``: one run in this process,
    returning the stage's summary. Otherwise a fleet run (one job per log, or per
    ``segment_s`` seconds of a long log; ``executor`` "local" (the default then), "ray" or an
    Executor), returning a ``logloc.fleet.FleetSummary`` whose ``result`` is the summary.

    Raises:
        UsageError, LogReadError, ...: the stage's own errors, before any output is written.
        FleetError: a fleet run in which every log failed.
    """
    files = outputs if isinstance(outputs, Files) else Files(Path(outputs))
    if executor is None and not resume and run_dir is None and segment_s is None:
        return run_once(stage, inputs, files, progress)
    summary: FleetSummary = run_fleet(stage, inputs, files, executor=executor or DEFAULT_EXECUTOR,
                                      address=address, resume=resume, run_dir=run_dir,
                                      segment_s=segment_s, progress=progress)
    return summary
