"""Log writers for synthetic traversals: ROS 2 MCAP, ROS 1 bag, Foxglove-protobuf MCAP."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from logloc.errors import UsageError
from logloc.synth.traversal import BASE_FROM_CAMERA
from logloc.types import CameraInfo, Pose

IMAGE_TOPIC = "/cam0/image_raw/compressed"
CAMERA_INFO_TOPIC = "/cam0/camera_info"
SEMANTIC_TOPIC = "/cam0/semantic/image_raw"
DEPTH_TOPIC = "/cam0/depth/image_raw"
POSE_TOPIC = "/cam0/pose"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
INFO_TOPIC = "/logloc/synth_info"
METADATA_NAME = "logloc.synth"
INFO_SCHEMA = "logloc.SynthInfo"
JPEG_FORMAT = "rgb8; jpeg compressed bgr8"

FORMATS = ("ros2", "ros1", "foxglove")
SUFFIX = {"ros2": ".mcap", "ros1": ".bag", "foxglove": ".mcap"}


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """Everything one frame writes; all messages share ``stamp_ns``."""

    stamp_ns: int
    jpeg: bytes
    labels: NDArray[np.uint8]
    depth_mm: NDArray[np.uint16]
    world_from_camera: Pose
    world_from_base: Pose


class LogWriter(Protocol):
    def write_start(self, info: dict[str, str], first_stamp_ns: int) -> None: ...
    def write_frame(self, rec: FrameRecord) -> None: ...
    def close(self) -> None: ...


def depth_to_mm(depth_m: NDArray[np.float32]) -> NDArray[np.uint16]:
    """Metres -> 16UC1 millimetres; 0 means no depth (sky, or beyond 65.535 m)."""
    mm = np.rint(np.asarray(depth_m, np.float64) * 1000.0)
    return np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)


def _sec_nsec(stamp_ns: int) -> tuple[int, int]:
    return stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000


def _xyzw(pose: Pose) -> tuple[float, float, float, float]:
    w, x, y, z = (float(v) for v in pose.q_wxyz)
    return x, y, z, w


def _proj(cam: CameraInfo) -> list[float]:
    k = list(cam.k)
    return [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]


_JSON_FIELDS = ("route",)  # metadata values that hold JSON; the info message nests them

# The JSON schema of /logloc/synth_info in the Foxglove format: the synth metadata as one
# object, each value a string except the route (the world's regions, an object).
INFO_JSON_SCHEMA: dict[str, Any] = {
    "title": INFO_SCHEMA,
    "type": "object",
    "properties": {"route": {"type": "object"}},
    "additionalProperties": {"type": "string"},
}


def info_object(info: dict[str, str]) -> dict[str, Any]:
    """The synth metadata as one JSON-ready object (JSON-valued fields nested, not strings)."""
    return {k: (json.loads(v) if k in _JSON_FIELDS else v) for k, v in sorted(info.items())}


def _info_json(info: dict[str, str]) -> str:
    return json.dumps(info_object(info), sort_keys=True)


# --------------------------------------------------------------------------- ROS 2 MCAP


class Ros2McapWriter:
    """ROS 2 profile MCAP: ros2msg schemas (embedded), cdr messages."""

    def __init__(self, path: Path, camera: CameraInfo, frame_ids: tuple[str, str, str]) -> None:
        self._cam = camera
        self._world, self._base, self._optical = frame_ids
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Ros2Writer(self._file)
        store = get_typestore(Stores.ROS2_HUMBLE)

        def schema(name: str) -> Any:
            return self._w.register_msgdef(name, store.generate_msgdef(name, ros_version=2)[0])

        self._s = {
            n: schema(n)
            for n in ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
                      "sensor_msgs/msg/Image", "geometry_msgs/msg/PoseStamped",
                      "tf2_msgs/msg/TFMessage", "std_msgs/msg/String")
        }

    def _hdr(self, stamp_ns: int, frame_id: str) -> dict[str, Any]:
        sec, nsec = _sec_nsec(stamp_ns)
        return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}

    def _tf(self, stamp_ns: int, parent: str, child: str, pose: Pose) -> dict[str, Any]:
        x, y, z, w = _xyzw(pose)
        t = pose.t_xyz
        return {"header": self._hdr(stamp_ns, parent), "child_frame_id": child,
                "transform": {"translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                              "rotation": {"x": x, "y": y, "z": z, "w": w}}}

    def write_start(self, info: dict[str, str], first_stamp_ns: int) -> None:
        self._w.add_metadata(METADATA_NAME, info)
        t0 = first_stamp_ns - 1_000_000
        self._w.write_message(INFO_TOPIC, self._s["std_msgs/msg/String"],
                              {"data": _info_json(info)}, log_time=t0, publish_time=t0)
        self._w.write_message(
            TF_STATIC_TOPIC, self._s["tf2_msgs/msg/TFMessage"],
            {"transforms": [self._tf(t0, self._base, self._optical, BASE_FROM_CAMERA)]},
            log_time=t0, publish_time=t0)

    def write_frame(self, rec: FrameRecord) -> None:
        st = rec.stamp_ns
        cam = self._cam
        hdr = self._hdr(st, self._optical)
        w = self._w.write_message
        s = self._s
        w(IMAGE_TOPIC, s["sensor_msgs/msg/CompressedImage"],
          {"header": hdr, "format": JPEG_FORMAT, "data": rec.jpeg}, log_time=st, publish_time=st)
        w(CAMERA_INFO_TOPIC, s["sensor_msgs/msg/CameraInfo"], {
            "header": hdr, "height": cam.height, "width": cam.width,
            "distortion_model": cam.distortion_model, "d": list(cam.d), "k": list(cam.k),
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "p": _proj(cam),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }, log_time=st, publish_time=st)
        h, wd = rec.labels.shape
        w(SEMANTIC_TOPIC, s["sensor_msgs/msg/Image"], {
            "header": hdr, "height": h, "width": wd, "encoding": "mono8", "is_bigendian": 0,
            "step": wd, "data": rec.labels.tobytes()}, log_time=st, publish_time=st)
        w(DEPTH_TOPIC, s["sensor_msgs/msg/Image"], {
            "header": hdr, "height": h, "width": wd, "encoding": "16UC1", "is_bigendian": 0,
            "step": wd * 2, "data": rec.depth_mm.astype("<u2").tobytes()},
          log_time=st, publish_time=st)
        x, y, z, qw = _xyzw(rec.world_from_camera)
        t = rec.world_from_camera.t_xyz
        w(POSE_TOPIC, s["geometry_msgs/msg/PoseStamped"], {
            "header": self._hdr(st, self._world),
            "pose": {"position": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                     "orientation": {"x": x, "y": y, "z": z, "w": qw}}},
          log_time=st, publish_time=st)
        w(TF_TOPIC, s["tf2_msgs/msg/TFMessage"],
          {"transforms": [self._tf(st, self._world, self._base, rec.world_from_base)]},
          log_time=st, publish_time=st)

    def close(self) -> None:
        self._w.finish()
        self._file.close()


# --------------------------------------------------------------------------- ROS 1 bag


class Ros1BagWriter:
    """ROS 1 bag (rosbags, Noetic types), uncompressed so output is byte-stable."""

    def __init__(self, path: Path, camera: CameraInfo, frame_ids: tuple[str, str, str]) -> None:
        self._cam = camera
        self._world, self._base, self._optical = frame_ids
        store = get_typestore(Stores.ROS1_NOETIC)
        if "tf2_msgs/msg/TFMessage" not in store.types:
            store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                              "tf2_msgs/msg/TFMessage"))
        self._store = store
        self._T = store.types
        path.unlink(missing_ok=True)  # rosbags refuses to overwrite
        self._w = Ros1Writer(path)
        self._w.open()
        self._seq = 0

        def conn(topic: str, typ: str, latching: int = 0) -> Any:
            return self._w.add_connection(topic, typ, typestore=store, latching=latching)

        self._c = {
            INFO_TOPIC: conn(INFO_TOPIC, "std_msgs/msg/String", 1),
            TF_STATIC_TOPIC: conn(TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", 1),
            IMAGE_TOPIC: conn(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage"),
            CAMERA_INFO_TOPIC: conn(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo"),
            SEMANTIC_TOPIC: conn(SEMANTIC_TOPIC, "sensor_msgs/msg/Image"),
            DEPTH_TOPIC: conn(DEPTH_TOPIC, "sensor_msgs/msg/Image"),
            POSE_TOPIC: conn(POSE_TOPIC, "geometry_msgs/msg/PoseStamped"),
            TF_TOPIC: conn(TF_TOPIC, "tf2_msgs/msg/TFMessage"),
        }

    def _put(self, topic: str, msg: Any, log_ns: int) -> None:
        data = self._store.serialize_ros1(msg, self._c[topic].msgtype)
        self._w.write(self._c[topic], log_ns, data)

    def _hdr(self, stamp_ns: int, frame_id: str) -> Any:
        sec, nsec = _sec_nsec(stamp_ns)
        return self._T["std_msgs/msg/Header"](
            seq=self._seq, stamp=self._T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
            frame_id=frame_id)

    def _tf(self, stamp_ns: int, parent: str, child: str, pose: Pose) -> Any:
        x, y, z, w = _xyzw(pose)
        t = pose.t_xyz
        T = self._T
        return T["geometry_msgs/msg/TransformStamped"](
            header=self._hdr(stamp_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]),
                                                           z=float(t[2])),
                rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)))

    def write_start(self, info: dict[str, str], first_stamp_ns: int) -> None:
        t0 = first_stamp_ns - 1_000_000
        self._put(INFO_TOPIC, self._T["std_msgs/msg/String"](data=_info_json(info)), t0)
        self._put(TF_STATIC_TOPIC, self._T["tf2_msgs/msg/TFMessage"](
            transforms=[self._tf(t0, self._base, self._optical, BASE_FROM_CAMERA)]), t0)

    def write_frame(self, rec: FrameRecord) -> None:
        T = self._T
        st = rec.stamp_ns
        cam = self._cam
        hdr = self._hdr(st, self._optical)
        self._put(IMAGE_TOPIC, T["sensor_msgs/msg/CompressedImage"](
            header=hdr, format=JPEG_FORMAT, data=np.frombuffer(rec.jpeg, np.uint8)), st)
        self._put(CAMERA_INFO_TOPIC, T["sensor_msgs/msg/CameraInfo"](
            header=hdr, height=cam.height, width=cam.width,
            distortion_model=cam.distortion_model, D=np.asarray(cam.d, np.float64),
            K=np.asarray(cam.k, np.float64), R=np.eye(3).reshape(-1),
            P=np.asarray(_proj(cam), np.float64), binning_x=0, binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)), st)
        h, wd = rec.labels.shape
        self._put(SEMANTIC_TOPIC, T["sensor_msgs/msg/Image"](
            header=hdr, height=h, width=wd, encoding="mono8", is_bigendian=0, step=wd,
            data=rec.labels.reshape(-1).copy()), st)
        self._put(DEPTH_TOPIC, T["sensor_msgs/msg/Image"](
            header=hdr, height=h, width=wd, encoding="16UC1", is_bigendian=0, step=wd * 2,
            data=np.frombuffer(rec.depth_mm.astype("<u2").tobytes(), np.uint8)), st)
        x, y, z, qw = _xyzw(rec.world_from_camera)
        t = rec.world_from_camera.t_xyz
        self._put(POSE_TOPIC, T["geometry_msgs/msg/PoseStamped"](
            header=self._hdr(st, self._world),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
                orientation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=qw))), st)
        self._put(TF_TOPIC, T["tf2_msgs/msg/TFMessage"](
            transforms=[self._tf(st, self._world, self._base, rec.world_from_base)]), st)
        self._seq += 1

    def close(self) -> None:
        self._w.close()


# --------------------------------------------------------------------------- Foxglove MCAP


class FoxgloveMcapWriter:
    """Foxglove SDK MCAP: protobuf foxglove.* schemas, explicit log times."""

    def __init__(self, path: Path, camera: CameraInfo, frame_ids: tuple[str, str, str]) -> None:
        # deferred: foxglove-sdk is optional (the dev extra); only --format foxglove needs it
        import foxglove
        from foxglove import channels as ch

        self._cam = camera
        self._world, self._base, self._optical = frame_ids
        self._ctx = foxglove.Context()
        # One compression thread: the output must not depend on scheduling.
        opts = foxglove.mcap.MCAPWriteOptions(compression_threads=0)
        self._w = foxglove.open_mcap(path, allow_overwrite=True, context=self._ctx,
                                     writer_options=opts)
        c = self._ctx
        # The content of the ROS logs' std_msgs/String, as one JSON object (not a string).
        self._info = foxglove.Channel(
            INFO_TOPIC, message_encoding="json", context=c,
            schema=foxglove.Schema(name=INFO_SCHEMA, encoding="jsonschema",
                                   data=json.dumps(INFO_JSON_SCHEMA).encode()))
        self._tf_static = ch.FrameTransformsChannel(TF_STATIC_TOPIC, context=c)
        self._image = ch.CompressedImageChannel(IMAGE_TOPIC, context=c)
        self._calib = ch.CameraCalibrationChannel(CAMERA_INFO_TOPIC, context=c)
        self._sem = ch.RawImageChannel(SEMANTIC_TOPIC, context=c)
        self._depth = ch.RawImageChannel(DEPTH_TOPIC, context=c)
        self._pose = ch.PoseInFrameChannel(POSE_TOPIC, context=c)
        self._tf = ch.FrameTransformsChannel(TF_TOPIC, context=c)

    @staticmethod
    def _ts(stamp_ns: int) -> Any:
        from foxglove.messages import Timestamp  # deferred: optional

        sec, nsec = _sec_nsec(stamp_ns)
        return Timestamp(sec, nsec)

    def _ft(self, stamp_ns: int, parent: str, child: str, pose: Pose) -> Any:
        from foxglove.messages import FrameTransform, Quaternion, Vector3  # deferred: optional

        x, y, z, w = _xyzw(pose)
        t = pose.t_xyz
        return FrameTransform(timestamp=self._ts(stamp_ns), parent_frame_id=parent,
                              child_frame_id=child,
                              translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                              rotation=Quaternion(x=x, y=y, z=z, w=w))

    def write_start(self, info: dict[str, str], first_stamp_ns: int) -> None:
        from foxglove.messages import FrameTransforms  # deferred: optional

        self._w.write_metadata(METADATA_NAME, info)
        t0 = first_stamp_ns - 1_000_000
        self._info.log(info_object(info), log_time=t0)
        self._tf_static.log(FrameTransforms(transforms=[
            self._ft(t0, self._base, self._optical, BASE_FROM_CAMERA)]), log_time=t0)

    def write_frame(self, rec: FrameRecord) -> None:
        # deferred: optional
        from foxglove.messages import (
            CameraCalibration,
            CompressedImage,
            FrameTransforms,
            PoseInFrame,
            Quaternion,
            RawImage,
            Vector3,
        )
        from foxglove.messages import Pose as FPose

        st = rec.stamp_ns
        ts = self._ts(st)
        cam = self._cam
        self._image.log(CompressedImage(timestamp=ts, frame_id=self._optical, data=rec.jpeg,
                                        format="jpeg"), log_time=st)
        self._calib.log(CameraCalibration(
            timestamp=ts, frame_id=self._optical, width=cam.width, height=cam.height,
            distortion_model=cam.distortion_model, D=list(cam.d), K=list(cam.k),
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], P=_proj(cam)), log_time=st)
        h, wd = rec.labels.shape
        self._sem.log(RawImage(timestamp=ts, frame_id=self._optical, width=wd, height=h,
                               encoding="mono8", step=wd, data=rec.labels.tobytes()), log_time=st)
        self._depth.log(RawImage(timestamp=ts, frame_id=self._optical, width=wd, height=h,
                                 encoding="16UC1", step=wd * 2,
                                 data=rec.depth_mm.astype("<u2").tobytes()), log_time=st)
        x, y, z, qw = _xyzw(rec.world_from_camera)
        t = rec.world_from_camera.t_xyz
        self._pose.log(PoseInFrame(
            timestamp=ts, frame_id=self._world,
            pose=FPose(position=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                       orientation=Quaternion(x=x, y=y, z=z, w=qw))), log_time=st)
        self._tf.log(FrameTransforms(transforms=[
            self._ft(st, self._world, self._base, rec.world_from_base)]), log_time=st)

    def close(self) -> None:
        self._w.close()


_WRITERS: dict[str, Callable[[Path, CameraInfo, tuple[str, str, str]], LogWriter]] = {
    "ros2": Ros2McapWriter,
    "ros1": Ros1BagWriter,
    "foxglove": FoxgloveMcapWriter,
}


def open_writer(fmt: str, path: Path, camera: CameraInfo, frame_ids: tuple[str, str, str]
                ) -> LogWriter:
    """A writer for ``fmt`` ('ros2', 'ros1' or 'foxglove') onto ``path``."""
    try:
        factory = _WRITERS[fmt]
    except KeyError:
        raise UsageError(f"unknown synthetic log format {fmt!r}; choose one of "
                         f"{', '.join(FORMATS)}") from None
    return factory(path, camera, frame_ids)
