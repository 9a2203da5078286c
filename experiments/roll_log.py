"""Turn a posed log's images in-plane (a rolled camera) into a new ROS 2 MCAP, with the real
writers: each image rotated about its principal point (a canvas of swapped size for +-90
degrees), its CameraInfo and ground-truth pose rotated with it (logloc's readers in,
experiments/eval_kitti.py's writer out). The log's metadata is kept (a synthetic log's condition).

    python experiments/roll_log.py QUERY.mcap OUT.mcap --deg 90 [--every-n 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_kitti import rotate, write_log

from logloc.io.log import AUTO_POSES, FrameFilter, open_log


def roll_log(src: Path, dst: Path, deg: float, every_n: int = 1) -> int:
    """Write ``dst``; returns the frames written (those with a pose and camera info)."""
    frames = []
    with open_log([src]) as lg:
        meta = lg.metadata()
        cam = lg.cameras()[0]
        ns, frame_id = cam.namespace, ""
        for f in lg.frames([cam.name], FrameFilter(every_n=every_n), poses=AUTO_POSES):
            if f.world_from_camera is None or f.camera_info is None:
                continue
            k = f.camera_info.k
            img, k2, rot_from_cam = rotate(f.image, (k[0], k[4], k[2], k[5]), deg)
            frames.append((f.stamp_ns, img, k2, f.world_from_camera @ rot_from_cam.inverse()))
            frame_id = f.frame_id
    write_log(dst, frames, ns=ns, frame_id=frame_id or "camera", metadata=meta)
    return len(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--deg", type=float, required=True)
    ap.add_argument("--every-n", type=int, default=1)
    a = ap.parse_args()
    print(roll_log(Path(a.src), Path(a.dst), a.deg, a.every_n))


if __name__ == "__main__":
    main()
