"""Image encoding for logs logloc writes and tests: raw messages in any raw encoding, JPEG
and PNG, from (H, W, 3) RGB or mono arrays."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError

from .image_raw import (
    _Encoding,
    _encoding,
    _to_uint8,
)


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
