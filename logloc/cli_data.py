"""The `logloc` subcommands about logs and files: info, synth, export-map, layout."""

from __future__ import annotations

import argparse
import json
from typing import Any

from logloc.cli_common import check_inputs, progress_for
from logloc.errors import EXIT_OK


def _cmd_info(args: argparse.Namespace) -> int:
    # deferred: the readers, as every command's work (logloc.cli_common)
    from logloc.info import expand_logs, format_info, format_logs_info, log_info, logs_info

    logs = expand_logs(args.logs)
    check_inputs([str(p) for p in logs])
    if len(logs) > 1:  # several logs, or a folder of them: each on its own
        many = logs_info(args.logs, check=args.check)
        print(json.dumps(many, indent=2) if args.json else format_logs_info(many))
        return EXIT_OK
    info = log_info(args.logs, check=args.check)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    return EXIT_OK


def _cmd_synth(args: argparse.Namespace) -> int:
    from logloc.synth import SynthConfig, generate  # deferred: the synthetic world

    kwargs: dict[str, object] = {"seed": args.seed, "fmt": args.format}
    if args.frames is not None:
        kwargs["frames"] = args.frames
    if args.width is not None:
        kwargs["width"] = args.width
    if args.height is not None:
        kwargs["height"] = args.height
    if args.conditions:
        kwargs["query_conditions"] = tuple(c for c in args.conditions.split(",") if c)
    if args.query_motion:
        kwargs["query_motion"] = tuple(m for m in args.query_motion.split(",") if m)
    config = SynthConfig(**kwargs)  # type: ignore[arg-type]
    with progress_for(args, "synth", unit="frames", loading="") as progress:
        paths = generate(args.out_dir, config, progress=progress)
    for p in paths:
        print(p)
    return EXIT_OK


def _cmd_export_map(args: argparse.Namespace) -> int:
    from logloc.export import export_colmap  # deferred: the map reader

    summary = export_colmap(args.map, args.output, binary=args.binary, localized=args.localized or ())
    pairs = f", {summary.pairs} retrieval pairs" if args.localized else ""
    print(f"{summary.folder}: COLMAP {'binary' if args.binary else 'text'} model of {summary.images} images, "
          f"{summary.cameras} cameras, {summary.points} points{pairs}")
    return EXIT_OK


def _cmd_layout(args: argparse.Namespace) -> int:
    from logloc.report.layout import write_layout  # deferred: the report package (matplotlib)

    print(write_layout(args.output, args.namespace, image_topic=args.image_topic, world_frame=args.world_frame,
                       gt_topic=args.gt_topic))
    return EXIT_OK


def add_commands(sub: Any) -> None:
    """Add these subcommands to the `logloc` subparsers ``sub``."""
    p = sub.add_parser("info", help="topics, cameras and pose sources of logs")
    p.add_argument("logs", nargs="+", help="MCAP, .bag, .db3 files or rosbag2 folders")
    p.add_argument("--json", action="store_true", help="print JSON (schema in README.md)")
    p.add_argument("--check", action="store_true",
                   help="decode every image: count the decodable and the damaged ones per camera")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("synth", help="write synthetic seasons logs (map + query traversals)")
    p.add_argument("out_dir")
    p.add_argument("--format", default="ros2", choices=["ros2", "ros1", "foxglove"])
    p.add_argument("--frames", type=int, default=None, help="frames per traversal")
    p.add_argument("--width", type=int, default=None)
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", default="", help="comma-separated query conditions")
    p.add_argument("--query-motion", default="", metavar="M,...",
                   help="query traversals also drive with: stops (standing still), speed (half/double-speed "
                        "stretches), reverse (the route backwards, in reverse gear); comma-separated")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("export-map", help="write a map as a COLMAP model with its 3-D points (hloc)")
    p.add_argument("map", help="map file (MCAP) written by build-map")
    p.add_argument("-o", "--output", required=True, help="folder for cameras.txt, images.txt, points3D.txt")
    p.add_argument("--binary", action="store_true", help="write cameras.bin, images.bin, points3D.bin instead")
    p.add_argument("--localized", action="append", metavar="LOC.mcap",
                   help="a localized log: also write hloc's pairs-from-retrieval.txt of its queries (repeatable)")
    p.set_defaults(func=_cmd_export_map)

    p = sub.add_parser("layout", help="write the Foxglove layout for localized logs")
    p.add_argument("-o", "--output", required=True, help="layout file to write (JSON)")
    p.add_argument("--namespace", default="/cam0", help="camera namespace (default /cam0)")
    p.add_argument("--image-topic", default=None, help="image topic (default <namespace>/image_raw/compressed)")
    p.add_argument("--world-frame", default="world", help="frame the 3D panel draws in (default world)")
    p.add_argument("--gt-topic", default=None, help="ground-truth pose topic, e.g. /odom (default <namespace>/pose)")
    p.set_defaults(func=_cmd_layout)
