"""The map database: per camera, map-image stamps, world_from_camera poses and descriptors.

On disk a map is an MCAP log (see README "Map log"): per camera a descriptor channel and a
map_pose channel, a metadata record ``logloc.map`` and the descriptor method's fitted state
as the attachment ``logloc/method.npz``. Loading parses the channels with a fast CDR reader.
A big map also has a stored search index beside it (logloc.mapdb.index): its cameras'
descriptors are then memory-mapped from there, not parsed into memory.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from numpy.typing import NDArray

from logloc.descriptors import DescriptorMethod, load_method
from logloc.errors import (
    KIND_CORRUPT,
    KIND_EMPTY,
    KIND_MISMATCH,
    DescriptorError,
    LoglocError,
    MapError,
)
from logloc.geometry import quat_to_matrix
from logloc.io.cdr import parse_global_descriptor, parse_pose_stamped
from logloc.io.topics import LOGLOC_SEGMENT
from logloc.mapdb.index import CameraIndex, MapIndex, map_index_meta, open_index
from logloc.mapdb.validate import MAP_FORMAT_VERSION as MAP_FORMAT_VERSION  # what build-map writes
from logloc.mapdb.validate import (
    RecordSkips,
    one_length,
    parse_record,
    read_map_meta,
    usable_images,
)
from logloc.refine.camera import CameraModel
from logloc.refine.store import (
    LOCAL_FEATURES_LEAF,
    MAP_POINTS_LEAF,
    parse_local_features,
    parse_point_cloud_xyz,
)
from logloc.types import CameraInfo, Pose

log = logging.getLogger(__name__)

MAP_METADATA = "logloc.map"
METHOD_ATTACHMENT = "logloc/method.npz"
_CONVERTED = (f"a map is the MCAP file build-map wrote, and converting it (rosbags-convert) drops "
              f"the '{MAP_METADATA}' metadata and the '{METHOD_ATTACHMENT}' attachment it needs: "
              "give the original map")


@dataclass
class LocalMap:
    """One camera's local features, row i of each list is map image i: keypoints (N_i, 2),
    8-bit SIFT descriptors (N_i, 128), point ids (N_i,) into ``points`` (P, 3) world points."""

    keypoints: list[NDArray[np.float32]]
    descriptors: list[NDArray[np.uint8]]
    point_ids: list[NDArray[np.int32]]
    points: NDArray[np.float32]
    extractor: str = ""

    @property
    def keypoint_count(self) -> int:
        return sum(k.shape[0] for k in self.keypoints)

    def observations(self) -> NDArray[np.int64]:
        """Map images observing each point, (P,)."""
        counts = np.zeros(self.points.shape[0], np.int64)
        for ids in self.point_ids:
            np.add.at(counts, ids[ids >= 0], 1)
        return counts


@dataclass
class MapCamera:
    """All map images of one camera, row i of every array is image i (sorted by stamp)."""

    name: str
    namespace: str
    stamps_ns: NDArray[np.int64]
    positions: NDArray[np.float64]  # (N, 3) camera centres, world frame
    quats_wxyz: NDArray[np.float64]  # (N, 4) world_from_camera rotations
    descriptors: NDArray[np.float32]  # (N, D)
    world_frame: str = "world"
    model: CameraModel | None = None  # intrinsics + distortion at the map images' size
    camera_info: CameraInfo | None = None  # as the map log's CameraInfo gave it
    local: LocalMap | None = None  # local features and 3-D points (None: retrieval-only)
    traversal: NDArray[np.int64] | None = None  # (N,) source-log index of each image; None: one
    index: CameraIndex | None = None  # the stored search index (descriptors then memory-mapped from it)

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    def traversals(self) -> NDArray[np.int64]:
        """(N,) traversal (source log) id of each map image."""
        return self.traversal if self.traversal is not None else np.zeros(len(self), np.int64)

    def world_from_camera(self, i: int) -> Pose:
        return Pose(self.quats_wxyz[i], self.positions[i])

    def rotations(self) -> NDArray[np.float64]:
        return quat_to_matrix(self.quats_wxyz)


@dataclass
class MapDB:
    """A loaded map: the method that made it, and its cameras."""

    path: Path
    method: DescriptorMethod
    method_id: str
    metric: str
    dim: int
    cameras: dict[str, MapCamera]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> int:
        return sum(len(c) for c in self.cameras.values())

    def camera(self, name: str) -> MapCamera:
        cam = self.cameras.get(name)
        if cam is None:
            choices = ", ".join(sorted(self.cameras)) or "none"
            raise MapError(f"{self.path}: query camera '{name}' is missing from the map (map cameras: {choices})",
                           path=self.path, kind=KIND_MISMATCH)
        return cam


def _namespace_of(topic: str, leaf: str) -> str | None:
    suffix = f"/{LOGLOC_SEGMENT}/{leaf}"
    if not topic.endswith(suffix):
        return None
    return topic[: -len(suffix)] or "/"


def open_stored_index(path: Path, meta_rec: dict[str, str]) -> MapIndex | None:
    """The map's stored index, or None (none, or unusable: said, and the map loads without)."""
    entry = map_index_meta(meta_rec)
    if entry is None:
        return None
    try:
        return open_index(path.parent / str(entry["file"]), str(entry.get("build_id", "")))
    except MapError as err:
        log.warning("%s: stored search index not used (%s); descriptors read from the map", path, err)
        return None


def load_map(path: str | Path, *, use_index: bool = True) -> MapDB:
    """Read a map log written by build_map (``use_index``: memory-map the descriptors of the
    cameras its stored index holds, instead of parsing them).

    Raises:
        MapError: the file is not a logloc map, or its channels disagree.
    """
    path = Path(path)
    if path.is_dir():
        raise MapError(f"{path}: a folder (a rosbag2 bag?), not a logloc map; {_CONVERTED}", path=path)
    if not path.is_file():
        raise MapError(f"{path}: no such map file" if not path.exists() else f"{path}: not a file, not a map",
                       path=path)
    if path.stat().st_size == 0:
        raise MapError(f"{path}: map file is empty", path=path, kind=KIND_EMPTY)
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith((b"#ROSBAG", b"SQLite format 3")):
        kind = "a ROS 1 bag" if head.startswith(b"#ROSBAG") else "a rosbag2 sqlite3 file"
        raise MapError(f"{path}: {kind}, not a logloc map; {_CONVERTED}", path=path)
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            meta_rec: dict[str, str] | None = None
            state: bytes | None = None
            for m in reader.iter_metadata():
                if m.name == MAP_METADATA:
                    meta_rec = dict(m.metadata)
            if meta_rec is None:
                summary = reader.get_summary()
                ours = summary is not None and any(
                    _namespace_of(c.topic, "descriptor") for c in summary.channels.values())
                if ours:  # map channels without the map's records: a converted or rewritten map
                    raise MapError(f"{path}: has map channels but no '{MAP_METADATA}' metadata record; {_CONVERTED}", path=path)
                raise MapError(f"{path}: not a logloc map (no '{MAP_METADATA}' metadata record)", path=path)
            checked = read_map_meta(path, meta_rec)  # every key, before any is used
            for a in reader.iter_attachments():
                if a.name == METHOD_ATTACHMENT:
                    state = bytes(a.data)
            stored = open_stored_index(path, meta_rec) if use_index else None
            indexed = set(stored.cameras) if stored is not None else set()
            desc: dict[str, dict[int, NDArray[np.float32]]] = {}
            poses: dict[str, dict[int, tuple[tuple[float, ...], tuple[float, ...], str]]] = {}
            local_by_ns: dict[str, dict[int, Any]] = {}
            points_by_ns: dict[str, NDArray[np.float32]] = {}
            skips = RecordSkips(path)  # one damaged image record costs that image
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                ns = _namespace_of(channel.topic, "descriptor")
                if ns in indexed:
                    continue
                if ns is not None:
                    rec = skips.parse(parse_global_descriptor, channel.topic, message)
                    if rec is not None:
                        desc.setdefault(ns, {})[rec.stamp_ns] = rec.vector
                    continue
                ns = _namespace_of(channel.topic, "map_pose")
                if ns is not None:
                    p = skips.parse(parse_pose_stamped, channel.topic, message)
                    if p is not None:
                        poses.setdefault(ns, {})[p.stamp_ns] = (p.t_xyz, p.q_xyzw, p.frame_id)
                    continue
                ns = _namespace_of(channel.topic, LOCAL_FEATURES_LEAF)
                if ns is not None:
                    feats = skips.parse(parse_local_features, channel.topic, message)
                    if feats is not None:
                        local_by_ns.setdefault(ns, {})[feats.stamp_ns] = feats
                    continue
                ns = _namespace_of(channel.topic, MAP_POINTS_LEAF)
                if ns is not None:
                    points_by_ns[ns] = parse_record(path, parse_point_cloud_xyz, channel.topic, message)
    except LoglocError:
        raise
    except (McapError, ValueError, OSError, EOFError) as err:
        # mcap's EndOfFile has no text and a seek before the start says "Invalid argument":
        # both mean the file is not a whole MCAP file.
        why = "not a complete MCAP file (cut off, or its footer is damaged)" if isinstance(
            err, (EOFError, OSError)) or not str(err) else str(err)
        raise MapError(f"{path}: cannot read map: {why}", path=path, kind=KIND_CORRUPT) from err
    if state is None:
        raise MapError(f"{path}: map has no '{METHOD_ATTACHMENT}' attachment (descriptor method state)", path=path)
    try:
        method = load_method(state)
    except DescriptorError as err:
        raise MapError(f"{path}: attachment '{METHOD_ATTACHMENT}': {err}", path=path, kind=KIND_CORRUPT) from err
    cam_meta, runs = checked.cameras, checked.traversals
    skipped: dict[str, int] = {}
    cameras: dict[str, MapCamera] = {}
    for ns in indexed:
        cam_index = stored.cameras[ns] if stored is not None else None
        if cam_index is None or not all(int(s) in poses.get(ns, {}) for s in cam_index.stamps_ns):
            log.warning("%s: %s: stored index does not match the map's poses; reading the map without it", path, ns)
            return load_map(path, use_index=False)
    for ns in sorted(set(desc) | indexed):
        pose_by_stamp = poses.get(ns, {})
        cam_index = stored.cameras[ns] if stored is not None and ns in indexed else None
        by_stamp = one_length(path, ns, desc.get(ns, {}))  # a descriptor of another length: skipped
        stamps = ([int(s) for s in cam_index.stamps_ns] if cam_index is not None else
                  sorted(s for s in by_stamp if s in pose_by_stamp))
        if cam_index is None and len(stamps) != len(by_stamp):
            log.warning("%s: %s: %d descriptors without a map pose ignored", path, ns, len(by_stamp) - len(stamps))
        if not stamps:
            continue
        name = cam_meta.get(ns, {}).get("name") or ns.strip("/").split("/")[-1]
        t = np.array([pose_by_stamp[s][0] for s in stamps], dtype=np.float64)
        q_xyzw = np.array([pose_by_stamp[s][1] for s in stamps], dtype=np.float64).reshape(-1, 4)
        usable = usable_images(path, ns, t.reshape(-1, 3), q_xyzw, None if cam_index is not None else
                               np.stack([by_stamp[s] for s in stamps]))
        if not usable.all():  # a NaN pose, a zero quaternion: skip those images, count them
            if cam_index is not None:  # the stored index's rows are every image: read without it
                return load_map(path, use_index=False)
            skipped[ns] = int((~usable).sum())
            stamps = [s for s, ok in zip(stamps, usable, strict=True) if ok]
            t, q_xyzw = t[usable], q_xyzw[usable]
            if not stamps:
                continue
        cameras[name] = MapCamera(
            name=name,
            namespace=ns,
            stamps_ns=np.array(stamps, dtype=np.int64),
            positions=t,
            quats_wxyz=q_xyzw[:, [3, 0, 1, 2]],
            descriptors=(cam_index.descriptors if cam_index is not None else
                         np.stack([by_stamp[s] for s in stamps]).astype(np.float32, copy=False)),
            world_frame=pose_by_stamp[stamps[0]][2] or "world",
            **_camera_intrinsics(path, cam_meta.get(ns, {})),
            local=_local_map(path, ns, stamps, local_by_ns.get(ns), points_by_ns.get(ns)),
            traversal=traversals_from_runs(runs.get(ns), np.array(stamps, dtype=np.int64)),
            index=cam_index,
        )
    if not cameras:
        why = "; ".join([*(f"camera {ns}: all {n} map images have a pose or descriptor that is not finite"
                           for ns, n in sorted(skipped.items())), *skips.lines()])
        raise MapError(f"{path}: map holds no posed images{' (' + why + ')' if why else ''}", path=path,
                       kind=KIND_CORRUPT if why else KIND_EMPTY)
    skips.report()
    for ns in sorted(set(skipped) - {c.namespace for c in cameras.values()}):
        log.warning("%s: camera %s: all %d map images skipped (pose or descriptor not finite)", path, ns, skipped[ns])
    dims = {c.descriptors.shape[1] for c in cameras.values()}
    if dims != {method.dim}:
        raise MapError(f"{path}: descriptor dimension {sorted(dims)} does not match method {method.method_id} ({method.dim})", path=path)
    meta: dict[str, Any] = dict(checked.record)  # JSON keys parsed
    return MapDB(
        path=path,
        method=method,
        method_id=meta_rec.get("method_id", method.method_id),
        metric=meta_rec.get("metric", method.metric),
        dim=method.dim,
        cameras=cameras,
        meta=meta,
    )


def _camera_intrinsics(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        if "intrinsics" in meta:
            out["model"] = CameraModel.from_dict(meta["intrinsics"])
        ci = meta.get("camera_info")
        if ci:
            out["camera_info"] = CameraInfo(int(ci["width"]), int(ci["height"]), tuple(map(float, ci["k"])),
                                            tuple(map(float, ci["d"])), str(ci.get("distortion_model", "")))
    except (KeyError, TypeError, ValueError, AssertionError) as err:
        raise MapError(f"{path}: camera '{meta.get('name', '?')}' has unreadable intrinsics: {err}", path=path,
                       kind=KIND_CORRUPT) from err
    return out


def _local_map(path: Path, ns: str, stamps: list[int], by_stamp: dict[int, Any] | None,
               points: NDArray[np.float32] | None) -> LocalMap | None:
    """A camera's LocalMap, aligned with its map images; None where the map has none."""
    if not by_stamp or points is None:
        return None
    empty_kp, empty_desc, empty_ids = np.zeros((0, 2), np.float32), np.zeros((0, 128), np.uint8), np.zeros(0, np.int32)
    kps, descs, ids = [], [], []
    extractor = ""
    for s in stamps:
        rec = by_stamp.get(s)
        if rec is None or rec.point_ids.size != len(rec.features):
            kps.append(empty_kp)
            descs.append(empty_desc)
            ids.append(empty_ids)
            continue
        if rec.point_ids.size and (rec.point_ids.max() >= points.shape[0] or rec.point_ids.min() < -1):
            raise MapError(f"{path}: {ns}: local features at stamp {s} name points the map does not hold")
        extractor = extractor or rec.extractor
        kps.append(rec.features.keypoints)
        descs.append(rec.features.descriptors)
        ids.append(rec.point_ids)
    return LocalMap(kps, descs, ids, points, extractor)


def traversal_runs(stamps_ns: NDArray[np.int64], traversal: NDArray[np.int64]) -> list[list[int]]:
    """Run-length form of one camera's traversal ids, for the map metadata: ``[first stamp,
    traversal]`` per run of images of one traversal, in stamp order."""
    st = np.asarray(stamps_ns, np.int64)
    tr = np.asarray(traversal, np.int64)
    order = np.lexsort((tr, st))
    st, tr = st[order], tr[order]
    starts = np.flatnonzero(np.concatenate([[True], tr[1:] != tr[:-1]])) if st.size else np.empty(0, np.int64)
    return [[int(st[i]), int(tr[i])] for i in starts]


def traversals_from_runs(runs: list[list[int]] | None, stamps_ns: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """Each image's traversal id from :func:`traversal_runs` (None without runs: an older map)."""
    if not runs:
        return None
    starts = np.array([r[0] for r in runs], np.int64)
    ids = np.array([r[1] for r in runs], np.int64)
    at = np.searchsorted(starts, stamps_ns, side="right") - 1
    return ids[np.clip(at, 0, len(ids) - 1)]
