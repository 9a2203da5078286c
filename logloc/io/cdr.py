"""Fast CDR parsing of the two logloc messages read in bulk (map loading): GlobalDescriptor
and PoseStamped. The generic decoders build Python objects field by field, which costs
seconds for a 20k-image map; these read the fixed layouts with numpy."""

from __future__ import annotations

import struct
from collections.abc import Sequence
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


# -- encoding ---------------------------------------------------------------------------------
# logloc writes a handful of fixed message layouts; encoding them here with numpy is ~50x
# faster than a generic per-field encoder for float arrays (a 16K descriptor is one memcpy).


class CdrWriter:
    """Little-endian CDR (CDR_LE encapsulation) for the layouts logloc writes."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def align(self, n: int) -> None:
        off = (len(self.buf) - _ENCAPSULATION) % n
        if off:
            self.buf += b"\x00" * (n - off)

    def u8(self, v: int) -> None:
        self.buf.append(v & 0xFF)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<I", v)

    def i32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<i", v)

    def f32(self, v: float) -> None:
        self.align(4)
        self.buf += struct.pack("<f", v)

    def f64s(self, *vs: float) -> None:
        self.align(8)
        self.buf += struct.pack(f"<{len(vs)}d", *vs)

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def f32_seq(self, arr: NDArray[np.float32]) -> None:
        a = np.ascontiguousarray(arr, dtype="<f4")
        self.u32(int(a.size))
        self.buf += a.tobytes()

    def u8_seq(self, data: bytes) -> None:
        self.u32(len(data))
        self.buf += data

    def time(self, stamp_ns: int) -> None:
        self.i32(stamp_ns // 1_000_000_000)
        self.u32(stamp_ns % 1_000_000_000)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.time(stamp_ns)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def encode_global_descriptor(
    stamp_ns: int, frame_id: str, source_topic: str, method: str, metric: str, vector: NDArray[np.float32]
) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(source_topic)
    w.string(method)
    w.string(metric)
    w.u32(int(vector.size))
    w.f32_seq(vector)
    return w.bytes()


def encode_pose_stamped(stamp_ns: int, frame_id: str, t_xyz: tuple[float, ...], q_xyzw: tuple[float, ...]) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.f64s(*t_xyz)
    w.f64s(*q_xyzw)
    return w.bytes()


def encode_path(
    stamp_ns: int, frame_id: str, poses: Sequence[tuple[int, tuple[float, ...], tuple[float, ...]]]
) -> bytes:
    """nav_msgs/Path: header, then PoseStamped[] (each with its own header, frame_id as the path's)."""
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u32(len(poses))
    for s, t, q_xyzw in poses:
        w.header(s, frame_id)
        w.f64s(*t)
        w.f64s(*q_xyzw)
    return w.bytes()


def encode_localization(
    stamp_ns: int, frame_id: str, source_topic: str, map_camera: str, matched_stamps_ns: list[int],
    distances: NDArray[np.float32], positions: NDArray[np.float64], confidence: float, method: str,
    refined: bool = False, inliers: int = 0, correspondences: int = 0, reprojection_error: float = float("nan"),
    sequence_length: int = 0, sequence_score: float = 0.0,
) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(source_topic)
    w.string(map_camera)
    w.u32(len(matched_stamps_ns))
    for s in matched_stamps_ns:
        w.time(int(s))
    w.f32_seq(distances)
    w.u32(int(positions.shape[0]))
    for p in positions:
        w.f64s(float(p[0]), float(p[1]), float(p[2]))
    w.f32(float(confidence))
    w.string(method)
    w.u8(1 if refined else 0)
    w.u32(int(inliers))
    w.u32(int(correspondences))
    w.f32(float(reprojection_error))
    w.u32(int(sequence_length))
    w.f32(float(sequence_score))
    return w.bytes()


def encode_image(stamp_ns: int, frame_id: str, height: int, width: int, encoding: str, step: int, data: bytes) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u32(height)
    w.u32(width)
    w.string(encoding)
    w.u8(0)
    w.u32(step)
    w.u8_seq(data)
    return w.bytes()


class StampView(NamedTuple):
    sec: int
    nanosec: int


class HeaderView(NamedTuple):
    stamp: StampView
    frame_id: str


class CompressedImageView(NamedTuple):
    """A ROS 2 sensor_msgs/msg/CompressedImage read without copying its data."""

    header: HeaderView
    format: str
    data: memoryview


def parse_compressed_image(buf: bytes | memoryview) -> CompressedImageView:
    """The hot path of reading JPEG logs: the generic decoder copies the image bytes and
    builds objects field by field; this reads the three fields and slices the data."""
    c = _Cursor(buf)
    sec = c.i32()
    nsec = c.u32()
    frame = c.string()
    fmt = c.string()
    n = c.u32()
    if c.pos + n > len(buf):
        raise ValueError("image data runs past the end of the message")
    data = memoryview(buf)[c.pos : c.pos + n]
    return CompressedImageView(HeaderView(StampView(sec, nsec), frame), fmt, data)
