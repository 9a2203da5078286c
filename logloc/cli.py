"""The `logloc` command: a thin layer over the Python API; owns the terminal and exit codes."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import traceback
from collections.abc import Callable, Sequence

from logloc import __version__
from logloc.errors import LoglocError
from logloc.progress import Progress

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2

log = logging.getLogger("logloc")

Handler = Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2 (its default code)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def _cmd_info(args: argparse.Namespace) -> int:
    from logloc.info import format_info, log_info

    info = log_info(args.logs)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    return EXIT_OK


def _cmd_synth(args: argparse.Namespace) -> int:
    from logloc.synth import SynthConfig, generate

    kwargs: dict[str, object] = {"seed": args.seed, "fmt": args.format}
    if args.frames is not None:
        kwargs["frames"] = args.frames
    if args.width is not None:
        kwargs["width"] = args.width
    if args.height is not None:
        kwargs["height"] = args.height
    if args.conditions:
        kwargs["query_conditions"] = tuple(c for c in args.conditions.split(",") if c)
    config = SynthConfig(**kwargs)  # type: ignore[arg-type]
    with Progress("synth frames", enabled=not args.quiet) as progress:
        paths = generate(args.out_dir, config, progress=progress)
    for p in paths:
        print(p)
    return EXIT_OK


def _progress(args: argparse.Namespace, label: str) -> Progress:
    return Progress(label, enabled=not args.quiet)


def _cmd_describe(args: argparse.Namespace) -> int:
    from logloc.pipeline import describe

    with _progress(args, "describe") as progress:
        summary = describe(
            args.logs, args.output, method=args.method, map_path=args.map,
            cameras=args.camera, every_n=args.every_n, progress=progress,
        )
    print(f"{summary.path}: {summary.frames} descriptors ({summary.method_id})")
    return EXIT_OK


def _cmd_build_map(args: argparse.Namespace) -> int:
    from logloc.pipeline import build_map

    with _progress(args, "build-map") as progress:
        summary = build_map(
            args.logs, args.output, method=args.method, pose_topic=args.pose_topic,
            world_frame=args.world_frame, cameras=args.camera, every_n=args.every_n,
            min_distance_m=args.min_distance, progress=progress,
        )
    frames = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    extra = f"; {summary.without_pose} frames without a pose skipped" if summary.without_pose else ""
    print(f"{summary.path}: map of {frames} images ({summary.method_id}){extra}")
    return EXIT_OK


def _cmd_localize(args: argparse.Namespace) -> int:
    from logloc.pipeline import localize

    with _progress(args, "localize") as progress:
        summary = localize(
            args.queries, args.map, args.output, args.poses, pose_format=args.pose_format,
            top_k=args.top_k, method=args.method, cameras=args.camera, progress=progress,
        )
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(summary.queries.items()))
    print(f"{summary.out}: localized {counts}; poses in {', '.join(map(str, summary.poses))}")
    return EXIT_OK


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from logloc.evaluation import format_table, to_json
    from logloc.pipeline import evaluate

    by = ("condition", "region") if args.by_region else ("condition",)
    table = evaluate(
        args.poses, args.gt, gt_topic=args.gt_topic, gt_world_frame=args.gt_world_frame,
        localized=args.localized or (), by=by,
    )
    if args.json:
        print(json.dumps(to_json(table), indent=2))
    else:
        print(format_table(table))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="logloc", description="Relocalize robot logs offline.")
    parser.add_argument("--version", action="version", version=f"logloc {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("info", help="topics, cameras and pose sources of logs")
    p.add_argument("logs", nargs="+", help="MCAP, .bag, .db3 files or rosbag2 folders")
    p.add_argument("--json", action="store_true", help="print JSON (schema in README.md)")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("synth", help="write synthetic seasons logs (map + query traversals)")
    p.add_argument("out_dir")
    p.add_argument("--format", default="ros2", choices=["ros2", "ros1", "foxglove"])
    p.add_argument("--frames", type=int, default=None, help="frames per traversal")
    p.add_argument("--width", type=int, default=None)
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", default="", help="comma-separated query conditions")
    p.set_defaults(func=_cmd_synth)

    from logloc.descriptors import DEFAULT_METHOD, available_methods

    methods = ", ".join(available_methods())

    p = sub.add_parser("describe", help="compute global descriptors into a new MCAP file")
    p.add_argument("logs", nargs="+")
    p.add_argument("-o", "--output", required=True, help="output MCAP file")
    p.add_argument("--method", default=DEFAULT_METHOD, help=f"descriptor method ({methods}); default {DEFAULT_METHOD}")
    p.add_argument("--map", default=None, help="take the method and its fitted state from this map")
    p.add_argument("--camera", action="append", help="camera name, namespace or topic (repeatable)")
    p.add_argument("--every-n", type=int, default=1, help="use every N-th frame")
    p.set_defaults(func=_cmd_describe)

    p = sub.add_parser("build-map", help="make a map from logs whose images have poses")
    p.add_argument("logs", nargs="+", help="one or several traversals")
    p.add_argument("-o", "--output", required=True, help="map file (MCAP)")
    p.add_argument("--method", default=DEFAULT_METHOD, help=f"descriptor method ({methods}); default {DEFAULT_METHOD}")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--pose-topic", default=None, help="topic giving camera poses")
    src.add_argument("--world-frame", default=None, help="chain /tf from this frame to each image frame")
    p.add_argument("--camera", action="append", help="camera name, namespace or topic (repeatable)")
    p.add_argument("--every-n", type=int, default=1, help="use every N-th frame")
    p.add_argument("--min-distance", type=float, default=0.0, help="skip frames closer than this (m)")
    p.set_defaults(func=_cmd_build_map)

    p = sub.add_parser("localize", help="localize query logs against a map")
    p.add_argument("queries", nargs="+", help="query logs")
    p.add_argument("--map", required=True)
    p.add_argument("-o", "--output", required=True, help="output MCAP with pose and localization channels")
    p.add_argument("--poses", required=True, help="pose file to write")
    p.add_argument("--pose-format", default="vl", choices=["vl", "tum"])
    p.add_argument("--top-k", type=int, default=10, help="map matches kept per query")
    p.add_argument("--method", default=None, help="check the map was built with this method")
    p.add_argument("--camera", action="append", help="query camera (repeatable)")
    p.set_defaults(func=_cmd_localize)

    p = sub.add_parser("evaluate", help="score a pose file against ground-truth poses")
    p.add_argument("poses")
    p.add_argument("--gt", action="append", required=True, help="query log with ground-truth poses (repeatable)")
    p.add_argument("--gt-topic", default=None, help="pose topic with the ground truth")
    p.add_argument("--gt-world-frame", default=None, help="ground truth from /tf in this frame")
    p.add_argument("--localized", action="append", help="localized MCAP (adds recall@N)")
    p.add_argument("--by-region", action="store_true", help="also group by region (synthetic logs)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


# Later stages (pipeline commands) add their subcommands here.
_EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []  # type: ignore[type-arg]


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("logloc: %(levelname)s: %(message)s"))
    root = logging.getLogger("logloc")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet)
    try:
        return int(args.func(args))
    except LoglocError as err:
        sys.stderr.write(f"logloc: error: {err}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write("logloc: interrupted\n")
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception:
        sys.stderr.write("logloc: internal error (a bug in logloc; please report it):\n")
        traceback.print_exc(file=sys.stderr)
        return EXIT_INTERNAL
