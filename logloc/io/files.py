"""Log fingerprints, the one owner: a log's files on disk, their size and mtime (cheap change
detection), a fast content fingerprint (MCAP CRCs) and the sha256 of every byte.

The fleet manifest (inputs and outputs of jobs), the descriptor-fit cache and the map's
``sources`` record all fingerprint logs with these."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

from logloc.errors import LogReadError
from logloc.io.mcap_fingerprint import mcap_fingerprint


def log_files(path: Path) -> list[Path]:
    """The files a log consists of: itself, or every file of a folder (rosbag2), sorted."""
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def file_stats(path: Path) -> dict[str, int]:
    """Size and mtime of a log (every file of a rosbag2 folder): cheap change detection.

    Raises:
        LogReadError: the log cannot be stat'ed.
    """
    try:
        files = log_files(path)
        return {
            "size": sum(p.stat().st_size for p in files),
            "mtime_ns": max((p.stat().st_mtime_ns for p in files), default=0),
            "files": len(files),
        }
    except OSError as err:
        raise LogReadError(f"{path}: cannot stat: {err.strerror or err}", path=path) from err


def content_sha256(path: Path) -> str:
    """sha256 of every byte of a file, or of every file of a folder (rosbag2) in name order."""
    h = hashlib.sha256()
    for f in log_files(path):
        with f.open("rb") as stream:
            while block := stream.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def content_fingerprint(path: Path) -> str:
    """A digest that changes when a log's content does, cheap where the format allows.

    An indexed MCAP file: its data section CRC (from the data end record) or else every
    chunk's CRC, plus its summary section, read in a few small reads. Otherwise (ROS 1
    bags, rosbag2 sqlite3, MCAP files without CRCs): the sha256 of every byte. Used to
    tell a log rewritten with its size and mtime kept from the one a part was made from.
    """
    h = hashlib.sha256()
    for f in log_files(path):
        fast = mcap_fingerprint(f) if f.suffix == ".mcap" else None
        if fast is not None:
            h.update(b"mcap-crc:" + fast)
            continue
        with f.open("rb") as stream:
            while block := stream.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def _file_stamps(paths: Sequence[str | Path]) -> tuple[tuple[str, int, int], ...] | None:
    """(path, size, mtime) of every file of the logs (a rosbag2 folder: each of its files)."""
    out: list[tuple[str, int, int]] = []
    try:
        for p in map(Path, paths):
            for f in log_files(p):
                st = f.stat()
                out.append((str(f.resolve()), st.st_size, st.st_mtime_ns))
    except OSError:
        return None
    return tuple(out)
