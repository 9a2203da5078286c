"""Format-neutral access to decoded messages: canonical type names, fields, stamps.

Decoded messages arrive as mcap_ros2/mcap_ros1 dynamic objects, rosbags dataclasses,
protobuf messages or JSON dicts. Code above this module reads them only through these
helpers, so it never cares which library decoded a message.
"""

from __future__ import annotations

import base64
import numbers
from collections.abc import Mapping
from datetime import datetime
from typing import Any

# Canonical type names (ROS 1 style, or foxglove.X for Foxglove schemas).
IMAGE = "sensor_msgs/Image"
COMPRESSED_IMAGE = "sensor_msgs/CompressedImage"
CAMERA_INFO = "sensor_msgs/CameraInfo"
FOXGLOVE_RAW_IMAGE = "foxglove.RawImage"
FOXGLOVE_COMPRESSED_IMAGE = "foxglove.CompressedImage"
FOXGLOVE_CALIBRATION = "foxglove.CameraCalibration"
POSE_STAMPED = "geometry_msgs/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/Odometry"
TF_MESSAGE = "tf2_msgs/TFMessage"
TRANSFORM_STAMPED = "geometry_msgs/TransformStamped"
FOXGLOVE_POSE_IN_FRAME = "foxglove.PoseInFrame"
FOXGLOVE_POSES_IN_FRAME = "foxglove.PosesInFrame"
FOXGLOVE_FRAME_TRANSFORM = "foxglove.FrameTransform"
FOXGLOVE_FRAME_TRANSFORMS = "foxglove.FrameTransforms"

IMAGE_TYPES = frozenset({IMAGE, COMPRESSED_IMAGE, FOXGLOVE_RAW_IMAGE, FOXGLOVE_COMPRESSED_IMAGE})
CAMERA_INFO_TYPES = frozenset({CAMERA_INFO, FOXGLOVE_CALIBRATION})
POSE_TYPES = frozenset(
    {POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY, FOXGLOVE_POSE_IN_FRAME, FOXGLOVE_POSES_IN_FRAME}
)
TF_TYPES = frozenset({TF_MESSAGE, FOXGLOVE_FRAME_TRANSFORM, FOXGLOVE_FRAME_TRANSFORMS})


def canonical_type(name: str) -> str:
    """'sensor_msgs/msg/Image' -> 'sensor_msgs/Image'; 'foxglove_msgs/msg/X' -> 'foxglove.X'."""
    name = name.strip()
    parts = [p for p in name.split("/") if p]
    if len(parts) == 3 and parts[1] == "msg":
        parts = [parts[0], parts[2]]
    if len(parts) == 2 and parts[0] == "foxglove_msgs":
        return f"foxglove.{parts[1]}"
    if len(parts) == 2:
        return f"{parts[0]}/{parts[1]}"
    return name


def get(msg: Any, name: str, default: Any = None) -> Any:
    """Field ``name`` of a decoded message, whichever library decoded it."""
    if isinstance(msg, Mapping):
        return msg.get(name, default)
    return getattr(msg, name, default)


def has(msg: Any, name: str) -> bool:
    """Whether field ``name`` is set (protobuf sub-messages that were never set read as absent)."""
    if isinstance(msg, Mapping):
        return name in msg
    if hasattr(msg, "HasField"):
        try:
            return bool(msg.HasField(name))
        except ValueError:
            return hasattr(msg, name)
    return hasattr(msg, name)


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds from any time representation.

    Handles ROS 2 (sec, nanosec), ROS 1 genpy (secs, nsecs), protobuf Timestamp
    (seconds, nanos), JSON dicts of any of those, and plain integers (already ns).
    """
    if stamp is None:
        return 0
    if isinstance(stamp, numbers.Integral):
        return int(stamp)
    for s_name, n_name in (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos"), ("sec", "nsec")):
        s = get(stamp, s_name)
        n = get(stamp, n_name)
        if s is not None and n is not None:
            return int(s) * 1_000_000_000 + int(n)
    if isinstance(stamp, Mapping) and "sec" in stamp:
        return int(stamp["sec"]) * 1_000_000_000
    if isinstance(stamp, str):  # protobuf JSON: RFC 3339

        dt = datetime.fromisoformat(stamp.replace("Z", "+00:00"))
        return int(round(dt.timestamp() * 1e9))
    if hasattr(stamp, "to_nsec"):
        return int(stamp.to_nsec())
    raise ValueError(f"unrecognised time value: {stamp!r}")


def header_stamp_ns(msg: Any) -> int | None:
    """The message's own stamp: header.stamp (ROS) or timestamp (Foxglove); None if absent."""
    header = get(msg, "header")
    if header is not None:
        return stamp_to_ns(get(header, "stamp"))
    ts = get(msg, "timestamp")
    if ts is not None:
        return stamp_to_ns(ts)
    return None


def frame_id(msg: Any) -> str:
    header = get(msg, "header")
    if header is not None:
        return str(get(header, "frame_id", "") or "")
    return str(get(msg, "frame_id", "") or "")


def as_bytes(data: Any) -> bytes | memoryview:
    """The bytes of a uint8[] field (bytes, bytearray, numpy array, list, or base64 JSON)."""
    if isinstance(data, (bytes, memoryview)):
        return data
    if isinstance(data, bytearray):
        return memoryview(data)
    if isinstance(data, str):  # JSON encodes bytes as base64

        return base64.b64decode(data)
    if hasattr(data, "tobytes"):
        return memoryview(data).cast("B") if getattr(data, "dtype", None) is not None and data.dtype.itemsize == 1 and data.flags["C_CONTIGUOUS"] else data.tobytes()
    return bytes(data)
