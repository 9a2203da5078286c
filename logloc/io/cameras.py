"""Cameras of a log, found by message type: one per image namespace (raw or compressed
transport, whichever holds more), with its CameraInfo, label and registered depth streams."""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence

from logloc.io import msg as _msg
from logloc.io.base import TopicInfo
from logloc.io.frames import CameraStream
from logloc.io.topics import (
    aux_role,
    camera_name,
    camera_namespace,
    depth_owner,
    info_namespace,
    registered_depth,
)

log = logging.getLogger(__name__)


def find_cameras(topics: Sequence[TopicInfo], log_name: str) -> list[CameraStream]:
    """The cameras of a log's topics (sizes not yet probed); ``log_name`` names the log in what
    is said about transports left unused."""
    image_topics = [t for t in topics if t.canonical_type in _msg.IMAGE_TYPES and t.count]
    aux: dict[tuple[str, str], str] = {}
    primary: dict[str, list[TopicInfo]] = defaultdict(list)
    for t in image_topics:
        role = aux_role(t.topic)
        if role is None:
            primary[camera_namespace(t.topic)].append(t)
        elif role[0] != "logloc":
            key = (role[1], role[0])
            # depth registered to the colour camera wins over raw depth beside it
            if key not in aux or (role[0] == "depth" and registered_depth(t.topic)
                                  and not registered_depth(aux[key])):
                aux[key] = t.topic
    for (parent, role_name), topic in sorted(aux.items()):
        # '/camera/depth_registered/...' beside the only camera '/camera/rgb' is that
        # camera's registered depth (an RGB-D driver's layout); raw depth there is in
        # the depth sensor's own frame, and with several cameras it is no one's
        if parent in primary or not registered_depth(topic):
            continue
        owner = depth_owner(parent, list(primary))
        if owner is not None:
            aux.setdefault((owner, role_name), topic)
    info_by_ns: dict[str, str] = {}
    for t in topics:
        if t.canonical_type in _msg.CAMERA_INFO_TYPES and t.count:
            info_by_ns.setdefault(info_namespace(t.topic, list(primary)), t.topic)
    cams: list[CameraStream] = []
    names: dict[str, int] = defaultdict(int)
    for ns in primary:
        names[camera_name(ns)] += 1
    for ns, cands in sorted(primary.items()):
        # One camera per namespace; with raw and compressed transports of the same
        # stream, take the one with more messages, raw (lossless) on a tie.
        cands.sort(key=lambda t: (-t.count, t.canonical_type != _msg.IMAGE, t.topic))
        chosen = cands[0]
        for other in cands[1:]:
            log.info("%s: camera %s: using %s, ignoring %s", log_name, ns, chosen.topic, other.topic)
        name = camera_name(ns)
        if names[name] > 1:
            name = ns.strip("/").replace("/", "_") or name
        cams.append(
            CameraStream(
                name=name,
                namespace=ns,
                topic=chosen.topic,
                type=chosen.canonical_type,
                count=chosen.count,
                camera_info_topic=info_by_ns.get(ns),
                labels_topic=aux.get((ns, "labels")),
                depth_topic=aux.get((ns, "depth")),
            )
        )
    return cams
