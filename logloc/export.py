"""`logloc export-map`: a map's poses and intrinsics as a COLMAP text model (for hloc).

COLMAP's text model is three files (colmap.github.io/format.html):

- ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``, one camera per map camera;
- ``images.txt``: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` with (q, t)
  camera_from_world, then a line of 2-D points (empty: no features are exported);
- ``points3D.txt``: empty (hloc's ``triangulation.py`` triangulates a reference model with
  known poses and no points).

Image names are the pose-file names of the map images (``<camera>/<stamp_us>.jpg``), so a
query's retrieved map images can be looked up by name. A camera without intrinsics (a map
of format 1, or a log without CameraInfo) is refused: COLMAP needs each camera's model.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logloc.errors import MapError, UsageError
from logloc.io.atomic import atomic_folder
from logloc.mapdb import load_map
from logloc.types import QueryKey

log = logging.getLogger(__name__)

CAMERAS = "cameras.txt"
IMAGES = "images.txt"
POINTS = "points3D.txt"


@dataclass(frozen=True)
class ExportSummary:
    folder: Path
    cameras: int
    images: int


def _num(v: float) -> str:
    return repr(float(v) + 0.0)


def colmap_camera(model: Any) -> tuple[str, int, int, list[float]]:
    """(COLMAP model, width, height, params) of a map camera's intrinsics (logloc.refine's
    CameraModel: ``model``, ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``, ``dist``).

    pinhole or no distortion -> PINHOLE (fx fy cx cy); plumb_bob -> OPENCV (+ k1 k2 p1 p2)
    when k3 is 0, else FULL_OPENCV (+ k1 k2 p1 p2 k3 k4 k5 k6); rational_polynomial ->
    FULL_OPENCV; equidistant -> OPENCV_FISHEYE (+ k1 k2 k3 k4).

    Raises:
        MapError: a distortion model COLMAP has no equivalent for.
    """
    name = str(model.model).lower()
    base = [float(model.fx), float(model.fy), float(model.cx), float(model.cy)]
    d = [float(v) for v in model.dist]
    w, h = int(model.width), int(model.height)
    if name == "pinhole" or not any(d):
        return "PINHOLE", w, h, base
    if name == "equidistant":
        return "OPENCV_FISHEYE", w, h, base + (d + [0.0] * 4)[:4]
    if name == "plumb_bob" and (len(d) < 5 or d[4] == 0.0):
        return "OPENCV", w, h, base + (d + [0.0] * 4)[:4]
    if name in ("plumb_bob", "rational_polynomial"):
        return "FULL_OPENCV", w, h, base + (d + [0.0] * 8)[:8]
    raise MapError(f"camera model {model.model!r} has no COLMAP equivalent")


def _check_target(target: Path, names: Sequence[str]) -> None:
    """An existing ``target`` may be replaced only when it holds nothing but an earlier
    export's files."""
    if target.exists():
        if not target.is_dir():
            raise UsageError(f"{target}: exists and is not a folder; give a folder for the COLMAP model")
        extra = sorted(p.name for p in target.iterdir() if p.name not in names)
        if extra:
            raise UsageError(f"{target}: folder holds other files ({extra[0]}, ...); choose a new or empty folder")


def export_colmap(map_path: str | Path, out_dir: str | Path) -> ExportSummary:
    """Write the map's cameras (intrinsics) and images (camera_from_world poses) as a COLMAP
    text model in ``out_dir`` (written under a temporary name, then renamed).

    Raises:
        MapError: the map cannot be read, or a camera has no intrinsics.
        UsageError: ``out_dir`` is a file or a folder of other files.
    """
    mp = load_map(map_path)
    out = Path(out_dir)
    if out.resolve() == Path(map_path).resolve():
        raise UsageError(f"{out}: would overwrite the map; choose a folder")
    cameras: list[str] = []
    images: list[str] = []
    for cam_id, (name, cam) in enumerate(sorted(mp.cameras.items()), start=1):
        model = getattr(cam, "model", None)
        if model is None:
            raise MapError(
                f"{mp.path}: map camera '{name}' has no intrinsics (a map of format "
                f"{mp.meta.get('format_version', '?')}, or its logs have no CameraInfo); "
                "rebuild the map from logs with camera info to export it")
        colmap_model, w, h, params = colmap_camera(model)
        cameras.append(" ".join([str(cam_id), colmap_model, str(w), str(h), *map(_num, params)]))
        for i in range(len(cam)):
            camera_from_world = cam.world_from_camera(i).inverse()
            values = [*camera_from_world.q_wxyz, *camera_from_world.t_xyz]
            image_name = QueryKey.of(name, int(cam.stamps_ns[i])).name
            images.append(" ".join([str(len(images) // 2 + 1), *map(_num, values), str(cam_id), image_name]))
            images.append("")  # no 2-D points
    n_images = len(images) // 2
    _check_target(out, (CAMERAS, IMAGES, POINTS))
    with atomic_folder(out) as tmp:
        (tmp / CAMERAS).write_text(
            "# Camera list with one line of data per camera:\n"
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
            f"# Number of cameras: {len(cameras)}\n" + "".join(c + "\n" for c in cameras), encoding="utf-8")
        (tmp / IMAGES).write_text(
            "# Image list with two lines of data per image:\n"
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
            "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
            f"# Number of images: {n_images}, mean observations per image: 0\n"
            + "".join(line + "\n" for line in images), encoding="utf-8")
        (tmp / POINTS).write_text(
            "# 3D point list with one line of data per point:\n"
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
            "# Number of points: 0, mean track length: 0\n", encoding="utf-8")
    log.info("exported %s: %d cameras, %d images -> %s", mp.path, len(cameras), n_images, out)
    return ExportSummary(out, len(cameras), n_images)
