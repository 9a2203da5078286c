"""Correspondences: exact from depth + poses, SIFT + RANSAC, nearest reference by pose."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.synth import World, build_world, camera_info, render_frame
from logloc.synth.traversal import camera_pose_at
from logloc.training.correspondence import (
    PosedImage,
    depth_correspondences,
    make_pairs,
    nearest_reference,
    scale_intrinsics,
    sift_correspondences,
)
from logloc.types import Pose


@pytest.fixture(scope="module")
def world() -> World:
    return build_world(0)


def _view(world: World, s: float, cond: str, lateral: float = -1.75, yaw: float = 0.0
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Pose]:
    pose = camera_pose_at(world, s, lateral, yaw)
    rgb, labels, depth = render_frame(world, pose, camera_info(320, 240), cond)
    return rgb, labels, depth, pose


def _at(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    xi = np.clip(np.rint(xy[:, 0]).astype(int), 0, img.shape[1] - 1)
    yi = np.clip(np.rint(xy[:, 1]).astype(int), 0, img.shape[0] - 1)
    return img[yi, xi]


def test_same_pose_maps_every_pixel_to_itself(world: World) -> None:
    _, _, depth, pose = _view(world, 80.0, "overcast")
    k = camera_info(320, 240).k_matrix
    c = depth_correspondences(depth, k, pose, depth, k, pose, stride=4)
    assert len(c) == (240 // 4) * (320 // 4)
    assert np.allclose(c.xy_ref, c.xy_tgt)


def test_exact_correspondences_land_on_the_same_class(world: World) -> None:
    _, lab_r, dep_r, pose_r = _view(world, 100.0, "overcast")
    _, lab_t, dep_t, pose_t = _view(world, 102.5, "night", lateral=-0.5, yaw=3.0)
    k = camera_info(320, 240).k_matrix
    c = depth_correspondences(dep_r, k, pose_r, dep_t, k, pose_t, stride=2)
    assert len(c) > 5000
    assert not np.allclose(c.xy_ref, c.xy_tgt)
    agree = np.mean(_at(lab_r, c.xy_ref) == _at(lab_t, c.xy_tgt))
    assert agree > 0.97


def test_occluded_points_are_dropped(world: World) -> None:
    _, _, dep_r, pose_r = _view(world, 100.0, "overcast")
    k = camera_info(320, 240).k_matrix
    wall = np.full_like(dep_r, 1.0)  # something right in front of the target camera
    assert len(depth_correspondences(dep_r, k, pose_r, wall, k, pose_r, far=False)) == 0


def test_sift_matches_agree_with_exact_geometry(world: World) -> None:
    rgb_r, _, dep_r, pose_r = _view(world, 140.0, "overcast")
    rgb_t, _, dep_t, pose_t = _view(world, 141.5, "sunny", lateral=-1.0, yaw=2.0)
    k = camera_info(320, 240).k_matrix
    sift = sift_correspondences(rgb_r, rgb_t)
    assert len(sift) >= 12 and sift.source == "sift"
    # Compare each match with where depth + poses send the reference pixel.
    exact = depth_correspondences(dep_r, k, pose_r, dep_t, k, pose_t, stride=1)
    lut = {(int(x), int(y)): xy for (x, y), xy in zip(exact.xy_ref, exact.xy_tgt, strict=True)}
    errs = [np.hypot(*(lut[key] - t)) for r, t in zip(sift.xy_ref, sift.xy_tgt, strict=True)
            if (key := (int(round(r[0])), int(round(r[1])))) in lut]
    assert len(errs) >= 10
    assert np.median(errs) < 3.0


def test_sift_finds_nothing_between_unrelated_images() -> None:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    b = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    assert len(sift_correspondences(a, b)) == 0


def test_nearest_reference_respects_distance_and_heading() -> None:
    def pose(x: float, yaw_deg: float) -> Pose:
        a = np.radians(yaw_deg)
        # optical axis (z) along (cos a, sin a, 0) in the world
        r = np.array([[np.sin(a), 0, np.cos(a)], [-np.cos(a), 0, np.sin(a)], [0, -1, 0]])
        return Pose.from_rt(r, [x, 0, 0])

    refs = [pose(0, 0), pose(3, 180), pose(4, 10), pose(20, 0)]
    assert nearest_reference(pose(3, 0), refs) == 2  # 1 is nearer but faces the other way
    assert nearest_reference(pose(50, 0), refs) is None


def test_scaled_intrinsics_project_consistently() -> None:
    k = camera_info(320, 240).k_matrix
    k2 = scale_intrinsics(k, (320, 240), (160, 120))
    p = np.array([1.0, -0.5, 4.0])
    u1 = (k @ p)[:2] / p[2]
    u2 = (k2 @ p)[:2] / p[2]
    assert np.allclose((u1 + 0.5) / 2 - 0.5, u2)


def test_make_pairs_methods(world: World) -> None:
    rgb_r, lab_r, dep_r, pose_r = _view(world, 140.0, "overcast")
    rgb_t, lab_t, dep_t, pose_t = _view(world, 141.0, "sunny", lateral=-1.0)
    k = camera_info(320, 240).k_matrix
    ref = PosedImage(rgb_r, lab_r, dep_r, pose_r, k, "map", 0, True)
    tgt = PosedImage(rgb_t, lab_t, None, pose_t, k, "query", 0, True)
    same_traversal = PosedImage(rgb_t, lab_t, dep_t, pose_t, k, "map", 1, True)
    with pytest.raises(UsageError, match="depth correspondences need depth"):
        make_pairs([ref], [tgt], method="depth")
    pairs = make_pairs([ref], [tgt])  # no depth on the target: falls back to SIFT
    assert len(pairs) == 1 and pairs[0].corr.source == "sift"
    assert make_pairs([ref], [same_traversal]) == []
    with pytest.raises(UsageError, match="auto, depth, sift"):
        make_pairs([ref], [tgt], method="flow")


def test_alignment_recovers_a_known_shift_and_scale() -> None:
    import cv2

    from logloc.training.correspondence import alignment_correspondences

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (64, 96)).astype(np.uint8), (5, 5), 0)
    img = np.dstack([base] * 3)
    c = np.array([47.5, 31.5])
    for s, tx, ty in ((1.0, 0.0, 0.0), (1.06, 3.0, -2.0), (0.94, -5.0, 1.0)):
        m = np.array([[s, 0, (1 - s) * c[0] + tx], [0, s, (1 - s) * c[1] + ty]])
        tgt = cv2.warpAffine(img, m, (96, 64), borderMode=cv2.BORDER_REFLECT)
        # a change of condition: darker, less contrast, noisier
        tgt = np.clip(tgt * 0.6 + 40 + rng.normal(0, 4, tgt.shape), 0, 255).astype(np.uint8)
        corr, score = alignment_correspondences(img, tgt)
        assert score > 0.5 and len(corr) > 1000 and corr.source == "align"
        true = corr.xy_ref * s + (1 - s) * c + np.array([tx, ty])
        assert np.abs(corr.xy_tgt - true).mean() < 0.6
        assert (corr.xy_tgt >= 0).all() and (corr.xy_tgt[:, 0] <= 95).all()


def test_alignment_refuses_unrelated_or_blank_images() -> None:
    from logloc.training.correspondence import alignment_correspondences

    rng = np.random.default_rng(1)
    a = rng.integers(0, 255, (64, 96, 3)).astype(np.uint8)
    b = rng.integers(0, 255, (64, 96, 3)).astype(np.uint8)
    corr, score = alignment_correspondences(a, b)
    assert len(corr) == 0 and score < 0.25
    blank = np.full((64, 96, 3), 30, np.uint8)
    assert len(alignment_correspondences(blank, a)[0]) == 0
    with pytest.raises(UsageError, match="one size"):
        alignment_correspondences(a, b[:32])
