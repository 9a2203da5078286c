"""build-map's side of refinement: per map frame its local features, lifted to 3-D where the
log has the camera's depth stream; each map camera's model from its CameraInfo."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import LoglocError
from logloc.geometry import is_far
from logloc.io import msg as _msg
from logloc.io.images import decode_depth
from logloc.refine.camera import CameraModel, CameraModelError, camera_model, scaled
from logloc.refine.features import SiftExtractor
from logloc.refine.store import FeatureRecord, camera_record
from logloc.refine.triangulate import lift_depth
from logloc.types import ImageFrame, Pose

log = logging.getLogger(__name__)

LOCAL_FEATURES_NONE = "none"
LOCAL_FEATURES_SIFT = "sift"
LOCAL_FEATURE_CHOICES = (LOCAL_FEATURES_SIFT, LOCAL_FEATURES_NONE)
_DEPTH_WAIT_NS = 2_000_000_000  # how far a depth image may trail or lead its colour image
# RGB-D drivers stamp depth and colour separately: a Kinect-class camera's are up to ~16 ms
# apart at 30 Hz, so a depth image pairs with the colour image nearest it within 20 ms.
DEFAULT_DEPTH_TOLERANCE_NS = 20_000_000


class _DepthStream:
    """Depth images of one camera read alongside its colour frames (both in log-time order),
    keeping only the few within the pairing wait in memory. Pairing is one to one: a depth
    image pairs with at most one colour frame, the nearest by stamp within the tolerance;
    the counts of paired and unpaired frames are kept."""

    def __init__(self, messages: Iterator[Any], tolerance_ns: int = DEFAULT_DEPTH_TOLERANCE_NS) -> None:
        self._it = messages
        self.tolerance_ns = int(tolerance_ns)
        self._buf: dict[int, tuple[int, Any]] = {}  # stamp -> (log time, raw message)
        self._last_log_ns = -(2**62)
        self._done = False
        self.depth_seen = 0
        self.paired = 0
        self.colour_unpaired = 0

    def _read_until(self, log_time_ns: int | None) -> None:
        while not self._done and (log_time_ns is None or self._last_log_ns <= log_time_ns + _DEPTH_WAIT_NS):
            raw = next(self._it, None)
            if raw is None:
                self._done = True
                break
            self._last_log_ns = raw.log_time_ns
            st = _msg.header_stamp_ns(raw.decoded) or raw.log_time_ns
            if int(st) not in self._buf:
                self.depth_seen += 1
            self._buf[int(st)] = (raw.log_time_ns, raw)

    @property
    def depth_unpaired(self) -> int:
        return self.depth_seen - self.paired

    def drain(self) -> None:
        """Read the rest of the stream, so that the unpaired depth count is complete."""
        self._read_until(None)

    def at(self, stamp_ns: int, log_time_ns: int) -> tuple[NDArray[np.float32], str] | None:
        """The depth image (metres) nearest the stamp within the tolerance and its frame_id."""
        self._read_until(log_time_ns)
        for s in [s for s, (t, _) in self._buf.items() if t < log_time_ns - _DEPTH_WAIT_NS]:
            del self._buf[s]
        best = min(self._buf, key=lambda s: (abs(s - stamp_ns), s)) if self._buf else None
        if best is None or abs(best - stamp_ns) > self.tolerance_ns:
            self.colour_unpaired += 1
            return None
        raw = self._buf.pop(best)[1]  # one to one: a depth image pairs once
        self.paired += 1
        try:
            return decode_depth(raw.canonical_type, raw.decoded), _msg.frame_id(raw.decoded)
        except LoglocError as err:
            log.warning("%s: depth image at %d ns not used: %s", raw.topic, best, err)
            return None


class MapFeatureExtractor:
    """Local features of map frames; a camera without usable CameraInfo is left out (its map
    is retrieval-only), said once on stderr through the log."""

    def __init__(self, lg: Any, cams: Sequence[Any], *, start_ns: int | None = None, end_ns: int | None = None,
                 extractor: SiftExtractor | None = None, use_depth: bool = True,
                 depth_tolerance_ns: int = DEFAULT_DEPTH_TOLERANCE_NS) -> None:
        self.extractor = extractor or SiftExtractor()
        self._lg = lg
        self._cams = {c.name: c for c in cams}
        self._models: dict[str, CameraModel | None] = {}
        self._infos: dict[str, Any] = {}
        self._scaled: dict[str, CameraModel] = {}
        self._depth: dict[str, _DepthStream] = {}
        self._use_depth = use_depth
        self._depth_tolerance_ns = int(depth_tolerance_ns)
        self._unregistered: set[str] = set()
        self._said_pairing: set[str] = set()
        self._window = (None if start_ns is None else start_ns - _DEPTH_WAIT_NS,
                        None if end_ns is None else end_ns + _DEPTH_WAIT_NS)

    def _model(self, frame: ImageFrame) -> CameraModel | None:
        if frame.camera not in self._models:
            info = frame.camera_info
            model: CameraModel | None = None
            if info is None:
                log.warning("%s: map camera '%s' has no CameraInfo, so its map is retrieval-only "
                            "(no local features)", frame.source or frame.topic, frame.camera)
            else:
                try:
                    model = camera_model(info)
                except CameraModelError as err:
                    log.warning("%s: map camera '%s': %s; its map is retrieval-only", frame.source or frame.topic,
                                frame.camera, err)
            self._models[frame.camera] = model
            self._infos[frame.camera] = info
            cam = self._cams.get(frame.camera)
            if model is not None and self._use_depth and cam is not None and cam.depth_topic:
                self._depth[frame.camera] = _DepthStream(
                    iter(self._lg.messages([cam.depth_topic], *self._window)), self._depth_tolerance_ns)
        model = self._models[frame.camera]
        if model is None:
            return None
        # the model at the image's own size, fixed by the camera's first frame
        return self._scaled.setdefault(frame.camera, scaled(model, frame.width, frame.height))

    def record(self, frame: ImageFrame) -> FeatureRecord | None:
        """The frame's features (with depth points where its depth image has them), or None
        when its camera has no usable CameraInfo."""
        model = self._model(frame)
        if model is None or frame.world_from_camera is None:
            return None
        feats = self.extractor.extract(frame.image)
        depth_pts = np.zeros((0, 3), np.float32)
        stream = self._depth.get(frame.camera)
        if stream is not None and len(feats):
            got = stream.at(frame.stamp_ns, frame.log_time_ns)
            if got is not None and self._registered(frame, got[1]):
                pose = frame.world_from_camera
                if is_far(pose.t_xyz):  # float32 holds them only about the camera (store.FeatureRecord)
                    pose = Pose(pose.q_wxyz, np.zeros(3))
                depth_pts = lift_depth(model, pose, feats.keypoints, got[0])
        return FeatureRecord(frame.stamp_ns, frame.frame_id, frame.topic, self.extractor.name, feats,
                             np.zeros(0, np.int32), depth_pts)

    def _registered(self, frame: ImageFrame, depth_frame_id: str) -> bool:
        """Whether a depth image is registered to the colour camera: lifting keypoints with
        the colour intrinsics needs depth in the colour camera's frame (a driver's
        ``aligned_depth_to_color`` / ``depth_registered`` stream). Depth in another optical
        frame (raw depth of a stereo or ToF sensor beside the colour camera) is not used: the
        camera's points are triangulated instead, said once."""
        if not depth_frame_id or not frame.frame_id or depth_frame_id == frame.frame_id:
            return True
        if frame.camera not in self._unregistered:
            self._unregistered.add(frame.camera)
            log.warning("%s: depth of map camera '%s' is in frame '%s', not the colour image's '%s' (not "
                        "registered to it), so its map points are triangulated, not lifted from depth",
                        frame.source or frame.topic, frame.camera, depth_frame_id, frame.frame_id)
        return False

    def model_of(self, name: str) -> CameraModel | None:
        """The camera's model at its images' size (None: retrieval-only or not seen)."""
        return self._scaled.get(name)

    def depth_pairing(self, name: str) -> dict[str, int] | None:
        """How a camera's depth paired with its colour frames (None: no depth stream): colour
        frames paired, colour frames without depth, depth frames without colour, tolerance.
        Said on stderr through the log when frames went unpaired."""
        stream = self._depth.get(name)
        if stream is None:
            return None
        stream.drain()
        if name in self._said_pairing:
            return None
        self._said_pairing.add(name)
        out = {"paired": stream.paired, "colour_unpaired": stream.colour_unpaired,
               "depth_unpaired": stream.depth_unpaired, "tolerance_ns": stream.tolerance_ns}
        if not (stream.colour_unpaired or stream.depth_unpaired):
            log.info("map camera '%s': all %d colour frames paired with depth within %.0f ms", name, stream.paired,
                     stream.tolerance_ns / 1e6)
        else:
            log.warning("map camera '%s': %d colour frames paired with depth within %.0f ms; %d colour frames "
                        "without depth, %d depth frames without a colour frame", name, stream.paired,
                        stream.tolerance_ns / 1e6, stream.colour_unpaired, stream.depth_unpaired)
        return out

    def camera_meta(self, name: str) -> dict[str, Any]:
        """Metadata of a camera's intrinsics for the map's ``cameras`` record (called once
        per camera when its frames are done: the depth pairing is said then)."""
        self.depth_pairing(name)
        return camera_record(self._scaled.get(name), self._infos.get(name))
