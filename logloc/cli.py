"""The `logloc` command: a thin layer over the Python API; owns the terminal, signals and exit codes.

The subcommands live in logloc/cli_*.py (each module's ``add_commands(sub)``); this module
builds the parser, accepts the global options before or after the subcommand, lists the
commands for a bare ``logloc`` or ``logloc help``, turns SIGTERM into the same clean stop as
Ctrl-C, and maps errors to exit codes (logloc.errors.EXIT_*).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import traceback
from collections.abc import Sequence
from types import FrameType
from typing import Any

from logloc import __version__, cli_data, cli_eval, cli_map, cli_stages
from logloc.cli_common import Parser
from logloc.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_PARTIAL, LoglocError
from logloc.io.atomic import os_error_line
from logloc.progress import OnceFilter
from logloc.training.cli import add_train_command

log = logging.getLogger("logloc")

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_OK", "EXIT_PARTIAL", "EXIT_SIGINT", "EXIT_SIGTERM", "build_parser", "main"]

EXIT_SIGINT = 128 + signal.SIGINT  # 130, as shells report a process ended by Ctrl-C
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143


class Terminated(KeyboardInterrupt):
    """SIGTERM (what `timeout`, schedulers and container runtimes send), raised where the
    program is, so every cleanup that runs for Ctrl-C runs for it too: temporaries removed,
    fleet manifests left as after the last finished job."""


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def _add_global_options(p: argparse.ArgumentParser, *, top: bool) -> None:
    """-v/-q on the main parser and on every subcommand, so either place works; on a
    subcommand they default to 'not given' and leave the main parser's value alone."""
    keep: dict[str, Any] = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("-v", "--verbose", action="count", help="more log output (-vv: debug)",
                   **({"default": 0} if top else keep))
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors; no progress",
                   **({"default": False} if top else keep))
    p.add_argument("--progress", action="store_true", help="progress lines even when stderr is not a terminal",
                   **({"default": False} if top else keep))
    if top:
        p.add_argument("--json", action="store_true", default=False,
                       help="print JSON (the commands that have it: info, evaluate)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="logloc", description="Relocalize robot logs offline.",
                    epilog="`logloc help` lists the commands; `logloc COMMAND --help` tells one.")
    parser.add_argument("--version", action="version", version=f"logloc {__version__}")
    _add_global_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")

    p = sub.add_parser("help", help="list the commands, or show one command's help")
    p.add_argument("topic", nargs="?", help="a command")
    cli_data.add_commands(sub)
    cli_stages.add_commands(sub)
    cli_eval.add_commands(sub)
    cli_map.add_commands(sub)
    add_train_command(sub)
    for name, p in sub.choices.items():
        _add_global_options(p, top=False)
        for a in p._actions:
            if a.dest == "json":  # given before or after the command: the main parser's default
                a.default = argparse.SUPPRESS
        if "json" not in {a.dest for a in p._actions}:  # `logloc --json synth` says it does not apply
            p.set_defaults(_no_json=name)
    return parser


def command_lines(parser: argparse.ArgumentParser) -> list[str]:
    """'  name  one-line help' per subcommand, in the order they were added."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    width = max(len(n) for n in sub.choices)
    return [f"  {name.ljust(width)}  {helps.get(name, '')}" for name in sub.choices]


def _help(parser: argparse.ArgumentParser, topic: str | None) -> int:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if topic:
        if topic not in sub.choices:
            sys.stderr.write(f"logloc: error: no command {topic!r}; `logloc help` lists them\n")
            return EXIT_BAD_INPUT
        sub.choices[topic].print_help()
        return EXIT_OK
    print(f"usage: logloc [-h] [--version] [-v] [-q] COMMAND ...\n\nlogloc {__version__}: relocalize robot "
          "logs offline. Commands:\n")
    print("\n".join(command_lines(parser)))
    print("\n`logloc COMMAND --help` for a command's options; -q, -v and --json go before or after it.")
    return EXIT_OK


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("logloc: %(levelname)s: %(message)s"))
    handler.addFilter(OnceFilter())
    root = logging.getLogger("logloc")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def _finish_logging() -> None:
    """Say how often a warning that was said once came back (logloc.progress.OnceFilter)."""
    for h in logging.getLogger("logloc").handlers:
        for f in h.filters:
            if isinstance(f, OnceFilter) and isinstance(h, logging.StreamHandler):
                f.report(h.stream)


def main(argv: Sequence[str] | None = None) -> int:
    previous = _install_sigterm()
    try:
        return _main(list(sys.argv[1:] if argv is None else argv))
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _install_sigterm() -> Any:
    """Turn SIGTERM into Terminated from the first moment; the previous handler, or None when
    signals cannot be set here (not the main thread: a notebook's worker thread)."""
    try:
        previous = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:
        return None
    return previous


def _main(argv: list[str]) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None or args.command == "help":
            return _help(parser, getattr(args, "topic", None))
        if args.json and getattr(args, "_no_json", None):
            sys.stderr.write(f"logloc: error: --json does not apply to {args._no_json}\n")
            return EXIT_BAD_INPUT
        _setup_logging(args.verbose, args.quiet)
        return int(args.func(args))
    except LoglocError as err:
        sys.stderr.write(f"logloc: error: {err}\n")
        return EXIT_BAD_INPUT
    except Terminated:
        sys.stderr.write("logloc: terminated (SIGTERM)\n")
        return EXIT_SIGTERM
    except KeyboardInterrupt:
        sys.stderr.write("logloc: interrupted\n")
        return EXIT_SIGINT
    except BrokenPipeError:
        return EXIT_OK
    except OSError as err:  # the machine, not logloc: a full disk, a folder that cannot be written
        sys.stderr.write(f"logloc: error: {os_error_line(err)}\n")
        return EXIT_BAD_INPUT
    except Exception:
        sys.stderr.write("logloc: internal error (a bug in logloc; please report it):\n")
        traceback.print_exc(file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        _finish_logging()
