"""MCAP output: McapOut writes logloc's ROS 2 (CDR, embedded ros2msg) channels to a new file."""

from __future__ import annotations

import contextlib
import importlib.resources
import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from numpy.typing import ArrayLike, NDArray

from logloc import __version__
from logloc.errors import DescriptorError, UsageError
from logloc.io import _cdr
from logloc.io.atomic import atomic_path
from logloc.io.topics import logloc_topic
from logloc.types import Pose

log = logging.getLogger(__name__)

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

GLOBAL_DESCRIPTOR = "logloc_msgs/msg/GlobalDescriptor"
LOCALIZATION = "logloc_msgs/msg/Localization"
IMAGE = "sensor_msgs/msg/Image"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"

DESCRIPTOR_LEAF = "descriptor"
LOCALIZATION_LEAF = "localization"
SEMANTIC_LEAF = "semantic"
MAP_POSE_LEAF = "map_pose"
POSE_LEAF = "pose"
MAP_PATH_LEAF = "map_path"

# How ROS 2 (rosbag2's MCAP storage) and mcap_ros2 join a definition with its dependencies.
MSGDEF_SEPARATOR = "=" * 80 + "\n"

# Definitions of the standard ROS 2 types logloc's messages use, field lines only, so the
# files decode with no ROS install. They match the wire layout of the ROS 2 interfaces.
_STANDARD_MSGDEFS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
    "sensor_msgs/Image": (
        "std_msgs/Header header\n"
        "uint32 height\n"
        "uint32 width\n"
        "string encoding\n"
        "uint8 is_bigendian\n"
        "uint32 step\n"
        "uint8[] data\n"
    ),
    "sensor_msgs/PointField": "string name\nuint32 offset\nuint8 datatype\nuint32 count\n",
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header header\n"
        "uint32 height\n"
        "uint32 width\n"
        "sensor_msgs/PointField[] fields\n"
        "bool is_bigendian\n"
        "uint32 point_step\n"
        "uint32 row_step\n"
        "uint8[] data\n"
        "bool is_dense\n"
    ),
}
_LOGLOC_PACKAGE = "logloc_msgs"
_PRIMITIVES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)
_ARRAY_OR_BOUND = re.compile(r"(\[[^\]]*\]|<=\d+)")

_INT32_MAX = 2**31 - 1
_NS = 1_000_000_000


def _short_name(datatype: str) -> str:
    """'pkg/msg/Type' -> 'pkg/Type'."""
    parts = datatype.split("/")
    return f"{parts[0]}/{parts[-1]}"


def msg_file_text(datatype: str) -> str:
    """The text of a logloc_msgs .msg file shipped inside the package.

    Raises:
        UsageError: if ``datatype`` is not a logloc_msgs type that logloc ships.
    """
    pkg, _, name = _short_name(datatype).partition("/")
    if pkg != _LOGLOC_PACKAGE:
        raise UsageError(f"{datatype!r} is not a {_LOGLOC_PACKAGE} message type")
    res = importlib.resources.files("logloc.schemas").joinpath(_LOGLOC_PACKAGE, "msg", f"{name}.msg")
    try:
        return res.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"no message definition {name}.msg in logloc/schemas") from None


def _own_text(short: str) -> str:
    if short in _STANDARD_MSGDEFS:
        return _STANDARD_MSGDEFS[short]
    return msg_file_text(short)


def _field_types(short: str, text: str) -> list[str]:
    """The complex types a definition's fields refer to, as 'pkg/Type', in order."""
    pkg = short.split("/")[0]
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        typ = _ARRAY_OR_BOUND.sub("", line.split()[0])
        if typ in _PRIMITIVES:
            continue
        if "/" not in typ:
            typ = f"{pkg}/{typ}"
        out.append(_short_name(typ))
    return out


def full_msgdef(datatype: str) -> str:
    """The definition of ``datatype`` with its dependencies appended, as ROS 2 embeds it.

    The type's own text comes first, then each type it depends on (depth-first, each once)
    after a line of 80 '=' and a 'MSG: pkg/Type' line.
    """
    short = _short_name(datatype)
    order: list[str] = []

    def visit(name: str) -> None:
        for dep in _field_types(name, _own_text(name)):
            if dep != short and dep not in order:
                order.append(dep)
                visit(dep)

    visit(short)
    text = _own_text(short)
    for dep in order:
        text = text.rstrip("\n") + "\n" + MSGDEF_SEPARATOR + f"MSG: {dep}\n" + _own_text(dep)
    return text


def _compression() -> CompressionType:
    # mcap compresses through optional modules; fall back rather than fail to write.
    with contextlib.suppress(ImportError):
        import zstandard  # deferred: probes for the compressor  # noqa: F401

        return CompressionType.ZSTD
    with contextlib.suppress(ImportError):
        import lz4.frame  # deferred: probes for the compressor  # noqa: F401

        return CompressionType.LZ4
    log.warning("neither zstandard nor lz4 is installed: writing uncompressed MCAP chunks")
    return CompressionType.NONE


def _time(stamp_ns: int, what: str) -> dict[str, int]:
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, _NS)
    if not 0 <= sec <= _INT32_MAX:
        raise UsageError(f"{what}: stamp {stamp_ns} ns does not fit builtin_interfaces/Time")
    return {"sec": sec, "nanosec": nanosec}


def _checked_stamp(stamp_ns: int, what: str) -> int:
    _time(stamp_ns, what)
    return int(stamp_ns)


def ratio_confidence(distances: ArrayLike) -> float:
    """Localization.confidence from ascending distances: 1 - d[0] / d[1], clipped to 0..1.

    0 when there are fewer than two distances or d[1] is 0 (no evidence the best stands out).
    """
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    if d.size < 2 or not d[1] > 0 or not np.isfinite(d[0]):
        return 0.0
    return float(np.clip(1.0 - d[0] / d[1], 0.0, 1.0))


class McapOut:
    """Writes one new MCAP file of logloc channels; the file appears only when complete.

    Use as a context manager. On leaving it normally the file is finished and renamed onto
    ``path``; on an exception nothing is left at ``path`` (nor any temporary file).
    Channels and schemas are registered the first time a topic is written.

    Args:
        path: The output file. Its folder is created if missing.
        metadata_name: When given, a metadata record of this name is written holding
            logloc's provenance (``writer``, ``logloc_version``).
    """

    def __init__(self, path: str | os.PathLike[str], *, metadata_name: str | None = None) -> None:
        self.path = Path(path)
        self._metadata_name = metadata_name
        self._stack: contextlib.ExitStack | None = None
        self._writer: McapWriter | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topic_types: dict[str, str] = {}
        self.message_count = 0

    def __enter__(self) -> McapOut:
        if self._stack is not None:
            raise UsageError(f"{self.path}: McapOut is already open")
        stack = contextlib.ExitStack()
        try:
            tmp = stack.enter_context(atomic_path(self.path))
            stream: IO[bytes] = stack.enter_context(open(tmp, "wb"))
            self._writer = McapWriter(stream, compression=_compression())
            self._writer.start(profile=PROFILE, library=f"logloc {__version__}")
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        if self._metadata_name is not None:
            self.add_metadata(
                self._metadata_name, {"writer": "logloc", "logloc_version": __version__}
            )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        stack, writer = self._stack, self._writer
        self._stack = self._writer = None
        if stack is None:
            return
        if exc is None:
            try:
                assert writer is not None
                writer.finish()
            except BaseException as err:
                # Let atomic_path see the failure so it removes the half-written file.
                stack.__exit__(type(err), err, err.__traceback__)
                raise
            stack.close()
            log.info("wrote %s (%d messages)", self.path, self.message_count)
        else:
            stack.__exit__(exc_type, exc, tb)

    def _require_writer(self) -> McapWriter:
        if self._writer is None:
            raise UsageError(f"{self.path}: McapOut is not open; use it in a 'with' block")
        return self._writer

    def write_raw(self, topic: str, datatype: str, data: bytes, log_time_ns: int) -> None:
        """Write an already CDR-encoded message of one of logloc's types (e.g. copied from
        another logloc file); the schema is registered from logloc's own definitions."""
        self._write(topic, datatype, data, log_time_ns)

    def _write(self, topic: str, datatype: str, data: bytes, log_time_ns: int) -> None:
        channel_id = self.register(topic, datatype)
        log_time_ns = int(log_time_ns)
        self._require_writer().add_message(channel_id, log_time=log_time_ns, data=data, publish_time=log_time_ns)
        self.message_count += 1

    def register(self, topic: str, datatype: str) -> int:
        """The channel id of ``topic`` (registered, with its schema, the first time)."""
        writer = self._require_writer()
        known = self._topic_types.get(topic)
        if known is not None and known != datatype:
            raise UsageError(
                f"{self.path}: topic {topic} already holds {known}, cannot write {datatype}"
            )
        schema_id = self._schemas.get(datatype)
        if schema_id is None:
            schema_id = writer.register_schema(
                name=datatype, encoding=SCHEMA_ENCODING, data=full_msgdef(datatype).encode()
            )
            self._schemas[datatype] = schema_id
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id
            )
            self._channels[topic] = channel_id
        self._topic_types[topic] = datatype
        return channel_id

    def write_descriptor(
        self,
        namespace: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        source_topic: str,
        method: str,
        metric: str,
        vector: NDArray[np.float32],
    ) -> None:
        """Write a GlobalDescriptor to ``<namespace>/logloc/descriptor``.

        Raises:
            DescriptorError: if the vector is not 1-D or not finite.
        """
        topic = logloc_topic(namespace, DESCRIPTOR_LEAF)
        vec = np.asarray(vector, dtype=np.float32)
        if vec.ndim != 1:
            raise DescriptorError(f"{topic}: descriptor must be 1-D, got shape {vec.shape}")
        if not np.all(np.isfinite(vec)):
            raise DescriptorError(f"{topic}: descriptor at stamp {stamp_ns} has NaN or inf")
        data = _cdr.encode_global_descriptor(
            _checked_stamp(stamp_ns, topic), str(frame_id), source_topic, method, metric, vec
        )
        self._write(topic, GLOBAL_DESCRIPTOR, data, log_time_ns)

    def write_pose(
        self,
        topic: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        world_from_camera: Pose,
    ) -> None:
        """Write a PoseStamped whose header.frame_id is the world frame the pose maps into."""
        q_w, q_x, q_y, q_z = (float(v) for v in world_from_camera.q_wxyz)
        t_x, t_y, t_z = (float(v) for v in world_from_camera.t_xyz)
        data = _cdr.encode_pose_stamped(
            _checked_stamp(stamp_ns, topic), str(frame_id), (t_x, t_y, t_z), (q_x, q_y, q_z, q_w)
        )
        self._write(topic, POSE_STAMPED, data, log_time_ns)

    def write_path(
        self,
        topic: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        stamps_ns: Sequence[int],
        positions: ArrayLike,
        quats_wxyz: ArrayLike,
    ) -> None:
        """Write a nav_msgs/Path of world_from_camera poses (e.g. a map's whole trajectory in
        one message, so Foxglove's 3D panel shows all of it at once)."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        quat = np.asarray(quats_wxyz, dtype=np.float64).reshape(-1, 4)
        if not len(stamps_ns) == pos.shape[0] == quat.shape[0]:
            raise UsageError(f"{topic}: {len(stamps_ns)} stamps, {pos.shape[0]} positions and {quat.shape[0]} rotations differ")
        poses = [
            (_checked_stamp(int(s), topic), tuple(map(float, t)), (float(q[1]), float(q[2]), float(q[3]), float(q[0])))
            for s, t, q in zip(stamps_ns, pos, quat, strict=True)
        ]
        data = _cdr.encode_path(_checked_stamp(stamp_ns, topic), str(frame_id), poses)
        self._write(topic, PATH, data, log_time_ns)

    def write_localization(
        self,
        namespace: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        source_topic: str,
        map_camera: str,
        matched_stamps_ns: Sequence[int],
        distances: ArrayLike,
        matched_positions: ArrayLike,
        confidence: float,
        method: str,
        refined: bool = False,
        inliers: int = 0,
        correspondences: int = 0,
        reprojection_error: float = float("nan"),
        sequence_length: int = 0,
        sequence_score: float = 0.0,
    ) -> None:
        """Write a Localization to ``<namespace>/logloc/localization``.

        ``refined``, ``inliers``, ``correspondences`` and ``reprojection_error`` (pixels)
        are the 6-DoF refinement's outcome (logloc.refine).

        ``matched_positions`` is (k, 3), one world camera centre per matched stamp.
        See :func:`ratio_confidence` for the documented meaning of ``confidence``.

        Raises:
            UsageError: if the k of stamps, distances and positions differ, or confidence
                is outside 0..1.
        """
        topic = logloc_topic(namespace, LOCALIZATION_LEAF)
        dist = np.asarray(distances, dtype=np.float32).reshape(-1)
        pos = np.asarray(matched_positions, dtype=np.float64)
        if pos.size == 0:
            pos = pos.reshape(0, 3)
        k = len(matched_stamps_ns)
        if dist.size != k or pos.shape != (k, 3):
            raise UsageError(
                f"{topic}: {k} matched stamps need {k} distances and ({k}, 3) positions, "
                f"got {dist.size} distances and positions of shape {pos.shape}"
            )
        if not 0.0 <= float(confidence) <= 1.0:
            raise UsageError(f"{topic}: confidence {confidence} is outside 0..1")
        data = _cdr.encode_localization(
            _checked_stamp(stamp_ns, topic), str(frame_id), source_topic, map_camera,
            [_checked_stamp(s, topic) for s in matched_stamps_ns], dist, pos, float(confidence),
            method, refined, inliers, correspondences, reprojection_error, int(sequence_length),
            float(sequence_score),
        )
        self._write(topic, LOCALIZATION, data, log_time_ns)

    def _write_image(
        self,
        topic: str,
        encoding: str,
        channels: int,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        image: NDArray[np.uint8],
    ) -> None:
        arr = np.asarray(image)
        want = "(H, W)" if channels == 1 else f"(H, W, {channels})"
        shape_ok = arr.ndim == 2 if channels == 1 else (arr.ndim == 3 and arr.shape[2] == channels)
        if arr.dtype != np.uint8 or not shape_ok:
            raise UsageError(
                f"{topic}: {encoding} image must be a {want} uint8 array, "
                f"got {arr.dtype} {arr.shape}"
            )
        height, width = int(arr.shape[0]), int(arr.shape[1])
        data = _cdr.encode_image(
            _checked_stamp(stamp_ns, topic), str(frame_id), height, width, encoding,
            width * channels, np.ascontiguousarray(arr).tobytes(),
        )
        self._write(topic, IMAGE, data, log_time_ns)

    def write_mono8(
        self,
        topic: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        image: NDArray[np.uint8],
    ) -> None:
        """Write an (H, W) uint8 image (e.g. semantic class ids) as a mono8 sensor_msgs/Image."""
        self._write_image(topic, "mono8", 1, log_time_ns, stamp_ns, frame_id, image)

    def write_rgb8(
        self,
        topic: str,
        *,
        log_time_ns: int,
        stamp_ns: int,
        frame_id: str,
        image: NDArray[np.uint8],
    ) -> None:
        """Write an (H, W, 3) uint8 RGB image as an rgb8 sensor_msgs/Image."""
        self._write_image(topic, "rgb8", 3, log_time_ns, stamp_ns, frame_id, image)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (string keys and values)."""
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise UsageError(f"{self.path}: metadata {name!r} has non-string entries {bad}")
        self._require_writer().add_metadata(name, dict(data))

    def add_attachment(
        self,
        name: str,
        data: bytes,
        media_type: str = "application/octet-stream",
        log_time_ns: int = 0,
    ) -> None:
        """Write an attachment (a named blob, e.g. a map's index or a config file)."""
        self._require_writer().add_attachment(
            create_time=0,
            log_time=int(log_time_ns),
            name=name,
            media_type=media_type,
            data=bytes(data),
        )
