"""localize's side of refinement: a query's local features matched to those of its retrieved
map images, lifted to the map's 3-D points, and an absolute pose by RANSAC; covisibility
clusters of the retrieved images (as hloc's ``localize_sfm``) are tried in turn."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from logloc.refine.camera import CameraModel, CameraModelError, camera_model, scaled
from logloc.refine.features import (
    DEFAULT_RATIO,
    LocalFeatures,
    SiftExtractor,
    match_mutual_ratio,
    root_sift,
)
from logloc.refine.map_view import MapImages as MapCamera  # mapdb's MapCamera is one
from logloc.refine.map_view import MapLocalFeatures as LocalMap
from logloc.refine.pose import BACKEND_PYCOLMAP, DEFAULT_THRESHOLD_PX, estimate_absolute_pose
from logloc.types import ImageFrame, Pose

log = logging.getLogger(__name__)

REFINE_AUTO = "auto"
REFINE_NONE = "none"
REFINE_PNP = "pnp"
REFINE_CHOICES = (REFINE_PNP, REFINE_NONE)


@dataclass(frozen=True)
class RefineConfig:
    """How a retrieved pose is refined and when the refined pose is accepted.

    A pose is accepted with at least ``min_inliers`` RANSAC inliers that are at least
    ``min_inlier_ratio`` of the 2-D–3-D correspondences (see README "Refinement" for the
    measurement behind the defaults). ``cluster_overlap``: retrieved map images sharing at
    least this many 3-D points are one covisibility cluster; ``max_clusters`` are tried.
    """

    ratio: float = DEFAULT_RATIO
    threshold_px: float = DEFAULT_THRESHOLD_PX
    min_inliers: int = 12
    min_inlier_ratio: float = 0.2
    cluster_overlap: int = 5
    max_clusters: int = 3
    backend: str = BACKEND_PYCOLMAP


@dataclass(frozen=True)
class RefineOutcome:
    """What refinement gave one query: the accepted ``world_from_camera`` (None: keep the
    retrieval pose), RANSAC inliers, correspondences tried and inlier RMS error (px)."""

    world_from_camera: Pose | None
    inliers: int = 0
    correspondences: int = 0
    reprojection_error_px: float = float("nan")
    reason: str = ""

    @property
    def refined(self) -> bool:
        return self.world_from_camera is not None


def _clusters(local: LocalMap, images: NDArray[np.int64], overlap: int) -> list[list[int]]:
    """Covisibility clusters of retrieved map images (indices into ``images``), in the order
    of their best-ranked member."""
    sets = [set(local.point_ids[int(i)][local.point_ids[int(i)] >= 0].tolist()) for i in images]
    parent = list(range(len(images)))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in range(len(images)):
        for b in range(a + 1, len(images)):
            if len(sets[a] & sets[b]) >= overlap:
                ra, rb = find(a), find(b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for a in range(len(images)):
        groups.setdefault(find(a), []).append(a)
    return sorted(groups.values(), key=lambda g: g[0])


def refine_pose(query: LocalFeatures, model: CameraModel, cam: MapCamera, retrieved: NDArray[np.int64],
                config: RefineConfig) -> RefineOutcome:
    """Refine one query against its retrieved map images (indices into ``cam``, best first)."""
    local = cam.local
    if local is None:
        return RefineOutcome(None, reason="map has no local features")
    if len(query) < 4:
        return RefineOutcome(None, reason="query image has no local features")
    q_desc = root_sift(query.descriptors)
    q_xy = model.undistort(query.keypoints)
    # 2-D–3-D matches per retrieved image: (query keypoint, point id)
    per_image: list[NDArray[np.int64]] = []
    for i in retrieved:
        ids = local.point_ids[int(i)]
        if ids.size == 0:
            per_image.append(np.zeros((0, 2), np.int64))
            continue
        m = match_mutual_ratio(q_desc, root_sift(local.descriptors[int(i)]), config.ratio)
        per_image.append(np.stack([m[:, 0], ids[m[:, 1]]], axis=1).astype(np.int64))
    best: RefineOutcome | None = None
    clusters = _clusters(local, retrieved, config.cluster_overlap)[: config.max_clusters]
    for members in clusters:
        corr = np.concatenate([per_image[a] for a in members])
        if corr.shape[0] == 0:
            continue
        corr = np.unique(corr, axis=0)  # one query keypoint seen by several images: once per point
        est = estimate_absolute_pose(q_xy[corr[:, 0]], local.points[corr[:, 1]].astype(np.float64),
                                     model.focal, threshold_px=config.threshold_px, backend=config.backend)
        if est is None:
            outcome = RefineOutcome(None, 0, int(corr.shape[0]), reason="no pose consensus")
        else:
            outcome = RefineOutcome(est.camera_from_world.inverse(), est.num_inliers, int(corr.shape[0]),
                                    est.reprojection_error_px)
        if best is None or outcome.inliers > best.inliers:
            best = outcome
    if best is None:
        return RefineOutcome(None, reason="no 2-D–3-D matches")
    if best.world_from_camera is None:
        return best
    if best.inliers < config.min_inliers or best.inliers < config.min_inlier_ratio * best.correspondences:
        return RefineOutcome(None, best.inliers, best.correspondences, best.reprojection_error_px,
                             reason="too few inliers")
    return best


class QueryRefiner:
    """Holds each query frame's local features from decoding until its retrieval is known
    (a sequence or two-sided match may come later), then refines it. A query camera without
    usable CameraInfo is said once and keeps retrieval poses."""

    def __init__(self, config: RefineConfig, extractor: SiftExtractor | None = None) -> None:
        self.config = config
        self.extractor = extractor or SiftExtractor()
        self._models: dict[str, CameraModel | None] = {}
        self._held: dict[object, tuple[LocalFeatures, CameraModel]] = {}

    def _model(self, frame: ImageFrame) -> CameraModel | None:
        if frame.camera not in self._models:
            model: CameraModel | None = None
            where = frame.source or frame.topic
            if frame.camera_info is None:
                log.warning("%s: query camera '%s' has no CameraInfo, so its poses are not refined "
                            "(retrieval poses kept)", where, frame.camera)
            else:
                try:
                    model = camera_model(frame.camera_info)
                except CameraModelError as err:
                    log.warning("%s: query camera '%s': %s; its poses are not refined (retrieval poses kept)",
                                where, frame.camera, err)
            self._models[frame.camera] = model
        model = self._models[frame.camera]
        return None if model is None else scaled(model, frame.width, frame.height)

    def add(self, frame: ImageFrame, key: object) -> None:
        model = self._model(frame)
        if model is not None:
            self._held[key] = (self.extractor.extract(frame.image), model)

    def refine(self, key: object, cam: MapCamera, retrieved: NDArray[np.int64]) -> RefineOutcome:
        held = self._held.pop(key, None)
        if held is None:
            return RefineOutcome(None, reason="no camera model")
        feats, model = held
        return refine_pose(feats, model, cam, np.asarray(retrieved, np.int64), self.config)
