"""Nordland-train helpers for the hybrid scripts: the split and MCAP logs with poses."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nordland-train"
SEASONS = ("summer", "winter")
# The last 20% of the frame indices (images-14310.png .. images-17880.png) are held out
# for evaluation and never trained on.
TRAIN_SHARE = 0.8
# Optical frame looking along world +x: camera x = -y (right), y = -z (down), z = +x.
WORLD_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def names(root: Path = ROOT) -> list[str]:
    """File names present in both seasons, in route order."""
    common = {p.name for p in (root / "summer").glob("images-*.png")}
    common &= {p.name for p in (root / "winter").glob("images-*.png")}
    return sorted(common, key=lambda n: int(n.split("-")[1].split(".")[0]))


def split(root: Path = ROOT) -> tuple[list[str], list[str]]:
    """(train names, held-out names): the first 80% of the route, the last 20%."""
    all_names = names(root)
    cut = int(len(all_names) * TRAIN_SHARE)
    return all_names[:cut], all_names[cut:]


def position_m(name: str) -> float:
    """Along-route position: names step by 10 per frame, frames are ~10 m apart."""
    return float(int(name.split("-")[1].split(".")[0]))


def read_rgb(path: Path) -> NDArray[np.uint8]:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise OSError(f"{path}: cannot read image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def write_log(out: Path, season: str, frame_names: list[str], root: Path = ROOT) -> Path:
    """A ROS 2 MCAP log of one season: PNG CompressedImage + PoseStamped per frame."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    from logloc.geometry import matrix_to_quat

    store = get_typestore(Stores.ROS2_HUMBLE)
    qw, qx, qy, qz = (float(v) for v in matrix_to_quat(WORLD_FROM_OPTICAL))
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("wb") as f:
        w = Writer(f)
        schemas = {n: w.register_msgdef(n, store.generate_msgdef(n, ros_version=2)[0])
                   for n in ("sensor_msgs/msg/CompressedImage", "geometry_msgs/msg/PoseStamped")}
        for i, name in enumerate(frame_names):
            stamp_ns = 1_600_000_000_000_000_000 + i * 100_000_000
            sec, nsec = divmod(stamp_ns, 1_000_000_000)
            data = (root / season / name).read_bytes()
            hdr = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "cam0_optical"}
            w.write_message("/cam0/image_raw/compressed", schemas["sensor_msgs/msg/CompressedImage"],
                            {"header": hdr, "format": "png", "data": data},
                            log_time=stamp_ns, publish_time=stamp_ns)
            w.write_message("/cam0/pose", schemas["geometry_msgs/msg/PoseStamped"], {
                "header": {"stamp": hdr["stamp"], "frame_id": "world"},
                "pose": {"position": {"x": position_m(name), "y": 0.0, "z": 0.0},
                         "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}},
                log_time=stamp_ns, publish_time=stamp_ns)
        w.finish()
    return out
