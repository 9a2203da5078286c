"""The pose file as a kapture folder: ``sensors/{sensors,trajectories,records_camera}.txt``.

kapture (naver/kapture, format 1.1) keeps camera poses in ``trajectories.txt`` as
``timestamp, device_id, qw, qx, qy, qz, tx, ty, tz`` with (q, t) camera_from_world (world to
device, as COLMAP and the vl pose file), the images in ``records_camera.txt`` as
``timestamp, device_id, image_path``, and each device in ``sensors.txt``. logloc writes:

- ``timestamp``: the image header stamp in integer nanoseconds (as kapture's own ROS export);
- ``device_id``: the part of the image's pose-file name before its last '/' (the camera,
  or ``<log>/<camera>`` with ``--name-by log``), so devices of two robots never merge;
- ``image_path``: the image's pose-file name (``<camera>/<stamp_us>.jpg``), so kapture and
  the vl pose file name images alike;
- ``sensors.txt``: one camera per device with the query camera's intrinsics
  (``camera_model``) or, without CameraInfo, ``UNKNOWN_CAMERA, width, height``.

The folder is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from logloc.errors import LoglocError, UsageError
from logloc.io.atomic import atomic_folder
from logloc.types import CameraInfo, Pose, QueryKey

log = logging.getLogger(__name__)

KAPTURE_VERSION_LINE = "# kapture format: 1.1"
SENSORS = Path("sensors") / "sensors.txt"
TRAJECTORIES = Path("sensors") / "trajectories.txt"
RECORDS_CAMERA = Path("sensors") / "records_camera.txt"


class KaptureError(LoglocError):
    """A kapture folder is missing a file or has a line that is not what kapture writes."""


def camera_model(info: CameraInfo) -> tuple[str, list[float]]:
    """The COLMAP / kapture camera model and its parameters (after width, height) of a
    CameraInfo: PINHOLE (fx, fy, cx, cy) without distortion, FULL_OPENCV for plumb_bob /
    rational_polynomial, OPENCV_FISHEYE for equidistant; UNKNOWN_CAMERA without a K.
    Both tools name these models alike."""
    k = list(info.k)
    if len(k) != 9 or not any(k) or k[0] <= 0 or k[4] <= 0:
        return "UNKNOWN_CAMERA", []
    pinhole = [k[0], k[4], k[2], k[5]]
    d = [float(v) for v in info.d]
    model = info.distortion_model.lower()
    if not any(d):
        return "PINHOLE", pinhole
    if model == "equidistant" and len(d) >= 4:
        return "OPENCV_FISHEYE", pinhole + d[:4]
    if model in ("plumb_bob", "rational_polynomial", "") and len(d) >= 4:
        # OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6]]; FULL_OPENCV takes k1 k2 p1 p2 k3 k4 k5 k6.
        return "FULL_OPENCV", pinhole + (d + [0.0] * 8)[:8]
    log.warning("camera %s: distortion model %r is not one kapture/COLMAP names; written as PINHOLE "
                "without its distortion", info.frame_id or "?", info.distortion_model)
    return "PINHOLE", pinhole


def _num(v: float) -> str:
    return repr(float(v) + 0.0)


def _check_id(value: str, what: str) -> None:
    if "," in value or value != value.strip() or not value:
        raise UsageError(f"{what} {value!r} cannot be a kapture field (no commas, no edge spaces)")


def _check_target(target: Path) -> None:
    """An existing ``target`` may be replaced only when it is an earlier kapture export."""
    if target.exists():
        if not target.is_dir():
            raise UsageError(f"{target}: exists and is not a folder; a kapture pose file is a folder")
        extra = [p.name for p in target.iterdir() if p.name != "sensors"]
        if extra or ((target / "sensors").exists() and not (target / SENSORS).is_file()):
            raise UsageError(f"{target}: folder is not empty and is not a kapture export; choose another")


def write_kapture(
    path: str | os.PathLike[str],
    records: Sequence[tuple[str, int, Pose]],
    cameras: Mapping[str, CameraInfo],
) -> Path:
    """Write (name, stamp_ns, world_from_camera) records as a kapture folder at ``path``.

    ``cameras`` maps each device id (a name's part before its last '/') to its CameraInfo
    (width and height at least).

    Raises:
        UsageError: a device without camera info, an id kapture cannot hold, or ``path`` is
            something other than a folder logloc may replace.
    """
    path = Path(path)
    devices = sorted({name.rpartition("/")[0] for name, _, _ in records})
    for dev in devices:
        _check_id(dev, "camera")
        if dev not in cameras:
            raise UsageError(f"{path}: no camera size or intrinsics for kapture device {dev!r}")
    seen: dict[tuple[int, str], str] = {}
    for name, stamp_ns, _ in records:
        _check_id(name, "image name")
        key = (stamp_ns, name.rpartition("/")[0])
        if key in seen:
            raise UsageError(f"{path}: images {seen[key]!r} and {name!r} share device and time stamp; "
                             "kapture keys records by (timestamp, device)")
        seen[key] = name
    sensors = [KAPTURE_VERSION_LINE, "# sensor_id, name, sensor_type, [sensor_params]+"]
    for dev in devices:
        info = cameras[dev]
        model, params = camera_model(info)
        fields = [dev, dev, "camera", model, str(int(info.width)), str(int(info.height)), *map(_num, params)]
        sensors.append(", ".join(fields))
    traj = [KAPTURE_VERSION_LINE, "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz"]
    recs = [KAPTURE_VERSION_LINE, "# timestamp, device_id, image_path"]
    for name, stamp_ns, world_from_camera in sorted(records, key=lambda r: (r[1], r[0])):
        dev = name.rpartition("/")[0]
        camera_from_world = world_from_camera.inverse()
        values = [*camera_from_world.q_wxyz, *camera_from_world.t_xyz]
        traj.append(", ".join([str(stamp_ns), dev, *map(_num, values)]))
        recs.append(", ".join([str(stamp_ns), dev, name]))
    _check_target(path)
    with atomic_folder(path) as tmp:
        (tmp / "sensors").mkdir()
        for rel, lines in ((SENSORS, sensors), (TRAJECTORIES, traj), (RECORDS_CAMERA, recs)):
            (tmp / rel).write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def is_kapture(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a kapture folder with trajectories (what read_kapture reads)."""
    return (Path(path) / TRAJECTORIES).is_file()


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise KaptureError(f"{path}: kapture file not found") from err
    except (OSError, UnicodeDecodeError) as err:
        raise KaptureError(f"{path}: cannot read: {err}") from err
    return [(n, [f.strip() for f in line.split(",")]) for n, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]


def read_kapture(path: str | os.PathLike[str]) -> list[tuple[str, int, Pose]]:
    """(image name, stamp_ns, world_from_camera) of every image of a kapture folder that has a
    pose: records_camera.txt joined with trajectories.txt on (timestamp, device_id); an image
    without a pose is left out. Without records_camera.txt, names are ``<device>/<stamp_us>.jpg``.

    Raises:
        KaptureError: a file is missing or a line is malformed (file and line named).
    """
    root = Path(path)
    poses: dict[tuple[int, str], Pose] = {}
    traj = root / TRAJECTORIES
    for n, f in _rows(traj):
        if len(f) != 9:
            raise KaptureError(f"{traj}:{n}: expected 'timestamp, device_id, qw, qx, qy, qz, tx, ty, tz', got {len(f)} fields")
        try:
            stamp = int(f[0])
            v = [float(x) for x in f[2:]]
            if not all(np.isfinite(v)):
                raise ValueError("non-finite number")
            camera_from_world = Pose(np.array(v[:4]), np.array(v[4:]))
        except ValueError as err:
            raise KaptureError(f"{traj}:{n}: {err}") from err
        poses[(stamp, f[1])] = camera_from_world.inverse()
    recs = root / RECORDS_CAMERA
    if not recs.is_file():
        return [(QueryKey.of(dev, stamp).name, stamp, p) for (stamp, dev), p in poses.items()]
    out = []
    for n, f in _rows(recs):
        if len(f) != 3:
            raise KaptureError(f"{recs}:{n}: expected 'timestamp, device_id, image_path', got {len(f)} fields")
        try:
            stamp = int(f[0])
        except ValueError as err:
            raise KaptureError(f"{recs}:{n}: bad timestamp {f[0]!r}") from err
        pose = poses.get((stamp, f[1]))
        if pose is not None:
            out.append((f[2], stamp, pose))
    return out
