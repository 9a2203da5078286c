"""`logloc export-map`: a map as a COLMAP model (text or binary) that COLMAP, pycolmap and
hloc open, with its 3-D points, and hloc's retrieval pairs of a localized log.

COLMAP's model is three files (colmap.github.io/format.html), ``.txt`` or ``.bin``:

- ``cameras``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``, one camera per map camera;
- ``images``: per image ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` with (q, t)
  camera_from_world, then its keypoints ``X Y POINT3D_ID`` (the map's stored keypoints,
  each with its 3-D point);
- ``points3D``: ``POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)``, ERROR the
  mean reprojection error (pixels) over the track, colour grey (the map keeps none).

Pixels follow COLMAP's convention: the centre of the top-left pixel is (0.5, 0.5), where ROS
(CameraInfo, and logloc's keypoints) puts it at (0, 0), so principal points and keypoints are
shifted by +0.5. Image names are the pose-file names of the map images
(``<camera>/<stamp_us>.jpg``). With a localized log, ``pairs-from-retrieval.txt`` lists each
query's retrieved map images (``query_name map_name`` per line, best first), hloc's pairs
file for ``match_features``/``localize_sfm``. A camera without intrinsics (a map of format 1,
or a log without CameraInfo) is refused: COLMAP needs each camera's model.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import MapError, UsageError
from logloc.io.atomic import atomic_folder
from logloc.io.mcap_logloc import read_localizations
from logloc.mapdb import load_map
from logloc.types import QueryKey

log = logging.getLogger(__name__)

CAMERAS = "cameras.txt"
IMAGES = "images.txt"
POINTS = "points3D.txt"
PAIRS = "pairs-from-retrieval.txt"
_ALL = (CAMERAS, IMAGES, POINTS, "cameras.bin", "images.bin", "points3D.bin", PAIRS)
# COLMAP's pixel centres are at +0.5 of ROS's (colmap.github.io/cameras.html)
COLMAP_PIXEL_SHIFT = 0.5
_MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4,
              "OPENCV_FISHEYE": 5, "FULL_OPENCV": 6}
_GREY = (128, 128, 128)


@dataclass(frozen=True)
class ExportSummary:
    folder: Path
    cameras: int
    images: int
    points: int = 0
    observations: int = 0
    pairs: int = 0


@dataclass
class _Model:
    """A COLMAP model in memory: cameras (id, model, w, h, params), images (id, q, t, camera
    id, name, keypoints (N, 2) COLMAP pixels, point ids (N,) 0 = none), points (id, xyz,
    error, track [(image id, point2D index)])."""

    cameras: list[tuple[int, str, int, int, list[float]]]
    images: list[tuple[int, list[float], int, str, NDArray[np.float64], NDArray[np.int64]]]
    points: list[tuple[int, NDArray[np.float64], float, list[tuple[int, int]]]]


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


def _reprojection_px(model: Any, world_from_camera: Any, xyz: NDArray[np.float64],
                     keypoints: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixel distance between keypoints and their points projected by the camera model."""
    pix, front = model.project(world_from_camera.inverse().transform_points(xyz))
    err = np.linalg.norm(pix - keypoints, axis=1)
    return np.asarray(np.where(front, err, np.inf))


def _model_of(mp: Any) -> _Model:
    cameras: list[tuple[int, str, int, int, list[float]]] = []
    images: list[tuple[int, list[float], int, str, NDArray[np.float64], NDArray[np.int64]]] = []
    points: list[tuple[int, NDArray[np.float64], float, list[tuple[int, int]]]] = []
    for cam_id, (name, cam) in enumerate(sorted(mp.cameras.items()), start=1):
        model = getattr(cam, "model", None)
        if model is None:
            raise MapError(
                f"{mp.path}: map camera '{name}' has no intrinsics (a map of format "
                f"{mp.meta.get('format_version', '?')}, or its logs have no CameraInfo); "
                "rebuild the map from logs with camera info to export it")
        colmap_model, w, h, params = colmap_camera(model)
        params[2] += COLMAP_PIXEL_SHIFT
        params[3] += COLMAP_PIXEL_SHIFT
        cameras.append((cam_id, colmap_model, w, h, params))
        local = cam.local
        base = len(points)  # this camera's points get ids base + 1 ...
        n_pts = 0 if local is None else int(local.points.shape[0])
        tracks: list[list[tuple[int, int]]] = [[] for _ in range(n_pts)]
        errors: list[list[float]] = [[] for _ in range(n_pts)]
        for i in range(len(cam)):
            image_id = len(images) + 1
            world_from_camera = cam.world_from_camera(i)
            camera_from_world = world_from_camera.inverse()
            values = [*camera_from_world.q_wxyz, *camera_from_world.t_xyz]
            kp = np.zeros((0, 2))
            ids = np.zeros(0, np.int64)
            if local is not None and local.keypoints[i].shape[0]:
                kp = local.keypoints[i].astype(np.float64)
                pid = local.point_ids[i].astype(np.int64)
                ids = np.where(pid >= 0, pid + base + 1, 0)
                has = np.nonzero(pid >= 0)[0]
                err = _reprojection_px(model, world_from_camera, local.points[pid[has]].astype(np.float64), kp[has])
                for j, e in zip(has.tolist(), err.tolist(), strict=True):
                    tracks[int(pid[j])].append((image_id, j))
                    errors[int(pid[j])].append(e)
                kp = kp + COLMAP_PIXEL_SHIFT
            images.append((image_id, values, cam_id, QueryKey.of(name, int(cam.stamps_ns[i])).name, kp, ids))
        for p in range(n_pts):
            assert local is not None
            finite = [e for e in errors[p] if np.isfinite(e)]
            points.append((base + p + 1, local.points[p].astype(np.float64),
                           float(np.mean(finite)) if finite else 0.0, tracks[p]))
    return _Model(cameras, images, points)


def _write_text(folder: Path, m: _Model) -> None:
    n_obs = sum(len(t) for *_, t in m.points)
    (folder / CAMERAS).write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(m.cameras)}\n"
        + "".join(" ".join([str(i), mod, str(w), str(h), *map(_num, prm)]) + "\n" for i, mod, w, h, prm in m.cameras),
        encoding="utf-8")
    lines = []
    for image_id, values, cam_id, name, kp, ids in m.images:
        lines.append(" ".join([str(image_id), *map(_num, values), str(cam_id), name]))
        lines.append(" ".join(f"{_num(x)} {_num(y)} {int(i) if i > 0 else -1}" for (x, y), i in zip(kp, ids, strict=True)))
    mean_obs = sum(int((ids > 0).sum()) for *_, ids in m.images) / max(len(m.images), 1)
    (folder / IMAGES).write_text(
        "# Image list with two lines of data per image:\n"
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        f"# Number of images: {len(m.images)}, mean observations per image: {mean_obs:g}\n"
        + "".join(line + "\n" for line in lines), encoding="utf-8")
    rows = [" ".join([str(pid), *map(_num, xyz), *map(str, _GREY), _num(err), *(f"{a} {b}" for a, b in track)])
            for pid, xyz, err, track in m.points]
    (folder / POINTS).write_text(
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        f"# Number of points: {len(m.points)}, mean track length: {n_obs / max(len(m.points), 1):g}\n"
        + "".join(r + "\n" for r in rows), encoding="utf-8")


def _write_binary(folder: Path, m: _Model) -> None:
    """COLMAP's binary model (little endian; src/colmap/scene/reconstruction_io.cc)."""
    buf = bytearray(struct.pack("<Q", len(m.cameras)))
    for i, mod, w, h, prm in m.cameras:
        buf += struct.pack("<iiQQ", i, _MODEL_IDS[mod], w, h) + struct.pack(f"<{len(prm)}d", *prm)
    (folder / "cameras.bin").write_bytes(bytes(buf))
    buf = bytearray(struct.pack("<Q", len(m.images)))
    for image_id, values, cam_id, name, kp, ids in m.images:
        buf += struct.pack("<I7dI", image_id, *values, cam_id) + name.encode("utf-8") + b"\0"
        buf += struct.pack("<Q", kp.shape[0])
        rec = np.zeros(kp.shape[0], dtype=[("x", "<f8"), ("y", "<f8"), ("id", "<i8")])
        rec["x"], rec["y"] = kp[:, 0], kp[:, 1]
        rec["id"] = np.where(ids > 0, ids, -1)  # -1: COLMAP's invalid id (all bits set)
        buf += rec.tobytes()
    (folder / "images.bin").write_bytes(bytes(buf))
    buf = bytearray(struct.pack("<Q", len(m.points)))
    for pid, xyz, err, track in m.points:
        buf += struct.pack("<Q3d3Bd", pid, *xyz, *_GREY, err) + struct.pack("<Q", len(track))
        buf += np.asarray(track, dtype="<u4").reshape(-1).tobytes()
    (folder / "points3D.bin").write_bytes(bytes(buf))


def retrieval_pairs(localized: Sequence[str | Path]) -> list[tuple[str, str]]:
    """(query name, map image name) of each query's retrieved map images, best first, from
    localized logs' ``*/logloc/localization`` messages; queries in name order."""
    out: list[tuple[str, str]] = []
    locs = read_localizations(localized)
    for name in sorted(locs):
        loc = locs[name]
        out += [(name, QueryKey.of(loc.map_camera, s).name) for s in loc.matched_stamps_ns]
    return out


def export_colmap(map_path: str | Path, out_dir: str | Path, *, binary: bool = False,
                  localized: Sequence[str | Path] = ()) -> ExportSummary:
    """Write the map as a COLMAP model in ``out_dir`` (text, or ``binary``; written under a
    temporary name, then renamed): cameras, images with their keypoints, 3-D points with
    their tracks; with ``localized`` logs, hloc's retrieval pairs file of their queries.

    Raises:
        MapError: the map cannot be read, or a camera has no intrinsics.
        UsageError: ``out_dir`` is a file or a folder of other files.
        LogReadError: a localized log has no localization channel.
    """
    mp = load_map(map_path)
    out = Path(out_dir)
    if out.resolve() == Path(map_path).resolve():
        raise UsageError(f"{out}: would overwrite the map; choose a folder")
    model = _model_of(mp)
    pairs = retrieval_pairs(localized) if localized else []
    _check_target(out, _ALL)
    with atomic_folder(out) as tmp:
        (_write_binary if binary else _write_text)(tmp, model)
        if localized:
            (tmp / PAIRS).write_text("".join(f"{q} {r}\n" for q, r in pairs), encoding="utf-8")
    n_obs = sum(len(t) for *_, t in model.points)
    log.info("exported %s: %d cameras, %d images, %d points (%d observations), %d pairs -> %s", mp.path,
             len(model.cameras), len(model.images), len(model.points), n_obs, len(pairs), out)
    return ExportSummary(out, len(model.cameras), len(model.images), len(model.points), n_obs, len(pairs))
