"""Raw camera images: the table of raw encodings (mono, colour, Bayer, 16-bit, float) and
their decoding to (H, W, 3) uint8 RGB as zero-copy views where they can be; the size limit
and the reasons a frame is damaged."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import KIND_UNSUPPORTED, ImageDecodeError
from logloc.io.msg import (
    as_bytes,
    get,
)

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
