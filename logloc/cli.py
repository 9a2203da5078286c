"""The `logloc` command: a thin layer over the Python API; owns the terminal and exit codes."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc import __version__
from logloc.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_PARTIAL, LoglocError
from logloc.progress import Progress

log = logging.getLogger("logloc")



class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2 (its default code)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def _cmd_info(args: argparse.Namespace) -> int:
    from logloc.info import format_info, log_info

    info = log_info(args.logs, check=args.check)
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
    if args.query_motion:
        kwargs["query_motion"] = tuple(m for m in args.query_motion.split(",") if m)
    config = SynthConfig(**kwargs)  # type: ignore[arg-type]
    with Progress("synth frames", enabled=not args.quiet) as progress:
        paths = generate(args.out_dir, config, progress=progress)
    for p in paths:
        print(p)
    return EXIT_OK


def _progress(args: argparse.Namespace, label: str) -> Progress:
    return Progress(label, enabled=not args.quiet)


def _method_options(args: argparse.Namespace) -> dict[str, object] | None:
    """The descriptor method's options from ``--method-opt name=value`` (typed by the
    method's declared options) and ``--weights``."""
    from logloc.descriptors import DEFAULT_METHOD, method_class

    pairs = args.method_opt or []
    method = args.method or DEFAULT_METHOD  # describe's --method is None without one (the map's)
    opts: dict[str, object] = dict(method_class(method).parse_options(pairs)) if pairs else {}
    if args.weights:
        opts["weights"] = args.weights
    return opts or None


def _methods_help() -> str:
    """The epilog of describe and build-map: every method's options with their defaults."""
    from logloc.descriptors import available_methods, method_class

    lines = ["descriptor method options (--method-opt NAME=VALUE, repeatable; lists comma-separated):"]
    for name in available_methods():
        cls = method_class(name)
        needs = [w for w, on in (("fitted on the map's images", cls.needs_fit), ("trained", cls.trained),
                                 ("reads label images", cls.needs_labels)) if on]
        lines.append(f"  {name}" + (f" ({', '.join(needs)})" if needs else " (training-free)") + ":")
        for o in cls.option_specs():
            lines.append(f"    {o.name}={o.show_default()}" + (f"  {o.help}" if o.help else ""))
    return "\n".join(lines)


def _add_method_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method-opt", action="append", metavar="NAME=VALUE",
                   help="set an option of the descriptor method, e.g. pca_dim=256 (listed below)")


def _drive(args: argparse.Namespace, stage: Any, inputs: Sequence[str], outputs: Any, label: str) -> tuple[Any, Any]:
    """The stage's summary and the fleet's (None for a single-process run): the stage run
    once in this process, or through logloc.fleet when a fleet flag is given."""
    from logloc.stages import run_once

    with _progress(args, label) as progress:
        if not _wants_fleet(args):
            return run_once(stage, inputs, outputs, progress), None
        from logloc.fleet import run_fleet

        fleet = run_fleet(stage, inputs, outputs, executor=args.executor or ("ray" if args.address else "local"),
                          address=args.address, resume=args.resume, run_dir=args.run_dir,
                          segment_s=args.segment, progress=progress)
    return fleet.result, fleet


def _cmd_describe(args: argparse.Namespace) -> int:
    from logloc.stages import DescribeConfig, DescribeStage, Files

    config = DescribeConfig(method=args.method, method_options=_method_options(args) or {}, map_path=args.map,
                            cameras=_cameras(args), every_n=args.every_n, strict=args.strict)
    summary, fleet = _drive(args, DescribeStage(config), args.logs, Files(Path(args.output)), "describe")
    print(f"{summary.path}: {summary.frames} descriptors ({summary.method_id}){_damaged_note(summary.damaged)}")
    return _fleet_exit(args, fleet)


def _cameras(args: argparse.Namespace) -> tuple[str, ...] | None:
    return tuple(args.camera) if args.camera else None


def _damaged_note(damaged: dict[str, dict[str, int]] | None) -> str:
    """'; 3 damaged images skipped (cam0: corrupt 2, empty 1)' or ''."""
    if not damaged:
        return ""
    total = sum(sum(r.values()) for r in damaged.values())
    cams = "; ".join(f"{c}: " + ", ".join(f"{k} {v}" for k, v in sorted(r.items())) for c, r in sorted(damaged.items()))
    return f"; {total} damaged images skipped ({cams})"


def _cmd_build_map(args: argparse.Namespace) -> int:
    from logloc.stages import BuildMapConfig, BuildMapStage, Files

    config = BuildMapConfig(method=args.method, method_options=_method_options(args) or {},
                            pose_topic=args.pose_topic, world_frame=args.world_frame, cameras=_cameras(args),
                            every_n=args.every_n, min_distance_m=args.min_distance, strict=args.strict,
                            local_features=args.local_features, camera_map=_camera_map(args, args.logs))
    summary, fleet = _drive(args, BuildMapStage(config), args.logs, Files(Path(args.output)), "build-map")
    frames = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    extra = f"; {summary.without_pose} frames without a pose skipped" if summary.without_pose else ""
    extra += _damaged_note(summary.damaged)
    print(f"{summary.path}: map of {frames} images ({summary.method_id}){extra}")
    return _fleet_exit(args, fleet)


def _cmd_localize(args: argparse.Namespace) -> int:
    from logloc.io.posefile import log_ids
    from logloc.stages import Files, LocalizeConfig, LocalizeStage

    config = LocalizeConfig(
        map_path=args.map, pose_format=args.pose_format, top_k=args.top_k, method=args.method,
        cameras=_cameras(args), sequence=args.sequence, two_sided=args.two_sided,
        sequence_search=args.sequence_search,
        odometry_topic=args.odometry_topic, pose_from=args.pose_from, pose_k=args.pose_k, index=args.index,
        index_storage=args.index_storage, strict=args.strict, refine=args.refine,
        camera_map=_camera_map(args, args.queries), name_by=args.name_by,
        # the ids of all query logs (a fleet job sees one)
        log_names=log_ids(args.queries) if args.name_by == "log" else {},
        retrieval_poses=args.retrieval_poses is not None,
    )
    outputs = Files(Path(args.output), Path(args.poses), Path(args.retrieval_poses) if args.retrieval_poses else None)
    summary, fleet = _drive(args, LocalizeStage(config), args.queries, outputs, "localize")
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(summary.queries.items()))
    note = f" ({sum(summary.refined.values())} refined to 6-DoF)" if summary.refined else ""
    print(f"{summary.out}: localized {counts}{note}; poses in {', '.join(map(str, summary.poses))}"
          f"{_damaged_note(summary.damaged)}")
    return _fleet_exit(args, fleet)


def _camera_map(args: argparse.Namespace, logs: Sequence[str]) -> dict[str, str]:
    """--camera-map's pairs, checked against all the logs before a fleet run splits them."""
    from logloc.cameramap import check_logs, parse_camera_map

    pairs = parse_camera_map(args.camera_map)
    check_logs(logs, pairs)
    return pairs


def _add_camera_map(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--camera-map", action="append", metavar="CAMERA=MAP_CAMERA", help=what + " (repeatable)")


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from logloc.evaluation import format_table, to_json
    from logloc.pipeline import evaluate

    by = ("condition", "region") if args.by_region else ("condition",)
    name_by = None if args.name_by == "auto" else args.name_by
    kw = {"gt_topic": args.gt_topic, "gt_world_frame": args.gt_world_frame,
          "localized": args.localized or (), "name_by": name_by}
    table = evaluate(args.poses, args.gt, by=by, **kw)
    # several query logs (robots): the same scores per log too
    per_log = evaluate(args.poses, args.gt, by=("log",), **kw) if len(set(args.gt)) > 1 else None
    if args.json:
        out = to_json(table)
        if per_log is not None:
            out["per_log"] = to_json(per_log)["groups"]
        print(json.dumps(out, indent=2))
    else:
        print(format_table(table))
        if per_log is not None:
            print("\nper query log:\n" + format_table(per_log))
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from logloc.report import write_report

    summary = write_report(
        args.poses, args.gt, args.map, args.output, localized=args.localized or (),
        map_logs=args.map_log, labels=args.label, gt_topic=args.gt_topic,
        gt_world_frame=args.gt_world_frame, worst=args.worst, title=args.title,
        name_by=None if args.name_by == "auto" else args.name_by,
    )
    print(summary.path)
    return EXIT_OK


def _cmd_export_map(args: argparse.Namespace) -> int:
    from logloc.export import export_colmap

    summary = export_colmap(args.map, args.output)
    print(f"{summary.folder}: COLMAP text model of {summary.images} images, {summary.cameras} cameras")
    return EXIT_OK


def _cmd_layout(args: argparse.Namespace) -> int:
    from logloc.report.layout import write_layout

    print(write_layout(args.output, args.namespace, image_topic=args.image_topic, world_frame=args.world_frame,
                       gt_topic=args.gt_topic))
    return EXIT_OK


def _cmd_train_seg(args: argparse.Namespace) -> int:
    from logloc.errors import UsageError
    from logloc.training.segmentation import SegTrainConfig, train_seg

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WxH, e.g. 160x120, got {args.size!r}") from None
    config = SegTrainConfig(
        preset=args.preset, input_size=(w, h), steps=args.steps, batch_labeled=args.batch,
        batch_pairs=args.pairs, lr=args.lr, omega=args.omega, corr_warmup=args.corr_warmup,
        clusters=args.clusters,
        seed=args.seed, threads=args.threads,
    )
    with _progress(args, "train-seg steps") as progress:
        summary = train_seg(
            args.logs, args.output, config, reference=args.reference, label_logs=args.label_log,
            every_n=args.every_n, correspondences=args.correspondences, camera=args.camera,
            init=args.init, progress=progress,
        )
    print(f"{summary.path}: {summary.steps} steps on {summary.labeled_images} labelled images and "
          f"{summary.pairs} pairs; L_ce {summary.loss_ce:.3f}, L_corr {summary.loss_corr:.3f} "
          f"({summary.seconds:.0f} s, {summary.images_per_s:.1f} images/s)")
    return EXIT_OK


def _cmd_segment(args: argparse.Namespace) -> int:
    from logloc.stages import Files, SegmentConfig, SegmentStage

    config = SegmentConfig(checkpoint=args.checkpoint, cameras=_cameras(args), every_n=args.every_n,
                           colour=not args.no_colour, threads=args.threads, strict=args.strict)
    summary, fleet = _drive(args, SegmentStage(config), args.logs, Files(Path(args.output)), "segment")
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    print(f"{summary.path}: segmented {counts} ({summary.checkpoint_id}, {summary.images_per_s:.1f} images/s)"
          f"{_damaged_note(summary.damaged)}")
    return _fleet_exit(args, fleet)


# -- fleet runs (logloc.fleet): --executor, --address, --resume, --run-dir ------------------


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _distance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite distance >= 0 (m), got {text}")
    return value


def _add_strict(p: argparse.ArgumentParser) -> None:
    p.add_argument("--strict", action="store_true",
                   help="fail on the first damaged image instead of skipping and counting it")


def _add_fleet_options(p: argparse.ArgumentParser) -> None:
    """Fleet flags for a stage's command; any of them routes it through logloc.fleet."""
    g = p.add_argument_group("fleet (one job per log or segment; any of these runs it through logloc.fleet)")
    g.add_argument("--executor", default=None, choices=["local", "ray"],
                   help="where jobs run: local (this process) or ray (actors; pip install 'logloc[fleet]')")
    g.add_argument("--address", default=None, help="Ray cluster to join (implies --executor ray)")
    g.add_argument("--resume", action="store_true", help="skip jobs the run folder holds complete and unchanged")
    g.add_argument("--run-dir", default=None, help="folder for part files and manifest.json (default OUTPUT.run)")
    g.add_argument("--segment", type=float, default=None, metavar="SECONDS",
                   help="cut logs longer than this (log time) into one job per SECONDS-long segment")


def _wants_fleet(args: argparse.Namespace) -> bool:
    return bool(args.executor or args.address or args.resume or args.run_dir or args.segment is not None)


def _fleet_exit(args: argparse.Namespace, summary: Any) -> int:
    """After a fleet run, name each failed log on stderr and exit EXIT_PARTIAL if any failed."""
    if summary is not None:
        from logloc.fleet import failure_lines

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="logloc", description="Relocalize robot logs offline.")
    parser.add_argument("--version", action="version", version=f"logloc {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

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

    from logloc.descriptors import DEFAULT_METHOD, available_methods

    methods = ", ".join(available_methods())
    from logloc.localize.pose_from_neighbours import POSE_METHODS
    from logloc.localize.search import BACKENDS, DEFAULT_TOP_K, STORAGES
    from logloc.localize.sequence import SEARCH_FLEX, SEARCHES

    p = sub.add_parser("describe", help="compute global descriptors into a new MCAP file",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_methods_help())
    p.add_argument("logs", nargs="+")
    p.add_argument("-o", "--output", required=True, help="output MCAP file")
    p.add_argument("--method", default=None, help=f"descriptor method ({methods}); default {DEFAULT_METHOD}, "
                   "or the map's with --map (another one is refused)")
    p.add_argument("--map", default=None, help="take the method and its fitted state from this map")
    p.add_argument("--weights", default=None, help="model file for a trained method (hybrid); default: the shipped one")
    _add_method_options(p)
    p.add_argument("--camera", action="append", help="camera name, namespace or topic (repeatable)")
    p.add_argument("--every-n", type=_positive_int, default=1, help="use every N-th frame")
    _add_strict(p)
    p.set_defaults(func=_cmd_describe)
    _add_fleet_options(p)

    p = sub.add_parser("build-map", help="make a map from logs whose images have poses",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_methods_help())
    p.add_argument("logs", nargs="+", help="one or several traversals")
    p.add_argument("-o", "--output", required=True, help="map file (MCAP)")
    p.add_argument("--method", default=DEFAULT_METHOD, help=f"descriptor method ({methods}); default {DEFAULT_METHOD}")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--pose-topic", default=None, help="topic giving camera poses")
    src.add_argument("--world-frame", default=None, help="chain /tf from this frame to each image frame")
    p.add_argument("--camera", action="append", help="camera name, namespace or topic (repeatable)")
    p.add_argument("--every-n", type=_positive_int, default=1, help="use every N-th frame")
    p.add_argument("--min-distance", type=_distance, default=0.0, help="skip frames closer than this (m)")
    p.add_argument("--local-features", default="sift", choices=["sift", "none"],
                   help="local features + 3-D points for 6-DoF refinement (default sift); none: retrieval-only map")
    p.add_argument("--weights", default=None, help="model file for a trained method (hybrid); default: the shipped one")
    _add_method_options(p)
    _add_strict(p)
    _add_camera_map(p, "write this log camera's images into the map camera of another name, e.g. front=cam0")
    p.set_defaults(func=_cmd_build_map)
    _add_fleet_options(p)

    p = sub.add_parser("localize", help="localize query logs against a map")
    p.add_argument("queries", nargs="+", help="query logs")
    p.add_argument("--map", required=True)
    p.add_argument("-o", "--output", required=True, help="output MCAP with pose and localization channels")
    p.add_argument("--poses", required=True, help="pose file to write")
    p.add_argument("--pose-format", default="vl", choices=["vl", "tum", "kapture"],
                   help="vl (benchmark lines, default), tum (evo), kapture (--poses names a folder)")
    p.add_argument("--top-k", type=int, default=DEFAULT_TOP_K,
                   help=f"map matches kept per query (default {DEFAULT_TOP_K}, as in the Python API)")
    p.add_argument("--method", default=None, help="check the map was built with this method")
    p.add_argument("--camera", action="append", help="query camera (repeatable)")
    p.add_argument("--sequence", type=int, default=1, metavar="N",
                   help="match each frame with its camera's last N frames (SeqSLAM-style; default 1: single frame)")
    p.add_argument("--two-sided", action="store_true",
                   help="offline: centre the --sequence window on each frame instead of ending it there")
    p.add_argument("--sequence-search", default=SEARCH_FLEX, choices=list(SEARCHES),
                   help="--sequence paths: flex (default) may change speed, stop and restart at any "
                        "frame; lines are SeqSLAM's straight paths")
    p.add_argument("--odometry-topic", default=None, metavar="T",
                   help="query pose topic of wheel/visual odometry: its travelled distance constrains "
                        "--sequence paths (never guessed; drift of a few percent is tolerated)")
    p.add_argument("--pose-from", default="top1", choices=list(POSE_METHODS),
                   help="pose of the top-1 match, or a weighted average of the best --pose-k (ewb, bdi, csi)")
    p.add_argument("--pose-k", type=int, default=3, help="matches averaged by --pose-from (default 3)")
    p.add_argument("--index", default="exact", choices=list(BACKENDS),
                   help="search backend: exact (default), faiss, quantized (uint8 + float32 rerank), ivf (approximate)")
    p.add_argument("--retrieval-poses", default=None, metavar="FILE",
                   help="also write the retrieval-only poses (as --refine none) to FILE, e.g. for report")
    p.add_argument("--refine", default="auto", choices=["auto", "pnp", "none"],
                   help="6-DoF refinement by local features + PnP: auto (default) when the map has local "
                        "features, pnp (say so when it has none), none: retrieval poses")
    p.add_argument("--index-storage", default="float32", choices=list(STORAGES),
                   help="map descriptor storage of the exact backend")
    _add_strict(p)
    _add_camera_map(p, "match this query camera against the map camera of another name, e.g. front=cam0")
    p.add_argument("--name-by", default="camera", choices=["camera", "log"],
                   help="pose-file names <camera>/<stamp_us>.jpg (default; two logs giving one name is refused) "
                        "or <log>/<camera>/<stamp_us>.jpg, which cannot collide")
    p.set_defaults(func=_cmd_localize)
    _add_fleet_options(p)

    p = sub.add_parser("evaluate", help="score a pose file against ground-truth poses")
    p.add_argument("poses")
    p.add_argument("--gt", action="append", required=True, help="query log with ground-truth poses (repeatable)")
    p.add_argument("--gt-topic", default=None, help="pose topic with the ground truth")
    p.add_argument("--gt-world-frame", default=None, help="ground truth from /tf in this frame")
    p.add_argument("--localized", action="append", help="localized MCAP (adds recall@N)")
    p.add_argument("--by-region", action="store_true", help="also group by region (synthetic logs)")
    p.add_argument("--name-by", default="auto", choices=["auto", "camera", "log"],
                   help="how the pose file names images (localize --name-by); default: detected")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("report", help="HTML evaluation report with plots (one or several runs)")
    p.add_argument("poses", nargs="+", help="pose file(s); several = runs shown side by side")
    p.add_argument("--gt", action="append", required=True, help="query log with ground-truth poses (repeatable)")
    p.add_argument("--map", required=True, help="the map the queries were localized against")
    p.add_argument("-o", "--output", required=True, help="report folder (index.html + PNGs)")
    p.add_argument("--localized", action="append", help="localized MCAP (adds recall@N and the matched images); one per pose file")
    p.add_argument("--map-log", action="append", help="map image logs (default: the map's recorded sources)")
    p.add_argument("--label", action="append", help="run label, one per pose file (default: file stems)")
    p.add_argument("--worst", type=int, default=6, help="failures shown per run (default 6)")
    p.add_argument("--title", default=None, help="page title")
    p.add_argument("--name-by", default="auto", choices=["auto", "camera", "log"],
                   help="how the pose files name images (localize --name-by); default: detected")
    p.add_argument("--gt-topic", default=None, help="pose topic with the ground truth")
    p.add_argument("--gt-world-frame", default=None, help="ground truth from /tf in this frame")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("export-map", help="write a map's poses and intrinsics as a COLMAP text model (hloc)")
    p.add_argument("map", help="map file (MCAP) written by build-map")
    p.add_argument("-o", "--output", required=True, help="folder for cameras.txt, images.txt, points3D.txt")
    p.set_defaults(func=_cmd_export_map)

    p = sub.add_parser("layout", help="write the Foxglove layout for localized logs")
    p.add_argument("-o", "--output", required=True, help="layout file to write (JSON)")
    p.add_argument("--namespace", default="/cam0", help="camera namespace (default /cam0)")
    p.add_argument("--image-topic", default=None, help="image topic (default <namespace>/image_raw/compressed)")
    p.add_argument("--world-frame", default="world", help="frame the 3D panel draws in (default world)")
    p.add_argument("--gt-topic", default=None, help="ground-truth pose topic, e.g. /odom (default <namespace>/pose)")
    p.set_defaults(func=_cmd_layout)

    p = sub.add_parser("train-seg", help="train the PSPNet segmenter (cross-entropy + correspondence loss)")
    p.add_argument("logs", nargs="+", help="traversals: labels where a log has them, pairs between them")
    p.add_argument("-o", "--output", required=True, help="checkpoint to write (.pt)")
    p.add_argument("--reference", action="append", help="traversal correspondences point into (repeatable; "
                   "default: the synthetic reference traversal, else the first log)")
    p.add_argument("--label-log", action="append", help="use labels only from these logs (repeatable; default: all)")
    p.add_argument("--correspondences", default="auto", choices=["auto", "depth", "sift"],
                   help="exact from depth, SIFT matching, or depth where present (default)")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--size", default="160x120", help="model input WxH (default 160x120)")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch", type=int, default=6, help="labelled images per step")
    p.add_argument("--pairs", type=int, default=3, help="correspondence pairs per step")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--omega", type=float, default=1.0, help="weight of the correspondence loss (0: off)")
    p.add_argument("--corr-warmup", type=float, default=0.3,
                   help="share of the steps over which that weight ramps up from 0 (default 0.3)")
    p.add_argument("--clusters", type=int, default=0, help="k-means classes instead of labels (FGSN)")
    p.add_argument("--init", default=None, help="start from this checkpoint")
    p.add_argument("--camera", default=None, help="camera name, namespace or topic")
    p.add_argument("--every-n", type=_positive_int, default=1, help="use every N-th frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.set_defaults(func=_cmd_train_seg)

    p = sub.add_parser("segment", help="write semantic class-id and colour channels into a new MCAP")
    p.add_argument("logs", nargs="+")
    p.add_argument("-o", "--output", required=True, help="output MCAP file")
    p.add_argument("--checkpoint", default=None, help="segmentation checkpoint (default: the shipped one)")
    p.add_argument("--camera", action="append", help="camera name, namespace or topic (repeatable)")
    p.add_argument("--every-n", type=_positive_int, default=1, help="use every N-th frame")
    p.add_argument("--no-colour", action="store_true", help="write only the class-id channel")
    p.add_argument("--threads", type=_positive_int, default=None, help="torch threads (default: torch's choice)")
    _add_strict(p)
    p.set_defaults(func=_cmd_segment)
    _add_fleet_options(p)

    from logloc.training.cli import add_train_command

    add_train_command(sub)

    return parser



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
    except OSError as err:  # the machine, not logloc: a full disk, a folder that cannot be written
        from logloc.io.atomic import os_error_line

        sys.stderr.write(f"logloc: error: {os_error_line(err)}\n")
        return EXIT_BAD_INPUT
    except Exception:
        sys.stderr.write("logloc: internal error (a bug in logloc; please report it):\n")
        traceback.print_exc(file=sys.stderr)
        return EXIT_INTERNAL
