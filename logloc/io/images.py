"""Image decoding and encoding: raw and compressed camera messages to (H, W, 3) uint8 RGB.

Every camera image logloc hands on is an (H, W, 3) uint8 C-contiguous array in RGB order
(see ``logloc.types.ImageFrame``): mono is replicated to three channels, 16-bit is scaled
to 8-bit by 1/257 (rounded), alpha is dropped. Raw images are read as zero-copy views of
the message bytes and converted in one pass; JPEGs go straight through ``cv2.imdecode``
with an RGB-producing flag, so decoding costs what OpenCV costs.

Arrays returned may share memory with the message (an rgb8 image whose rows are not padded
is returned as a view of the message bytes); copy before writing into them.

One cohesive thing, kept in one module past the 600-line guideline: every encoding's
decoder, its checks and its damage reasons share one table of encodings and one fast path.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import KIND_UNSUPPORTED, ImageDecodeError, UsageError
from logloc.io.msg import (
    COMPRESSED_IMAGE,
    FOXGLOVE_COMPRESSED_IMAGE,
    FOXGLOVE_RAW_IMAGE,
    IMAGE,
    as_bytes,
    canonical_type,
    get,
)

logger = logging.getLogger(__name__)

__all__ = [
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

# Largest image logloc decodes: 8192 x 8192 pixels (about 200 MB as RGB). A header that
# claims more (a damaged or hostile frame) is refused before any pixel memory is taken.
MAX_IMAGE_PIXELS = 8192 * 8192

# Why a frame cannot be used, as ``ImageDecodeError.kind``: counted per camera and reason.
DAMAGE_EMPTY = "empty"
DAMAGE_UNDECODABLE = "undecodable"
DAMAGE_CORRUPT = "corrupt"  # decodes, but the decoder reported damaged data
DAMAGE_SIZE = "size-mismatch"  # raw: width/height/step disagree with the data
DAMAGE_TOO_LARGE = "too-large"
DAMAGE_UNSUPPORTED = "unsupported"


@dataclass(frozen=True)
class _Encoding:
    """How one raw encoding lays out its bytes and how to get RGB from it."""

    name: str
    kind: str  # "mono", "color", "bayer", "yuv"
    channels: int  # values per pixel in the byte stream
    dtype: str  # numpy kind + size, without byte order: "u1", "u2", "f4"
    order: str = ""  # color: channel letters ("bgra"); bayer: 2x2 pattern ("rggb")
    to_rgb: int | None = None  # cv2 conversion code from the native layout to RGB

    @property
    def itemsize(self) -> int:
        return int(self.dtype[1])

    @property
    def bytes_per_pixel(self) -> int:
        return self.channels * self.itemsize


def _bayer_code(pattern: str) -> int:
    # OpenCV's two-letter Bayer names (COLOR_BayerBG2RGB) name the second row's pixels,
    # so they read shifted against ROS's names; the four-letter aliases of newer OpenCV
    # match ROS (round-trip tested); the legacy table was checked by hand on OpenCV 5.1.
    long_name = f"COLOR_Bayer{pattern.upper()}2RGB"
    if hasattr(cv2, long_name):
        return int(getattr(cv2, long_name))
    legacy = {"rggb": "BG", "bggr": "RG", "gbrg": "GR", "grbg": "GB"}[pattern]
    return int(getattr(cv2, f"COLOR_Bayer{legacy}2RGB"))


def _build_encodings() -> dict[str, _Encoding]:
    table: list[_Encoding] = [
        _Encoding("mono8", "mono", 1, "u1"),
        _Encoding("8UC1", "mono", 1, "u1"),
        _Encoding("mono16", "mono", 1, "u2"),
        _Encoding("16UC1", "mono", 1, "u2"),
        _Encoding("32FC1", "mono", 1, "f4"),
        _Encoding("rgb8", "color", 3, "u1", "rgb"),
        _Encoding("bgr8", "color", 3, "u1", "bgr", cv2.COLOR_BGR2RGB),
        _Encoding("8UC3", "color", 3, "u1", "bgr", cv2.COLOR_BGR2RGB),
        _Encoding("rgba8", "color", 4, "u1", "rgba", cv2.COLOR_RGBA2RGB),
        _Encoding("bgra8", "color", 4, "u1", "bgra", cv2.COLOR_BGRA2RGB),
        _Encoding("8UC4", "color", 4, "u1", "bgra", cv2.COLOR_BGRA2RGB),
        _Encoding("rgb16", "color", 3, "u2", "rgb"),
        _Encoding("bgr16", "color", 3, "u2", "bgr", cv2.COLOR_BGR2RGB),
        _Encoding("rgba16", "color", 4, "u2", "rgba", cv2.COLOR_RGBA2RGB),
        _Encoding("bgra16", "color", 4, "u2", "bgra", cv2.COLOR_BGRA2RGB),
        # ROS "yuv422" is UYVY byte order; "yuv422_yuy2" (and Foxglove "yuyv") is YUYV.
        _Encoding("yuv422", "yuv", 2, "u1", "uyvy", cv2.COLOR_YUV2RGB_UYVY),
        _Encoding("uyvy", "yuv", 2, "u1", "uyvy", cv2.COLOR_YUV2RGB_UYVY),
        _Encoding("yuv422_yuy2", "yuv", 2, "u1", "yuyv", cv2.COLOR_YUV2RGB_YUY2),
        _Encoding("yuyv", "yuv", 2, "u1", "yuyv", cv2.COLOR_YUV2RGB_YUY2),
    ]
    for pattern in ("rggb", "bggr", "gbrg", "grbg"):
        code = _bayer_code(pattern)
        table.append(_Encoding(f"bayer_{pattern}8", "bayer", 1, "u1", pattern, code))
        table.append(_Encoding(f"bayer_{pattern}16", "bayer", 1, "u2", pattern, code))
    return {e.name.lower(): e for e in table}


_ENCODINGS = _build_encodings()
RAW_ENCODINGS: tuple[str, ...] = tuple(e.name for e in _ENCODINGS.values())


def _encoding(encoding: str) -> _Encoding:
    enc = _ENCODINGS.get(str(encoding).strip().lower())
    if enc is None:
        raise ImageDecodeError(
            f"unsupported raw image encoding {encoding!r}; supported: {', '.join(RAW_ENCODINGS)}",
            kind=KIND_UNSUPPORTED, reason=DAMAGE_UNSUPPORTED,
        )
    return enc


def _byte_view(data: Any) -> NDArray[np.uint8]:
    """A flat uint8 view of a bytes-like field without copying it."""
    if isinstance(data, np.ndarray) and data.dtype == np.uint8 and data.ndim == 1:
        return data
    if not isinstance(data, (bytes, memoryview)):
        if data is None:
            raise ImageDecodeError("image message has no data field", reason=DAMAGE_EMPTY)
        data = as_bytes(data)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError) as err:  # e.g. a non-contiguous memoryview
        raise ImageDecodeError(f"image data is not a contiguous byte buffer: {err}") from err


# ---------------------------------------------------------------------------------------
# raw images


def decode_raw(
    encoding: str,
    width: int,
    height: int,
    step: int,
    data: Any,
    *,
    is_bigendian: bool = False,
) -> NDArray[Any]:
    """Decode raw pixel bytes into their native array.

    Returns (H, W) uint8 for mono8/8UC1, (H, W) uint16 for mono16/16UC1, (H, W) float32
    for 32FC1, (H, W, 3) uint16 RGB for the 16-bit colour and Bayer encodings, and
    (H, W, 3) uint8 RGB for every other encoding. Rows may be padded (``step`` larger than
    ``width`` times the pixel size); a ``step`` of 0 is read as unpadded.

    Raises:
        ImageDecodeError: unknown encoding, non-positive size, ``step`` too small, or fewer
            bytes than the size and step need.
    """
    enc = _encoding(encoding)
    width, height, step = int(width), int(height), int(step)
    flat = _byte_view(data)
    row_bytes = width * enc.bytes_per_pixel
    what = f"{enc.name} image {width}x{height} (step {step}, {flat.size} bytes)"
    if width <= 0 or height <= 0:
        raise ImageDecodeError(f"{what}: width and height must be positive", reason=DAMAGE_SIZE)
    if width * height > MAX_IMAGE_PIXELS:
        raise ImageDecodeError(f"{what}: larger than the {MAX_IMAGE_PIXELS} pixels logloc decodes",
                               reason=DAMAGE_TOO_LARGE)
    if step == 0:
        step = row_bytes
    if step < row_bytes:
        raise ImageDecodeError(
            f"{what}: step is smaller than width x {enc.bytes_per_pixel} bytes = {row_bytes}",
            reason=DAMAGE_SIZE,
        )
    needed = step * (height - 1) + row_bytes
    if flat.size < needed:
        raise ImageDecodeError(f"{what}: data too short, need at least {needed} bytes", reason=DAMAGE_SIZE)
    if enc.kind == "yuv" and width % 2:
        raise ImageDecodeError(f"{what}: 4:2:2 images need an even width", reason=DAMAGE_SIZE)

    if flat.size >= step * height:
        rows = flat[: step * height].reshape(height, step)[:, :row_bytes]
    else:  # some writers trim the last row's padding
        rows = np.lib.stride_tricks.as_strided(
            flat, shape=(height, row_bytes), strides=(step, 1), writeable=False
        )
    pixels: NDArray[Any] = rows
    if enc.itemsize > 1:
        stored = np.dtype(enc.dtype).newbyteorder(">" if is_bigendian else "<")
        pixels = rows.view(stored)
        if not stored.isnative or not pixels.flags.aligned:
            pixels = pixels.astype(np.dtype(enc.dtype))
    if enc.channels > 1:
        pixels = pixels.reshape(height, width, enc.channels)
    if enc.to_rgb is None:
        return pixels
    return _cvt(pixels, enc.to_rgb)


def _cvt(arr: NDArray[Any], code: int) -> NDArray[Any]:
    try:
        return np.asarray(cv2.cvtColor(arr, code))
    except cv2.error:
        # OpenCV refuses some strided layouts; one copy makes any of them acceptable.
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(arr), code))


def _to_uint8(arr: NDArray[Any]) -> NDArray[np.uint8]:
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype == np.uint16:
        # round(v / 257) without floats; 257 is odd so there are no ties
        return ((arr.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if arr.dtype.kind == "f":
        # Float images (32FC1 depth) have no fixed range: stretch the finite values.
        values = arr.astype(np.float32)
        finite = np.isfinite(values)
        if not finite.any():
            return np.zeros(arr.shape, dtype=np.uint8)
        lo = float(values[finite].min())
        hi = float(values[finite].max())
        scale = 255.0 / (hi - lo) if hi > lo else 0.0
        out = np.where(finite, (values - lo) * scale, 0.0)
        return np.rint(out).astype(np.uint8)
    raise ImageDecodeError(f"cannot convert a {arr.dtype} image to 8-bit RGB")


def to_rgb8(arr: NDArray[Any]) -> NDArray[np.uint8]:
    """Convert a native image (any ``decode_raw`` output) to (H, W, 3) uint8 C-contiguous RGB.

    Mono is replicated, uint16 is scaled by 1/257 (rounded), a fourth channel is dropped,
    floats are stretched from their finite min..max to 0..255 (NaN/inf become 0).
    """
    arr = np.asarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        gray = _to_uint8(arr)
        return np.asarray(_cvt(gray, cv2.COLOR_GRAY2RGB), dtype=np.uint8)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        rgb = _to_uint8(arr[:, :, :3])
        return np.ascontiguousarray(rgb)
    raise ImageDecodeError(f"cannot convert an image of shape {arr.shape} to RGB")


def _raw_fields(msg: Any) -> tuple[str, int, int, int, Any, bool]:
    encoding = get(msg, "encoding")
    width = get(msg, "width")
    height = get(msg, "height")
    data = get(msg, "data")
    if encoding is None or width is None or height is None or data is None:
        raise ImageDecodeError(
            "raw image message lacks one of the fields encoding, width, height, data"
        )
    step = get(msg, "step", 0) or 0
    return (
        str(encoding),
        int(width),
        int(height),
        int(step),
        data,
        bool(get(msg, "is_bigendian", False)),
    )


def _decode_raw_msg(msg: Any) -> tuple[str, NDArray[Any]]:
    encoding, width, height, step, data, bigendian = _raw_fields(msg)
    return encoding, decode_raw(encoding, width, height, step, data, is_bigendian=bigendian)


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
    import ctypes
    import ctypes.util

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


def _scale_dtype(arr: NDArray[Any], dtype: str) -> NDArray[Any]:
    if dtype == "f4":
        return arr.astype(np.float32)
    if dtype == "u1":
        if arr.dtype == np.uint8:
            return arr
        if arr.dtype == np.uint16:
            return _to_uint8(arr)
    if dtype == "u2":
        if arr.dtype == np.uint16:
            return arr
        if arr.dtype == np.uint8:
            return arr.astype(np.uint16) * np.uint16(257)
    raise UsageError(f"cannot encode a {arr.dtype} image as {dtype} samples")


def _as_rgb(arr: NDArray[Any]) -> NDArray[Any]:
    if arr.ndim == 2:
        return np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        return arr[:, :, :3]
    raise UsageError(f"expected an (H, W) or (H, W, 3) image, got shape {arr.shape}")


def _native_for(arr: NDArray[Any], enc: _Encoding) -> NDArray[Any]:
    """The array whose bytes, in C order, are ``enc``'s pixel stream."""
    if enc.kind == "mono":
        if arr.ndim == 3:
            if enc.dtype == "f4":
                raise UsageError(f"{enc.name} needs a single-channel image, got {arr.shape}")
            rgb = np.ascontiguousarray(_as_rgb(arr))
            if rgb.dtype not in (np.uint8, np.uint16):
                raise UsageError(f"cannot encode a {rgb.dtype} image as {enc.name}")
            arr = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        return _scale_dtype(arr, enc.dtype)
    rgb = _scale_dtype(_as_rgb(arr), enc.dtype)
    if enc.kind == "color":
        planes = {"r": rgb[:, :, 0], "g": rgb[:, :, 1], "b": rgb[:, :, 2]}
        if enc.channels == 4:
            planes["a"] = np.full(rgb.shape[:2], np.iinfo(rgb.dtype).max, dtype=rgb.dtype)
        return np.stack([planes[c] for c in enc.order], axis=2)
    if enc.kind == "bayer":
        mosaic = np.empty(rgb.shape[:2], dtype=rgb.dtype)
        channel = {"r": 0, "g": 1, "b": 2}
        for k, letter in enumerate(enc.order):
            dy, dx = divmod(k, 2)
            mosaic[dy::2, dx::2] = rgb[dy::2, dx::2, channel[letter]]
        return mosaic
    # yuv 4:2:2
    if rgb.shape[1] % 2:
        raise UsageError(f"{enc.name} needs an even width, got {rgb.shape[1]}")
    code = cv2.COLOR_RGB2YUV_UYVY if enc.order == "uyvy" else cv2.COLOR_RGB2YUV_YUY2
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(rgb), code))


def encode_raw(
    rgb_or_mono: NDArray[Any],
    encoding: str,
    *,
    pad_to_step: int | None = None,
    bigendian: bool = False,
) -> tuple[bytes, int]:
    """Encode an RGB (H, W, 3) or mono (H, W) image as a raw message's (data, step).

    RGB is converted to grey for mono encodings and sampled by the mosaic for Bayer ones;
    mono is replicated for colour ones; uint8 and uint16 are scaled into each other by 257.
    ``pad_to_step`` pads each row with zeros to that many bytes.

    Raises:
        ImageDecodeError: unknown encoding.
        UsageError: an image or step that the encoding cannot hold.
    """
    enc = _encoding(encoding)
    native = _native_for(np.asarray(rgb_or_mono), enc)
    height, width = native.shape[:2]
    if enc.itemsize > 1:
        native = native.astype(np.dtype(enc.dtype).newbyteorder(">" if bigendian else "<"))
    rows = np.ascontiguousarray(native).reshape(height, -1).view(np.uint8)
    row_bytes = width * enc.bytes_per_pixel
    step = row_bytes if pad_to_step is None else int(pad_to_step)
    if step < row_bytes:
        raise UsageError(f"pad_to_step {step} is below the {row_bytes} bytes of a {enc.name} row")
    if step == row_bytes:
        return rows.tobytes(), step
    out = np.zeros((height, step), dtype=np.uint8)
    out[:, :row_bytes] = rows
    return out.tobytes(), step


def _bgr_for_write(arr: NDArray[Any]) -> NDArray[Any]:
    arr = np.asarray(arr)
    if arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 1):
        return np.ascontiguousarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 3:
        return np.ascontiguousarray(arr[:, :, ::-1])
    if arr.ndim == 3 and arr.shape[2] == 4:
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(arr), cv2.COLOR_RGBA2BGRA))
    raise UsageError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got {arr.shape}")


def encode_jpeg(rgb: NDArray[np.uint8], quality: int = 90) -> bytes:
    """JPEG bytes of an RGB (H, W, 3) or grey (H, W) uint8 image."""
    arr = np.asarray(rgb)
    if arr.dtype != np.uint8:
        raise UsageError(f"JPEG needs uint8 pixels, got {arr.dtype}")
    ok, buf = cv2.imencode(".jpg", _bgr_for_write(arr), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise UsageError(f"OpenCV could not encode a {arr.shape} image as JPEG")
    return bytes(buf.tobytes())


def encode_png(arr: NDArray[Any]) -> bytes:
    """PNG bytes of a grey (H, W) or RGB(A) (H, W, 3|4) image, uint8 or uint16."""
    a = np.asarray(arr)
    if a.dtype not in (np.uint8, np.uint16):
        raise UsageError(f"PNG needs uint8 or uint16 pixels, got {a.dtype}")
    ok, buf = cv2.imencode(".png", _bgr_for_write(a))
    if not ok:
        raise UsageError(f"OpenCV could not encode a {a.shape} image as PNG")
    return bytes(buf.tobytes())
