"""The `logloc` subcommands that run a stage (describe, build-map, localize, segment) and train-seg
(each command's options generated from its configs: logloc.cli_options)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from logloc.cli_common import (
    add_fleet_options,
    check_inputs,
    damaged_note,
    drive,
    fleet_exit,
    methods_help,
    progress_for,
)
from logloc.cli_map import add_to_map
from logloc.cli_options import add_config_options, config_from_args, defer_config_options
from logloc.errors import EXIT_OK, UsageError
from logloc.training.seg_config import SegTrainConfig, SegTrainData


def _loading(logs: list[str], map_path: str | None = None) -> str:
    """What the first progress line says is loading: 'loading map.mcap and 2 logs'."""
    what = f"{len(logs)} logs" if len(logs) > 1 else str(logs[0]) if logs else "logs"
    return f"loading {map_path} and {what}" if map_path else f"loading {what}"


def _cmd_describe(args: argparse.Namespace) -> int:
    with progress_for(args, "describe", loading=_loading(args.logs)) as progress:
        check_inputs(args.logs, "a log")
        from logloc.stages import DescribeConfig, DescribeStage, Files  # deferred: the stages

        config = config_from_args(DescribeConfig, args, args.logs)
        summary, fleet = drive(args, DescribeStage(config), args.logs, Files(Path(args.output)), progress)
    print(f"{summary.path}: {summary.frames} descriptors ({summary.method_id}){damaged_note(summary.damaged)}")
    return fleet_exit(args, fleet)


def _cmd_build_map(args: argparse.Namespace) -> int:
    if args.append is not None:  # an alias of `map add` (one owner of growing a map: logloc.cli_map)
        return add_to_map(args, args.append, "build-map --append")
    if args.output is None:
        raise UsageError("build-map: -o/--output is required (or --append MAP to grow a map)")
    with progress_for(args, "build-map", loading=_loading(args.logs)) as progress:
        check_inputs(args.logs, "a log")
        from logloc.stages import BuildMapConfig, BuildMapStage, Files  # deferred: the stages

        config = config_from_args(BuildMapConfig, args, args.logs)
        summary, fleet = drive(args, BuildMapStage(config), args.logs, Files(Path(args.output)), progress)
    frames = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    extra = f"; {summary.without_pose} frames without a pose skipped" if summary.without_pose else ""
    extra += damaged_note(summary.damaged)
    print(f"{summary.path}: map of {frames} images ({summary.method_id}){extra}")
    return fleet_exit(args, fleet)


def _cmd_localize(args: argparse.Namespace) -> int:
    with progress_for(args, "localize", loading=_loading(args.queries, args.map_path)) as progress:
        check_inputs(args.queries, "a query log", query=True)
        if args.rig and args.pose_format != "kapture":
            raise UsageError("--rig describes the cameras of a kapture export: give --pose-format kapture")
        from logloc.stages import Files, LocalizeConfig, LocalizeStage  # deferred: the stages

        config = config_from_args(LocalizeConfig, args, args.queries)
        outputs = Files(Path(args.output), Path(args.poses), Path(args.retrieval_poses) if args.retrieval_poses else None)
        summary, fleet = drive(args, LocalizeStage(config), args.queries, outputs, progress)
        if args.pose_format == "kapture":
            from logloc.io.kapture_rig import finish_kapture, log_prefixes  # deferred: the readers

            finish_kapture(args.poses, args.output, args.queries, rig_file=args.rig,
                           log_prefixes=log_prefixes(args.queries, args.name_by))
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(summary.queries.items()))
    note = f" ({sum(summary.refined.values())} refined to 6-DoF)" if summary.refined else ""
    print(f"{summary.out}: localized {counts}{note}; poses in {', '.join(map(str, summary.poses))}"
          f"{damaged_note(summary.damaged)}")
    return fleet_exit(args, fleet)


def _cmd_segment(args: argparse.Namespace) -> int:
    with progress_for(args, "segment", loading=_loading(args.logs)) as progress:
        check_inputs(args.logs, "a log")
        from logloc.stages import Files, SegmentConfig, SegmentStage  # deferred: the stages

        config = config_from_args(SegmentConfig, args, args.logs)
        summary, fleet = drive(args, SegmentStage(config), args.logs, Files(Path(args.output)), progress)
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    print(f"{summary.path}: segmented {counts} ({summary.checkpoint_id}, {summary.images_per_s:.1f} images/s)"
          f"{damaged_note(summary.damaged)}")
    return fleet_exit(args, fleet)


def _cmd_train_seg(args: argparse.Namespace) -> int:
    from logloc.training.segmentation import train_seg  # deferred: torch (~2 s)

    config = config_from_args(SegTrainConfig, args, args.logs)
    data = config_from_args(SegTrainData, args, args.logs)
    with progress_for(args, "train-seg", unit="steps", loading="") as progress:
        summary = train_seg(args.logs, args.output, config, progress=progress, **data.keywords())
    print(f"{summary.path}: {summary.steps} steps on {summary.labeled_images} labelled images and "
          f"{summary.pairs} pairs; L_ce {summary.loss_ce:.3f}, L_corr {summary.loss_corr:.3f} "
          f"({summary.seconds:.0f} s, {summary.images_per_s:.1f} images/s)")
    return EXIT_OK


def _methods() -> dict[str, str]:
    from logloc.descriptors import available_methods  # deferred: the methods

    return {"methods": ", ".join(available_methods())}


def _methods_epilog(p: argparse.ArgumentParser) -> None:
    p.epilog = methods_help()


def _add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default=None, metavar="FILE",
                   help="kapture: rigs.txt for the cameras (rig_id, sensor_id, qw..tz as sensor_from_rig, "
                        "sensor ids the camera names); default: from the query logs' /tf_static")


def add_commands(sub: Any) -> None:
    """Add these subcommands to the `logloc` subparsers ``sub`` (a stage command's options,
    generated from its config, are added when the command is parsed or shown)."""

    p = sub.add_parser("describe", help="compute global descriptors into a new MCAP file",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+")
    p.add_argument("-o", "--output", required=True, help="output MCAP file")
    defer_config_options(p, "DescribeConfig", fill=_methods)
    p.defer(_methods_epilog)
    p.set_defaults(func=_cmd_describe)
    p.defer(add_fleet_options)  # after the config's options, as before

    p = sub.add_parser("build-map", help="make a map from logs whose images have poses",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", help="one or several traversals")
    p.add_argument("-o", "--output", default=None, help="map file (MCAP); with --append: the grown map (default: MAP, replaced atomically)")
    p.add_argument("--append", metavar="MAP", default=None, help="add the logs to this map, as `logloc map add MAP LOGS` (the map's method, fitted state and local features kept)")
    defer_config_options(p, "BuildMapConfig", fill=_methods)
    p.defer(_methods_epilog)
    p.set_defaults(func=_cmd_build_map)
    p.defer(add_fleet_options)  # after the config's options, as before

    p = sub.add_parser("localize", help="localize query logs against a map")
    p.add_argument("queries", nargs="+", help="query logs")
    p.add_argument("-o", "--output", required=True, help="output MCAP with pose and localization channels")
    p.add_argument("--poses", required=True, help="pose file to write")
    defer_config_options(p, "LocalizeConfig")
    p.defer(_add_rig)
    p.set_defaults(func=_cmd_localize)
    p.defer(add_fleet_options)  # after the config's options, as before

    p = sub.add_parser("segment", help="write semantic class-id and colour channels into a new MCAP")
    p.add_argument("logs", nargs="+")
    p.add_argument("-o", "--output", required=True, help="output MCAP file")
    defer_config_options(p, "SegmentConfig")
    p.set_defaults(func=_cmd_segment)
    p.defer(add_fleet_options)  # after the config's options, as before

    p = sub.add_parser("train-seg", help="train the PSPNet segmenter (cross-entropy + correspondence loss)")
    p.add_argument("logs", nargs="+", help="traversals: labels where a log has them, pairs between them")
    p.add_argument("-o", "--output", required=True, help="checkpoint to write (.pt)")
    add_config_options(p, SegTrainData)
    add_config_options(p, SegTrainConfig)
    p.set_defaults(func=_cmd_train_seg)
