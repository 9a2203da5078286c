"""localize's side of refinement: a query's local features matched to those of its retrieved
map images, lifted to the map's 3-D points, and an absolute pose by RANSAC; covisibility
clusters of the retrieved images (as hloc's ``localize_sfm``) are tried in turn."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.refine.camera import CameraModel, CameraModelError, camera_model, scaled
from logloc.refine.features import (
    DEFAULT_RATIO,
    LocalFeatures,
    SiftExtractor,
    match_batched,
    root_sift,
)
from logloc.refine.map_view import MapImages as MapCamera  # mapdb's MapCamera is one
from logloc.refine.map_view import MapLocalFeatures as LocalMap
from logloc.refine.pose import (
    BACKEND_PYCOLMAP,
    DEFAULT_THRESHOLD_PX,
    PoseEstimate,
    estimate_absolute_pose,
)
from logloc.refine.sanity import (
    PoseChecks,
    check_pose,
    distance_bound_m,
    map_spacing_m,
    scene_depth_m,
)
from logloc.types import ImageFrame, Pose

log = logging.getLogger(__name__)

REFINE_AUTO = "auto"
REFINE_NONE = "none"
REFINE_PNP = "pnp"
REFINE_CHOICES = (REFINE_PNP, REFINE_NONE)


@dataclass(frozen=True)
class RefineConfig:
    """How a retrieved pose is refined and when the refined pose is accepted.

    Retrieval verified by local features (as hierarchical localization): the query's
    features are matched (mutual nearest neighbour + ratio test, one matrix product) to those
    of its ``verify_k`` best global candidates, each candidate's matches verified by RANSAC
    (``verify_trials`` hypotheses) and the candidates re-ranked by verified inliers; those with
    at least ``min_verified_inliers`` are verified, and the best ``refine_k`` of them refine
    the pose. With none verified, the ``--top-k`` retrieved images are refined from as before
    verification existed. ``cluster_overlap``: images sharing at least this many 3-D points
    are one covisibility cluster; ``max_clusters`` are tried, the pose with most inliers
    kept. ``checks`` decide whether the pose is believed (logloc.refine.sanity); a pose that
    fails them is not written (the retrieval pose is) and is flagged with its reason.
    """

    ratio: float = DEFAULT_RATIO
    threshold_px: float = DEFAULT_THRESHOLD_PX
    cluster_overlap: int = 5
    max_clusters: int = 3
    backend: str = BACKEND_PYCOLMAP
    verify_k: int = 30
    min_verified_inliers: int = 8
    verify_trials: int = 300
    refine_k: int = 5
    checks: PoseChecks = field(default_factory=PoseChecks)

    def validate(self) -> None:
        if self.verify_k < 0:
            raise UsageError(f"verification candidates must be >= 0, got {self.verify_k}")
        if self.refine_k < 1:
            raise UsageError(f"refine_k must be >= 1, got {self.refine_k}")


@dataclass(frozen=True)
class RefineOutcome:
    """What refinement gave one query: the accepted ``world_from_camera`` (None: keep the
    retrieval pose), RANSAC inliers, correspondences tried and inlier RMS error (px).
    ``rejected``: a pose was estimated and not believed (``reason`` says why); ``verified``:
    candidates verified by local features; ``best_candidate``: the map image (index) with
    most verified inliers, -1 for none; ``distance_m``: from the estimated camera to the
    nearest map image it was refined from."""

    world_from_camera: Pose | None
    inliers: int = 0
    correspondences: int = 0
    reprojection_error_px: float = float("nan")
    reason: str = ""
    rejected: bool = False
    verified: int = 0
    best_candidate: int = -1
    distance_m: float = float("nan")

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


def _candidates(retrieved: NDArray[np.int64], extra: NDArray[np.int64] | None, verify_k: int) -> NDArray[np.int64]:
    """The retrieved images, then further global candidates, ``verify_k`` (or the retrieved
    ones if more) in all, each once."""
    out = [int(i) for i in retrieved]
    seen = set(out)
    for i in ([] if extra is None else extra.tolist()):
        if len(out) >= max(verify_k, len(retrieved)):
            break
        if int(i) not in seen:
            seen.add(int(i))
            out.append(int(i))
    return np.asarray(out, np.int64)


def refine_pose(query: LocalFeatures, model: CameraModel, cam: MapCamera, retrieved: NDArray[np.int64],
                config: RefineConfig, candidates: NDArray[np.int64] | None = None,
                spacing_m: float | None = None) -> RefineOutcome:
    """Refine one query against its retrieved map images (indices into ``cam``, best first),
    verifying them and ``candidates`` (further global candidates, best first) first."""
    local = cam.local
    if local is None:
        return RefineOutcome(None, reason="map has no local features")
    if len(query) < 4:
        return RefineOutcome(None, reason="query image has no local features")
    cands = _candidates(retrieved, candidates, config.verify_k)
    q_desc = root_sift(query.descriptors)
    q_xy = model.undistort(query.keypoints)
    counts = np.array([local.point_ids[int(i)].size for i in cands], np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    stacked = (root_sift(np.concatenate([local.descriptors[int(i)] for i in cands]))
               if offsets[-1] else np.zeros((0, 128), np.float32))
    matches = match_batched(q_desc, stacked, offsets, config.ratio)
    # 2-D–3-D matches per candidate: (query keypoint, point id)
    per_image = [np.stack([m[:, 0], local.point_ids[int(i)][m[:, 1]]], axis=1).astype(np.int64)
                 for i, m in zip(cands, matches, strict=True)]
    verified: list[tuple[int, int]] = []  # (inliers, position in cands)
    for a, corr in enumerate(per_image):
        if corr.shape[0] < config.min_verified_inliers:
            continue
        est = estimate_absolute_pose(q_xy[corr[:, 0]], local.points[corr[:, 1]].astype(np.float64), model.focal,
                                     threshold_px=config.threshold_px, backend=config.backend,
                                     max_trials=config.verify_trials)
        if est is not None and est.num_inliers >= config.min_verified_inliers:
            verified.append((est.num_inliers, a))
    verified.sort(key=lambda v: (-v[0], v[1]))
    if verified:
        members = np.array([a for _, a in verified[: config.refine_k]], np.int64)
    else:  # nothing verified: the retrieved images, as before verification
        members = np.arange(len(retrieved), dtype=np.int64)
    best: tuple[RefineOutcome, list[int], PoseEstimate | None, NDArray[np.int64]] | None = None
    for group in _clusters(local, cands[members], config.cluster_overlap)[: config.max_clusters]:
        ids = [int(members[g]) for g in group]
        corr = np.concatenate([per_image[a] for a in ids])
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
        if best is None or outcome.inliers > best[0].inliers:
            best = (outcome, ids, est, corr)
    n_ver = len(verified)
    top = int(cands[verified[0][1]]) if verified else -1
    if best is None:
        return RefineOutcome(None, reason="no 2-D–3-D matches", verified=n_ver, best_candidate=top)
    outcome, ids, est, corr = best
    if est is None or outcome.world_from_camera is None:
        return dataclasses.replace(outcome, verified=n_ver, best_candidate=top)
    centres = cam.positions[cands[ids]]
    if spacing_m is None:
        spacing_m = map_spacing_m(cam.positions)
    depths = [scene_depth_m(cam.positions[int(cands[a])], local.points[local.point_ids[int(cands[a])]])
              for a in ids]
    reason, dist = check_pose(
        outcome.world_from_camera, inliers=outcome.inliers, correspondences=outcome.correspondences,
        rms_px=outcome.reprojection_error_px, threshold_px=config.threshold_px,
        inlier_pixels=query.keypoints[corr[est.inliers, 0]].astype(np.float64),
        longer_side=max(model.width, model.height), reference_centres=centres,
        bound_m=distance_bound_m(spacing_m, depths, config.checks), checks=config.checks)
    if reason:
        return RefineOutcome(None, outcome.inliers, outcome.correspondences, outcome.reprojection_error_px,
                             reason=reason, rejected=True, verified=n_ver, best_candidate=top, distance_m=dist)
    return dataclasses.replace(outcome, verified=n_ver, best_candidate=top, distance_m=dist)


class QueryRefiner:
    """Holds each query frame's local features from decoding until its retrieval is known
    (a sequence or two-sided match may come later), then refines it. A query camera without
    usable CameraInfo is said once and keeps retrieval poses."""

    def __init__(self, config: RefineConfig, extractor: SiftExtractor | None = None) -> None:
        self.config = config
        self.extractor = extractor or SiftExtractor()
        self._models: dict[str, CameraModel | None] = {}
        self._held: dict[object, tuple[LocalFeatures, CameraModel]] = {}
        self._spacing: dict[int, float] = {}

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

    def refine(self, key: object, cam: MapCamera, retrieved: NDArray[np.int64],
               candidates: NDArray[np.int64] | None = None) -> RefineOutcome:
        """Refine a held query from its retrieved map images and further global candidates
        (``candidates``, best first; see RefineConfig.verify_k)."""
        held = self._held.pop(key, None)
        if held is None:
            return RefineOutcome(None, reason="no camera model")
        feats, model = held
        if id(cam) not in self._spacing:
            self._spacing[id(cam)] = map_spacing_m(cam.positions)
        return refine_pose(feats, model, cam, np.asarray(retrieved, np.int64), self.config,
                           None if candidates is None else np.asarray(candidates, np.int64), self._spacing[id(cam)])
