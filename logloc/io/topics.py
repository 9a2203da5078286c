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
    "confidence": "confidence",  # ZED's confidence map beside its depth
    "confidence_map": "confidence",
    "disparity": "disparity",
}
# Driver segments below a depth stream's own (OpenNI's hw/sw registration, ZED's
# 'depth/depth_registered'): the stream is the depth of the camera above them.
_DEPTH_SUBSTREAMS = ("hw_registered", "sw_registered", "depth_registered")
# With several colour cameras under an RGB-D device, its registered depth belongs to the one
# the driver registers it to, named so (ZED: rgb = the left camera).
_REGISTERED_TO = ("rgb", "color", "colour", "left")
LOGLOC_SEGMENT = "logloc"
_REGISTERED_DEPTH_PREFIXES = ("aligned_depth_to_", "depth_to_")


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
    # '/camera/depth_registered/hw_registered/image_rect_raw', '/zed/zed_node/depth/depth_registered'
    while len(ns_parts) >= 3 and ns_parts[-1] in _DEPTH_SUBSTREAMS and ns_parts[-2] in ("depth", "depth_registered"):
        ns_parts = ns_parts[:-1]
    if len(ns_parts) >= 2 and ns_parts[-1] in AUX_ROLES:
        return AUX_ROLES[ns_parts[-1]], "/" + "/".join(ns_parts[:-1])
    # Depth registered to a sibling colour camera, as RGB-D drivers name it:
    # '/camera/aligned_depth_to_color/image_raw' (RealSense) -> ('depth', '/camera/color'),
    # '/depth_to_rgb/image_raw' (Azure Kinect) -> ('depth', '/rgb').
    if ns_parts:
        last = ns_parts[-1]
        for prefix in _REGISTERED_DEPTH_PREFIXES:
            if last.startswith(prefix) and len(last) > len(prefix):
                return "depth", "/" + "/".join([*ns_parts[:-1], last[len(prefix):]])
    return None


def registered_depth(topic: str) -> bool:
    """Whether a depth topic says by its name that it is registered to a colour camera."""
    ns_parts = [p for p in camera_namespace(topic).split("/") if p]
    return bool(ns_parts) and (ns_parts[-1] in _DEPTH_SUBSTREAMS
                               or any(ns_parts[-1].startswith(p) for p in _REGISTERED_DEPTH_PREFIXES))


def depth_owner(parent: str, cameras: list[str]) -> str | None:
    """The camera namespace (of ``cameras``) that a registered depth stream of an RGB-D
    device ``parent`` belongs to: the only camera under it, else the one the drivers register
    depth to ('rgb', 'color', 'left'); None when that is not clear."""
    under = [ns for ns in cameras if ns.startswith(parent.rstrip("/") + "/")]
    if len(under) == 1:
        return under[0]
    for name in _REGISTERED_TO:
        named = [ns for ns in under if ns.rstrip("/").rsplit("/", 1)[-1] == name]
        if len(named) == 1:
            return named[0]
    return None


def info_namespace(info_topic: str, cameras: list[str]) -> str:
    """The camera namespace a CameraInfo topic belongs to: the folder it sits in when that is
    a camera's ('/camera/rgb/camera_info' -> '/camera/rgb', as OpenNI and ZED publish it
    beside '/camera/rgb/image_color'), else that folder read as an image topic's namespace."""
    folder = info_topic.rsplit("/", 1)[0] or "/"
    return folder if folder in cameras else camera_namespace(folder)


def logloc_topic(namespace: str, leaf: str) -> str:
    """'/cam0', 'descriptor' -> '/cam0/logloc/descriptor'."""
    ns = namespace.rstrip("/")
    return f"{ns}/{LOGLOC_SEGMENT}/{leaf}"
