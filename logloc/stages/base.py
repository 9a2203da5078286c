"""The shape every stage has, and the single-process driver.

A stage (describe, build-map, localize, segment) is a ``Stage`` subclass built from its
frozen config dataclass:

- ``check(inputs, outputs)``: refuse bad arguments before any work;
- ``prepare(inputs, cache)``: the whole-input step before the per-log work (a DenseVLAD
  fit over all logs, the map's method check); returns the payload every worker gets once;
- ``run(ctx, inputs, window, part)``: the work over some logs, or one time window of one,
  into part files (``Files``); returns a JSON-able record of counts;
- ``merge(payload, parts, outputs, ...)``: the parts into the stage's outputs, written
  beside the stage's own output format, with room for a whole-output step (build-map
  triangulates the whole map there).

``run_once`` is the single-process pipeline: one run per input log, then the merge;
``logloc.fleet`` plans the same jobs (one per log, or per time segment of one), keeps a
manifest and runs them on an Executor, then calls the same merge. So per-log state
(``--every-n``'s count, ``--min-distance``'s last kept position, a ``--sequence`` window)
never spans two logs in either. Per-worker caches live in the ``RunContext``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import glob
import logging
import os
import shutil
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

from logloc.errors import UsageError
from logloc.io.atomic import check_output, is_stream
from logloc.io.log import PosePasses
from logloc.stages.common import ProgressFn, check_outputs, no_progress

C = TypeVar("C")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Window:
    """Which images of the inputs a run covers: log time in [start_ns, end_ns) (None:
    unbounded). ``several``: the window is one of several time segments of a log, so it
    may hold no image at all (the log as a whole is judged when the fleet run ends)."""

    start_ns: int | None = None
    end_ns: int | None = None
    several: bool = False

    def __post_init__(self) -> None:
        if self.start_ns is not None and self.end_ns is not None and self.end_ns <= self.start_ns:

            raise UsageError(f"empty time window: end {self.end_ns} ns is not after start {self.start_ns} ns")


WHOLE = Window()


@dataclass(frozen=True)
class Files:
    """A stage's files: its MCAP, and for localize the pose file(s). The same shape for a
    run's part and for the final outputs."""

    mcap: Path
    poses: Path | None = None
    retrieval_poses: Path | None = None

    def all(self) -> list[Path]:
        return [p for p in (self.mcap, self.poses, self.retrieval_poses) if p is not None]


@dataclass
class RunContext:
    """What a worker sets up once and keeps for all its jobs: the stage's payload (the
    descriptor method's state, ...), objects built from it (``cache``), the maps it loaded,
    the last pose pass (the time segments of one log read its poses once), and the notes
    said once per run (not once per job)."""

    payload: Any = None
    progress: ProgressFn = no_progress  # images done, images expected (single-process runs)
    cache: dict[str, Any] = field(default_factory=dict)
    pose_passes: PosePasses = field(default_factory=PosePasses)
    said: set[Any] = field(default_factory=set)

    def once(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()``, made on first use and kept (a model, a map, a search index)."""
        if key not in self.cache:
            self.cache[key] = build()
        return self.cache[key]

    def say_once(self, key: Any) -> bool:
        """True the first time ``key`` is asked about in this context."""
        if key in self.said:
            return False
        self.said.add(key)
        return True


class Stage(ABC, Generic[C]):
    """One stage of logloc, built from its config (see the module docstring)."""

    name: ClassVar[str]
    # What a log whose every time segment was empty fails with (None: empty is fine).
    empty_log_error: ClassVar[str | None] = None

    def __init__(self, config: C) -> None:
        self.config = config

    def check(self, inputs: Sequence[Path], outputs: Files) -> None:
        """Refuse bad arguments and unwritable outputs before any work (default: outputs)."""

        check_outputs(inputs, *outputs.all())

    def prepare(self, inputs: Sequence[Path], cache: Path | None = None, resume: bool = False) -> Any:
        """The whole-input step before the runs; its result is every worker's payload.
        ``cache`` is a folder where a fleet run may keep it for ``resume``."""
        return None

    def fleet_config(self, payload: Any) -> dict[str, Any]:
        """The config as the fleet manifest records it, with what ``prepare`` made of it (a
        change redoes every job)."""
        return {}

    def for_workers(self) -> Stage[C]:
        """This stage as it travels to fleet workers (a describe or build-map run sends the
        method as state bytes in the payload, not as an object in every job)."""
        return self

    def part(self, folder: Path, stem: str) -> Files:
        """The part files of a run named ``stem`` in ``folder``."""
        return Files(folder / f"{stem}.mcap")

    @abstractmethod
    def run(self, ctx: RunContext, inputs: Sequence[Path], window: Window, part: Files) -> dict[str, Any]:
        """The work over ``inputs`` (merged by log time) within ``window``, into ``part``;
        returns counts (JSON-able; ``count``: the images worked on)."""

    @abstractmethod
    def merge(self, payload: Any, parts: Sequence[tuple[Files, dict[str, Any]]], outputs: Files, *,
              scratch: Path, move: bool = False) -> Any:
        """The parts, in input order, into ``outputs``; returns the stage's summary.
        ``move``: the parts are temporary and may be moved onto the outputs."""


def config_of(cls: type[Any], **options: Any) -> Any:
    """A stage config from keyword arguments (a list of cameras becomes a tuple): how the
    Python API and the fleet both build a stage's config."""
    if options.get("cameras") is not None:
        options["cameras"] = tuple(options["cameras"])
    for key in ("camera_map", "log_names", "method_options"):
        if key in options and options[key] is None:
            del options[key]
    return cls(**options)


def config_record(config: Any) -> dict[str, Any]:
    """Every field of a stage config as JSON (tuples as lists, mappings with str keys, nested
    configs as dicts; a Python object by its type, as ``fleet_config`` adds what ``prepare``
    made of it): what a fleet manifest's config hash is derived from, so a field added to a
    config is in it without anyone listing it."""
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def _plain(v: Any) -> Any:
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in sorted(v.items(), key=lambda kv: str(kv[0]))}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {"type": type(v).__qualname__, **config_record(v)}
    return f"{type(v).__module__}.{type(v).__qualname__}"


def run_once(stage: Stage[Any], inputs: Sequence[str | Path], outputs: Files,
             progress: ProgressFn | None = no_progress) -> Any:
    """The single-process pipeline: check, prepare, run each input log, merge.

    The part files go to a hidden temporary folder beside the output, removed afterwards
    (on success the parts are moved or merged into the outputs; on failure nothing is left).
    """
    paths = [Path(p) for p in inputs]
    stage.check(paths, outputs)
    payload = stage.prepare(paths)
    ctx = RunContext(payload, progress or no_progress)
    out = check_output(outputs.mcap)
    # a device or FIFO output (/dev/null) is streamed into at the end: its parts go elsewhere
    folder = Path(tempfile.gettempdir()) if is_stream(out) else out.parent
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    prefix = f".{out.name[:180]}."
    _remove_stale_run_folders(folder, prefix)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".run", dir=folder))
    lock = os.open(tmp / ".lock", os.O_CREAT | os.O_RDWR, 0o600)
    fcntl.flock(lock, fcntl.LOCK_EX)  # a live run's folder: never taken for a killed run's
    try:
        parts: list[tuple[Files, Any]] = []
        for i, path in enumerate(paths):  # one run per log, as a fleet's jobs: state never spans two logs
            part = stage.part(tmp, f"part{i}")
            ctx.progress = _running_total(progress or no_progress, parts)
            parts.append((part, stage.run(ctx, [path], WHOLE, part)))
        return stage.merge(payload, parts, outputs, scratch=tmp / "scratch", move=True)
    except BaseException as err:
        if isinstance(err, OSError) and err.filename is not None and Path(str(err.filename)).is_relative_to(tmp):
            err.filename = str(out)  # a full disk while writing a part: name the output the user gave
        if created:
            shutil.rmtree(tmp, ignore_errors=True)
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        os.close(lock)


def _running_total(progress: ProgressFn, done_parts: Sequence[tuple[Files, Mapping[str, Any]]]) -> ProgressFn:
    """``progress`` counted on from the logs already run (their records' ``count``)."""
    offset = sum(int(info.get("count", 0)) for _, info in done_parts)
    if not offset:
        return progress

    def on(done: int, total: int | None = None) -> None:
        progress(offset + done, None if total is None else offset + total)

    return on


def _remove_stale_run_folders(folder: Path, prefix: str) -> None:
    """Delete the part folders (``.<output>.*.run``) that killed runs of the same output left;
    a folder whose run is alive holds its lock and is kept."""
    for d in folder.glob(f"{glob.escape(prefix)}*.run"):
        try:
            fd = os.open(d / ".lock", os.O_RDWR)
        except OSError:
            continue  # not a run folder of ours, or one still being made
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            shutil.rmtree(d, ignore_errors=True)
            log.info("removed %s, left by an interrupted run", d)
        finally:
            os.close(fd)
