"""Repeated images in one camera stream: exact copies (a doubled recorder) dropped and counted,
two different images at one header stamp refused naming the log."""

from __future__ import annotations

import zlib
from collections import OrderedDict
from typing import Any

from logloc.errors import KIND_CORRUPT, LogReadError
from logloc.io import _msg
from logloc.io.base import RawMessage

# Stamps remembered per camera: the copies of a doubled recorder sit close together in log
# time, so a bounded window finds them without a dict of every stamp of a long log.
WINDOW = 4096


def image_digest(raw: RawMessage, msg: Any) -> tuple[str, int, int] | None:
    """(type, byte count, CRC-32) of an image message's pixel bytes; None where it has none.

    A CRC of the whole payload, not a cryptographic hash: it runs at several GB/s, and two
    different images that share a stamp, a length and a CRC by chance are vanishingly rare."""
    data = _msg.get(msg, "data")
    if data is None:
        return None
    buf = _msg.as_bytes(data)
    extra = f"{_msg.get(msg, 'format', '') or ''}|{_msg.get(msg, 'encoding', '') or ''}|" \
            f"{_msg.get(msg, 'width', '') or ''}x{_msg.get(msg, 'height', '') or ''}"
    return f"{raw.canonical_type}|{extra}", len(buf), zlib.crc32(buf)


class StampGuard:
    """Per log file and camera, the digests of the images recently given out by header stamp.

    Args:
        refuse_clash: two different images at one stamp raise (a map or a pose file keys images
            by camera and stamp, so one of them would be lost or misnamed); False keeps both
            (describe writes a descriptor per message) and only counts them.
    """

    def __init__(self, refuse_clash: bool = True) -> None:
        self.refuse_clash = refuse_clash
        self._seen: dict[tuple[str, str], OrderedDict[int, tuple[str, int, int] | None]] = {}
        self.clashes: dict[str, int] = {}

    def is_copy(self, camera: str, raw: RawMessage, msg: Any, stamp_ns: int) -> bool:
        """True when this image repeats, byte for byte, the one already given at its stamp.

        Raises:
            LogReadError: a different image at a stamp already given (with ``refuse_clash``).
        """
        # per file: the same camera name in two logs given together is their naming clash
        # (localize's --name-by log), not a clash inside one log
        seen = self._seen.setdefault((raw.source, camera), OrderedDict())
        digest = image_digest(raw, msg)
        if stamp_ns not in seen:
            seen[stamp_ns] = digest
            if len(seen) > WINDOW:
                seen.popitem(last=False)
            return False
        if digest is not None and seen[stamp_ns] == digest:
            return True
        if self.refuse_clash:
            raise LogReadError(
                f"{raw.source}: topic {raw.topic}: two different images at stamp {stamp_ns} ns (camera "
                f"{camera}); a map and a pose file hold one image per camera and stamp, so this log "
                "cannot be used as it is (a driver that repeats its header stamps?)",
                path=raw.source or None, kind=KIND_CORRUPT)
        self.clashes[camera] = self.clashes.get(camera, 0) + 1
        return False
