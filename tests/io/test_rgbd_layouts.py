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


# Every common RGB-D driver layout, written by the real writers (rosbags' CDR serialiser,
# mcap's Writer): colour image topics, CameraInfo beside them, registered and raw depth.
# Each expects {camera namespace: (camera info topic, depth topic)}.
_LAYOUTS = {
    "openni-image-color": (
        ["/camera/rgb/image_color", "/camera/depth_registered/image_raw", "/camera/depth/image_raw"],
        ["/camera/rgb/camera_info", "/camera/depth_registered/camera_info", "/camera/depth/camera_info"],
        {"/camera/rgb": ("/camera/rgb/camera_info", "/camera/depth_registered/image_raw")}),
    "openni-image-raw": (
        ["/camera/rgb/image_raw", "/camera/depth_registered/image_raw"],
        ["/camera/rgb/camera_info", "/camera/depth_registered/camera_info"],
        {"/camera/rgb": ("/camera/rgb/camera_info", "/camera/depth_registered/image_raw")}),
    "openni-hw-registered-rect-color": (
        ["/camera/rgb/image_rect_color", "/camera/depth_registered/hw_registered/image_rect_raw"],
        ["/camera/rgb/camera_info", "/camera/depth_registered/camera_info"],
        {"/camera/rgb": ("/camera/rgb/camera_info", "/camera/depth_registered/hw_registered/image_rect_raw")}),
    "realsense": (
        ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/depth/image_rect_raw"],
        ["/camera/color/camera_info", "/camera/aligned_depth_to_color/camera_info", "/camera/depth/camera_info"],
        {"/camera/color": ("/camera/color/camera_info", "/camera/aligned_depth_to_color/image_raw")}),
    "realsense-ros2": (
        ["/camera/camera/color/image_rect_raw", "/camera/camera/aligned_depth_to_color/image_raw"],
        ["/camera/camera/color/camera_info", "/camera/camera/aligned_depth_to_color/camera_info"],
        {"/camera/camera/color": ("/camera/camera/color/camera_info", "/camera/camera/aligned_depth_to_color/image_raw")}),
    "zed": (
        ["/zed/zed_node/rgb/image_rect_color", "/zed/zed_node/left/image_rect_color",
         "/zed/zed_node/depth/depth_registered", "/zed/zed_node/confidence/confidence_map"],
        ["/zed/zed_node/rgb/camera_info", "/zed/zed_node/left/camera_info", "/zed/zed_node/depth/camera_info"],
        {"/zed/zed_node/rgb": ("/zed/zed_node/rgb/camera_info", "/zed/zed_node/depth/depth_registered"),
         "/zed/zed_node/left": ("/zed/zed_node/left/camera_info", None)}),
    "azure-kinect": (
        ["/rgb/image_raw", "/depth_to_rgb/image_raw", "/depth/image_raw"],
        ["/rgb/camera_info", "/depth_to_rgb/camera_info", "/depth/camera_info"],
        {"/rgb": ("/rgb/camera_info", "/depth_to_rgb/image_raw"), "/depth": ("/depth/camera_info", None)}),
}


def _write_driver_log(path: Path, images: list[str], infos: list[str]) -> None:
    """Two frames per topic, 8x6: colour (rgb8) where the topic is no depth stream, else
    16UC1 millimetres; depth stamped 12 ms after colour, as unsynchronised drivers do."""
    from mcap.writer import Writer as McapWriter
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    with path.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="logloc-tests")
        ch: dict[str, int] = {}
        msgs = []
        for i in range(2):
            for topic in images + infos:
                depthish = any(s in topic for s in ("depth", "confidence"))
                stamp = 1_000_000_000 + i * 33_000_000 + (12_000_000 if depthish else 0)
                hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9,
                                                                                     nanosec=stamp % 10**9),
                                               frame_id="camera_rgb_optical_frame")
                if topic in infos:
                    k = np.array([5.0, 0, 4, 0, 5.0, 3, 0, 0, 1])
                    msg = t["sensor_msgs/msg/CameraInfo"](
                        header=hdr, height=6, width=8, distortion_model="plumb_bob", d=np.zeros(5), k=k,
                        r=np.eye(3).ravel(), p=np.concatenate([k.reshape(3, 3), np.zeros((3, 1))], 1).ravel(),
                        binning_x=0, binning_y=0, roi=t["sensor_msgs/msg/RegionOfInterest"](
                            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
                    typ = "sensor_msgs/msg/CameraInfo"
                else:
                    data = np.full((6, 8), 1000, "<u2") if depthish else np.zeros((6, 8, 3), np.uint8)
                    msg = t["sensor_msgs/msg/Image"](header=hdr, height=6, width=8,
                                                     encoding="16UC1" if depthish else "rgb8", is_bigendian=0,
                                                     step=data.strides[0], data=data.view(np.uint8).reshape(-1))
                    typ = "sensor_msgs/msg/Image"
                msgs.append((stamp, topic, typ, msg))
        for stamp, topic, typ, msg in sorted(msgs, key=lambda m: (m[0], m[1])):
            if topic not in ch:
                sid = w.register_schema(name=typ, encoding="ros2msg",
                                        data=ts.generate_msgdef(typ, ros_version=2)[0].encode())
                ch[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            w.add_message(ch[topic], log_time=stamp, data=bytes(ts.serialize_cdr(msg, typ)), publish_time=stamp)
        w.finish()


@pytest.mark.parametrize("layout", sorted(_LAYOUTS))
def test_driver_layout_finds_camera_info_and_depth(layout: str, tmp_path: Path) -> None:
    images, infos, want = _LAYOUTS[layout]
    p = tmp_path / f"{layout}.mcap"
    _write_driver_log(p, images, infos)
    with open_log([p]) as lg:
        got = {c.namespace: (c.camera_info_topic, c.depth_topic) for c in lg.cameras()}
        assert got == want
        # and the frames carry the calibration
        frames = list(lg.frames(None))
    assert frames and all(f.camera_info is not None and f.camera_info.k[0] == 5.0 for f in frames)


def test_info_json_shows_the_kinect_calibration(tmp_path: Path) -> None:
    from logloc.info import log_info

    images, infos, _ = _LAYOUTS["openni-image-color"]
    p = tmp_path / "kinect.mcap"
    _write_driver_log(p, images, infos)
    cams = log_info([p])["cameras"]
    assert [(c["namespace"], c["camera_info"], c["camera_info_topic"], c["depth_topic"]) for c in cams] == [
        ("/camera/rgb", True, "/camera/rgb/camera_info", "/camera/depth_registered/image_raw")]
