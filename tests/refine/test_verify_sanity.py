"""Retrieval verified by local features (re-ranking a deep candidate list) and the checks a
refined pose must pass, on synthetic 2-D–3-D geometry with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.mapdb.mapdb import LocalMap, MapCamera
from logloc.refine.camera import CameraModel
from logloc.refine.features import LocalFeatures, match_batched, match_mutual_ratio, root_sift
from logloc.refine.localizer import RefineConfig, refine_pose
from logloc.refine.sanity import (
    REASON_CLUSTERED,
    REASON_FAR,
    REASON_FEW_INLIERS,
    REASON_NOT_FINITE,
    PoseChecks,
    check_pose,
    map_spacing_m,
)
from logloc.types import Pose

W, H = 640, 480
MODEL = CameraModel("pinhole", W, H, 500.0, 500.0, 319.5, 239.5)


def _rz(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])


def _look(centre: np.ndarray, roll_deg: float = 0.0) -> Pose:
    """world_from_camera looking down +y (world z up), rolled about the optical axis."""
    base = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # camera x, y, z in world
    return Pose.from_rt(base @ _rz(roll_deg), centre)


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = np.stack([rng.uniform(-30, 30, 6000), rng.uniform(8, 14, 6000), rng.uniform(-3, 3, 6000)], axis=1)
    desc = rng.integers(0, 120, (6000, 128)).astype(np.uint8)  # one descriptor per 3-D point
    return pts, desc


def _observe(pose: Pose, pts: np.ndarray, desc: np.ndarray, ids: np.ndarray, rng: np.random.Generator,
             noise: int = 6) -> tuple[LocalFeatures, np.ndarray]:
    pc = pose.inverse().transform_points(pts[ids])
    px, front = MODEL.project(pc)
    ok = front & (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    ids = ids[ok]
    d = np.clip(desc[ids].astype(np.int32) + rng.integers(-noise, noise + 1, (ids.size, 128)), 0, 255)
    return LocalFeatures(px[ok].astype(np.float32), d.astype(np.uint8), np.ones(ids.size, np.float32)), ids


def _map(n: int = 40, spacing: float = 1.5) -> tuple[MapCamera, np.ndarray, np.ndarray]:
    """A straight route of map images along x, each seeing the points in front of it."""
    pts, desc = _scene()
    rng = np.random.default_rng(1)
    kps, descs, pids, poses = [], [], [], []
    for i in range(n):
        pose = _look(np.array([-30 + i * spacing, 0.0, 0.0]))
        feats, ids = _observe(pose, pts, desc, np.arange(pts.shape[0]), rng)
        keep = rng.permutation(len(feats))[:300]
        kps.append(feats.keypoints[keep])
        descs.append(feats.descriptors[keep])
        pids.append(ids[keep].astype(np.int32))
        poses.append(pose)
    cam = MapCamera("cam0", "/cam0", np.arange(n, dtype=np.int64) * 10**8,
                    np.stack([p.t_xyz for p in poses]), np.stack([p.q_wxyz for p in poses]), np.zeros((n, 4), np.float32),
                    model=MODEL, local=LocalMap(kps, descs, pids, pts.astype(np.float32)))
    return cam, pts, desc


def test_batched_matching_equals_one_image_at_a_time() -> None:
    rng = np.random.default_rng(3)
    q = root_sift(rng.integers(0, 200, (300, 128)).astype(np.uint8))
    refs = [root_sift(rng.integers(0, 200, (n, 128)).astype(np.uint8)) for n in (50, 1, 0, 120)]
    refs[3][:40] = q[:40] + 0.001  # some true matches
    offsets = np.concatenate([[0], np.cumsum([r.shape[0] for r in refs])])
    got = match_batched(q, np.concatenate(refs), offsets, 0.85)
    for g, r in zip(got, refs, strict=True):
        assert np.array_equal(g, match_mutual_ratio(q, r, 0.85))
    assert got[3].shape[0] >= 40


@pytest.mark.parametrize("roll", [0.0, 30.0, -90.0])
def test_a_candidate_deep_in_the_list_is_verified_and_refines(roll: float) -> None:
    cam, pts, desc = _map()
    truth = _look(np.array([0.7, 0.4, 0.2]), roll)
    q, _ = _observe(truth, pts, desc, np.arange(pts.shape[0]), np.random.default_rng(5))
    near = int(np.argmin(np.linalg.norm(cam.positions - truth.t_xyz, axis=1)))
    far = [i for i in range(len(cam)) if abs(i - near) > 15]
    retrieved = np.array(far[:10], np.int64)  # retrieval got it wrong (a rolled view)
    candidates = np.array(far[:25] + [near], np.int64)  # the right place, 26th
    out = refine_pose(q, MODEL, cam, retrieved, RefineConfig(verify_k=30), candidates)
    assert out.refined, out.reason
    assert out.verified >= 1 and abs(out.best_candidate - near) <= 2
    assert out.world_from_camera is not None
    assert np.linalg.norm(out.world_from_camera.t_xyz - truth.t_xyz) < 0.05
    # without the deeper candidates there is nothing to verify and the retrieved ones fail
    alone = refine_pose(q, MODEL, cam, retrieved, RefineConfig(verify_k=0))
    assert not alone.refined


def test_a_pose_far_from_the_images_it_came_from_is_rejected() -> None:
    cam, pts, desc = _map()
    truth = _look(np.array([0.7, 0.4, 0.2]))
    q, _ = _observe(truth, pts, desc, np.arange(pts.shape[0]), np.random.default_rng(5))
    # the map says its images were 40 m above where their points put them: the bound is
    # max(10 x 1.5 m spacing, 0.5 x ~41 m scene depth) ~ 20.5 m
    moved = MapCamera(cam.name, cam.namespace, cam.stamps_ns, cam.positions + [0.0, 0.0, 40.0], cam.quats_wxyz,
                      cam.descriptors, model=MODEL, local=cam.local)
    near = int(np.argmin(np.linalg.norm(cam.positions - truth.t_xyz, axis=1)))
    config = RefineConfig(checks=PoseChecks(depth_factor=0.5))
    out = refine_pose(q, MODEL, moved, np.array([near], np.int64), config)
    assert not out.refined and out.rejected and out.reason == REASON_FAR
    assert 39 < out.distance_m < 41
    assert out.inliers > 100  # a pose with every other check passed
    assert refine_pose(q, MODEL, cam, np.array([near], np.int64), config).refined


def _good_pixels(n: int = 60) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.stack([rng.uniform(0, W, n), rng.uniform(0, H, n)], axis=1)


def _check(pose: Pose | None, **kw: object) -> str:
    args: dict[str, object] = {"inliers": 60, "correspondences": 100, "rms_px": 1.5, "threshold_px": 8.0,
                               "inlier_pixels": _good_pixels(), "longer_side": W,
                               "reference_centres": np.zeros((1, 3)), "bound_m": 5.0, "checks": PoseChecks()}
    args.update(kw)
    return check_pose(pose, **args)[0]  # type: ignore[arg-type]


def test_checks_accept_a_sound_pose_and_name_what_is_wrong() -> None:
    ok = Pose.from_rt(np.eye(3), np.array([1.0, 0, 0]))
    assert _check(ok) == ""
    assert _check(None) == REASON_NOT_FINITE
    assert _check(ok, inliers=8) == REASON_FEW_INLIERS
    assert _check(ok, inlier_pixels=np.stack([np.linspace(0, W, 60), np.full(60, 200.0)], axis=1)) == REASON_CLUSTERED
    assert _check(ok, rms_px=6.5) != ""
    far = Pose.from_rt(np.eye(3), np.array([4.5e14, 0, 0]))
    assert _check(far) == REASON_FAR


def test_map_spacing_ignores_standing_still() -> None:
    pos = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 0], [3.5, 0, 0.0]])
    assert map_spacing_m(pos) == pytest.approx(1.0)
    assert map_spacing_m(pos[:1]) == 0.0
