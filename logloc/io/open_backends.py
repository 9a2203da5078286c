"""Which backend reads a path: the format by its first bytes, rosbag2 folders by their
metadata.yaml, and the record-by-record reader for a ROS 1 bag whose index is unreadable or
misses chunks."""

from __future__ import annotations

import logging
from pathlib import Path

from ruamel.yaml import YAML  # rosbags' own YAML library, so always installed

from logloc.errors import KIND_CORRUPT, KIND_EMPTY, KIND_NOT_A_LOG, KIND_NOT_FOUND, LogReadError
from logloc.io.atomic import special_kind
from logloc.io.bag1_recover import RecoveredBag, unindexed_chunks
from logloc.io.bag_reader import BagLog
from logloc.io.base import LogBackend
from logloc.io.mcap_reader import McapLog

log = logging.getLogger(__name__)

_BAG_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
LOG_SUFFIXES = (".mcap", ".bag", ".db3")


def _sniff(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(16)
    except OSError as err:
        raise LogReadError(f"{path}: cannot open: {err.strerror}", path=path, kind=KIND_NOT_FOUND) from err


def _rosbag2_storage_files(folder: Path) -> tuple[str, list[Path]]:
    where = folder / "metadata.yaml"
    try:
        text = where.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        why = err.strerror if isinstance(err, OSError) else "not UTF-8 text"
        raise LogReadError(f"{where}: cannot read: {why}", path=where, kind=KIND_NOT_FOUND) from err
    try:
        meta = YAML(typ="safe").load(text)
    except Exception as err:
        raise LogReadError(f"{where}: not valid YAML: {str(err).splitlines()[0] if str(err) else err}",
                           path=where, kind=KIND_CORRUPT) from err
    info = meta.get("rosbag2_bagfile_information") if isinstance(meta, dict) else None
    if not isinstance(info, dict):
        got = type(meta).__name__ if not isinstance(meta, dict) else "a mapping without it"
        raise LogReadError(f"{where}: not rosbag2 metadata (expected a mapping with "
                           f"rosbag2_bagfile_information, got {got})", path=where, kind=KIND_CORRUPT)
    storage = str(info.get("storage_identifier", "") or "")
    rel = info.get("relative_file_paths") or []
    if not isinstance(rel, list) or not all(isinstance(p, str) for p in rel):
        raise LogReadError(f"{where}: relative_file_paths is not a list of file names",
                           path=where, kind=KIND_CORRUPT)
    files = [folder / p for p in rel]
    missing = [f for f in files if not f.exists()]
    if missing:
        raise LogReadError(f"{missing[0]}: storage file listed in {where} is missing",
                           path=missing[0], kind=KIND_NOT_FOUND)
    return storage, files


def open_backends(path: Path) -> list[LogBackend]:
    """The backends that read ``path``: by content, a folder's files each, recovery readers
    for a ROS 1 bag whose index is unreadable or misses chunks."""
    if not path.exists():
        raise LogReadError(f"{path}: no such file or folder", path=path, kind=KIND_NOT_FOUND)
    special = special_kind(path)
    if special is not None:  # a FIFO would hang the open, and no log is read without seeking
        raise LogReadError(f"{path}: is {special}, not a log file (logs are read by seeking: give the file)",
                           path=path, kind=KIND_NOT_A_LOG)
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            storage, files = _rosbag2_storage_files(path)
            if storage == "mcap" or (not storage and any(path.glob("*.mcap"))):
                # rosbags reads only ros2-profile MCAP; the mcap library reads every profile.
                files = files or sorted(path.glob("*.mcap"))
                return [McapLog(f) for f in files]
            return [BagLog(path)]
        inner = sorted(p for p in path.iterdir() if p.suffix in LOG_SUFFIXES)
        if not inner:
            raise LogReadError(f"{path}: folder holds no log files ({', '.join(LOG_SUFFIXES)})", path=path,
                               kind=KIND_NOT_A_LOG)
        return [b for p in inner for b in open_backends(p)]
    head = _sniff(path)
    if not head:
        raise LogReadError(f"{path}: file is empty", path=path, kind=KIND_EMPTY)
    if head.startswith(_MCAP_MAGIC):
        return [McapLog(path)]
    if head.startswith(_BAG_MAGIC):
        if path.suffix != ".bag":
            raise LogReadError(f"{path}: a ROS 1 bag must have the .bag suffix to be read")
        try:
            bag = BagLog(path)
        except LogReadError as err:
            # rosbags needs the index a bag gets when recording stops cleanly; a bag with
            # the right magic whose index cannot be read (cut off, damaged) is read record
            # by record instead. Only when that finds nothing is the bag unreadable.
            try:
                return [RecoveredBag(path)]
            except LogReadError:
                raise err from None
        missed = unindexed_chunks(path)
        if missed:  # chunks the index does not list (written after it): read them too
            bag.close()
            log.warning("%s: %d chunks are not in the bag's index (a recorder stopped while re-indexing?); "
                        "reading the bag record by record to use them", path, missed)
            return [RecoveredBag(path, quiet=True)]
        return [bag]
    if head.startswith(_SQLITE_MAGIC):
        if path.suffix != ".db3":
            raise LogReadError(f"{path}: a rosbag2 sqlite3 file must have the .db3 suffix")
        return [BagLog(path)]
    if path.suffix in LOG_SUFFIXES:
        raise LogReadError(f"{path}: not a valid {path.suffix} log (unrecognised file header)")
    raise LogReadError(
        f"{path}: not a log file (expected MCAP, ROS 1 bag or rosbag2 .db3 / folder)"
    )
