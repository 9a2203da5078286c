"""Small test logs written by the real writers (mcap, rosbags, foxglove-sdk) in every format.

A log is described once, format-neutrally (cameras, frames with images and poses, TF), and
written as: ROS 2 MCAP, ROS 1 MCAP, Foxglove protobuf MCAP, Foxglove JSON MCAP, ROS 1 bag,
rosbag2 sqlite3 folder, rosbag2 MCAP folder. Messages are built with rosbags' typestores
and serialised with their CDR / ROS 1 serialisers; MCAP files are written by mcap's Writer.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from logloc.io.images import encode_jpeg, encode_png, encode_raw
from logloc.types import Pose

TS1 = get_typestore(Stores.ROS1_NOETIC)
# ROS 1's tf2_msgs is not in rosbags' noetic store; its definition is one line.
TS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
TS2 = get_typestore(Stores.ROS2_HUMBLE)

FORMATS = ("ros2-mcap", "ros1-mcap", "foxglove-mcap", "json-mcap", "ros1-bag", "rosbag2-db3", "rosbag2-mcap")


@dataclass
class FrameSpec:
    stamp_ns: int
    image: np.ndarray  # RGB (H, W, 3) uint8
    world_from_camera: Pose | None = None
    labels: np.ndarray | None = None
    # Hostile frames: the image message's bytes as written instead of the encoded image
    # (a garbage or cut JPEG), and a raw image's step instead of the true one.
    payload: bytes | None = None
    raw_step: int | None = None


@dataclass
class LogSpec:
    """One camera, its frames, and how they are stored."""

    frames: list[FrameSpec]
    namespace: str = "/cam0"
    compressed: bool = True  # CompressedImage JPEG, else raw Image
    raw_encoding: str = "rgb8"
    compressed_format: str = "jpeg"  # "jpeg" or "png"
    camera_info: bool = True
    pose_topic: bool = True  # /<ns>/pose PoseStamped in frame world_frame
    world_frame: str = "world"  # the pose topic's and /tf's parent frame (ROS writers)
    tf: bool = False  # /tf world->base_link per frame, /tf_static base_link->cam0_optical
    base_from_camera: Pose = field(default_factory=Pose.identity)
    frame_id: str = "cam0_optical"
    extra_pose_stamps_ns: list[int] = field(default_factory=list)
    # nav_msgs/Odometry samples (stamp, odom_from_camera) on ``odometry_topic``, frame "odom"
    # (ROS formats): wheel or visual odometry, which drifts from the ground-truth pose topic
    odometry: list[tuple[int, Pose]] = field(default_factory=list)
    odometry_topic: str = "/odom"

    @property
    def image_topic(self) -> str:
        return f"{self.namespace}/image_raw" + ("/compressed" if self.compressed else "")


def _time(ts: Any, ns: int) -> Any:
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ts: Any, ros1: bool, ns: int, frame_id: str) -> Any:
    h = ts.types["std_msgs/msg/Header"]
    if ros1:
        return h(seq=0, stamp=_time(ts, ns), frame_id=frame_id)
    return h(stamp=_time(ts, ns), frame_id=frame_id)


def _pose_msg(ts: Any, pose: Pose) -> Any:
    t = ts.types
    w, x, y, z = pose.q_wxyz
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(pose.t_xyz[0]), y=float(pose.t_xyz[1]), z=float(pose.t_xyz[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
    )


def _transform(ts: Any, ros1: bool, ns: int, parent: str, child: str, pose: Pose) -> Any:
    t = ts.types
    w, x, y, z = pose.q_wxyz
    return t["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, ros1, ns, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(pose.t_xyz[0]), y=float(pose.t_xyz[1]), z=float(pose.t_xyz[2])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
        ),
    )


def _compressed(spec: LogSpec, fr: FrameSpec) -> bytes:
    if fr.payload is not None:
        return fr.payload
    return encode_jpeg(fr.image) if spec.compressed_format == "jpeg" else encode_png(fr.image)


def _raw(spec: LogSpec, fr: FrameSpec) -> tuple[bytes, int]:
    data, step = encode_raw(fr.image, spec.raw_encoding)
    return (fr.payload if fr.payload is not None else data), (fr.raw_step if fr.raw_step is not None else step)


def ros_messages(spec: LogSpec, ros1: bool) -> list[tuple[str, str, int, Any]]:
    """(topic, ROS 2 type name, log_time_ns, rosbags message) in log-time order."""
    ts = TS1 if ros1 else TS2
    t = ts.types
    out: list[tuple[str, str, int, Any]] = []
    ns = spec.namespace
    if spec.tf:
        out.append(("/tf_static", "tf2_msgs/msg/TFMessage", spec.frames[0].stamp_ns - 1,
                    t["tf2_msgs/msg/TFMessage"](transforms=[_transform(ts, ros1, 0, "base_link", spec.frame_id, spec.base_from_camera)])))
    for fr in spec.frames:
        h, w = fr.image.shape[:2]
        hdr = _header(ts, ros1, fr.stamp_ns, spec.frame_id)
        if spec.camera_info:
            k = np.array([w * 0.8, 0, w / 2, 0, w * 0.8, h / 2, 0, 0, 1], dtype=np.float64)
            fields = {"header": hdr, "height": h, "width": w, "distortion_model": "plumb_bob",
                      "binning_x": 0, "binning_y": 0,
                      "roi": t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)}
            names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
            fields.update({names[0]: np.zeros(5), names[1]: k, names[2]: np.eye(3).ravel(),
                           names[3]: np.concatenate([k.reshape(3, 3), np.zeros((3, 1))], 1).ravel()})
            out.append((f"{ns}/camera_info", "sensor_msgs/msg/CameraInfo", fr.stamp_ns, t["sensor_msgs/msg/CameraInfo"](**fields)))
        if spec.compressed:
            data = _compressed(spec, fr)
            fmt = "rgb8; jpeg compressed bgr8" if spec.compressed_format == "jpeg" else "rgb8; png compressed bgr8"
            msg = t["sensor_msgs/msg/CompressedImage"](header=hdr, format=fmt, data=np.frombuffer(data, np.uint8))
            out.append((spec.image_topic, "sensor_msgs/msg/CompressedImage", fr.stamp_ns, msg))
        else:
            data, step = _raw(spec, fr)
            msg = t["sensor_msgs/msg/Image"](header=hdr, height=h, width=w, encoding=spec.raw_encoding,
                                             is_bigendian=0, step=step, data=np.frombuffer(data, np.uint8))
            out.append((spec.image_topic, "sensor_msgs/msg/Image", fr.stamp_ns, msg))
        if fr.labels is not None:
            data, step = encode_raw(fr.labels, "mono8")
            msg = t["sensor_msgs/msg/Image"](header=hdr, height=h, width=w, encoding="mono8",
                                             is_bigendian=0, step=step, data=np.frombuffer(data, np.uint8))
            out.append((f"{ns}/semantic/image_raw", "sensor_msgs/msg/Image", fr.stamp_ns + 1, msg))
    pose_stamps = sorted({fr.stamp_ns for fr in spec.frames if fr.world_from_camera is not None}
                         | set(spec.extra_pose_stamps_ns))
    pose_at = {fr.stamp_ns: fr.world_from_camera for fr in spec.frames if fr.world_from_camera is not None}
    for s in pose_stamps:
        pose = pose_at.get(s)
        if pose is None:
            continue
        if spec.pose_topic:
            msg = t["geometry_msgs/msg/PoseStamped"](header=_header(ts, ros1, s, spec.world_frame), pose=_pose_msg(ts, pose))
            out.append((f"{ns}/pose", "geometry_msgs/msg/PoseStamped", s, msg))
        if spec.tf:
            world_from_base = pose @ spec.base_from_camera.inverse()
            msg = t["tf2_msgs/msg/TFMessage"](transforms=[_transform(ts, ros1, s, spec.world_frame, "base_link", world_from_base)])
            out.append(("/tf", "tf2_msgs/msg/TFMessage", s, msg))
    for s, pose in spec.odometry:
        msg = t["nav_msgs/msg/Odometry"](
            header=_header(ts, ros1, s, "odom"), child_frame_id=spec.frame_id,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose_msg(ts, pose), covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                   angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))
        out.append((spec.odometry_topic, "nav_msgs/msg/Odometry", s, msg))
    out.sort(key=lambda m: m[2])
    return out


def _write_mcap_ros(path: Path, spec: LogSpec, ros1: bool, chunk_size: int = 64 * 1024,
                    compression: CompressionType = CompressionType.ZSTD) -> None:
    ts = TS1 if ros1 else TS2
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start(profile="ros1" if ros1 else "ros2", library="logloc-tests")
        channels: dict[str, int] = {}
        for topic, typ, log_time, msg in ros_messages(spec, ros1):
            if topic not in channels:
                name = typ.replace("/msg/", "/") if ros1 else typ
                msgdef = ts.generate_msgdef(typ, ros_version=1 if ros1 else 2)[0]
                sid = w.register_schema(name=name, encoding="ros1msg" if ros1 else "ros2msg", data=msgdef.encode())
                channels[topic] = w.register_channel(topic=topic, message_encoding="ros1" if ros1 else "cdr", schema_id=sid)
            data = ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ)
            w.add_message(channels[topic], log_time=log_time, data=bytes(data), publish_time=log_time)
        w.add_metadata("logloc.test", {"condition": "test"})
        w.finish()


def _write_rosbags(path: Path, spec: LogSpec, kind: str, bag_chunk_bytes: int | None = None) -> Path:
    if kind == "ros1-bag":
        from rosbags.rosbag1 import Writer as Writer1

        ctx: Any = Writer1(path)
        if bag_chunk_bytes is not None:  # the writer's own knob: a chunk closes past this size
            ctx.chunk_threshold = bag_chunk_bytes
        ts, ros1 = TS1, True
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if kind == "rosbag2-mcap" else StoragePlugin.SQLITE3
        ctx = Writer2(path, version=9, storage_plugin=plugin)
        ts, ros1 = TS2, False
    with ctx as w:
        conns: dict[str, Any] = {}
        for topic, typ, log_time, msg in ros_messages(spec, ros1):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            data = ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ)
            w.write(conns[topic], log_time, bytes(data))
    return path


def _fox_time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _write_foxglove(path: Path, spec: LogSpec) -> None:
    import foxglove
    from foxglove.messages import (
        CameraCalibration,
        CompressedImage,
        FrameTransform,
        FrameTransforms,
        PoseInFrame,
        Quaternion,
        RawImage,
        Timestamp,
        Vector3,
    )
    from foxglove.messages import Pose as FPose

    def ts_(ns: int) -> Timestamp:
        return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def fpose(p: Pose) -> FPose:
        w, x, y, z = (float(v) for v in p.q_wxyz)
        return FPose(position=Vector3(x=float(p.t_xyz[0]), y=float(p.t_xyz[1]), z=float(p.t_xyz[2])),
                     orientation=Quaternion(x=x, y=y, z=z, w=w))

    ns = spec.namespace
    with foxglove.open_mcap(str(path), allow_overwrite=True):
        chans: dict[str, Any] = {}

        def log(topic: str, chan_cls: Any, msg: Any, t: int) -> None:
            if topic not in chans:
                chans[topic] = chan_cls(topic)
            chans[topic].log(msg, log_time=t)

        from foxglove.channels import (
            CameraCalibrationChannel,
            CompressedImageChannel,
            FrameTransformsChannel,
            PoseInFrameChannel,
            RawImageChannel,
        )

        if spec.tf:
            w, x, y, z = (float(v) for v in spec.base_from_camera.q_wxyz)
            t0 = spec.frames[0].stamp_ns - 1
            log("/tf", FrameTransformsChannel, FrameTransforms(transforms=[FrameTransform(
                timestamp=ts_(t0), parent_frame_id="base_link", child_frame_id=spec.frame_id,
                translation=Vector3(x=float(spec.base_from_camera.t_xyz[0]), y=float(spec.base_from_camera.t_xyz[1]), z=float(spec.base_from_camera.t_xyz[2])),
                rotation=Quaternion(x=x, y=y, z=z, w=w))]), t0)
        for fr in spec.frames:
            h, w_ = fr.image.shape[:2]
            if spec.camera_info:
                log(f"{ns}/camera_info", CameraCalibrationChannel, CameraCalibration(
                    timestamp=ts_(fr.stamp_ns), frame_id=spec.frame_id, width=w_, height=h,
                    distortion_model="plumb_bob", D=[0.0] * 5,
                    K=[w_ * 0.8, 0, w_ / 2, 0, w_ * 0.8, h / 2, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                    P=[w_ * 0.8, 0, w_ / 2, 0, 0, w_ * 0.8, h / 2, 0, 0, 0, 1, 0]), fr.stamp_ns)
            if spec.compressed:
                data = _compressed(spec, fr)
                log(spec.image_topic, CompressedImageChannel, CompressedImage(
                    timestamp=ts_(fr.stamp_ns), frame_id=spec.frame_id, data=data, format=spec.compressed_format), fr.stamp_ns)
            else:
                data, step = _raw(spec, fr)
                log(spec.image_topic, RawImageChannel, RawImage(
                    timestamp=ts_(fr.stamp_ns), frame_id=spec.frame_id, width=w_, height=h,
                    encoding=spec.raw_encoding, step=step, data=data), fr.stamp_ns)
            if fr.labels is not None:
                data, step = encode_raw(fr.labels, "mono8")
                log(f"{ns}/semantic/image_raw", RawImageChannel, RawImage(
                    timestamp=ts_(fr.stamp_ns), frame_id=spec.frame_id, width=w_, height=h,
                    encoding="mono8", step=step, data=data), fr.stamp_ns + 1)
            if fr.world_from_camera is not None:
                if spec.pose_topic:
                    log(f"{ns}/pose", PoseInFrameChannel, PoseInFrame(
                        timestamp=ts_(fr.stamp_ns), frame_id="world", pose=fpose(fr.world_from_camera)), fr.stamp_ns)
                if spec.tf:
                    wb = fr.world_from_camera @ spec.base_from_camera.inverse()
                    q = [float(v) for v in wb.q_wxyz]
                    log("/tf", FrameTransformsChannel, FrameTransforms(transforms=[FrameTransform(
                        timestamp=ts_(fr.stamp_ns), parent_frame_id="world", child_frame_id="base_link",
                        translation=Vector3(x=float(wb.t_xyz[0]), y=float(wb.t_xyz[1]), z=float(wb.t_xyz[2])),
                        rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]))]), fr.stamp_ns)


_JSON_SCHEMAS = {
    "foxglove.CompressedImage": {"type": "object", "properties": {"timestamp": {"type": "object"}, "frame_id": {"type": "string"},
                                                                  "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"}}},
    "foxglove.PoseInFrame": {"type": "object"},
}


def _write_json(path: Path, spec: LogSpec) -> None:
    """Foxglove JSON encoding: jsonschema schemas, json messages, bytes as base64."""
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="logloc-tests")
        cids: dict[str, int] = {}

        def chan(topic: str, name: str) -> int:
            if topic not in cids:
                sid = w.register_schema(name=name, encoding="jsonschema", data=json.dumps(_JSON_SCHEMAS.get(name, {"type": "object"})).encode())
                cids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            return cids[topic]

        for fr in spec.frames:
            data = _compressed(spec, fr)
            msg = {"timestamp": _fox_time(fr.stamp_ns), "frame_id": spec.frame_id,
                   "data": base64.b64encode(data).decode(), "format": spec.compressed_format}
            w.add_message(chan(spec.image_topic, "foxglove.CompressedImage"), log_time=fr.stamp_ns,
                          data=json.dumps(msg).encode(), publish_time=fr.stamp_ns)
            if fr.world_from_camera is not None and spec.pose_topic:
                p = fr.world_from_camera
                qw, qx, qy, qz = (float(v) for v in p.q_wxyz)
                msg = {"timestamp": _fox_time(fr.stamp_ns), "frame_id": "world",
                       "pose": {"position": dict(zip("xyz", (float(v) for v in p.t_xyz), strict=True)),
                                "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}}
                w.add_message(chan(f"{spec.namespace}/pose", "foxglove.PoseInFrame"), log_time=fr.stamp_ns,
                              data=json.dumps(msg).encode(), publish_time=fr.stamp_ns)
        w.finish()


def write_log(tmp: Path, fmt: str, spec: LogSpec, name: str = "log") -> Path:
    """Write ``spec`` in format ``fmt`` under ``tmp``; returns the path to open."""
    tmp.mkdir(parents=True, exist_ok=True)
    if fmt == "ros2-mcap":
        p = tmp / f"{name}.mcap"
        _write_mcap_ros(p, spec, ros1=False)
    elif fmt == "ros1-mcap":
        p = tmp / f"{name}.mcap"
        _write_mcap_ros(p, spec, ros1=True)
    elif fmt == "foxglove-mcap":
        p = tmp / f"{name}.mcap"
        _write_foxglove(p, spec)
    elif fmt == "json-mcap":
        p = tmp / f"{name}.mcap"
        _write_json(p, spec)
    elif fmt == "ros1-bag":
        p = _write_rosbags(tmp / f"{name}.bag", spec, fmt)
    elif fmt in ("rosbag2-db3", "rosbag2-mcap"):
        p = _write_rosbags(tmp / name, spec, fmt)
    else:
        raise ValueError(fmt)
    return p


def smooth_image(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A smooth random RGB image (JPEG-friendly, distinct per seed)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    import cv2

    return np.ascontiguousarray(cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR))


def line_poses(n: int, step_m: float = 1.0) -> list[Pose]:
    """Cameras along world +x, looking along +x (optical z = world x)."""
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # world_from_optical
    return [Pose.from_rt(r, [i * step_m, 0.0, 1.5]) for i in range(n)]


def simple_spec(n: int = 5, **kw: Any) -> LogSpec:
    t0 = 1_700_000_000_000_000_000
    poses = line_poses(n)
    frames = [FrameSpec(t0 + i * 100_000_000, smooth_image(i), poses[i]) for i in range(n)]
    return LogSpec(frames=frames, **kw)
