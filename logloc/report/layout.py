"""The Foxglove layout shipped with logloc (logloc/layouts/localized.json), adapted and written."""

from __future__ import annotations

import importlib.resources
import json
import logging
import re
from pathlib import Path
from typing import Any

from logloc.errors import UsageError
from logloc.io.atomic import atomic_path

log = logging.getLogger(__name__)

LAYOUT_RESOURCE = "layouts/localized.json"
DEFAULT_NAMESPACE = "/cam0"
DEFAULT_WORLD_FRAME = "world"
_NAMESPACE_RE = re.compile(r"^(/[A-Za-z0-9_.~-]+)+$")
GT_LEAF = "pose"  # the shipped layout's ground truth: <namespace>/pose
# The 3D panel's arrows (Okabe-Ito colours, told apart also with red-green colour blindness);
# the shipped layout's own values, which tests/report/test_layout.py checks against these.
POSE_COLOURS = {"estimate": "#d55e00ff", "ground truth": "#009e73ff", "map": "#0072b2ff"}


def read_layout() -> dict[str, Any]:
    """The shipped layout as a dict (camera namespace /cam0, world frame 'world')."""
    text = importlib.resources.files("logloc").joinpath(LAYOUT_RESOURCE).read_text(encoding="utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


def _retopic(value: Any, namespace: str) -> Any:
    """Rename every /cam0/... topic (in keys and strings) to the given namespace."""
    prefix = DEFAULT_NAMESPACE + "/"
    if isinstance(value, dict):
        return {_retopic(k, namespace): _retopic(v, namespace) for k, v in value.items()}
    if isinstance(value, list):
        return [_retopic(v, namespace) for v in value]
    if isinstance(value, str) and value.startswith(prefix):
        return namespace + "/" + value[len(prefix):]
    return value


def layout_for(
    namespace: str = DEFAULT_NAMESPACE,
    *,
    image_topic: str | None = None,
    world_frame: str = DEFAULT_WORLD_FRAME,
    gt_topic: str | None = None,
) -> dict[str, Any]:
    """The layout for one camera: its image, logloc's pose and localization channels.

    ``namespace`` is the camera namespace (``/cam0`` for ``/cam0/image_raw/compressed``);
    the image panel shows ``<namespace>/image_raw/compressed`` unless ``image_topic`` is
    given. The 3D panel is drawn in ``world_frame``, the frame of the map's poses; it shows
    the estimate, the ground truth (``gt_topic``, default ``<namespace>/pose``: any pose
    topic, e.g. ``/odom``) and the map pose as arrows of three colours (``POSE_COLOURS``).

    Raises:
        UsageError: a namespace or topic that is not a ROS topic name.
    """
    if not _NAMESPACE_RE.match(namespace):
        raise UsageError(f"camera namespace {namespace!r} is not a topic name like /cam0 (no trailing '/')")
    if image_topic is not None and not _NAMESPACE_RE.match(image_topic):
        raise UsageError(f"image topic {image_topic!r} is not a topic name like /cam0/image_raw")
    if gt_topic is not None and not _NAMESPACE_RE.match(gt_topic):
        raise UsageError(f"ground-truth topic {gt_topic!r} is not a topic name like /odom")
    if gt_topic in (f"{namespace}/logloc/pose", f"{namespace}/logloc/map_pose"):
        raise UsageError(f"ground-truth topic {gt_topic!r} is one of logloc's own pose channels")
    if not world_frame or any(c.isspace() for c in world_frame):
        raise UsageError(f"world frame {world_frame!r} is not a frame id")
    data = _retopic(read_layout(), namespace)
    configs = data["configById"]
    for key, config in configs.items():
        if key.startswith("Image!") and image_topic is not None:
            config["imageMode"]["imageTopic"] = image_topic
        if key.startswith("3D!"):
            config["followTf"] = world_frame
            if gt_topic is not None:
                topics = config["topics"]
                topics[gt_topic] = topics.pop(f"{namespace}/{GT_LEAF}")
    return data


def write_layout(
    path: str | Path,
    namespace: str = DEFAULT_NAMESPACE,
    *,
    image_topic: str | None = None,
    world_frame: str = DEFAULT_WORLD_FRAME,
    gt_topic: str | None = None,
) -> Path:
    """Write the layout as JSON (atomically) to ``path``; Foxglove imports it from there."""
    data = layout_for(namespace, image_topic=image_topic, world_frame=world_frame, gt_topic=gt_topic)
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{path}: is a folder; give a file name for the layout (e.g. logloc.json)")
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    log.info("layout %s for %s", path, namespace)
    return path
