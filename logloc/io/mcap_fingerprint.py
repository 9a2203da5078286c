"""A CRC-based content digest of a complete, indexed MCAP file: its data-end or chunk CRCs
and summary section, read without reading the data (logloc.io.files.content_fingerprint)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

from mcap.reader import SeekingReader

from logloc.io.mcap_records import _OP_DATA_END, _OP_FOOTER, _SUMMARY_DAMAGE, MCAP_MAGIC


def mcap_fingerprint(path: Path) -> bytes | None:
    """CRC-based content digest of a complete, indexed MCAP file (see
    logloc.io.log.content_fingerprint); None when the file does not carry the CRCs."""
    try:
        with path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            footer_len = 1 + 8 + 20
            if size < 2 * len(MCAP_MAGIC) + footer_len:
                return None
            f.seek(size - len(MCAP_MAGIC) - footer_len)
            footer = f.read(footer_len + len(MCAP_MAGIC))
            if footer[0] != _OP_FOOTER or footer[-len(MCAP_MAGIC):] != MCAP_MAGIC:
                return None
            summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
            if not summary_start or not summary_crc or summary_start > size:
                return None
            f.seek(summary_start)
            summary = f.read(size - summary_start)
            f.seek(0)
            summary_obj = SeekingReader(f).get_summary()
            # The data end record sits just before the summary: opcode, length 4, crc.
            f.seek(summary_start - 13)
            data_end = f.read(13)
            if len(data_end) == 13 and data_end[0] == _OP_DATA_END:
                (data_crc,) = struct.unpack_from("<I", data_end, 9)
                if data_crc:
                    return b"data:" + data_crc.to_bytes(4, "little") + summary
            if summary_obj is None or not summary_obj.chunk_indexes:
                return None
            crcs = []
            for ci in summary_obj.chunk_indexes:
                f.seek(ci.chunk_start_offset + 9 + 24)
                (crc,) = struct.unpack("<I", f.read(4))
                if not crc:
                    return None  # a chunk without its CRC: only the bytes tell
                crcs.append(crc.to_bytes(4, "little"))
            return b"chunks:" + b"".join(crcs) + summary
    except _SUMMARY_DAMAGE:
        return None
