"""Local features and 3-D points in a map log: the LocalFeatures and PointCloud2 codecs, and
the step that gives a map its structure (depth lifting / triangulation) from the raw
per-image features that build-map jobs write, run once over the whole map."""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.geometry import is_far
from logloc.io.cdr import CdrWriter, _Cursor, parse_pose_stamped
from logloc.io.topics import logloc_topic
from logloc.refine.camera import CameraModel
from logloc.refine.features import DESCRIPTOR_DIM, LocalFeatures
from logloc.refine.triangulate import MapImage, TriangulationConfig, reconstruct
from logloc.types import Pose

log = logging.getLogger(__name__)

LOCAL_FEATURES = "logloc_msgs/msg/LocalFeatures"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
LOCAL_FEATURES_LEAF = "local_features"
MAP_POINTS_LEAF = "map_points"
# Keypoints kept per map image: 448 x (8 + 128 + 4) bytes = 61.25 KB, inside the issue's
# 64 KB budget of local-feature data per map image.
MAX_STORED_KEYPOINTS = 448
_PF_FLOAT32 = 7
_PF_FLOAT64 = 8
_PF_UINT32 = 6


@dataclass(frozen=True, eq=False)
class FeatureRecord:
    """One LocalFeatures message."""

    stamp_ns: int
    frame_id: str
    source_topic: str
    extractor: str
    features: LocalFeatures
    point_ids: NDArray[np.int32]  # (N,) or (0,) before triangulation
    depth_points: NDArray[np.float32]  # (N, 3) or (0, 3): world; minus the camera centre where that is_far


def encode_local_features(rec: FeatureRecord) -> bytes:
    f = rec.features
    n = len(f)
    w = CdrWriter()
    w.header(rec.stamp_ns, rec.frame_id)
    w.string(rec.source_topic)
    w.string(rec.extractor)
    w.u32(n)
    w.f32_seq(f.keypoints.reshape(-1))
    w.u8_seq(np.ascontiguousarray(f.descriptors, dtype=np.uint8).tobytes())
    ids = np.ascontiguousarray(rec.point_ids, dtype="<i4")
    w.u32(int(ids.size))
    w.buf += ids.tobytes()
    w.f32_seq(rec.depth_points.reshape(-1))
    return w.bytes()


def parse_local_features(buf: bytes | memoryview) -> FeatureRecord:
    c = _Cursor(buf)
    stamp, frame = c.header()
    source = c.string()
    extractor = c.string()
    n = c.u32()
    kp = c.f32_seq()
    nd = c.u32()
    if nd != n * DESCRIPTOR_DIM or c.pos + nd > len(c.buf):
        raise ValueError(f"LocalFeatures: {nd} descriptor bytes for {n} keypoints")
    desc = np.frombuffer(c.buf, np.uint8, count=nd, offset=c.pos).reshape(n, DESCRIPTOR_DIM)
    c.pos += nd
    ni = c.u32()
    if ni not in (0, n) or c.pos + 4 * ni > len(c.buf):
        raise ValueError(f"LocalFeatures: {ni} point ids for {n} keypoints")
    ids = np.frombuffer(c.buf, "<i4", count=ni, offset=c.pos).astype(np.int32)
    c.pos += 4 * ni
    dp = c.f32_seq()
    if kp.size != 2 * n or dp.size not in (0, 3 * n):
        raise ValueError(f"LocalFeatures: {kp.size} keypoint and {dp.size} depth values for {n} keypoints")
    feats = LocalFeatures(kp.reshape(n, 2).astype(np.float32), desc, np.zeros(n, np.float32))
    return FeatureRecord(stamp, frame, source, extractor, feats, ids, dp.reshape(-1, 3).astype(np.float32))


def depth_in_world(rec: FeatureRecord, world_from_camera: Pose) -> NDArray[np.floating] | None:
    """A record's depth points in the world (None: it has none); see FeatureRecord."""
    if not rec.depth_points.size:
        return None
    if is_far(world_from_camera.t_xyz):
        return rec.depth_points.astype(np.float64) + world_from_camera.t_xyz
    return rec.depth_points


def encode_point_cloud(stamp_ns: int, frame_id: str, points: NDArray[np.floating],
                       observations: NDArray[np.int64]) -> bytes:
    """sensor_msgs/PointCloud2, one row: x y z float32 (float64 for a map far from zero,
    is_far; Foxglove reads both) and the number of map images that observe each point
    (uint32 ``observations``, for colouring in Foxglove)."""
    n = int(points.shape[0])
    f = "<f8" if is_far(points) else "<f4"
    size, dt = (8, _PF_FLOAT64) if f == "<f8" else (4, _PF_FLOAT32)
    rec = np.zeros(n, dtype=[("x", f), ("y", f), ("z", f), ("observations", "<u4")])
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["observations"] = observations
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u32(1)
    w.u32(n)
    fields = (("x", 0, dt), ("y", size, dt), ("z", 2 * size, dt), ("observations", 3 * size, _PF_UINT32))
    w.u32(len(fields))
    for name, off, dt in fields:
        w.string(name)
        w.u32(off)
        w.u8(dt)
        w.u32(1)
    w.u8(0)  # is_bigendian
    w.u32(rec.dtype.itemsize)
    w.u32(rec.dtype.itemsize * n)
    w.u8_seq(rec.tobytes())
    w.u8(1)  # is_dense
    return w.bytes()


def parse_point_cloud_xyz(buf: bytes | memoryview) -> NDArray[np.floating]:
    """The x y z fields of a PointCloud2 as (N, 3): float32 as most maps hold them, float64
    where the map is far from zero (encode_point_cloud)."""
    c = _Cursor(buf)
    c.header()
    height = c.u32()
    width = c.u32()
    offsets: dict[str, tuple[int, str]] = {}
    for _ in range(c.u32()):
        name = c.string()
        off = c.u32()
        dt = c.buf[c.pos]
        c.pos += 1
        c.u32()
        if dt in (_PF_FLOAT32, _PF_FLOAT64):
            offsets[name] = (off, "<f4" if dt == _PF_FLOAT32 else "<f8")
    c.pos += 1
    step = c.u32()
    c.u32()
    nbytes = c.u32()
    n = height * width
    if not {"x", "y", "z"} <= set(offsets) or nbytes < n * step or c.pos + nbytes > len(c.buf) \
            or any(o + int(t[-1]) > step for o, t in offsets.values()):
        raise ValueError("PointCloud2 without float x, y, z or with short data")
    raw = np.frombuffer(c.buf, np.uint8, count=n * step, offset=c.pos).reshape(n, step)
    cols = [raw[:, o:o + int(t[-1])].copy().view(t).reshape(n) for o, t in (offsets[k] for k in ("x", "y", "z"))]
    wide = any(t == "<f8" for _, t in offsets.values())
    return np.stack(cols, axis=1).astype(np.float64 if wide else np.float32)


@dataclass
class _CameraFrames:
    log_time_ns: dict[int, int] = field(default_factory=dict)
    records: dict[int, FeatureRecord] = field(default_factory=dict)
    poses: dict[int, Pose] = field(default_factory=dict)
    frame_id: str = "world"


class StructureBuilder:
    """Collects a map's raw local features and poses (from build-map's frames or from fleet
    parts), then writes, per camera, the kept features with point ids and the point cloud.

    The same messages in give the same messages out, in the same order, whichever process
    fed them: fleet output equals single-process output.
    """

    def __init__(self, cameras: dict[str, CameraModel], config: TriangulationConfig | None = None,
                 max_keypoints: int = MAX_STORED_KEYPOINTS) -> None:
        self.cameras = cameras  # by namespace
        self.config = config or TriangulationConfig()
        self.max_keypoints = max_keypoints
        self._by_ns: dict[str, _CameraFrames] = defaultdict(_CameraFrames)

    def add_features(self, namespace: str, log_time_ns: int, rec: FeatureRecord) -> None:
        cf = self._by_ns[namespace]
        cf.records[rec.stamp_ns] = rec
        cf.log_time_ns[rec.stamp_ns] = log_time_ns

    def add_features_message(self, namespace: str, log_time_ns: int, data: bytes) -> None:
        self.add_features(namespace, log_time_ns, parse_local_features(data))

    def add_pose(self, namespace: str, stamp_ns: int, world_from_camera: Pose, frame_id: str) -> None:
        cf = self._by_ns[namespace]
        cf.poses[stamp_ns] = world_from_camera
        cf.frame_id = frame_id or cf.frame_id

    def add_pose_message(self, namespace: str, data: bytes) -> None:
        p = parse_pose_stamped(data)
        q = p.q_xyzw
        self.add_pose(namespace, p.stamp_ns, Pose(np.array([q[3], q[0], q[1], q[2]]), np.array(p.t_xyz)), p.frame_id)

    def write(self, write_raw: Any) -> dict[str, dict[str, int]]:
        """Reconstruct each camera and write through ``write_raw(topic, datatype, data,
        log_time_ns)``. Returns per namespace the counts (images, points, kept keypoints)."""

        out: dict[str, dict[str, int]] = {}
        for ns in sorted(self._by_ns):
            cf = self._by_ns[ns]
            cam = self.cameras.get(ns)
            stamps = sorted(s for s in cf.records if s in cf.poses)
            if cam is None or not stamps:
                continue
            images = [MapImage(cam, cf.poses[s], cf.records[s].features, depth_in_world(cf.records[s], cf.poses[s]))
                      for s in stamps]
            rec = reconstruct(images, self.config)
            kept_ids, points, obs = self._prune(rec.point_ids, rec.points, images)
            topic = logloc_topic(ns, LOCAL_FEATURES_LEAF)
            kept = 0
            for s, (keep, ids) in zip(stamps, kept_ids, strict=True):
                r = cf.records[s]
                feats = r.features.subset(keep)
                kept += len(feats)
                msg = FeatureRecord(r.stamp_ns, r.frame_id, r.source_topic, r.extractor, feats, ids,
                                    np.zeros((0, 3), np.float32))
                write_raw(topic, LOCAL_FEATURES, encode_local_features(msg), cf.log_time_ns[s])
            write_raw(logloc_topic(ns, MAP_POINTS_LEAF), POINT_CLOUD2,
                      encode_point_cloud(stamps[0], cf.frame_id, points, obs), cf.log_time_ns[stamps[0]])
            out[ns] = {"images": len(stamps), "points": int(points.shape[0]), "keypoints": kept, **rec.stats}
            log.info("%s: %d map points from %d images (%d keypoints kept; %s)", ns, points.shape[0],
                     len(stamps), kept, ", ".join(f"{k} {v}" for k, v in rec.stats.items()))
        return out

    def _prune(self, point_ids: list[NDArray[np.int32]], points: NDArray[np.float32], images: list[MapImage]
               ) -> tuple[list[tuple[NDArray[np.intp], NDArray[np.int32]]], NDArray[np.float32], NDArray[np.int64]]:
        """Keep only keypoints with a point (at most ``max_keypoints`` per image: those whose
        points more images see, then the stronger), renumber the points that remain."""
        n_obs = np.zeros(points.shape[0], np.int64)
        for ids in point_ids:
            np.add.at(n_obs, ids[ids >= 0], 1)
        keeps: list[NDArray[np.intp]] = []
        used = np.zeros(points.shape[0], bool)
        for ids in point_ids:
            cand = np.nonzero(ids >= 0)[0]
            if cand.size > self.max_keypoints:
                # stable: ties keep keypoint order (the extractor's strongest first)
                order = np.argsort(-n_obs[ids[cand]], kind="stable")
                cand = np.sort(cand[order[: self.max_keypoints]])
            keeps.append(cand)
            used[ids[cand]] = True
        renum = np.full(points.shape[0], -1, np.int32)
        renum[used] = np.arange(int(used.sum()), dtype=np.int32)
        counts = np.zeros(int(used.sum()), np.int64)
        out = []
        for keep, ids in zip(keeps, point_ids, strict=True):
            new = renum[ids[keep]]
            np.add.at(counts, new, 1)
            out.append((keep, new))
        return out, points[used], counts


def camera_record(model: CameraModel | None, info: Any) -> dict[str, Any]:
    """What the map's metadata says of a camera's intrinsics (for refinement and exports)."""
    rec: dict[str, Any] = {}
    if info is not None:
        rec["camera_info"] = {"width": int(info.width), "height": int(info.height), "k": list(info.k),
                              "d": list(info.d), "distortion_model": info.distortion_model}
    if model is not None:
        rec["intrinsics"] = model.to_dict()
    return rec

