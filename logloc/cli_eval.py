"""The `logloc` subcommands that score pose files: evaluate and report (evaluate's options,
and report's ground-truth ones, are generated from logloc.stages.evaluate.EvaluateConfig:
logloc.cli_options)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from logloc.cli_common import check_inputs
from logloc.cli_options import config_from_args, defer_config_options
from logloc.errors import EXIT_OK

# The EvaluateConfig fields report has flags for (its --localized is one file per pose file).
REPORT_FIELDS = ("gt_logs", "gt_topic", "gt_world_frame", "name_by")


def _cmd_evaluate(args: argparse.Namespace) -> int:
    # deferred: the scoring (polars, the readers), as every command's work (logloc.cli_common)
    from logloc.evaluation import format_table, to_json
    from logloc.evaluation.ape import ape_json, format_ape_table
    from logloc.evaluation.per_pose import write_errors
    from logloc.stages import EvaluateConfig

    config = config_from_args(EvaluateConfig, args, [])
    by = config.groups()
    ev = config.score(args.poses)
    ev.require_matches()
    table, ape = ev.table(by), ev.ape(by)
    # several query logs (robots): the same scores per log too
    per_log = (ev.table(("log",)), ev.ape(("log",))) if len(set(config.gt_logs)) > 1 else None
    if args.errors:
        write_errors(args.errors, ev.per_pose())
    if args.json:
        out = to_json(table)
        if per_log is not None:
            out["per_log"] = to_json(per_log[0])["groups"]
        out["ape"] = ape_json(ape)
        if per_log is not None:
            out["ape_per_log"] = ape_json(per_log[1])
        print(json.dumps(out, indent=2))
        return EXIT_OK
    print(format_table(table))
    print("\nAPE of the localized queries (as evo_ape, no alignment):\n" + format_ape_table(ape))
    if per_log is not None:
        print("\nper query log:\n" + format_table(per_log[0]))
        print("\nAPE per query log:\n" + format_ape_table(per_log[1]))
    if args.errors:
        print(f"\nper-pose errors in {args.errors}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    # deferred: the report (matplotlib, the readers), as every command's work (logloc.cli_common)
    from logloc.io.kinds import check_pose_file
    from logloc.report import write_report
    from logloc.stages import EvaluateConfig

    truth = config_from_args(EvaluateConfig, args, [], only=REPORT_FIELDS)
    for poses in args.poses:
        check_pose_file(poses)
    check_inputs(truth.gt_logs, "a query log with ground-truth poses (--gt)")
    summary = write_report(
        args.poses, truth.gt_logs, args.map, args.output, localized=args.localized or (),
        map_logs=args.map_log, labels=args.label, gt_topic=truth.gt_topic,
        gt_world_frame=truth.gt_world_frame, worst=args.worst, title=args.title, name_by=truth.name_by,
    )
    print(summary.path)
    return EXIT_OK


def _add_evaluate_outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--errors", default=None, metavar="FILE",
                   help="write one CSV row per query: name, stamp_ns, condition, log, localized, "
                        "trans_err_m, rot_err_deg, refined (true/false from --localized)")


def add_commands(sub: Any) -> None:
    """Add these subcommands to the `logloc` subparsers ``sub``."""
    p = sub.add_parser("evaluate", help="score a pose file against ground-truth poses")
    p.add_argument("poses")
    defer_config_options(p, "EvaluateConfig")
    p.defer(_add_evaluate_outputs)  # after the config's options, as before
    p.add_argument("--json", action="store_true", help="print every table as JSON")  # now: `logloc --json` sees it
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("report", help="HTML evaluation report with plots (one or several runs)")
    p.add_argument("poses", nargs="+", help="pose file(s); several = runs shown side by side")
    p.add_argument("--map", required=True, help="the map the queries were localized against")
    p.add_argument("-o", "--output", required=True, help="report folder (index.html + PNGs)")
    p.add_argument("--localized", action="append", help="localized MCAP (adds recall@N and the matched images); one per pose file")
    p.add_argument("--map-log", action="append", help="map image logs (default: the map's recorded sources)")
    p.add_argument("--label", action="append", help="run label, one per pose file (default: file stems)")
    p.add_argument("--worst", type=int, default=6, help="failures shown per run (default 6)")
    p.add_argument("--title", default=None, help="page title")
    defer_config_options(p, "EvaluateConfig", only=REPORT_FIELDS)
    p.set_defaults(func=_cmd_report)
