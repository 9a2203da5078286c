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
    from logloc.progress import Progress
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
