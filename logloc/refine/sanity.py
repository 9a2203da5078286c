"""When a refined pose is believed: finite, enough well-spread inliers, a sensible
reprojection error and inlier ratio, and near the map images it was refined from, by a
bound that follows from the map's own scale (its image spacing and scene depth)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from logloc.types import Pose

REASON_NOT_FINITE = "pose not finite"
REASON_FEW_INLIERS = "too few inliers"
REASON_LOW_RATIO = "inlier ratio too low"
REASON_CLUSTERED = "inliers not spread over the image"
REASON_REPROJECTION = "reprojection error too large"
REASON_FAR = "too far from the map images it was refined from"


@dataclass(frozen=True)
class PoseChecks:
    """Thresholds of :func:`check_pose`.

    ``min_inliers`` RANSAC inliers that are at least ``min_inlier_ratio`` of the 2-D–3-D
    correspondences; ``min_spread``: the inliers' standard deviation along their narrowest
    direction, as a share of the image's longer side (a pose from points on a line or in one
    corner is ill-conditioned); ``max_rms_share``: the inliers' RMS reprojection error at most
    this share of the RANSAC threshold (a consensus of random matches spreads evenly up to
    the threshold, a true one sits well inside it); the camera centre within
    ``max(spacing_factor x the map's median image spacing, depth_factor x the median scene
    depth of the map images it was refined from)`` of the nearest of those images.
    """

    min_inliers: int = 12
    min_inlier_ratio: float = 0.2
    min_spread: float = 0.02
    max_rms_share: float = 0.6
    spacing_factor: float = 10.0
    depth_factor: float = 1.0


def map_spacing_m(positions: NDArray[np.float64]) -> float:
    """Median distance between consecutive map images that moved (0 for a map that never
    moved, or of one image)."""
    if positions.shape[0] < 2:
        return 0.0
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    steps = steps[np.isfinite(steps) & (steps > 1e-6)]
    return float(np.median(steps)) if steps.size else 0.0


def scene_depth_m(centre: NDArray[np.float64], points: NDArray[np.float32]) -> float:
    """Median distance from a map image's centre to the 3-D points it observes (NaN: none)."""
    if points.shape[0] == 0:
        return float("nan")
    d = np.linalg.norm(points.astype(np.float64) - centre[None], axis=1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else float("nan")


def spread(keypoints: NDArray[np.float64], longer_side: int) -> float:
    """Standard deviation of image points along their narrowest direction, as a share of
    the image's longer side."""
    if keypoints.shape[0] < 3 or longer_side <= 0:
        return 0.0
    c = np.cov(keypoints.astype(np.float64).T)
    lo = float(np.linalg.eigvalsh(c)[0])
    return math.sqrt(max(lo, 0.0)) / float(longer_side)


def check_pose(
    world_from_camera: Pose | None, *, inliers: int, correspondences: int, rms_px: float, threshold_px: float,
    inlier_pixels: NDArray[np.float64], longer_side: int, reference_centres: NDArray[np.float64],
    bound_m: float, checks: PoseChecks,
) -> tuple[str, float]:
    """('' or the first reason the pose is not believed, distance in metres to the nearest
    reference centre)."""
    if world_from_camera is None or not (np.isfinite(world_from_camera.t_xyz).all()
                                         and np.isfinite(world_from_camera.q_wxyz).all()):
        return REASON_NOT_FINITE, float("nan")
    dist = float("nan")
    if reference_centres.shape[0]:
        dist = float(np.min(np.linalg.norm(reference_centres - world_from_camera.t_xyz[None], axis=1)))
    if inliers < checks.min_inliers:
        return REASON_FEW_INLIERS, dist
    if inliers < checks.min_inlier_ratio * correspondences:
        return REASON_LOW_RATIO, dist
    if spread(inlier_pixels, longer_side) < checks.min_spread:
        return REASON_CLUSTERED, dist
    if not math.isfinite(rms_px) or rms_px > checks.max_rms_share * threshold_px:
        return REASON_REPROJECTION, dist
    if not math.isfinite(dist) or dist > bound_m:
        return REASON_FAR, dist
    return "", dist


def distance_bound_m(spacing_m: float, depths_m: list[float], checks: PoseChecks) -> float:
    """The farthest a refined camera may be from the map images it was refined from."""
    finite = [d for d in depths_m if math.isfinite(d)]
    depth = float(np.median(finite)) if finite else 0.0
    return max(checks.spacing_factor * spacing_m, checks.depth_factor * depth)
