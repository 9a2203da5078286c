"""Pose messages to samples: every pose and TF message type logloc reads, as timed
parent-from-child poses (PoseSample), and the pose sources a log offers."""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import PoseError
from logloc.io import msg as _msg
from logloc.io.msg import POSE_TYPES, TF_TYPES, TRANSFORM_STAMPED, canonical_type, get, has
from logloc.types import Pose

log = logging.getLogger(__name__)



F64 = NDArray[np.float64]


# Stands in for the rotation of a message whose pose field is missing altogether.
_MISSING: Any = object()


# Every message type that pose_samples understands: per-topic poses and transforms.
POSE_TOPIC_TYPES: frozenset[str] = POSE_TYPES | TF_TYPES | frozenset({TRANSFORM_STAMPED})


def normalize_frame(frame: str) -> str:
    """Frame id without ROS 1's leading '/' (so '/world' and 'world' are one frame)."""
    return frame.strip().lstrip("/")


def is_static_tf_topic(topic: str) -> bool:
    """True for '/tf_static' (and namespaced '/robot/tf_static'): transforms that never change."""
    return topic.rstrip("/").rsplit("/", 1)[-1] == "tf_static"


@dataclass(frozen=True)
class PoseSample:
    """One transform at a time: ``parent_from_child`` maps child coordinates into the parent.

    ``child_frame`` is "" for pose messages that do not name the body they describe
    (PoseStamped, PoseInFrame): the body is the topic itself.
    """

    stamp_ns: int
    parent_frame: str
    child_frame: str
    parent_from_child: Pose


@dataclass(frozen=True)
class PoseSource:
    """A topic of a log that carries poses or transforms, as ``logloc info`` lists them."""

    topic: str
    type_name: str
    count: int

    @property
    def kind(self) -> str:
        """'tf' for transform topics (TF tree), 'pose' for per-topic pose streams."""
        name = canonical_type(self.type_name)
        return "tf" if name in TF_TYPES or name == TRANSFORM_STAMPED else "pose"


def _vec3(v: Any) -> tuple[float, float, float]:
    if v is None:
        return (0.0, 0.0, 0.0)
    return (float(get(v, "x", 0.0) or 0.0), float(get(v, "y", 0.0) or 0.0),
            float(get(v, "z", 0.0) or 0.0))


def _quat_wxyz(q: Any) -> tuple[float, float, float, float]:
    # An absent orientation means identity (Foxglove omits default fields); a present one
    # that is all zeros is a broken message and is rejected by the caller.
    if q is None:
        return (1.0, 0.0, 0.0, 0.0)
    return (float(get(q, "w", 0.0) or 0.0), float(get(q, "x", 0.0) or 0.0),
            float(get(q, "y", 0.0) or 0.0), float(get(q, "z", 0.0) or 0.0))


def _field(msg: Any, name: str) -> Any:
    """Sub-message ``name``, or None when it is absent (protobuf unset fields included)."""
    if not has(msg, name):
        return None
    return get(msg, name)


def _make_pose(translation: Any, rotation: Any) -> Pose | str:
    """The Pose, or a short reason why the numbers cannot make one."""
    t = _vec3(translation)
    q = _quat_wxyz(rotation)
    if not all(math.isfinite(v) for v in t):
        return f"non-finite translation {t}"
    if not all(math.isfinite(v) for v in q):
        return f"non-finite quaternion (w, x, y, z) = {q}"
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 1e-12:
        return "zero quaternion"
    if not math.isfinite(norm):  # finite components whose squares overflow
        return f"quaternion too large to normalise (w, x, y, z) = {q}"
    return Pose(np.array(q), np.array(t))


def _stamp(msg: Any) -> int:
    stamp = _msg.header_stamp_ns(msg)
    return 0 if stamp is None else stamp


def _raw_samples(type_name: str, msg: Any) -> list[tuple[int, str, str, Any, Any]]:
    """(stamp_ns, parent, child, translation, rotation) per transform in the message."""
    if type_name in (_msg.POSE_STAMPED, _msg.POSE_COV_STAMPED, _msg.ODOMETRY):
        pose = get(msg, "pose")
        if type_name != _msg.POSE_STAMPED and pose is not None:
            pose = get(pose, "pose")  # the *WithCovariance wrapper
        child = str(get(msg, "child_frame_id", "") or "") if type_name == _msg.ODOMETRY else ""
        if pose is None:
            return [(_stamp(msg), _msg.frame_id(msg), child, None, _MISSING)]
        return [(_stamp(msg), _msg.frame_id(msg), child,
                 _field(pose, "position"), _field(pose, "orientation"))]
    if type_name in (_msg.FOXGLOVE_POSE_IN_FRAME, _msg.FOXGLOVE_POSES_IN_FRAME):
        if type_name == _msg.FOXGLOVE_POSES_IN_FRAME:
            # PosesInFrame is a path (all poses share one stamp); the first pose is the one
            # that describes "now", the rest would collide at the same stamp in a track.
            poses = list(get(msg, "poses", None) or [])
            pose = poses[0] if poses else None
            if pose is None:
                return []
        else:
            pose = _field(msg, "pose")
        stamp = _msg.stamp_to_ns(get(msg, "timestamp"))
        frame = str(get(msg, "frame_id", "") or "")
        if pose is None:  # an unset pose is the identity pose, as Foxglove draws it
            return [(stamp, frame, "", None, None)]
        return [(stamp, frame, "", _field(pose, "position"), _field(pose, "orientation"))]
    if type_name == _msg.TF_MESSAGE:
        out: list[tuple[int, str, str, Any, Any]] = []
        for ts in get(msg, "transforms", None) or []:
            out.extend(_raw_samples(TRANSFORM_STAMPED, ts))
        return out
    if type_name == TRANSFORM_STAMPED:
        tf = get(msg, "transform")
        if tf is None:
            return [(_stamp(msg), _msg.frame_id(msg), str(get(msg, "child_frame_id", "") or ""),
                     None, _MISSING)]
        return [(_stamp(msg), _msg.frame_id(msg), str(get(msg, "child_frame_id", "") or ""),
                 _field(tf, "translation"), _field(tf, "rotation"))]
    if type_name == _msg.FOXGLOVE_FRAME_TRANSFORM:
        return [(_msg.stamp_to_ns(get(msg, "timestamp")),
                 str(get(msg, "parent_frame_id", "") or ""),
                 str(get(msg, "child_frame_id", "") or ""),
                 _field(msg, "translation"), _field(msg, "rotation"))]
    if type_name == _msg.FOXGLOVE_FRAME_TRANSFORMS:
        out = []
        for ft in get(msg, "transforms", None) or []:
            out.extend(_raw_samples(_msg.FOXGLOVE_FRAME_TRANSFORM, ft))
        return out
    raise PoseError(
        f"message type {type_name!r} carries no pose; expected one of "
        f"{', '.join(sorted(POSE_TOPIC_TYPES))}"
    )


def pose_samples(
    type_name: str, msg: Any, skipped: Counter[str] | None = None
) -> list[PoseSample]:
    """The transforms carried by one decoded pose or TF message.

    Works on messages decoded by mcap_ros2, mcap_ros1, rosbags, protobuf or from JSON.
    Frame ids lose ROS 1's leading '/'. ``foxglove.PosesInFrame`` gives only its first
    pose (the message is a path at one stamp). A transform with a zero or non-finite
    quaternion or translation is dropped: it is counted in ``skipped`` (keyed
    "parent->child") when given, else logged as a warning.

    Raises:
        PoseError: ``type_name`` is not a pose or transform type.
    """
    name = canonical_type(type_name)
    out: list[PoseSample] = []
    for stamp_ns, parent, child, translation, rotation in _raw_samples(name, msg):
        parent, child = normalize_frame(parent), normalize_frame(child)
        pose = "missing pose field" if rotation is _MISSING else _make_pose(translation, rotation)
        if isinstance(pose, str):
            key = f"{parent}->{child}"
            if skipped is not None:
                skipped[key] += 1
                log.debug("dropped %s transform %s at %d ns: %s", name, key, stamp_ns, pose)
            else:
                log.warning("dropped %s transform %s at %d ns: %s", name, key, stamp_ns, pose)
            continue
        out.append(PoseSample(stamp_ns, parent, child, pose))
    return out
