"""What the `logloc` subcommands share: the parser class, the fleet options, method options
and camera maps from their flags, the stage driver (one process or logloc.fleet) and summary
notes (the stages' own options are generated from their configs: logloc.cli_options).

Every `logloc` call, `logloc help` included, builds the whole parser, so the CLI modules
import at their top only what is light (argparse, logloc.errors, logloc.progress,
logloc.options). What a command runs (the stages, the fleet, the descriptor methods, the
readers: numpy, OpenCV, polars, mcap, about 1-2 s to import on a busy 2-core machine; torch
another 2 s) is imported in the function that runs it, each such import marked ``deferred``
(tests/test_layers.py), so `logloc help` starts in ~0.05 s and `logloc info` never loads the
stages (tests/test_cli_options.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from logloc.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_PARTIAL
from logloc.options import positive_int
from logloc.progress import Progress

__all__ = ["Parser", "add_fleet_options", "camera_map", "check_inputs", "damaged_note", "drive", "fleet_exit",
           "method_options", "methods_help", "positive_int", "progress_for", "wants_fleet"]


class Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2 (its default code), and
    adds a command's deferred arguments (``defer``) when it is first parsed or shown: a stage
    command's options come from its config, whose module imports the stage's libraries, so
    `logloc info` does not wait for them."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deferred: list[Callable[[argparse.ArgumentParser], None]] = []

    def defer(self, add: Callable[[argparse.ArgumentParser], None]) -> None:
        self._deferred.append(add)

    def complete(self) -> Parser:
        """Add the deferred arguments now (parsing and help do it themselves)."""
        while self._deferred:
            self._deferred.pop(0)(self)
        return self

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self.complete()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self.complete()
        return super().format_help()

    def format_usage(self) -> str:
        self.complete()
        return super().format_usage()

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def progress_for(args: argparse.Namespace, label: str, unit: str = "images",
                 loading: str = "loading") -> Progress:
    """The command's progress bar: drawn on a terminal (or with --progress), never with -q;
    its first line, saying what is loading, comes before any heavy import."""
    return Progress(label, enabled=not args.quiet, force=args.progress, unit=unit, loading=loading)


def check_inputs(paths: Sequence[str], role: str = "a log", *, query: bool = False) -> None:
    """Refuse, in one line naming the path, a pose file given as a log, a map given as a
    query log (``query``) and a folder of logs of several formats (logloc.io.kinds)."""
    from logloc.io.kinds import check_log  # deferred: the readers (see the module's docstring)

    for p in paths:
        check_log(p, role, query=query)


def method_options(args: argparse.Namespace) -> dict[str, object] | None:
    """The descriptor method's options from ``--method-opt name=value`` (typed by the
    method's declared options) and ``--weights``."""
    from logloc.descriptors import DEFAULT_METHOD, method_class  # deferred: the methods

    pairs = args.method_opt or []
    method = args.method or DEFAULT_METHOD  # describe's --method is None without one (the map's)
    opts: dict[str, object] = dict(method_class(method).parse_options(pairs)) if pairs else {}
    if args.weights:
        opts["weights"] = args.weights
    return opts or None


def methods_help() -> str:
    """The epilog of describe and build-map: every method's options with their defaults."""
    from logloc.descriptors import available_methods, method_class  # deferred: the methods

    lines = ["descriptor method options (--method-opt NAME=VALUE, repeatable; lists comma-separated):"]
    for name in available_methods():
        cls = method_class(name)
        needs = [w for w, on in (("fitted on the map's images", cls.needs_fit), ("trained", cls.trained),
                                 ("reads label images", cls.needs_labels)) if on]
        lines.append(f"  {name}" + (f" ({', '.join(needs)})" if needs else " (training-free)") + ":")
        for o in cls.option_specs():
            lines.append(f"    {o.name}={o.show_default()}" + (f"  {o.help}" if o.help else ""))
    return "\n".join(lines)




def drive(args: argparse.Namespace, stage: Any, inputs: Sequence[str], outputs: Any,
          progress: Progress) -> tuple[Any, Any]:
    """The stage's summary and the fleet's (None for a single-process run): the stage run
    once in this process, or through logloc.fleet when a fleet flag is given."""
    from logloc.stages import run_once  # deferred: the stages (see the module's docstring)

    if not wants_fleet(args):
        return run_once(stage, inputs, outputs, progress), None
    from logloc.fleet import run_fleet  # deferred: the fleet

    fleet = run_fleet(stage, inputs, outputs, executor=args.executor or ("ray" if args.address else "local"),
                      address=args.address, resume=args.resume, run_dir=args.run_dir,
                      segment_s=args.segment, progress=progress)
    return fleet.result, fleet



def damaged_note(damaged: dict[str, dict[str, int]] | None) -> str:
    """'; 3 damaged images skipped (cam0: corrupt 2, empty 1)' or ''."""
    if not damaged:
        return ""
    total = sum(sum(r.values()) for r in damaged.values())
    cams = "; ".join(f"{c}: " + ", ".join(f"{k} {v}" for k, v in sorted(r.items())) for c, r in sorted(damaged.items()))
    return f"; {total} damaged images skipped ({cams})"


def camera_map(args: argparse.Namespace, logs: Sequence[str]) -> dict[str, str]:
    """--camera-map's pairs, checked against all the logs before a fleet run splits them."""
    from logloc.cameramap import check_logs, parse_camera_map  # deferred: opens logs

    pairs = parse_camera_map(args.camera_map)
    check_logs(logs, pairs)
    return pairs






def add_fleet_options(p: argparse.ArgumentParser) -> None:
    """Fleet flags for a stage's command; any of them routes it through logloc.fleet."""
    g = p.add_argument_group("fleet (one job per log or segment; any of these runs it through logloc.fleet)")
    g.add_argument("--executor", default=None, choices=["local", "ray"],
                   help="where jobs run: local (this process) or ray (actors; pip install 'logloc[fleet]')")
    g.add_argument("--address", default=None, help="Ray cluster to join (implies --executor ray)")
    g.add_argument("--resume", action="store_true", help="skip jobs the run folder holds complete and unchanged")
    g.add_argument("--run-dir", default=None, help="folder for part files and manifest.json (default OUTPUT.run)")
    g.add_argument("--segment", type=float, default=None, metavar="SECONDS",
                   help="cut logs longer than this (log time) into one job per SECONDS-long segment")


def wants_fleet(args: argparse.Namespace) -> bool:
    return bool(args.executor or args.address or args.resume or args.run_dir or args.segment is not None)


def fleet_exit(args: argparse.Namespace, summary: Any) -> int:
    """After a fleet run, name each failed log on stderr and exit EXIT_PARTIAL if any failed."""
    if summary is not None:
        from logloc.fleet import failure_lines  # deferred: the fleet

        for line in failure_lines(summary.failed):
            sys.stderr.write(f"logloc: error: {line}\n")
        for r in summary.failed:
            if r.internal and r.traceback:
                sys.stderr.write(r.traceback)
                break
        counts = summary.counts()
        what = "jobs" if any(r.segments > 1 for r in summary.jobs) else "logs"
        bad = list(dict.fromkeys(str(r.log) for r in summary.failed))
        if summary.failed or not args.quiet:
            sys.stderr.write(
                f"logloc: {summary.command}: {counts.get('done', 0)} {what} done, "
                f"{counts.get('skipped', 0)} resumed, {counts.get('failed', 0)} failed"
                + (f" ({', '.join(bad)})" if bad else "")
                + f"; run folder {summary.run_dir}\n"
            )
        if any(r.internal for r in summary.failed):
            return EXIT_INTERNAL
        return EXIT_PARTIAL if summary.failed else EXIT_OK
    return EXIT_OK
