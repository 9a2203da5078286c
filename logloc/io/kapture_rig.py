"""A kapture export's rig and nanosecond stamps: ``sensors/rigs.txt`` for the cameras of one
device (from the query logs' /tf_static, else a ``--rig FILE``), record stamps from the
localized log's header stamps.

kapture's rigs.txt holds ``rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz`` with (q, t) the
sensor_from_rig transform (kapture composes camera_from_world = sensor_from_rig ·
rig_from_world). From /tf_static a camera's device is the frame reached by climbing static
transforms from the camera's image frame (the T265's ``camera_pose_frame``, a robot's
``base_link``); cameras of one device form one rig named after that frame. The trajectories
stay per camera: each query image is localized on its own.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from logloc.errors import KIND_CORRUPT, KIND_NOT_FOUND, UsageError
from logloc.io import msg as _msg
from logloc.io.atomic import atomic_path, output_group
from logloc.io.log import NO_POSES, open_log
from logloc.io.mcap_logloc import _names_by_log, read_logloc_messages
from logloc.io.posefile import log_ids
from logloc.io.posefile_kapture import (
    KAPTURE_VERSION_LINE,
    RECORDS_CAMERA,
    TRAJECTORIES,
    KaptureError,
    _num,
)
from logloc.io.poses import TfBuffer, is_static_tf_topic, normalize_frame, pose_samples
from logloc.io.topics import camera_name
from logloc.types import Pose, QueryKey

log = logging.getLogger(__name__)

RIGS = Path("sensors") / "rigs.txt"
Rig = dict[str, dict[str, Pose]]  # rig id -> sensor id -> sensor_from_rig


def read_rig_file(path: str | os.PathLike[str]) -> Rig:
    """A kapture rigs.txt (``rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz``, sensor_from_rig)
    whose sensor ids are logloc camera names.

    Raises:
        KaptureError: the file is missing or a line is not a rig line (file and line named).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise KaptureError(f"{p}: cannot read the rig file: {getattr(err, 'strerror', None) or err}", path=p,
                           kind=KIND_NOT_FOUND) from err
    rig: Rig = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = [x.strip() for x in line.split(",")]
        try:
            if len(f) != 9:
                raise ValueError(f"expected 'rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz', got {len(f)} fields")
            v = [float(x) for x in f[2:]]
            if not all(np.isfinite(v)):
                raise ValueError("non-finite number")
            rig.setdefault(f[0], {})[f[1]] = Pose(np.array(v[:4]), np.array(v[4:]))
        except ValueError as err:
            raise KaptureError(f"{p}:{n}: {err}", path=p, kind=KIND_CORRUPT) from err
    if not rig:
        raise KaptureError(f"{p}: no rig lines", path=p, kind=KIND_CORRUPT)
    return rig


def rig_from_tf_static(log_path: str | os.PathLike[str], prefix: str = "") -> Rig:
    """The rigs of a log's cameras from its /tf_static: each camera's image frame climbed
    along static transforms to its device frame; {} when the log has no static transforms
    above its cameras. ``prefix`` ('<log>/' with --name-by log) goes before ids."""
    tf = TfBuffer()
    frames: dict[str, str] = {}
    with open_log([Path(log_path)]) as lg:
        static = [t.topic for t in lg.topics() if is_static_tf_topic(t.topic)]
        if not static:
            return {}
        for raw in lg.messages(static):
            tf.add_all(pose_samples(raw.canonical_type, raw.decoded), static=True)
        for f in lg.frames(poses=NO_POSES, decode=False):
            frames.setdefault(f.camera, normalize_frame(f.frame_id))
            if len(frames) == len(lg.cameras()):
                break
    rig: Rig = {}
    for camera, frame in sorted(frames.items()):
        top = frame
        while tf.has_frame(top) and tf.parent(top) is not None and tf.is_static(top):
            top = tf.parent(top) or top
        if top == frame:
            continue  # no static transform above this camera: not part of a rig
        rig_from_camera = tf.lookup(top, frame, 0, None)
        if rig_from_camera is not None:
            rig.setdefault(prefix + top, {})[prefix + camera] = rig_from_camera.inverse()
    return rig


def header_stamps(localized: str | os.PathLike[str]) -> dict[str, int]:
    """Pose-file name -> the image header stamp in ns, from a localized log's pose channels."""
    by_log = _names_by_log(localized)
    out: dict[str, int] = {}
    for ns, _t, msg in read_logloc_messages(localized, "pose"):
        stamp = _msg.header_stamp_ns(msg)
        if stamp is None:
            continue
        log_id = ""
        if by_log:
            log_id, _, rest = ns.lstrip("/").partition("/")
            ns = "/" + rest
        out[QueryKey.of(camera_name(ns), stamp, log_id).name] = int(stamp)
    return out


def log_prefixes(queries: Sequence[str | os.PathLike[str]], name_by: str) -> dict[str, str]:
    """'<log id>/' per query log with ``--name-by log`` (the kapture devices' prefix), else {}."""
    return {k: v + "/" for k, v in log_ids(queries).items()} if name_by == "log" else {}


def finish_kapture(folder: str | os.PathLike[str], localized: str | os.PathLike[str],
                   query_logs: Sequence[str | os.PathLike[str]], *, rig_file: str | os.PathLike[str] | None = None,
                   log_prefixes: Mapping[str, str] | None = None) -> Rig:
    """Give a kapture export written by localize its records' nanosecond stamps (from the
    localized log) and its rigs.txt (``rig_file``, else the query logs' /tf_static), each
    file replaced atomically. Returns the rig written ({} for none).

    Raises:
        KaptureError: the rig file is unreadable or names a camera the export does not have.
    """
    root = Path(folder)
    stamps = header_stamps(localized)
    with output_group():  # the files appear together, or not at all
        return _finish(root, stamps, query_logs, rig_file, log_prefixes or {})


def _finish(root: Path, stamps: Mapping[str, int], query_logs: Sequence[str | os.PathLike[str]],
            rig_file: str | os.PathLike[str] | None, log_prefixes: Mapping[str, str]) -> Rig:
    devices = _rewrite_stamps(root, stamps)
    if rig_file is not None:
        rig = read_rig_file(rig_file)
    else:
        rig = {}
        for q in query_logs:
            for rid, sensors in rig_from_tf_static(q, log_prefixes.get(str(q), "")).items():
                rig.setdefault(rid, {}).update(sensors)
    rig = {rid: s for rid, s in rig.items() if rig_file is not None or set(s) & devices}
    unknown = sorted({s for sensors in rig.values() for s in sensors} - devices)
    if rig_file is not None and unknown:
        raise KaptureError(f"{rig_file}: names cameras the kapture export has no images of: {', '.join(unknown)} "
                           f"(its cameras: {', '.join(sorted(devices))})", path=rig_file, kind=KIND_NOT_FOUND)
    if rig:
        lines = [KAPTURE_VERSION_LINE, "# rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz"]
        for rid in sorted(rig):
            for sid, p in sorted(rig[rid].items()):
                if sid in devices:
                    lines.append(", ".join([rid, sid, *map(_num, [*p.q_wxyz, *p.t_xyz])]))
        _write(root / RIGS, lines)
    return rig


def _write(path: Path, lines: list[str]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def _rewrite_stamps(root: Path, stamps: Mapping[str, int]) -> set[str]:
    """records_camera.txt and trajectories.txt with each image's header stamp in ns (the
    microsecond name's stamp where the localized log has none); returns the devices."""
    recs, traj = root / RECORDS_CAMERA, root / TRAJECTORIES
    if not recs.is_file() or not traj.is_file():
        raise UsageError(f"{root}: not a kapture export (no {RECORDS_CAMERA} / {TRAJECTORIES})")
    old_to_new: dict[tuple[str, str], str] = {}
    rec_lines, devices = [], set()
    for line in recs.read_text(encoding="utf-8").splitlines():
        f = [x.strip() for x in line.split(",")]
        if line.startswith("#") or len(f) != 3:
            rec_lines.append(line)
            continue
        new = str(stamps.get(f[2], f[0]))
        old_to_new[(f[0], f[1])] = new
        devices.add(f[1])
        rec_lines.append(", ".join([new, f[1], f[2]]))
    traj_lines = []
    for line in traj.read_text(encoding="utf-8").splitlines():
        f = [x.strip() for x in line.split(",")]
        if not line.startswith("#") and len(f) == 9:
            f[0] = old_to_new.get((f[0], f[1]), f[0])
            line = ", ".join(f)
        traj_lines.append(line)
    body = [x for x in rec_lines if not x.startswith("#")]
    head = [x for x in rec_lines if x.startswith("#")]
    _write(recs, head + sorted(body, key=lambda x: (int(x.split(",")[0]), x)))
    tbody = [x for x in traj_lines if not x.startswith("#")]
    _write(traj, [x for x in traj_lines if x.startswith("#")] + sorted(tbody, key=lambda x: (int(x.split(",")[0]), x)))
    return devices
