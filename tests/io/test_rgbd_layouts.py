"""Depth streams of RGB-D drivers' topic layouts are found as their colour camera's depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer

from logloc.io.log import open_log
from logloc.io.topics import aux_role, registered_depth

_IMAGE = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


@pytest.mark.parametrize(("topic", "role"), [
    ("/camera/aligned_depth_to_color/image_raw", ("depth", "/camera/color")),  # RealSense
    ("/depth_to_rgb/image_raw", ("depth", "/rgb")),  # Azure Kinect
    ("/camera/depth_registered/image_raw", ("depth", "/camera")),  # OpenNI
    ("/camera/depth/image_rect_raw", ("depth", "/camera")),
    ("/camera/color/image_raw", None),
    ("/depth/image_raw", None),  # a depth camera of its own
])
def test_aux_role_of_driver_depth_topics(topic: str, role: tuple[str, str] | None) -> None:
    assert aux_role(topic) == role


def test_registered_depth_by_name() -> None:
    assert registered_depth("/camera/aligned_depth_to_color/image_raw")
    assert registered_depth("/camera/depth_registered/image_raw")
    assert not registered_depth("/camera/depth/image_rect_raw")


def _write(path: Path, topics: dict[str, tuple[str, str]]) -> None:
    """One 8x6 image per topic: topic -> (encoding, frame_id)."""
    with path.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Image", _IMAGE)
        for i, (topic, (enc, frame)) in enumerate(sorted(topics.items())):
            data = np.zeros((6, 8, 3), np.uint8) if enc == "rgb8" else np.full((6, 8), 1000, "<u2")
            w.write_message(topic, schema, {
                "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": frame}, "height": 6, "width": 8,
                "encoding": enc, "is_bigendian": 0, "step": data.strides[0], "data": data.tobytes()},
                log_time=1_000_000_000 + i, publish_time=1_000_000_000 + i)
        w.finish()


def test_realsense_layout_uses_the_aligned_depth(tmp_path: Path) -> None:
    p = tmp_path / "rs.mcap"
    _write(p, {"/camera/color/image_raw": ("rgb8", "camera_color_optical_frame"),
               "/camera/depth/image_rect_raw": ("16UC1", "camera_depth_optical_frame"),
               "/camera/aligned_depth_to_color/image_raw": ("16UC1", "camera_color_optical_frame")})
    with open_log([p]) as lg:
        cams = lg.cameras()
    # one camera (the aligned depth is not a camera of its own), with the registered depth
    assert [(c.namespace, c.depth_topic) for c in cams] == [("/camera/color", "/camera/aligned_depth_to_color/image_raw")]


def test_registered_depth_beside_the_only_camera(tmp_path: Path) -> None:
    p = tmp_path / "openni.mcap"
    _write(p, {"/camera/rgb/image_raw": ("rgb8", "camera_rgb_optical_frame"),
               "/camera/depth_registered/image_raw": ("16UC1", "camera_rgb_optical_frame")})
    with open_log([p]) as lg:
        assert [(c.namespace, c.depth_topic) for c in lg.cameras()] == [
            ("/camera/rgb", "/camera/depth_registered/image_raw")]
    # raw depth beside the colour camera is in the depth sensor's frame: not given to it
    q = tmp_path / "raw.mcap"
    _write(q, {"/camera/color/image_raw": ("rgb8", "camera_color_optical_frame"),
               "/camera/depth/image_rect_raw": ("16UC1", "camera_depth_optical_frame")})
    with open_log([q]) as lg:
        assert [(c.namespace, c.depth_topic) for c in lg.cameras()] == [("/camera/color", None)]
