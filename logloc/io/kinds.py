"""What a path given on the command line holds (a log, a map, a pose file, a folder of logs),
so that a file given in the wrong place is named as what it is, in one line."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

from logloc.errors import KIND_MISMATCH, KIND_NOT_A_LOG, LogReadError
from logloc.io.mcap_logloc import read_metadata
from logloc.io.posefile import PoseFileError
from logloc.types import QueryKey

_MAGIC = {b"\x89MCAP": "MCAP log", b"#ROSBAG": "ROS 1 bag", b"SQLite format 3\x00": "rosbag2 .db3 log"}
LOG_SUFFIXES = (".mcap", ".bag", ".db3")
MAP_METADATA = "logloc.map"  # logloc.mapdb's record; read here without loading the map


def _head(path: Path, n: int = 4096) -> bytes:
    if not path.is_file():  # a FIFO would wait for a writer here: its readers say what it is
        return b""
    try:
        with path.open("rb") as f:
            return f.read(n)
    except OSError:
        return b""


def log_format(path: Path) -> str | None:
    """'MCAP log', 'ROS 1 bag', 'rosbag2 .db3 log' or 'rosbag2 folder' by content; else None."""
    if path.is_dir():
        return "rosbag2 folder" if (path / "metadata.yaml").is_file() else None
    head = _head(path, 16)
    return next((what for magic, what in _MAGIC.items() if head.startswith(magic)), None)


def pose_format(path: Path) -> str | None:
    """'kapture' (a folder with sensors/trajectories.txt), 'vl' or 'tum' (a text file whose first
    data line is a pose line of that format); else None."""
    if path.is_dir():
        return "kapture" if (path / "sensors" / "trajectories.txt").is_file() else None
    try:
        text = _head(path).decode("utf-8")
    except UnicodeDecodeError:
        return None
    for line in text.splitlines():
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if len(tokens) != 8:
            return None
        if QueryKey.looks_like(tokens[0]):
            return "vl"
        try:
            [float(t) for t in tokens]
        except ValueError:
            return None
        return "tum"
    return None


def is_map(path: Path) -> bool:
    """Whether an MCAP file is a map written by ``build-map`` (it has the map's metadata)."""
    if log_format(path) != "MCAP log":
        return False

    try:
        return read_metadata(path, MAP_METADATA) is not None
    except LogReadError:
        return False  # a damaged file: the reader names what is wrong with it


def check_pose_file(path: str | os.PathLike[str]) -> None:
    """Refuse a log given where a pose file is expected, naming what it is.

    Raises:
        PoseFileError: ``path`` is a log or a map.
    """
    p = Path(path)
    what = log_format(p) if p.exists() else None
    if what is None:
        return
    if is_map(p):
        what = "map (build-map's output)"
    raise PoseFileError(f"{p}: a {what}, not a pose file; give the --poses file (or kapture folder) "
                        "that localize wrote", path=p, kind=KIND_MISMATCH)


def check_log(path: str | os.PathLike[str], role: str = "a log", *, query: bool = False) -> None:
    """Refuse a pose file given where a log is expected, a map given as a query (``query``),
    and a plain folder that holds logs of several formats, each in one line naming the path.

    Raises:
        LogReadError: the path is one of those.
    """
    p = Path(path)
    if not p.exists():
        return  # the reader says so
    fmt = pose_format(p)
    if fmt is not None:
        raise LogReadError(f"{p}: a pose file ({fmt}), not a log; {role} is an MCAP file, a ROS 1 .bag, "
                           "a rosbag2 .db3 file or folder", path=p, kind=KIND_NOT_A_LOG)
    if query and is_map(p):
        raise LogReadError(f"{p}: a map (build-map's output), not a query log; give the logs to localize "
                           "and the map with --map", path=p, kind=KIND_MISMATCH)
    if p.is_dir() and log_format(p) is None:
        kinds = Counter(f.suffix for f in p.iterdir() if f.suffix in LOG_SUFFIXES)
        if len(kinds) > 1:
            counts = ", ".join(f"{n} {s}" for s, n in sorted(kinds.items()))
            raise LogReadError(f"{p}: folder holds logs of several formats ({counts}); give the files, "
                               "or one folder per format", path=p, kind=KIND_MISMATCH)


def logs_in(folder: Path) -> list[Path]:
    """The logs a plain folder holds (its .mcap, .bag and .db3 files and rosbag2 sub-folders),
    in name order; a rosbag2 folder is one log."""
    if log_format(folder) is not None:
        return [folder]
    return sorted(f for f in folder.iterdir()
                  if (f.is_file() and f.suffix in LOG_SUFFIXES) or (f.is_dir() and log_format(f) is not None))
