"""Reading logloc's own MCAP output back: */logloc/<leaf> channels, metadata, attachments."""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray

from logloc.errors import LogReadError
from logloc.io import _msg
from logloc.io._msg import get
from logloc.io.log import open_log
from logloc.io.topics import LOGLOC_SEGMENT, camera_name
from logloc.types import QueryKey

log = logging.getLogger(__name__)

# What the mcap reader and its decompressors raise on a corrupt or truncated file.
_READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, struct.error, EOFError, ValueError, KeyError, RuntimeError,
)
try:
    from zstandard import ZstdError

    _READ_ERRORS = (*_READ_ERRORS, ZstdError)
except ImportError:  # pragma: no cover - zstandard is optional for mcap
    pass


def _open(path: Path) -> IO[bytes]:
    try:
        return open(path, "rb")
    except OSError as err:
        raise LogReadError(f"{path}: cannot open: {err.strerror or err}") from err


def _fail(path: Path, err: BaseException) -> LogReadError:
    return LogReadError(f"{path}: not a readable MCAP file: {type(err).__name__}: {err}")


def _namespace(topic: str, leaf: str) -> str | None:
    suffix = f"/{LOGLOC_SEGMENT}/{leaf}"
    if not topic.endswith(suffix):
        return None
    return topic[: -len(suffix)] or "/"


def read_logloc_channels(
    path: str | os.PathLike[str], leaf: str
) -> Iterator[tuple[str, int, Any]]:
    """Yield (namespace, log_time_ns, decoded message) for every ``*/logloc/<leaf>`` topic.

    Messages of all matching namespaces come merged in log-time order, decoded by
    mcap_ros2 from the schemas embedded in the file.

    Raises:
        LogReadError: if the file is missing, not MCAP, corrupt or truncated.
    """
    path = Path(path)
    factory = DecoderFactory()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with _open(path) as stream:
        try:
            reader: McapReader = make_reader(stream)
            summary = reader.get_summary()
            topics: list[str] | None = None
            if summary is not None:
                topics = [
                    c.topic for c in summary.channels.values() if _namespace(c.topic, leaf)
                ]
                if not topics:
                    return
            for schema, channel, message in reader.iter_messages(topics=topics):
                namespace = _namespace(channel.topic, leaf)
                if namespace is None:
                    continue
                decoder = decoders.get(channel.id)
                if decoder is None:
                    found = factory.decoder_for(channel.message_encoding, schema)
                    if found is None:
                        raise LogReadError(
                            f"{path}: channel {channel.topic} is not ros2msg/cdr "
                            f"(message encoding {channel.message_encoding!r})"
                        )
                    decoder = decoders[channel.id] = found
                yield namespace, int(message.log_time), decoder(message.data)
        except LogReadError:
            raise
        except _READ_ERRORS as err:
            raise _fail(path, err) from err


_MCAP_MAGIC = b"\x89MCAP"


def read_logloc_messages(
    path: str | os.PathLike[str], leaf: str
) -> Iterator[tuple[str, int, Any]]:
    """:func:`read_logloc_channels` for a logloc output in any format the readers support:
    an MCAP file as written, or one converted (``rosbags-convert`` to a ROS 1 bag or rosbag2).

    Raises:
        LogReadError: if the file cannot be read as a log.
    """
    path = Path(path)
    is_mcap = False
    if not path.is_dir():  # a rosbag2 folder is opened by open_log
        with _open(path) as stream:
            is_mcap = stream.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC
    if is_mcap:
        yield from read_logloc_channels(path, leaf)
        return

    with open_log([path]) as lg:
        topics = [t.topic for t in lg.topics() if _namespace(t.topic, leaf)]
        if not topics:
            return
        for raw in lg.messages(topics):
            ns = _namespace(raw.topic, leaf)
            assert ns is not None
            yield ns, raw.log_time_ns, raw.decoded


def read_metadata(path: str | os.PathLike[str], name: str) -> dict[str, str] | None:
    """The metadata record called ``name`` (the last one if repeated), or None.

    Raises:
        LogReadError: if the file is missing, not MCAP, corrupt or truncated.
    """
    path = Path(path)
    found: dict[str, str] | None = None
    with _open(path) as stream:
        try:
            for record in make_reader(stream).iter_metadata():
                if record.name == name:
                    found = dict(record.metadata)
        except _READ_ERRORS as err:
            raise _fail(path, err) from err
    return found


def read_attachment(path: str | os.PathLike[str], name: str) -> bytes | None:
    """The data of the attachment called ``name`` (the last one if repeated), or None.

    Raises:
        LogReadError: if the file is missing, not MCAP, corrupt or truncated.
    """
    path = Path(path)
    found: bytes | None = None
    with _open(path) as stream:
        try:
            for record in make_reader(stream).iter_attachments():
                if record.name == name:
                    found = bytes(record.data)
        except _READ_ERRORS as err:
            raise _fail(path, err) from err
    return found


def descriptor_vector(msg: Any) -> NDArray[np.float32]:
    """The float32 vector of a decoded GlobalDescriptor (any decoding library)."""
    return np.asarray(get(msg, "data"), dtype=np.float32).reshape(-1)


@dataclass(frozen=True)
class Localization:
    map_camera: str
    matched_stamps_ns: tuple[int, ...]
    matched_positions: NDArray[np.float64]
    refined: bool | None = None  # None: written before refinement existed
    inliers: int = 0
    reprojection_error: float = float("nan")
    sequence_length: int = 0  # query frames of the sequence that chose the match; 0: single frame
    correspondences: int = 0


def _float_or_nan(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _names_by_log(path: str | os.PathLike[str]) -> bool:
    """Whether a localized log was written with ``--name-by log`` (its ``logloc.localized``
    metadata; a log converted to another format has lost it and is read by camera names)."""
    p = Path(path)
    if p.is_dir():
        return False
    with _open(p) as stream:
        if stream.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            return False
    meta = read_metadata(p, "logloc.localized") or {}
    return meta.get("name_by") == "log"


def read_localizations(paths: Iterable[str | Path]) -> dict[str, Localization]:
    """The ``*/logloc/localization`` messages of localized logs, keyed by pose-file name
    (``<camera>/<stamp_us>.jpg``).

    Raises:
        LogReadError: a file has no localization channel.
    """
    out: dict[str, Localization] = {}
    for p in paths:
        found = 0
        by_log = _names_by_log(p)
        for ns, _t, msg in read_logloc_messages(p, "localization"):
            stamp = _msg.header_stamp_ns(msg) or 0
            pts = _msg.get(msg, "matched_positions") or []
            positions = np.array(
                [[_msg.get(q, "x"), _msg.get(q, "y"), _msg.get(q, "z")] for q in pts], dtype=np.float64
            ).reshape(-1, 3)
            stamps = tuple(_msg.stamp_to_ns(s) or 0 for s in (_msg.get(msg, "matched_stamps") or []))
            log_id = ""
            if by_log:  # localize --name-by log: /<log id><namespace>, names <log id>/<camera>/...
                log_id, _, rest = ns.lstrip("/").partition("/")
                ns = "/" + rest
            out[QueryKey.of(camera_name(ns), stamp, log_id).name] = Localization(
                str(_msg.get(msg, "map_camera") or camera_name(ns)), stamps, positions,
                None if _msg.get(msg, "refined") is None else bool(_msg.get(msg, "refined")),
                int(_msg.get(msg, "inliers") or 0), _float_or_nan(_msg.get(msg, "reprojection_error")),
                int(_msg.get(msg, "sequence_length") or 0), int(_msg.get(msg, "correspondences") or 0),
            )
            found += 1
        if not found:
            raise LogReadError(f"{p}: no */logloc/localization channel (is it a localized log?)")
    return out
