"""Pose sources in one place: pose/TF messages to samples (``pose_samples.py``), pose tracks
with interpolation (``pose_track.py``) and the TF tree (``tf.py``)."""

from __future__ import annotations

from logloc.io.msg import POSE_TYPES, TF_TYPES
from logloc.io.pose_samples import (
    POSE_TOPIC_TYPES,
    PoseSample,
    PoseSource,
    is_static_tf_topic,
    normalize_frame,
    pose_samples,
)
from logloc.io.pose_track import PoseTrack
from logloc.io.tf import TfBuffer

__all__ = [
    "POSE_TOPIC_TYPES",
    "POSE_TYPES",
    "TF_TYPES",
    "PoseSample",
    "PoseSource",
    "PoseTrack",
    "TfBuffer",
    "is_static_tf_topic",
    "normalize_frame",
    "pose_samples",
]
