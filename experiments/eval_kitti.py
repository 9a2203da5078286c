"""6-DoF refinement on a real camera: KITTI odometry 07 (../shared/data/kitti07) packed into
ROS 2 MCAP logs with the real writers (rosbags' CDR serialiser, mcap's Writer): even frames
make the map log, odd frames the query logs, each also rotated in-plane about the principal
point (0, +-30, +-90 degrees; the ground truth and the camera info rotated with it). A mono
map (triangulated from the map's poses), then localize (default settings, --retrieval-poses)
and evaluate per rotation. Prints one table.

    python experiments/eval_kitti.py [--data ../shared/data/kitti07] [--work DIR] [--angles 0,30,-30,90,-90]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

from logloc.io.images import encode_jpeg
from logloc.types import Pose

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
NS = "/kitti/camera_gray_left"
FRAME = "camera_gray_left"


def read_kitti(data: Path) -> tuple[list[Path], NDArrayF, list[Pose], tuple[float, float, float, float]]:
    images = sorted((data / "image_0").glob("*.png"))
    times = np.loadtxt(data / "times.txt").reshape(-1)
    poses = []
    for row in np.loadtxt(data / "poses.txt").reshape(-1, 12):
        m = np.eye(4)
        m[:3] = row.reshape(3, 4)
        poses.append(Pose.from_matrix(m))
    p0 = next(line for line in (data / "calib.txt").read_text().splitlines() if line.startswith("P0:"))
    p = np.array([float(v) for v in p0.split()[1:]]).reshape(3, 4)
    n = min(len(images), len(times), len(poses))
    return images[:n], times[:n], poses[:n], (p[0, 0], p[1, 1], p[0, 2], p[1, 2])


NDArrayF = np.ndarray


def rotate(grey: np.ndarray, k: tuple[float, float, float, float], deg: float) -> tuple[np.ndarray, tuple[float, float, float, float], Pose]:
    """The image turned by ``deg`` about the principal point (a canvas of swapped size for
    +-90), its intrinsics, and rotated_camera_from_camera (a turn about the optical axis)."""
    fx, fy, cx, cy = k
    h, w = grey.shape[:2]
    if deg == 0:
        return grey, k, Pose.identity()
    w2, h2 = (h, w) if abs(abs(deg) - 90) < 1e-9 else (w, h)
    c2 = (cx + (w2 - w) / 2.0, cy + (h2 - h) / 2.0)
    th = np.radians(deg)
    r2 = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    a = np.concatenate([r2, (np.array(c2) - r2 @ np.array([cx, cy]))[:, None]], axis=1)
    out = cv2.warpAffine(grey, a, (w2, h2), flags=cv2.INTER_LINEAR, borderValue=0)
    r3 = np.eye(3)
    r3[:2, :2] = r2  # normalised coordinates turn with the pixels (fx = fy)
    return out, (fx, fy, c2[0], c2[1]), Pose.from_rt(r3, np.zeros(3))


def _header(stamp_ns: int, frame: str) -> object:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                    frame_id=frame)


def write_log(path: Path, frames: list[tuple[int, np.ndarray, tuple[float, float, float, float], Pose]],
              ns: str = NS, frame_id: str = FRAME, metadata: dict[str, dict[str, str]] | None = None) -> None:
    """A ROS 2 MCAP: CompressedImage (JPEG; grey or RGB images), CameraInfo and a PoseStamped
    ground truth under the camera namespace ``ns``."""
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="logloc experiments/eval_kitti.py")
        ch: dict[str, int] = {}

        def put(topic: str, typ: str, stamp: int, msg: object) -> None:
            if topic not in ch:
                sid = w.register_schema(name=typ, encoding="ros2msg", data=TS.generate_msgdef(typ, ros_version=2)[0].encode())
                ch[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            w.add_message(ch[topic], log_time=stamp, data=bytes(TS.serialize_cdr(msg, typ)), publish_time=stamp)

        for stamp, img, (fx, fy, cx, cy), world_from_camera in frames:
            h, wd = img.shape[:2]
            kk = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0])
            put(f"{ns}/camera_info", "sensor_msgs/msg/CameraInfo", stamp, T["sensor_msgs/msg/CameraInfo"](
                header=_header(stamp, frame_id), height=h, width=wd, distortion_model="plumb_bob", d=np.zeros(5), k=kk,
                r=np.eye(3).ravel(), p=np.concatenate([kk.reshape(3, 3), np.zeros((3, 1))], 1).ravel(),
                binning_x=0, binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))
            data = encode_jpeg(img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2), quality=95)
            put(f"{ns}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", stamp, T["sensor_msgs/msg/CompressedImage"](
                header=_header(stamp, frame_id), format="rgb8; jpeg compressed bgr8", data=np.frombuffer(data, np.uint8)))
            q, t = world_from_camera.q_wxyz, world_from_camera.t_xyz
            put(f"{ns}/pose", "geometry_msgs/msg/PoseStamped", stamp, T["geometry_msgs/msg/PoseStamped"](
                header=_header(stamp, "world"), pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))))
        for name, rec in (metadata or {}).items():
            w.add_metadata(name, rec)
        w.finish()


def pack(data: Path, logs: Path, angles: list[float]) -> dict[str, Path]:
    images, times, poses, k = read_kitti(data)
    logs.mkdir(parents=True, exist_ok=True)
    stamps = [1_700_000_000_000_000_000 + int(round(t * 1e9)) for t in times]
    out = {"map": logs / "map.mcap"}
    if not out["map"].exists():
        write_log(out["map"], [(stamps[i], cv2.imread(str(images[i]), cv2.IMREAD_GRAYSCALE), k, poses[i])
                               for i in range(0, len(images), 2)])
    for deg in angles:
        p = logs / f"query_rot{deg:+g}.mcap"
        out[f"{deg:+g}"] = p
        if p.exists():
            continue
        frames = []
        for i in range(1, len(images), 2):
            img, k2, rot_from_cam = rotate(cv2.imread(str(images[i]), cv2.IMREAD_GRAYSCALE), k, deg)
            frames.append((stamps[i], img, k2, poses[i] @ rot_from_cam.inverse()))
        write_log(p, frames)
    return out


def run(*args: str) -> str:
    res = subprocess.run([sys.executable, "-m", "logloc", "-q", *args], check=True, capture_output=True, text=True)
    return res.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti07"))
    ap.add_argument("--work", default=None)
    ap.add_argument("--angles", default="0,30,-30,90,-90")
    ap.add_argument("--method", default=None, help="descriptor method (default: the CLI's)")
    a = ap.parse_args()
    work = Path(a.work or tempfile.mkdtemp(prefix="eval_kitti_"))
    angles = [float(x) for x in a.angles.split(",")]
    logs = pack(Path(a.data), work / "logs", angles)
    mp = work / "map.map.mcap"
    if not mp.exists():
        run("build-map", str(logs["map"]), "-o", str(mp), *(["--method", a.method] if a.method else []))
    print(f"KITTI 07, 80 map / 80 query frames at 1226x370 (odd frames, turned in-plane), mono map; work {work}")
    print(f"{'rotation':>8} {'poses':10} {'0.25m,2°':>9} {'0.5m,5°':>8} {'5m,10°':>7} {'refined':>8} {'flagged':>8}")
    for deg in angles:
        stem = work / f"rot{deg:+g}"
        run("localize", str(logs[f"{deg:+g}"]), "--map", str(mp), "-o", f"{stem}.mcap", "--poses", f"{stem}.txt",
            "--retrieval-poses", f"{stem}.retrieval.txt")
        from logloc.io.mcap_logloc import read_localizations
        from logloc.io.refinement import read_refinements

        loc = read_localizations([f"{stem}.mcap"])
        ref = read_refinements([f"{stem}.mcap"])
        n_ref = sum(1 for v in loc.values() if v.refined)
        n_flag = sum(1 for v in ref.values() if not v.refined)
        for mode, poses in (("refined", f"{stem}.txt"), ("retrieval", f"{stem}.retrieval.txt")):
            g = json.loads(run("evaluate", poses, "--gt", str(logs[f"{deg:+g}"]), "--json"))["groups"][-1]
            cells = " ".join(f"{100 * g[key]:>{wd}.1f}" for key, wd in (("0.25m_2deg", 9), ("0.5m_5deg", 8), ("5m_10deg", 7)))
            extra = f" {n_ref:>8} {n_flag:>8}" if mode == "refined" else ""
            print(f"{deg:>+8g} {mode:10} {cells}{extra}")


if __name__ == "__main__":
    main()
