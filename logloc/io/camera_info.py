"""Camera calibration messages as CameraInfo, and a calibration fitted to the size of the image
actually decoded (a resized stream, a size change mid-log)."""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

from logloc.io import msg as _msg
from logloc.types import CameraInfo

log = logging.getLogger(__name__)

# Largest relative difference between the two axes' scale factors for a calibration to be
# scaled to an image of another size: beyond it the image was cropped or padded, not resized,
# and no scaling of K describes it.
ASPECT_TOLERANCE = 0.02


def camera_info_from_message(type_name: str, msg: Any) -> CameraInfo:
    """CameraInfo from sensor_msgs/CameraInfo (ROS 1 'K' or ROS 2 'k') or foxglove.CameraCalibration."""
    def field(*names: str) -> Any:
        for n in names:
            v = _msg.get(msg, n)
            if v is not None:
                return v
        return None

    k = field("k", "K")
    d = field("d", "D")
    return CameraInfo(
        width=int(field("width") or 0),
        height=int(field("height") or 0),
        k=tuple(float(x) for x in (k if k is not None else [])),
        d=tuple(float(x) for x in (d if d is not None else [])),
        distortion_model=str(field("distortion_model") or ""),
        frame_id=_msg.frame_id(msg),
    )


def fit_to_image(info: CameraInfo | None, width: int, height: int) -> tuple[CameraInfo | None, str]:
    """``info`` for an image of ``width`` x ``height``: itself when the sizes agree (or the
    calibration states no size), K scaled when the image is the calibrated view resized (the
    same aspect ratio), None when it is not (cropped, padded, rotated). The second value says
    what was done ('' when nothing), for one warning per camera."""
    if info is None or not info.width or not info.height or (info.width, info.height) == (width, height):
        return info, ""
    if len(info.k) != 9 or width <= 0 or height <= 0:
        return info, ""
    sx, sy = width / info.width, height / info.height
    if abs(sx - sy) > ASPECT_TOLERANCE * max(sx, sy):
        return None, (f"images are {width}x{height} but the calibration is for {info.width}x{info.height}, "
                      "another aspect ratio (cropped?): the calibration is not used for these images")
    k = list(info.k)
    # pixel centres: x' + 0.5 = (x + 0.5) * s
    k[0], k[2] = k[0] * sx, (k[2] + 0.5) * sx - 0.5
    k[4], k[5] = k[4] * sy, (k[5] + 0.5) * sy - 0.5
    return replace(info, width=width, height=height, k=tuple(k)), (
        f"images are {width}x{height} but the calibration is for {info.width}x{info.height}: its "
        "intrinsics are scaled to the images")
