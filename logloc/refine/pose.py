"""Absolute camera pose from 2-D–3-D correspondences: RANSAC (P3P) + non-linear refinement.

Points are given in normalised image coordinates (undistorted by the camera model), so every
distortion model goes through the same solver; the error threshold is in pixels of a focal
length ``focal_px``. Two backends: pycolmap's ``estimate_and_refine_absolute_pose`` (the
default, see scripts/bench_refine.py for the measurement behind the choice) and OpenCV's
``solvePnPRansac`` + ``solvePnPRefineLM``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.geometry import FAR_M
from logloc.types import Pose

log = logging.getLogger(__name__)

BACKEND_PYCOLMAP = "pycolmap"
BACKEND_OPENCV = "opencv"
BACKENDS = (BACKEND_PYCOLMAP, BACKEND_OPENCV)
DEFAULT_THRESHOLD_PX = 8.0
DEFAULT_MAX_TRIALS = 2000
_MIN_POINTS = 6


@dataclass(frozen=True)
class PoseEstimate:
    """A RANSAC pose: ``camera_from_world``, inlier mask over the input correspondences and
    the inliers' RMS reprojection error in pixels."""

    camera_from_world: Pose
    inliers: NDArray[np.bool_]
    reprojection_error_px: float

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def reprojection_errors_px(camera_from_world: Pose, xy_norm: NDArray[np.float64],
                           xyz_world: NDArray[np.float64], focal_px: float) -> NDArray[np.float64]:
    """Per-point distance, in pixels of ``focal_px``, between observed and projected points."""
    pc = camera_from_world.transform_points(xyz_world)
    z = pc[:, 2]
    proj = pc[:, :2] / np.where(z > 1e-9, z, np.nan)[:, None]
    err = np.linalg.norm(proj - xy_norm, axis=1) * focal_px
    return np.where(np.isfinite(err), err, np.inf)


def estimate_absolute_pose(
    xy_norm: NDArray[np.float64],
    xyz_world: NDArray[np.float64],
    focal_px: float,
    *,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    backend: str = BACKEND_PYCOLMAP,
    seed: int = 0,
    max_trials: int = DEFAULT_MAX_TRIALS,
) -> PoseEstimate | None:
    """The camera pose that best explains the correspondences, or None (too few points,
    no consensus, a solver that gave no finite pose). ``xy_norm`` (N, 2) normalised
    coordinates, ``xyz_world`` (N, 3); ``max_trials`` bounds the RANSAC hypotheses."""
    xy = np.ascontiguousarray(xy_norm, dtype=np.float64).reshape(-1, 2)
    xyz = np.ascontiguousarray(xyz_world, dtype=np.float64).reshape(-1, 3)
    if xy.shape[0] < _MIN_POINTS:
        return None
    if backend not in BACKENDS:
        raise ValueError(f"unknown absolute pose backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    # Points far from zero (a UTM-like offset: 1e9 m and more) swamp the solver's arithmetic:
    # solve about their median and put the pose back in the world.
    origin = np.median(xyz, axis=0) if np.abs(xyz).max() > FAR_M else np.zeros(3)
    try:
        est = (_pycolmap(xy, xyz - origin, focal_px, threshold_px, seed, max_trials) if backend == BACKEND_PYCOLMAP
               else _opencv(xy, xyz - origin, focal_px, threshold_px, max_trials))
        if est is not None and origin.any():
            est = Pose(est.q_wxyz, est.t_xyz - est.rotation @ origin)
    except ValueError as exc:  # a degenerate solve: NaN or infinite translation
        log.debug("absolute pose gave no finite pose: %s", exc)
        return None
    if est is None:
        return None
    err = reprojection_errors_px(est, xy, xyz, focal_px)
    inl = err <= threshold_px
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float("inf")
    return PoseEstimate(est, inl, rms)


def _pycolmap(xy: NDArray[np.float64], xyz: NDArray[np.float64], focal_px: float, threshold_px: float,
              seed: int, max_trials: int) -> Pose | None:
    import pycolmap  # deferred: ~0.4 s to import; only refinement (--refine) needs it

    # A pinhole camera of the given focal length centred at 0 turns normalised coordinates
    # back into pixels, so the RANSAC threshold is in pixels.
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=2, height=2, params=[focal_px, 0.0, 0.0])
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = float(threshold_px)
    opts.ransac.random_seed = int(seed)
    opts.ransac.min_inlier_ratio = 0.05
    opts.ransac.max_num_trials = int(max_trials)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = False
    ref.refine_extra_params = False
    res = pycolmap.estimate_and_refine_absolute_pose(xy * focal_px, xyz, cam, opts, ref)
    if res is None:
        return None
    rig = res["cam_from_world"]
    q_xyzw = np.asarray(rig.rotation.quat, dtype=np.float64)
    return Pose(q_xyzw[[3, 0, 1, 2]], np.asarray(rig.translation, dtype=np.float64))


def _opencv(xy: NDArray[np.float64], xyz: NDArray[np.float64], focal_px: float, threshold_px: float,
            max_trials: int) -> Pose | None:
    k = np.array([[focal_px, 0, 0], [0, focal_px, 0], [0, 0, 1.0]])
    px = xy * focal_px
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        xyz, px, k, None, iterationsCount=int(max_trials), reprojectionError=float(threshold_px),
        confidence=0.9999, flags=cv2.SOLVEPNP_AP3P)
    if not ok or inl is None or len(inl) < _MIN_POINTS:
        return None
    idx = np.asarray(inl, dtype=np.intp).reshape(-1)
    rvec, tvec = cv2.solvePnPRefineLM(xyz[idx], px[idx], k, None, rvec, tvec)
    rot, _ = cv2.Rodrigues(rvec)
    return Pose.from_rt(rot, tvec.reshape(3))
