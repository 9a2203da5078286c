"""Fast CDR parsing of the two logloc messages read in bulk (map loading): GlobalDescriptor
and PoseStamped. The generic decoders build Python objects field by field, which costs
seconds for a 20k-image map; these read the fixed layouts with numpy."""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

_ENCAPSULATION = 4  # CDR_LE header bytes; alignment counts from after it


class _Cursor:
    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes | memoryview) -> None:
        if len(buf) < _ENCAPSULATION or bytes(buf[:2]) != b"\x00\x01":
            raise ValueError("not little-endian CDR (encapsulation header is not CDR_LE)")
        self.buf = buf
        self.pos = _ENCAPSULATION

    def align(self, n: int) -> None:
        off = (self.pos - _ENCAPSULATION) % n
        if off:
            self.pos += n - off

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<I", self.buf, self.pos)
        self.pos += 4
        return int(v)

    def i32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<i", self.buf, self.pos)
        self.pos += 4
        return int(v)

    def string(self) -> str:
        n = self.u32()
        s = bytes(self.buf[self.pos : self.pos + max(n - 1, 0)]).decode("utf-8", "replace")
        self.pos += n
        return s

    def f64s(self, n: int) -> tuple[float, ...]:
        self.align(8)
        v = struct.unpack_from(f"<{n}d", self.buf, self.pos)
        self.pos += 8 * n
        return tuple(float(x) for x in v)

    def f32_seq(self) -> NDArray[np.float32]:
        n = self.u32()
        end = self.pos + 4 * n
        if end > len(self.buf):
            raise ValueError("float32 sequence runs past the end of the message")
        arr = np.frombuffer(self.buf, dtype="<f4", count=n, offset=self.pos)
        self.pos = end
        return arr

    def header(self) -> tuple[int, str]:
        sec = self.i32()
        nsec = self.u32()
        return sec * 1_000_000_000 + nsec, self.string()


class DescriptorRecord(NamedTuple):
    stamp_ns: int
    frame_id: str
    source_topic: str
    method: str
    metric: str
    vector: NDArray[np.float32]


class PoseRecord(NamedTuple):
    stamp_ns: int
    frame_id: str
    t_xyz: tuple[float, float, float]
    q_xyzw: tuple[float, float, float, float]


def parse_global_descriptor(buf: bytes | memoryview) -> DescriptorRecord:
    c = _Cursor(buf)
    stamp, frame = c.header()
    source = c.string()
    method = c.string()
    metric = c.string()
    dim = c.u32()
    vec = c.f32_seq()
    if vec.size != dim:
        raise ValueError(f"descriptor dim field says {dim} but data holds {vec.size} values")
    return DescriptorRecord(stamp, frame, source, method, metric, vec)


def parse_pose_stamped(buf: bytes | memoryview) -> PoseRecord:
    c = _Cursor(buf)
    stamp, frame = c.header()
    x, y, z = c.f64s(3)
    qx, qy, qz, qw = c.f64s(4)
    return PoseRecord(stamp, frame, (x, y, z), (qx, qy, qz, qw))
