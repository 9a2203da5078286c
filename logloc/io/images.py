"""Image decoding and encoding: raw and compressed camera messages to (H, W, 3) uint8 RGB.

Every camera image logloc hands on is an (H, W, 3) uint8 C-contiguous array in RGB order
(see ``logloc.types.ImageFrame``): mono is replicated to three channels, 16-bit is scaled
to 8-bit by 1/257 (rounded), alpha is dropped. Raw images are read as zero-copy views of
the message bytes and converted in one pass; JPEGs go straight through ``cv2.imdecode``
with an RGB-producing flag, so decoding costs what OpenCV costs.

Arrays returned may share memory with the message (an rgb8 image whose rows are not padded
is returned as a view of the message bytes); copy before writing into them.

Raw encodings and their decoding are ``image_raw.py``, writing images ``image_encode.py``;
their names are re-exported here.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import os
import struct
import tempfile
import threading
from collections.abc import Callable, Iterator
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import ImageDecodeError
from logloc.io.msg import (
    COMPRESSED_IMAGE,
    FOXGLOVE_COMPRESSED_IMAGE,
    FOXGLOVE_RAW_IMAGE,
    IMAGE,
    canonical_type,
    get,
)

from .image_encode import encode_jpeg, encode_png, encode_raw
from .image_raw import (
    DAMAGE_CORRUPT,
    DAMAGE_EMPTY,
    DAMAGE_SIZE,
    DAMAGE_TOO_LARGE,
    DAMAGE_UNDECODABLE,
    DAMAGE_UNSUPPORTED,
    MAX_IMAGE_PIXELS,
    RAW_ENCODINGS,
    _byte_view,
    _cvt,
    _decode_raw_msg,
    decode_raw,
    to_rgb8,
)

logger = logging.getLogger(__name__)

__all__ = [
    "DAMAGE_CORRUPT",
    "DAMAGE_EMPTY",
    "DAMAGE_SIZE",
    "DAMAGE_TOO_LARGE",
    "DAMAGE_UNDECODABLE",
    "DAMAGE_UNSUPPORTED",
    "MAX_IMAGE_PIXELS",
    "RAW_ENCODINGS",
    "decode_compressed",
    "decode_depth",
    "decode_image",
    "decode_labels",
    "decode_raw",
    "encode_jpeg",
    "encode_png",
    "encode_raw",
    "image_size",
    "to_rgb8",
]

_RAW_TYPES = frozenset({IMAGE, FOXGLOVE_RAW_IMAGE})
_COMPRESSED_TYPES = frozenset({COMPRESSED_IMAGE, FOXGLOVE_COMPRESSED_IMAGE})

# Newer OpenCV (IMREAD_COLOR_RGB) has libjpeg write RGB directly, which saves a full-image pass.
# EXIF orientation is ignored: camera intrinsics describe the pixels as stored.
_IMREAD_RGB: int | None = getattr(cv2, "IMREAD_COLOR_RGB", None)
_IMREAD_FLAGS = (cv2.IMREAD_COLOR if _IMREAD_RGB is None else _IMREAD_RGB) | int(
    cv2.IMREAD_IGNORE_ORIENTATION
)
_IMREAD_RAW = cv2.IMREAD_UNCHANGED | int(cv2.IMREAD_IGNORE_ORIENTATION)

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------------------
# raw images


# ---------------------------------------------------------------------------------------
# compressed images


def _sniff(flat: NDArray[np.uint8]) -> str:
    head = flat[:16].tobytes()
    if head.startswith(_JPEG_MAGIC):
        return "jpeg"
    if head.startswith(_PNG_MAGIC):
        return "png"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    return ""


class _NativeStderr:
    """Catches what C libraries write to file descriptor 2 while a decode runs.

    libjpeg reports damaged data ("Corrupt JPEG data: premature end of data segment") by
    printing a warning and still returning an image; logloc turns that text into a
    damaged-frame error instead of letting it reach the terminal unattributed. Descriptor 2
    points at a private temporary file only for the length of one decode (two dup2 calls);
    anything else written meanwhile (another thread's log line) is passed on to stderr.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sink: int | None = None

    @contextlib.contextmanager
    def capture(self) -> Iterator[list[str]]:
        out: list[str] = []
        with self._lock:
            try:
                if self._sink is None:
                    with tempfile.TemporaryFile() as f:
                        self._sink = os.dup(f.fileno())
                saved = os.dup(2)
            except OSError:  # no descriptors left: decode without catching
                yield out
                return
            try:
                os.dup2(self._sink, 2)
                try:
                    yield out
                finally:
                    _flush_c_stdio()
                    os.dup2(saved, 2)
            finally:
                os.close(saved)
            if os.fstat(self._sink).st_size:
                os.lseek(self._sink, 0, os.SEEK_SET)
                text = os.read(self._sink, 1 << 16).decode("utf-8", "replace")
                os.ftruncate(self._sink, 0)
                os.lseek(self._sink, 0, os.SEEK_SET)
                for line in text.splitlines():
                    if "JPEG" in line or "jpeg" in line:
                        out.append(line.strip())
                    elif line.strip():
                        os.write(2, (line + "\n").encode())


def _c_fflush() -> Callable[[], None]:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        fflush = libc.fflush
    except (OSError, AttributeError):
        return lambda: None
    fflush.argtypes = [ctypes.c_void_p]
    return lambda: fflush(None)


# libjpeg writes with stdio, which may buffer when stderr is not a terminal.
_flush_c_stdio = _c_fflush()
_NATIVE_STDERR = _NativeStderr()


def _imdecode(flat: NDArray[np.uint8], flags: int, fmt: str) -> NDArray[Any]:
    if flat.size == 0:
        raise ImageDecodeError(f"compressed image (format {fmt!r}) has no data", reason=DAMAGE_EMPTY)
    kind = _sniff(flat)
    parser = _SIZE_PARSERS.get(kind)
    size = parser(flat[:_SIZE_PROBE].tobytes()) if parser is not None else None
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ImageDecodeError(
            f"compressed image (format {fmt!r}) claims {size[0]}x{size[1]} pixels, more than "
            f"the {MAX_IMAGE_PIXELS} logloc decodes",
            reason=DAMAGE_TOO_LARGE,
        )
    warnings: list[str] = []
    try:
        if kind == "jpeg":
            with _NATIVE_STDERR.capture() as warnings:
                img = cv2.imdecode(flat, flags)
        else:
            img = cv2.imdecode(flat, flags)
    except cv2.error as err:
        img = None
        logger.debug("cv2.imdecode failed: %s", err)
    if img is None:
        raise ImageDecodeError(
            f"cannot decode compressed image (format {fmt!r}, {flat.size} bytes, "
            f"starting {flat[:8].tobytes().hex()})",
            reason=DAMAGE_UNDECODABLE,
        )
    if warnings:
        raise ImageDecodeError(
            f"damaged compressed image (format {fmt!r}, {flat.size} bytes): {warnings[0]}",
            reason=DAMAGE_CORRUPT,
        )
    return np.asarray(img)


def _png_needs_raw_read(flat: NDArray[np.uint8]) -> bool:
    # IMREAD_COLOR turns 16-bit into 8-bit by a shift, not logloc's /257 rounding.
    return flat.size > 24 and int(flat[24]) == 16


def _decode_compressed_depth(fmt: str, flat: NDArray[np.uint8]) -> NDArray[np.float32]:
    """compressed_depth_image_transport payload (12-byte header + PNG) to metres."""
    # Header: int32 format, float32 depthQuantA, float32 depthQuantB.
    start = flat[:64].tobytes().find(_PNG_MAGIC)
    if start < 0:
        raise ImageDecodeError(
            f"compressed depth image (format {fmt!r}, {flat.size} bytes) holds no PNG; "
            "only the PNG variant is supported"
        )
    raw = _imdecode(flat[start:], _IMREAD_RAW, fmt)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ImageDecodeError(
            f"compressed depth image (format {fmt!r}) is not a 16-bit single-channel PNG"
        )
    source = fmt.split(";", 1)[0].strip().lower()
    if source == "32fc1":
        if start < 12:
            raise ImageDecodeError(f"compressed depth image (format {fmt!r}) lacks its header")
        quant_a, quant_b = struct.unpack_from("<ff", flat[start - 8 : start].tobytes())
        values = raw.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            metres = np.float32(quant_a) / (values - np.float32(quant_b))
        return np.where(raw == 0, np.float32(np.nan), metres).astype(np.float32)
    return _millimetres_to_metres(raw)


def _millimetres_to_metres(mm: NDArray[np.uint16]) -> NDArray[np.float32]:
    # 0 means "no measurement" in 16UC1 depth (REP 118); NaN says so in float metres.
    metres = mm.astype(np.float32) * np.float32(0.001)
    metres[mm == 0] = np.nan
    return metres


def decode_compressed(fmt: str, data: Any) -> NDArray[np.uint8]:
    """Decode a compressed image (JPEG, PNG, WebP) to (H, W, 3) uint8 RGB.

    ``fmt`` is the message's format string as ROS ("jpeg", "bgr8; jpeg compressed bgr8",
    "mono8; png compressed", "16UC1; compressedDepth png") or Foxglove ("jpeg", "png",
    "webp") write it; the container is recognised from its magic bytes, so an empty or
    wrong format string still decodes.

    Raises:
        ImageDecodeError: empty or undecodable bytes.
    """
    fmt = fmt or ""
    flat = _byte_view(data)
    if "compresseddepth" in fmt.lower():
        return to_rgb8(_decode_compressed_depth(fmt, flat))
    kind = _sniff(flat)
    if kind == "png" and _png_needs_raw_read(flat):
        return to_rgb8(_bgr_to_rgb(_imdecode(flat, _IMREAD_RAW, fmt)))
    img = _imdecode(flat, _IMREAD_FLAGS, fmt)
    if _IMREAD_RGB is None:
        img = _cvt(img, cv2.COLOR_BGR2RGB)
    return img


def _bgr_to_rgb(img: NDArray[Any]) -> NDArray[Any]:
    if img.ndim == 3 and img.shape[2] == 3:
        return _cvt(img, cv2.COLOR_BGR2RGB)
    if img.ndim == 3 and img.shape[2] == 4:
        return _cvt(img, cv2.COLOR_BGRA2RGB)
    return img


# ---------------------------------------------------------------------------------------
# message-level entry points


def _type(type_name: str) -> str:
    name = canonical_type(type_name)
    if name not in _RAW_TYPES and name not in _COMPRESSED_TYPES:
        raise ImageDecodeError(f"{type_name!r} is not an image message type")
    return name


def decode_image(type_name: str, msg: Any) -> NDArray[np.uint8]:
    """Decode any image message (ROS Image/CompressedImage, Foxglove RawImage/CompressedImage)
    to (H, W, 3) uint8 C-contiguous RGB.

    Raises:
        ImageDecodeError: not an image type, missing fields, or undecodable content.
    """
    name = _type(type_name)
    if name in _RAW_TYPES:
        return to_rgb8(_decode_raw_msg(msg)[1])
    return decode_compressed(str(get(msg, "format", "") or ""), get(msg, "data"))


def decode_labels(type_name: str, msg: Any) -> NDArray[np.uint8]:
    """Decode a class-id image to (H, W) uint8, from mono8/8UC1 raw or PNG compressed.

    Labels are never colour-converted or interpolated; lossy formats are refused.

    Raises:
        ImageDecodeError: another encoding, a lossy format, or a PNG that is not 8-bit mono.
    """
    name = _type(type_name)
    if name in _RAW_TYPES:
        encoding, native = _decode_raw_msg(msg)
        if native.ndim != 2 or native.dtype != np.uint8:
            raise ImageDecodeError(
                f"label image has encoding {encoding!r}; labels must be mono8 or 8UC1"
            )
        return np.ascontiguousarray(native)
    fmt = str(get(msg, "format", "") or "")
    flat = _byte_view(get(msg, "data"))
    kind = _sniff(flat)
    if kind != "png":
        raise ImageDecodeError(
            f"label image (format {fmt!r}) is {kind or 'not recognised'}, not PNG; "
            "labels need a lossless mono8 PNG"
        )
    img = _imdecode(flat, _IMREAD_RAW, fmt)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        # Grey stored as RGB is still class ids; real colours (palettes) are not.
        first = img[:, :, 0]
        if all(np.array_equal(first, img[:, :, c]) for c in (1, 2)):
            img = first
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ImageDecodeError(
            f"label PNG (format {fmt!r}) is {img.dtype} with shape {img.shape}; "
            "labels must be 8-bit single-channel"
        )
    return np.ascontiguousarray(img)


def decode_depth(type_name: str, msg: Any) -> NDArray[np.float32]:
    """Decode a depth image to (H, W) float32 metres; missing measurements are NaN.

    Raw 16UC1/mono16 are millimetres (0 = missing), raw 32FC1 is metres; compressed depth
    is the compressed_depth_image_transport PNG format or a plain 16-bit PNG in millimetres.

    Raises:
        ImageDecodeError: not a depth encoding, or undecodable content.
    """
    name = _type(type_name)
    if name in _RAW_TYPES:
        encoding, native = _decode_raw_msg(msg)
        if native.ndim == 2 and native.dtype == np.uint16:
            return _millimetres_to_metres(native)
        if native.ndim == 2 and native.dtype == np.float32:
            return np.array(native, dtype=np.float32, order="C")
        raise ImageDecodeError(
            f"depth image has encoding {encoding!r}; depth must be 16UC1, mono16 or 32FC1"
        )
    fmt = str(get(msg, "format", "") or "")
    flat = _byte_view(get(msg, "data"))
    if "compresseddepth" in fmt.lower():
        return _decode_compressed_depth(fmt, flat)
    if _sniff(flat) == "png":
        img = _imdecode(flat, _IMREAD_RAW, fmt)
        if img.ndim == 2 and img.dtype == np.uint16:
            return _millimetres_to_metres(img)
    raise ImageDecodeError(
        f"compressed depth image (format {fmt!r}) is neither compressedDepth nor a 16-bit mono PNG"
    )


# ---------------------------------------------------------------------------------------
# size without decoding

_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_size(b: bytes) -> tuple[int, int] | None:
    i, n = 2, len(b)
    while i + 4 <= n:
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if marker == 0xDA:  # start of scan before any frame header
            return None
        if marker in _JPEG_SOF:
            if i + 9 > n:
                return None
            height, width = struct.unpack_from(">HH", b, i + 5)
            return (width, height) if width and height else None
        i += 2 + ((b[i + 2] << 8) | b[i + 3])
    return None


def _png_size(b: bytes) -> tuple[int, int] | None:
    if len(b) < 24 or b[12:16] != b"IHDR":
        return None
    width, height = struct.unpack_from(">II", b, 16)
    return int(width), int(height)


def _webp_size(b: bytes) -> tuple[int, int] | None:
    chunk = b[12:16]
    if chunk == b"VP8X" and len(b) >= 30:
        w = int.from_bytes(b[24:27], "little") + 1
        h = int.from_bytes(b[27:30], "little") + 1
        return w, h
    if chunk == b"VP8L" and len(b) >= 25 and b[20] == 0x2F:
        bits = int.from_bytes(b[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8 " and len(b) >= 30 and b[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack_from("<HH", b, 26)
        return w & 0x3FFF, h & 0x3FFF
    return None


# Header bytes read when looking for the size; a JPEG's SOF sits after its EXIF/ICC
# segments, which rarely exceed this.
_SIZE_PROBE = 1 << 16
_SIZE_PARSERS: dict[str, Callable[[bytes], tuple[int, int] | None]] = {
    "jpeg": _jpeg_size,
    "png": _png_size,
    "webp": _webp_size,
}


def image_size(type_name: str, msg: Any) -> tuple[int, int]:
    """(width, height) of an image message, from its header fields or the compressed
    stream's header (JPEG SOF, PNG IHDR, WebP), decoding only when those fail.

    Raises:
        ImageDecodeError: not an image type, or nothing tells the size.
    """
    name = _type(type_name)
    if name in _RAW_TYPES:
        width, height = get(msg, "width"), get(msg, "height")
        if width is None or height is None:
            raise ImageDecodeError("raw image message lacks width/height fields")
        return int(width), int(height)
    fmt = str(get(msg, "format", "") or "")
    flat = _byte_view(get(msg, "data"))
    if "compresseddepth" in fmt.lower():
        start = flat[:64].tobytes().find(_PNG_MAGIC)
        if start >= 0:
            flat = flat[start:]
    parser = _SIZE_PARSERS.get(_sniff(flat))
    if parser is not None:
        size = parser(flat[:_SIZE_PROBE].tobytes())
        if size is not None:
            return size
    if "compresseddepth" in fmt.lower():
        depth = _decode_compressed_depth(fmt, _byte_view(get(msg, "data")))
        return int(depth.shape[1]), int(depth.shape[0])
    img = decode_compressed(fmt, flat)
    return int(img.shape[1]), int(img.shape[0])


# ---------------------------------------------------------------------------------------
# encoders (writers and tests)


