"""The benchmark pose file: write and read 'vl' (visuallocalization.net) and 'tum' lines.

vl:  ``<camera>/<stamp_us>.jpg qw qx qy qz tx ty tz``, (q, t) camera_from_world (t = -R·C).
tum: ``stamp_s tx ty tz qx qy qz qw``, world_from_camera, one camera per file.

TUM lines have no camera column, so entries of more than one camera are written one file
per camera, ``<stem>.<camera><suffix>`` beside the given path (no combined file), and
:func:`read_poses` on the given path reads those files back.
"""

from __future__ import annotations

import fcntl
import logging
import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from logloc.errors import KIND_CORRUPT, KIND_NOT_FOUND, LoglocError, UsageError
from logloc.io.atomic import atomic_path
from logloc.io.posefile_kapture import KaptureError, is_kapture, read_kapture, write_kapture
from logloc.types import CameraInfo, Pose, QueryKey

log = logging.getLogger(__name__)

FORMATS = ("vl", "tum", "kapture")

__all__ = ["FORMATS", "NAME_BY", "PoseFileEntry", "PoseFileError", "log_ids", "pose_line_order", "read_poses", "tum_paths",
           "write_poses"]


class PoseFileError(LoglocError):
    """A pose file is missing or has a line that is not a pose."""


@dataclass(frozen=True)
class PoseFileEntry:
    """One image's pose: the camera's name, the image header stamp, world_from_camera."""

    camera: str
    stamp_ns: int
    world_from_camera: Pose

    @property
    def stamp_us(self) -> int:
        return self.key.stamp_us

    @property
    def key(self) -> QueryKey:
        return QueryKey.of(self.camera, self.stamp_ns)

    @property
    def name(self) -> str:
        """'<camera>/<stamp_us>.jpg' (integer microseconds, floored), as the benchmark names it."""
        return self.key.name


NAME_BY = ("camera", "log")
_ID_UNSAFE = re.compile(r"[^A-Za-z0-9_.~-]+")


def log_ids(paths: Iterable[str | os.PathLike[str]]) -> dict[str, str]:
    """A short id per query log for ``--name-by log`` names (``<log>/<camera>/<stamp_us>.jpg``),
    keyed by ``str(path)`` as given and resolved: the file stem (a rosbag2 folder's name), one topic-name segment
    (other characters become '_'); logs whose stems collide take their parent folders too
    (``robotA_run1``, ``robotB_run1``), so logs of the same stem in different folders never
    share an id. The ids depend on the set of logs: give evaluate the same query logs.
    """
    given = list(dict.fromkeys(str(p) for p in paths))
    resolved = {p: Path(p).resolve() for p in given}
    depth = dict.fromkeys(given, 0)

    def ident(p: str) -> str:
        path = resolved[p]
        parts = [*[a.name for a in list(path.parents)[: depth[p]][::-1]], path.stem if path.suffix else path.name]
        return _ID_UNSAFE.sub("_", "_".join(x for x in parts if x)) or "log"

    def keyed(ids: dict[str, str]) -> dict[str, str]:  # by the path as given and resolved
        return {**{str(resolved[p]): i for p, i in ids.items()}, **ids}

    for _ in range(64):
        ids = {p: ident(p) for p in given}
        clash = {p for p in given if list(ids.values()).count(ids[p]) > 1}
        if not clash:
            return keyed(ids)
        grown = False
        for p in clash:
            if depth[p] < len(resolved[p].parents):
                depth[p] += 1
                grown = True
        if not grown:
            break
    ids = {p: ident(p) for p in given}
    seen: dict[str, int] = {}
    for p in given:  # the same file twice, or paths alike to the root: number them
        n = seen[ids[p]] = seen.get(ids[p], 0) + 1
        if n > 1:
            ids[p] = f"{ids[p]}_{n}"
    return keyed(ids)


def _num(v: float) -> str:
    # repr is the shortest string that parses back to the same double: exact round trips.
    return repr(float(v) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _stamp_s(stamp_ns: int) -> str:
    """Seconds with 9 decimals, from integer arithmetic so no digit is lost to floats."""
    sign = "-" if stamp_ns < 0 else ""
    s, ns = divmod(abs(stamp_ns), 1_000_000_000)
    return f"{sign}{s}.{ns:09d}"


def _camera_file_part(camera: str) -> str:
    return camera.replace("/", "_") or "camera"


def tum_paths(path: str | os.PathLike[str], cameras: Iterable[str]) -> dict[str, Path]:
    """The file each camera's TUM lines go to: ``path`` for one camera, else one per camera."""
    path = Path(path)
    names = sorted(set(cameras))
    if len(names) <= 1:
        return dict.fromkeys(names, path)
    return {c: path.with_name(f"{path.stem}.{_camera_file_part(c)}{path.suffix}") for c in names}


def check_camera_name(camera: str, where: str = "", path: str | os.PathLike[str] | None = None) -> None:
    """Refuse a camera name a pose file line cannot hold; ``where`` (the log and topic it came
    from) starts the message, ``path`` is the log's file.

    Raises:
        PoseFileError: the name holds whitespace.
    """
    if any(ch.isspace() for ch in camera):
        raise PoseFileError(f"{where + ': ' if where else ''}camera name {camera!r} has whitespace; "
                            "a pose file line cannot hold it", path=path)


_check_camera = check_camera_name


def _vl_line(e: PoseFileEntry) -> str:
    camera_from_world = e.world_from_camera.inverse()
    values = [*camera_from_world.q_wxyz, *camera_from_world.t_xyz]
    return " ".join([e.name, *(_num(v) for v in values)])


def _tum_line(e: PoseFileEntry) -> str:
    q = e.world_from_camera.q_wxyz
    values = [*e.world_from_camera.t_xyz, q[1], q[2], q[3], q[0]]
    return " ".join([_stamp_s(e.stamp_ns), *(_num(v) for v in values)])


def _write_lines(path: Path, lines: list[str]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def write_poses(
    path: str | os.PathLike[str], entries: Iterable[PoseFileEntry], fmt: str = "vl",
    cameras: Mapping[str, CameraInfo] | None = None,
) -> list[Path]:
    """Write a pose file (atomically) and return the paths written.

    ``fmt="vl"`` writes one file, lines sorted by (camera, stamp). ``fmt="tum"`` writes
    ``path`` when all entries share one camera, else one file per camera named
    ``<stem>.<camera><suffix>`` ('/' in a camera name becomes '_') and no file at ``path``.
    ``fmt="kapture"`` writes the folder ``path`` (logloc.io.posefile_kapture), with each
    camera's size and intrinsics from ``cameras`` (by the name's part before its last '/').
    Numbers are written at full double precision.

    Raises:
        UsageError: unknown ``fmt``.
        PoseFileError: a camera name holds whitespace.
    """
    if fmt not in FORMATS:
        raise UsageError(f"unknown pose format {fmt!r}; choose one of {', '.join(FORMATS)}")
    path = Path(path)
    items = sorted(entries, key=lambda e: (e.camera, e.stamp_ns))
    for camera in {e.camera for e in items}:
        _check_camera(camera)
    if fmt == "kapture":

        records = [(e.name, e.stamp_ns, e.world_from_camera) for e in items]
        return [write_kapture(path, records, cameras or {})]
    if fmt == "vl":
        names = [e.name for e in items]
        if len(set(names)) != len(names):
            log.warning("%s: %d images share a name with another (same camera and microsecond)",
                        path, len(names) - len(set(names)))
        _write_lines(path, [_vl_line(e) for e in items])
        return [path]
    targets = tum_paths(path, (e.camera for e in items))
    if not targets:
        _write_lines(path, [])
        return [path]
    written = []
    for camera, target in targets.items():
        _write_lines(target, [_tum_line(e) for e in items if e.camera == camera])
        written.append(target)
    return written


def _tum_stamp_ns(token: str) -> int:
    """A TUM line's stamp (decimal seconds) in integer ns, exactly; ValueError when it is none."""
    try:
        return int((Decimal(token) * 1_000_000_000).to_integral_value())
    except (InvalidOperation, ValueError):
        raise ValueError(f"bad time stamp {token!r}") from None


def pose_line_order(fmt: str, line: str) -> tuple[str, int]:
    """The (camera, stamp) order :func:`write_poses` writes a line of format ``fmt`` in, read
    back from the line (so that sorted files can be merged line by line without a reparse
    of their numbers).

    Raises:
        ValueError: the line's first field is not a name (vl) or stamp (tum).
    """
    first = line.split(maxsplit=1)[0]
    if fmt == "vl":
        key = QueryKey.parse(first)
        return key.camera, key.stamp_us
    return "", _tum_stamp_ns(first)


def _floats(path: Path, lineno: int, tokens: list[str]) -> list[float]:
    try:
        values = [float(t) for t in tokens]
    except ValueError as err:
        raise PoseFileError(f"{path}:{lineno}: not a number in {' '.join(tokens)!r}", path=path,
                             kind=KIND_CORRUPT) from err
    if not all(math.isfinite(v) for v in values):
        raise PoseFileError(f"{path}:{lineno}: non-finite number in {' '.join(tokens)!r}", path=path,
                             kind=KIND_CORRUPT)
    return values


def _pose(path: Path, lineno: int, q_wxyz: list[float], t_xyz: list[float]) -> Pose:
    try:
        return Pose(np.array(q_wxyz), np.array(t_xyz))
    except ValueError as err:
        raise PoseFileError(f"{path}:{lineno}: bad quaternion {q_wxyz}: {err}", path=path,
                            kind=KIND_CORRUPT) from err


def _parse_vl(path: Path, lineno: int, tokens: list[str]) -> PoseFileEntry:
    if len(tokens) != 8:
        raise PoseFileError(
            f"{path}:{lineno}: expected '<camera>/<stamp_us>.jpg qw qx qy qz tx ty tz' "
            f"(8 fields), got {len(tokens)}", path=path, kind=KIND_CORRUPT,
        )
    try:
        key = QueryKey.parse(tokens[0])
    except ValueError as err:
        raise PoseFileError(f"{path}:{lineno}: {err}", path=path, kind=KIND_CORRUPT) from err
    v = _floats(path, lineno, tokens[1:])
    camera_from_world = _pose(path, lineno, v[0:4], v[4:7])
    return PoseFileEntry(key.camera, key.stamp_us * 1000, camera_from_world.inverse())


def _parse_tum(path: Path, lineno: int, tokens: list[str], camera: str) -> PoseFileEntry:
    if len(tokens) != 8:
        raise PoseFileError(
            f"{path}:{lineno}: expected 'stamp_s tx ty tz qx qy qz qw' (8 fields), "
            f"got {len(tokens)}", path=path, kind=KIND_CORRUPT,
        )
    try:
        stamp_ns = _tum_stamp_ns(tokens[0])
    except ValueError as err:
        raise PoseFileError(f"{path}:{lineno}: {err}", path=path, kind=KIND_CORRUPT) from err
    v = _floats(path, lineno, tokens[1:])
    world_from_camera = _pose(path, lineno, [v[6], v[3], v[4], v[5]], v[0:3])
    return PoseFileEntry(camera, stamp_ns, world_from_camera)


def _read_text(path: Path) -> str:
    """The file's text; a FIFO is opened without waiting for a writer (a FIFO nobody writes to
    reads as empty instead of hanging; process substitution, ``<(...)``, reads as usual)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    with os.fdopen(fd, "rb") as f:
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return f.read().decode("utf-8")


def _data_lines(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = _read_text(path)
    except FileNotFoundError as err:
        raise PoseFileError(f"{path}: pose file not found", path=path, kind=KIND_NOT_FOUND) from err
    except UnicodeDecodeError as err:
        raise PoseFileError(f"{path}: not a pose file (binary content, not vl or TUM text lines)", path=path,
                            kind=KIND_CORRUPT) from err
    except OSError as err:
        raise PoseFileError(f"{path}: cannot read pose file: {err}", path=path) from err
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((lineno, s.split()))
    return out


def _camera_from_file_name(path: Path) -> str:
    """'poses.cam0.txt' -> 'cam0' (the per-camera TUM naming); 'poses.txt' -> ''."""
    stem = path.stem
    return stem.rsplit(".", 1)[1] if "." in stem else ""


def _read_kapture(path: Path) -> list[PoseFileEntry]:

    if not is_kapture(path):
        raise PoseFileError(f"{path}: a folder, but not a kapture export (no sensors/trajectories.txt)")
    try:
        records = read_kapture(path)
    except KaptureError as err:
        raise PoseFileError(str(err)) from err
    out = []
    for name, stamp_ns, world_from_camera in records:
        camera = name.rpartition("/")[0]
        # the image path names the query (<camera>/<stamp_us>.jpg); its stamp is the record's
        out.append(PoseFileEntry(camera, stamp_ns, world_from_camera))
    return out


def read_poses(
    path: str | os.PathLike[str], fmt: str | None = None, camera: str | None = None
) -> list[PoseFileEntry]:
    """Read a pose file, in file order.

    A folder is read as kapture (``sensors/trajectories.txt`` + ``records_camera.txt``).
    ``fmt`` None detects it from the first data line (a first field ending in .jpg, .jpeg or
    .png is vl, anything else tum). Blank lines and '#' comments are skipped. vl names may
    hold extra path parts: the camera is everything before the last '/', the stamp the stem.
    TUM has no camera column: ``camera`` names it, else it is taken from a
    ``<stem>.<camera><suffix>`` file name, else "". When ``path`` does not exist but
    per-camera TUM files written for it do, those are read (cameras in name order).

    Raises:
        UsageError: unknown ``fmt``.
        PoseFileError: the file is missing or unreadable, or a line is malformed (the
            message names the file and line number).
    """
    if fmt is not None and fmt not in FORMATS:
        raise UsageError(f"unknown pose format {fmt!r}; choose one of {', '.join(FORMATS)}")
    path = Path(path)
    if fmt == "kapture" or (fmt is None and path.is_dir()):
        return _read_kapture(path)
    if not path.exists() and fmt in (None, "tum"):
        siblings = sorted(path.parent.glob(f"{path.stem}.*{path.suffix}"))
        if siblings:
            out: list[PoseFileEntry] = []
            for sib in siblings:
                out.extend(read_poses(sib, "tum", camera))
            return out
    lines = _data_lines(path)
    if not lines:
        return []
    if fmt is None:
        fmt = "vl" if QueryKey.looks_like(lines[0][1][0]) else "tum"
    if fmt == "vl":
        return [_parse_vl(path, n, tokens) for n, tokens in lines]
    tum_camera = _camera_from_file_name(path) if camera is None else camera
    return [_parse_tum(path, n, tokens, tum_camera) for n, tokens in lines]
