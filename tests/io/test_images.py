"""Tests for logloc.io.images: raw/compressed decoding, encoders, sizes, labels, depth."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from logloc.errors import ImageDecodeError, UsageError
from logloc.io._msg import (
    COMPRESSED_IMAGE,
    FOXGLOVE_COMPRESSED_IMAGE,
    FOXGLOVE_RAW_IMAGE,
    IMAGE,
    canonical_type,
)
from logloc.io.images import (
    RAW_ENCODINGS,
    decode_compressed,
    decode_depth,
    decode_image,
    decode_labels,
    decode_raw,
    encode_jpeg,
    encode_png,
    encode_raw,
    image_size,
    to_rgb8,
)

H, W = 48, 64
DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
T265_BAG = DATA / "t265" / "trimmed_locoffice.bag"
T265_KAPTURE = DATA / "t265" / "ros_kapture" / "sensors"

MONO8 = ("mono8", "8UC1")
MONO16 = ("mono16", "16UC1")
BAYER = tuple(e for e in RAW_ENCODINGS if e.startswith("bayer_"))
YUV = ("yuv422", "uyvy", "yuv422_yuy2", "yuyv")


def smooth_rgb(h: int = H, w: int = W) -> NDArray[np.uint8]:
    """Gradients in every channel, so Bayer interpolation is near exact away from borders."""
    y, x = np.mgrid[0:h, 0:w]
    rgb = np.stack([x * 3 + 10, y * 4 + 5, 250 - x * 2 - y], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def gray_of(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.uint8)


def raw_msg(encoding: str, data: bytes, step: int, h: int = H, w: int = W, **extra: Any) -> Any:
    return {"encoding": encoding, "width": w, "height": h, "step": step, "data": data, **extra}


def ros2_image(encoding: str, data: bytes, step: int, *, bigendian: bool = False) -> Any:
    """A real sensor_msgs/msg/Image as rosbags decodes it (CDR round trip)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    msg = types["sensor_msgs/msg/Image"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
        ),
        height=H,
        width=W,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=step,
        data=np.frombuffer(data, dtype=np.uint8),
    )
    raw = store.serialize_cdr(msg, "sensor_msgs/msg/Image")
    return store.deserialize_cdr(raw, "sensor_msgs/msg/Image")


def expected_rgb(encoding: str, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    if encoding in MONO8 + MONO16:
        return np.repeat(gray_of(rgb)[:, :, None], 3, axis=2)
    return rgb


def source_for(encoding: str, rgb: NDArray[np.uint8]) -> NDArray[Any]:
    if encoding == "32FC1":
        return gray_of(rgb).astype(np.float32) / 255.0
    return rgb


def interior_error(a: NDArray[Any], b: NDArray[Any], border: int = 3) -> float:
    sl = (slice(border, -border), slice(border, -border))
    return float(np.abs(a[sl].astype(np.int32) - b[sl].astype(np.int32)).mean())


# ---------------------------------------------------------------------------------------
# raw round trips


@pytest.mark.parametrize("encoding", [e for e in RAW_ENCODINGS if e != "32FC1"])
@pytest.mark.parametrize("pad", [0, 13])
def test_raw_round_trip_every_encoding(encoding: str, pad: int) -> None:
    rgb = smooth_rgb()
    data, step = encode_raw(rgb, encoding)
    if pad:
        data, step = encode_raw(rgb, encoding, pad_to_step=step + pad)
        assert len(data) == step * H
    want = expected_rgb(encoding, rgb)
    # Exact for lossless layouts; Bayer is interpolated and 4:2:2 subsamples chroma.
    tol = 1.5 if encoding in YUV else 0.0
    border = 3 if encoding in BAYER else 0
    for msg in (raw_msg(encoding, data, step), ros2_image(encoding, data, step)):
        out = decode_image(IMAGE, msg)
        assert out.shape == (H, W, 3)
        assert out.dtype == np.uint8
        assert out.flags.c_contiguous
        if border:
            assert interior_error(out, want) <= tol
            # borders are interpolated from fewer neighbours but still close
            assert float(np.abs(out.astype(int) - want).mean()) < 3.0
        else:
            assert float(np.abs(out.astype(int) - want).mean()) <= tol


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "32FC1", "rgb8", "bgra8", "bayer_rggb8"])
def test_decode_raw_native_shapes_and_dtypes(encoding: str) -> None:
    rgb = smooth_rgb()
    data, step = encode_raw(source_for(encoding, rgb), encoding)
    native = decode_raw(encoding, W, H, step, data)
    expected = {
        "mono8": ((H, W), np.uint8),
        "mono16": ((H, W), np.uint16),
        "32FC1": ((H, W), np.float32),
        "rgb8": ((H, W, 3), np.uint8),
        "bgra8": ((H, W, 3), np.uint8),
        "bayer_rggb8": ((H, W, 3), np.uint8),
    }[encoding]
    assert native.shape == expected[0]
    assert native.dtype == expected[1]


def test_mono16_values_are_native_and_scaled_by_257() -> None:
    mono = np.arange(H * W, dtype=np.uint32).reshape(H, W) * 21
    mono16 = (mono % 65536).astype(np.uint16)
    data, step = encode_raw(mono16, "16UC1")
    native = decode_raw("16UC1", W, H, step, data)
    np.testing.assert_array_equal(native, mono16)
    rgb = to_rgb8(native)
    want = np.round(mono16.astype(np.float64) / 257).astype(np.uint8)
    np.testing.assert_array_equal(rgb[:, :, 0], want)
    np.testing.assert_array_equal(rgb[:, :, 2], want)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
def test_big_endian_mono16(encoding: str) -> None:
    mono16 = np.full((H, W), 0x0102, dtype=np.uint16)
    mono16[0, 0] = 0xABCD
    data, step = encode_raw(mono16, encoding, bigendian=True)
    assert data[:2] == b"\xab\xcd"
    assert data[2:4] == b"\x01\x02"
    native = decode_raw(encoding, W, H, step, data, is_bigendian=True)
    np.testing.assert_array_equal(native, mono16)
    assert native.dtype.isnative
    # read as little-endian, the same bytes give swapped values
    assert decode_raw(encoding, W, H, step, data)[0, 0] == 0xCDAB
    msg = ros2_image(encoding, data, step, bigendian=True)
    assert decode_depth(IMAGE, msg)[0, 1] == pytest.approx(0x0102 / 1000)


def test_big_endian_padded_float() -> None:
    depth = np.linspace(0.5, 9.0, H * W, dtype=np.float32).reshape(H, W)
    data, step = encode_raw(depth, "32FC1", pad_to_step=W * 4 + 6, bigendian=True)
    native = decode_raw("32FC1", W, H, step, data, is_bigendian=True)
    np.testing.assert_array_equal(native, depth)


def test_padded_rows_are_skipped_not_read() -> None:
    rgb = smooth_rgb()
    data, step = encode_raw(rgb, "bgr8", pad_to_step=W * 3 + 17)
    padded = bytearray(data)
    for row in range(H):  # garbage in the padding must not leak into the image
        padded[row * step + W * 3 : (row + 1) * step] = b"\xff" * 17
    out = decode_raw("bgr8", W, H, step, bytes(padded))
    np.testing.assert_array_equal(out, rgb)


def test_last_row_without_padding_is_accepted() -> None:
    mono = gray_of(smooth_rgb())
    data, step = encode_raw(mono, "mono8", pad_to_step=W + 8)
    trimmed = data[: step * (H - 1) + W]
    np.testing.assert_array_equal(decode_raw("mono8", W, H, step, trimmed), mono)


def test_step_zero_means_unpadded() -> None:
    rgb = smooth_rgb()
    data, _ = encode_raw(rgb, "rgb8")
    np.testing.assert_array_equal(decode_raw("rgb8", W, H, 0, data), rgb)


def test_rgb8_unpadded_is_zero_copy() -> None:
    rgb = smooth_rgb()
    data, step = encode_raw(rgb, "rgb8")
    buf = bytearray(data)
    out = decode_image(IMAGE, raw_msg("rgb8", buf, step))  # type: ignore[arg-type]
    buf[0] = 123
    assert out[0, 0, 0] == 123


def test_bayer_encoder_follows_ros_pattern_names() -> None:
    rgb = smooth_rgb()
    channel = {"r": 0, "g": 1, "b": 2}
    for encoding in ("bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"):
        pattern = encoding[6:10]
        data, _ = encode_raw(rgb, encoding)
        mosaic = np.frombuffer(data, dtype=np.uint8).reshape(H, W)
        for k, letter in enumerate(pattern):
            dy, dx = divmod(k, 2)
            assert mosaic[dy + 2, dx + 4] == rgb[dy + 2, dx + 4, channel[letter]], encoding


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"])
def test_bayer_demosaic_channel_means(encoding: str) -> None:
    # Distinct flat colours per channel: a shifted OpenCV code would swap R and B means.
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 120, 30
    data, step = encode_raw(rgb, encoding)
    out = decode_image(IMAGE, raw_msg(encoding, data, step))
    means = out[4:-4, 4:-4].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means, [200, 120, 30], atol=1.0)


def test_yuv422_byte_order() -> None:
    gray = np.full((H, W, 3), 180, dtype=np.uint8)
    uyvy, _ = encode_raw(gray, "yuv422")
    yuyv, _ = encode_raw(gray, "yuv422_yuy2")
    u = np.frombuffer(uyvy, dtype=np.uint8)
    v = np.frombuffer(yuyv, dtype=np.uint8)
    # luma sits on odd bytes in UYVY and even bytes in YUYV; neutral chroma is 128
    assert abs(int(u[1]) - 180) <= 25
    assert abs(int(u[0]) - 128) <= 2
    assert abs(int(v[0]) - 180) <= 25
    assert abs(int(v[1]) - 128) <= 2


def test_alpha_is_dropped() -> None:
    rgb = smooth_rgb()
    for encoding in ("rgba8", "bgra8", "rgba16", "bgra16"):
        data, step = encode_raw(rgb, encoding)
        np.testing.assert_array_equal(decode_image(IMAGE, raw_msg(encoding, data, step)), rgb)


def test_foxglove_raw_image_dict() -> None:
    rgb = smooth_rgb()
    data, step = encode_raw(rgb, "bgr8", pad_to_step=W * 3 + 4)
    msg = {
        "timestamp": {"sec": 1, "nsec": 0},
        "frame_id": "cam",
        "width": W,
        "height": H,
        "encoding": "bgr8",
        "step": step,
        "data": data,
    }
    np.testing.assert_array_equal(decode_image(FOXGLOVE_RAW_IMAGE, msg), rgb)
    assert image_size(FOXGLOVE_RAW_IMAGE, msg) == (W, H)


def test_non_canonical_type_names_are_accepted() -> None:
    data, step = encode_raw(smooth_rgb(), "rgb8")
    out = decode_image("sensor_msgs/msg/Image", raw_msg("rgb8", data, step))
    assert out.shape == (H, W, 3)


# ---------------------------------------------------------------------------------------
# raw errors


def test_step_too_small_raises_with_details() -> None:
    data, _ = encode_raw(smooth_rgb(), "rgb8")
    with pytest.raises(ImageDecodeError, match=r"rgb8 image 64x48 \(step 100, 9216 bytes\)"):
        decode_raw("rgb8", W, H, 100, data)


def test_short_data_raises_with_details() -> None:
    data, step = encode_raw(smooth_rgb(), "mono16")
    with pytest.raises(
        ImageDecodeError, match=r"mono16 image 64x48 \(step 128, 6000 bytes\).*short"
    ):
        decode_raw("mono16", W, H, step, data[:6000])


def test_unknown_encoding_lists_supported() -> None:
    with pytest.raises(ImageDecodeError, match=r"'nv21'.*supported: mono8.*bayer_rggb8"):
        decode_raw("nv21", W, H, W, b"\0" * (W * H))
    with pytest.raises(ImageDecodeError, match="unsupported raw image encoding"):
        encode_raw(smooth_rgb(), "nv21")


def test_empty_size_and_missing_fields_raise() -> None:
    with pytest.raises(ImageDecodeError, match="must be positive"):
        decode_raw("mono8", 0, H, 0, b"")
    with pytest.raises(ImageDecodeError, match="lacks one of the fields"):
        decode_image(IMAGE, {"width": W, "height": H, "data": b""})
    with pytest.raises(ImageDecodeError, match="not an image message type"):
        decode_image("sensor_msgs/Imu", {})


def test_encoder_rejects_bad_step() -> None:
    with pytest.raises(UsageError, match="pad_to_step"):
        encode_raw(smooth_rgb(), "rgb8", pad_to_step=W)


# ---------------------------------------------------------------------------------------
# compressed


ROS_JPEG_FORMATS = ["jpeg", "bgr8; jpeg compressed bgr8", "rgb8; jpeg compressed bgr8", ""]
ROS_PNG_FORMATS = ["png", "bgr8; png compressed bgr8", "rgb8; png compressed bgr8", ""]


@pytest.mark.parametrize("fmt", ROS_JPEG_FORMATS)
def test_jpeg_ros_formats(fmt: str) -> None:
    rgb = smooth_rgb()
    jpeg = encode_jpeg(rgb, quality=95)
    out = decode_image(COMPRESSED_IMAGE, {"format": fmt, "data": jpeg})
    assert out.shape == (H, W, 3)
    assert out.dtype == np.uint8
    assert out.flags.c_contiguous
    assert float(np.abs(out.astype(int) - rgb).mean()) < 2.0
    # channel order: red grows along x, blue falls
    assert out[:, -1, 0].mean() > out[:, 0, 0].mean()
    assert out[:, -1, 2].mean() < out[:, 0, 2].mean()


@pytest.mark.parametrize("fmt", ROS_PNG_FORMATS)
def test_png_ros_formats_are_lossless(fmt: str) -> None:
    rgb = smooth_rgb()
    out = decode_image(COMPRESSED_IMAGE, {"format": fmt, "data": encode_png(rgb)})
    np.testing.assert_array_equal(out, rgb)


@pytest.mark.parametrize("fmt", ["mono8; png compressed", "mono8; jpeg compressed mono8"])
def test_mono_compressed_is_replicated(fmt: str) -> None:
    mono = gray_of(smooth_rgb())
    data = encode_png(mono) if "png" in fmt else encode_jpeg(mono)
    out = decode_compressed(fmt, data)
    assert out.shape == (H, W, 3)
    np.testing.assert_array_equal(out[:, :, 0], out[:, :, 1])
    np.testing.assert_array_equal(out[:, :, 0], out[:, :, 2])
    assert float(np.abs(out[:, :, 0].astype(int) - mono).mean()) < 2.0


def test_16bit_png_is_scaled_by_257() -> None:
    mono16 = (np.arange(H * W, dtype=np.uint32).reshape(H, W) * 21 % 65536).astype(np.uint16)
    out = decode_compressed("mono16; png compressed", encode_png(mono16))
    want = np.round(mono16.astype(np.float64) / 257).astype(np.uint8)
    np.testing.assert_array_equal(out[:, :, 1], want)


def test_rgba_png_drops_alpha() -> None:
    rgba = np.dstack([smooth_rgb(), np.full((H, W), 7, dtype=np.uint8)])
    np.testing.assert_array_equal(decode_compressed("png", encode_png(rgba)), rgba[:, :, :3])


@pytest.mark.parametrize("fmt", ["jpeg", "png", "webp"])
def test_foxglove_compressed_image(fmt: str) -> None:
    rgb = smooth_rgb()
    if fmt == "webp":
        ok, buf = cv2.imencode(".webp", rgb[:, :, ::-1], [cv2.IMWRITE_WEBP_QUALITY, 101])
        assert ok
        data = buf.tobytes()
    else:
        data = encode_jpeg(rgb, 95) if fmt == "jpeg" else encode_png(rgb)
    msg = {"timestamp": {"sec": 0, "nsec": 5}, "frame_id": "cam", "format": fmt, "data": data}
    out = decode_image(FOXGLOVE_COMPRESSED_IMAGE, msg)
    assert float(np.abs(out.astype(int) - rgb).mean()) < 2.0
    assert image_size(FOXGLOVE_COMPRESSED_IMAGE, msg) == (W, H)


def test_compressed_from_memoryview_and_numpy() -> None:
    jpeg = encode_jpeg(smooth_rgb())
    a = decode_compressed("jpeg", memoryview(jpeg))
    b = decode_compressed("jpeg", np.frombuffer(jpeg, dtype=np.uint8))
    np.testing.assert_array_equal(a, b)


def test_json_base64_data() -> None:
    # Foxglove JSON channels carry bytes fields as base64 strings
    import base64

    rgb = smooth_rgb()
    png = base64.b64encode(encode_png(rgb)).decode()
    out = decode_image(FOXGLOVE_COMPRESSED_IMAGE, {"format": "png", "data": png})
    np.testing.assert_array_equal(out, rgb)
    raw, step = encode_raw(rgb, "rgb8")
    msg = raw_msg("rgb8", base64.b64encode(raw).decode(), step)  # type: ignore[arg-type]
    np.testing.assert_array_equal(decode_image(FOXGLOVE_RAW_IMAGE, msg), rgb)


def test_ros2_compressed_image_message() -> None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    jpeg = encode_jpeg(smooth_rgb(), 95)
    msg = types["sensor_msgs/msg/CompressedImage"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
        ),
        format="bgr8; jpeg compressed bgr8",
        data=np.frombuffer(jpeg, dtype=np.uint8),
    )
    raw = store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage")
    decoded = store.deserialize_cdr(raw, "sensor_msgs/msg/CompressedImage")
    name = canonical_type("sensor_msgs/msg/CompressedImage")
    np.testing.assert_array_equal(decode_image(name, decoded), decode_compressed("", jpeg))
    assert image_size(name, decoded) == (W, H)


@pytest.mark.parametrize("data", [b"", b"not an image at all", b"\xff\xd8\xff\xe0garbage"])
def test_undecodable_compressed_raises(data: bytes) -> None:
    with pytest.raises(ImageDecodeError, match=r"compressed image \(format 'jpeg'"):
        decode_compressed("jpeg", data)


def test_truncated_png_raises() -> None:
    png = encode_png(smooth_rgb())
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        decode_compressed("png", png[:40])


# ---------------------------------------------------------------------------------------
# sizes


@pytest.mark.parametrize("kind", ["jpeg", "jpeg-progressive", "jpeg-gray", "png", "png16"])
@pytest.mark.parametrize("size", [(64, 48), (333, 17)])
def test_image_size_agrees_with_decode(kind: str, size: tuple[int, int]) -> None:
    w, h = size
    rgb = smooth_rgb(h, w)
    if kind == "jpeg":
        data = encode_jpeg(rgb)
    elif kind == "jpeg-progressive":
        _, buf = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
        data = buf.tobytes()
    elif kind == "jpeg-gray":
        data = encode_jpeg(gray_of(rgb))
    elif kind == "png":
        data = encode_png(rgb)
    else:
        data = encode_png(gray_of(rgb).astype(np.uint16) * 257)
    msg = {"format": "", "data": data}
    img = decode_image(COMPRESSED_IMAGE, msg)
    assert image_size(COMPRESSED_IMAGE, msg) == (img.shape[1], img.shape[0]) == (w, h)


def test_image_size_raw_uses_fields_only() -> None:
    # no data at all: the size must come from the fields, not a decode
    assert image_size(IMAGE, {"width": 848, "height": 800, "encoding": "mono8"}) == (848, 800)


def test_image_size_of_garbage_raises() -> None:
    with pytest.raises(ImageDecodeError):
        image_size(COMPRESSED_IMAGE, {"format": "jpeg", "data": b"\x00" * 32})


# ---------------------------------------------------------------------------------------
# labels and depth


def test_labels_from_raw_mono8_padded() -> None:
    labels = (np.arange(H * W) % 19).astype(np.uint8).reshape(H, W)
    data, step = encode_raw(labels, "mono8", pad_to_step=W + 3)
    out = decode_labels(IMAGE, raw_msg("mono8", data, step))
    np.testing.assert_array_equal(out, labels)
    assert out.flags.c_contiguous


def test_labels_from_png_exact() -> None:
    labels = (np.arange(H * W) % 150).astype(np.uint8).reshape(H, W)
    out = decode_labels(COMPRESSED_IMAGE, {"format": "png", "data": encode_png(labels)})
    np.testing.assert_array_equal(out, labels)
    grey_rgb = np.repeat(labels[:, :, None], 3, axis=2)
    out = decode_labels(COMPRESSED_IMAGE, {"format": "png", "data": encode_png(grey_rgb)})
    np.testing.assert_array_equal(out, labels)


def test_labels_refuse_lossy_colour_and_wrong_encodings() -> None:
    labels = (np.arange(H * W) % 7).astype(np.uint8).reshape(H, W)
    with pytest.raises(ImageDecodeError, match="not PNG"):
        decode_labels(COMPRESSED_IMAGE, {"format": "jpeg", "data": encode_jpeg(labels)})
    with pytest.raises(ImageDecodeError, match="8-bit single-channel"):
        decode_labels(COMPRESSED_IMAGE, {"format": "png", "data": encode_png(smooth_rgb())})
    data, step = encode_raw(smooth_rgb(), "rgb8")
    with pytest.raises(ImageDecodeError, match=r"'rgb8'.*mono8"):
        decode_labels(IMAGE, raw_msg("rgb8", data, step))


def test_depth_16uc1_millimetres_to_metres() -> None:
    mm = np.full((H, W), 1500, dtype=np.uint16)
    mm[0, 0] = 0
    mm[1, 1] = 65535
    data, step = encode_raw(mm, "16UC1", pad_to_step=W * 2 + 2)
    depth = decode_depth(IMAGE, ros2_image("16UC1", data, step))
    assert depth.dtype == np.float32
    assert depth.shape == (H, W)
    assert np.isnan(depth[0, 0])
    assert depth[1, 1] == pytest.approx(65.535)
    assert depth[5, 5] == pytest.approx(1.5)


def test_depth_32fc1_metres() -> None:
    metres = np.linspace(0.2, 12.0, H * W, dtype=np.float32).reshape(H, W)
    data, step = encode_raw(metres, "32FC1")
    np.testing.assert_array_equal(decode_depth(IMAGE, raw_msg("32FC1", data, step)), metres)
    rgb_data, rgb_step = encode_raw(smooth_rgb(), "rgb8")
    with pytest.raises(ImageDecodeError, match="depth must be"):
        decode_depth(IMAGE, raw_msg("rgb8", rgb_data, rgb_step))


def compressed_depth_16uc1(mm: NDArray[np.uint16]) -> bytes:
    # compressed_depth_image_transport: int32 format, float32 quant A, float32 quant B, PNG
    return struct.pack("<iff", 0, 0.0, 0.0) + encode_png(mm)


def test_compressed_depth_16uc1() -> None:
    mm = (np.arange(H * W, dtype=np.uint32).reshape(H, W) * 3 % 60000).astype(np.uint16)
    msg = {"format": "16UC1; compressedDepth png", "data": compressed_depth_16uc1(mm)}
    depth = decode_depth(COMPRESSED_IMAGE, msg)
    np.testing.assert_allclose(depth[mm > 0], mm[mm > 0] / 1000.0, rtol=1e-6)
    assert np.isnan(depth[0, 0])
    assert image_size(COMPRESSED_IMAGE, msg) == (W, H)
    assert decode_image(COMPRESSED_IMAGE, msg).shape == (H, W, 3)


def test_compressed_depth_32fc1_inverse_quantisation() -> None:
    quant_a, quant_b = 100.0, 10.0
    metres = np.linspace(0.5, 5.0, H * W, dtype=np.float32).reshape(H, W)
    stored = np.round(quant_a / metres + quant_b).astype(np.uint16)
    stored[0, 0] = 0  # no measurement
    data = struct.pack("<iff", 0, quant_a, quant_b) + encode_png(stored)
    depth = decode_depth(COMPRESSED_IMAGE, {"format": "32FC1; compressedDepth png", "data": data})
    assert np.isnan(depth[0, 0])
    want = quant_a / (stored.astype(np.float64) - quant_b)
    np.testing.assert_allclose(depth.ravel()[1:], want.ravel()[1:], rtol=1e-6)
    np.testing.assert_allclose(depth.ravel()[1:], metres.ravel()[1:], rtol=0.03)


def test_plain_16bit_png_depth() -> None:
    mm = np.full((H, W), 2500, dtype=np.uint16)
    depth = decode_depth(COMPRESSED_IMAGE, {"format": "png", "data": encode_png(mm)})
    np.testing.assert_allclose(depth, 2.5)
    with pytest.raises(ImageDecodeError, match="neither compressedDepth"):
        decode_depth(COMPRESSED_IMAGE, {"format": "jpeg", "data": encode_jpeg(smooth_rgb())})


# ---------------------------------------------------------------------------------------
# to_rgb8


def test_to_rgb8_float_is_stretched_and_nan_safe() -> None:
    arr = np.array([[0.0, 1.0], [np.nan, 2.0]], dtype=np.float32)
    out = to_rgb8(arr)
    assert out.shape == (2, 2, 3)
    np.testing.assert_array_equal(out[:, :, 0], [[0, 128], [0, 255]])


def test_to_rgb8_rejects_odd_shapes() -> None:
    with pytest.raises(ImageDecodeError, match="shape"):
        to_rgb8(np.zeros((4, 4, 2), dtype=np.uint8))


# ---------------------------------------------------------------------------------------
# real data: the T265 bag against kapture's own JPEG export


def kapture_images() -> dict[tuple[int, str], Path]:
    records = T265_KAPTURE / "records_camera.txt"
    out: dict[tuple[int, str], Path] = {}
    for line in records.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        stamp, sensor, path = (p.strip() for p in line.split(","))
        out[(int(stamp), sensor)] = T265_KAPTURE / "records_data" / path
    return out


@pytest.mark.skipif(not T265_BAG.exists(), reason="T265 sample bag not present")
def test_t265_bag_matches_kapture_export() -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from logloc.io._msg import header_stamp_ns

    expected = kapture_images()
    sensor_of_topic = {
        "/camera/fisheye1/image_raw": "cam001",
        "/camera/fisheye2/image_raw": "cam002",
    }
    compared = 0
    with AnyReader([T265_BAG], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as reader:
        connections = [c for c in reader.connections if c.topic in sensor_of_topic]
        for con, _, rawdata in reader.messages(connections=connections):
            msg = reader.deserialize(rawdata, con.msgtype)
            name = canonical_type(con.msgtype)
            assert image_size(name, msg) == (848, 800)
            img = decode_image(name, msg)
            assert img.shape == (800, 848, 3)
            assert img.flags.c_contiguous
            stamp_ns = header_stamp_ns(msg)
            assert stamp_ns is not None
            path = expected[(stamp_ns, sensor_of_topic[con.topic])]
            ref = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            assert ref is not None
            # kapture stored JPEG: about 1 grey level of loss; the other camera is ~16 away
            assert float(np.abs(img[:, :, 0].astype(int) - ref).mean()) < 2.5
            np.testing.assert_array_equal(img[:, :, 0], img[:, :, 2])
            compared += 1
    assert compared == 6
