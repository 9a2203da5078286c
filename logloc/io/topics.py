"""Topic naming rules: camera namespaces, camera names, auxiliary image streams."""

from __future__ import annotations

# Transport and image suffixes stripped from an image topic to get the camera namespace.
_TRANSPORTS = ("compressed", "compressedDepth", "theora", "ffmpeg", "zstd")
_IMAGE_SUFFIXES = (
    "image_raw", "image_rect", "image_rect_color", "image_color", "image_mono",
    "image_rect_raw", "image", "raw", "rgb",
)

# An image topic whose namespace ends in one of these is not a camera of its own but an
# auxiliary stream of the camera above it (labels, depth), or logloc's own output.
AUX_ROLES: dict[str, str] = {
    "semantic": "labels",
    "labels": "labels",
    "label": "labels",
    "segmentation": "labels",
    "depth": "depth",
    "depth_registered": "depth",
}
LOGLOC_SEGMENT = "logloc"


def camera_namespace(topic: str) -> str:
    """'/cam0/image_raw/compressed' -> '/cam0'; '/front/image' -> '/front'; '/img' -> '/img'."""
    parts = [p for p in topic.split("/") if p]
    if len(parts) > 1 and parts[-1] in _TRANSPORTS:
        parts = parts[:-1]
    if len(parts) > 1 and parts[-1] in _IMAGE_SUFFIXES:
        parts = parts[:-1]
    return "/" + "/".join(parts)


def camera_name(namespace: str) -> str:
    """Last segment of the namespace ('/robot/cam0' -> 'cam0'); 'camera' for '/'."""
    parts = [p for p in namespace.split("/") if p]
    return parts[-1] if parts else "camera"


def aux_role(topic: str) -> tuple[str, str] | None:
    """(role, parent namespace) when an image topic is an auxiliary stream, else None.

    '/cam0/semantic/image_raw' -> ('labels', '/cam0'); '/cam0/logloc/semantic' ->
    ('logloc', '/cam0'). A top-level '/depth/image_raw' has no parent and stays a camera.
    """
    parts = [p for p in topic.split("/") if p]
    if LOGLOC_SEGMENT in parts[:-1] or (parts and parts[-1] == LOGLOC_SEGMENT):
        idx = parts.index(LOGLOC_SEGMENT)
        return "logloc", "/" + "/".join(parts[:idx])
    ns_parts = [p for p in camera_namespace(topic).split("/") if p]
    if len(ns_parts) >= 2 and ns_parts[-1] in AUX_ROLES:
        return AUX_ROLES[ns_parts[-1]], "/" + "/".join(ns_parts[:-1])
    return None


def logloc_topic(namespace: str, leaf: str) -> str:
    """'/cam0', 'descriptor' -> '/cam0/logloc/descriptor'."""
    ns = namespace.rstrip("/")
    return f"{ns}/{LOGLOC_SEGMENT}/{leaf}"
