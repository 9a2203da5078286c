"""Known-geometry tests of the refinement stage: camera models, PnP, triangulation."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.refine.camera import CameraModelError, camera_model, scaled
from logloc.refine.features import LocalFeatures
from logloc.refine.pose import BACKENDS, estimate_absolute_pose
from logloc.refine.triangulate import (
    MapImage,
    TriangulationConfig,
    lift_depth,
    reconstruct,
    triangulate_views,
)
from logloc.types import CameraInfo, Pose

K = (400.0, 0.0, 319.5, 0.0, 410.0, 239.5, 0.0, 0.0, 1.0)


def _yaw(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.mark.parametrize(("model", "d"), [
    ("plumb_bob", (-0.28, 0.09, 0.001, -0.0015, -0.012)),
    ("rational_polynomial", (0.4, -0.1, 0.001, 0.002, 0.01, 0.7, -0.05, 0.02)),
    ("equidistant", (-0.02, 0.01, -0.004, 0.001)),
    ("fisheye", (0.05, -0.01, 0.002, 0.0)),
])
def test_distortion_round_trips(model: str, d: tuple[float, ...]) -> None:
    cam = camera_model(CameraInfo(640, 480, K, d, model))
    assert cam.distorted
    rng = np.random.default_rng(1)
    xy = rng.uniform([-0.7, -0.5], [0.7, 0.5], (500, 2))
    px = cam.distort(xy)
    assert not np.allclose(px, camera_model(CameraInfo(640, 480, K)).distort(xy), atol=1.0)  # distortion acts
    back = cam.undistort(px)
    np.testing.assert_allclose(back, xy, atol=1e-6)


def test_camera_info_checks() -> None:
    with pytest.raises(CameraModelError, match="intrinsics"):
        camera_model(CameraInfo(640, 480, (0.0,) * 9, (0.0,) * 5, "plumb_bob"))
    with pytest.raises(CameraModelError, match="unknown distortion model"):
        camera_model(CameraInfo(640, 480, K, (0.1,), "double_sphere"))
    cam = camera_model(CameraInfo(640, 480, K, (0.0,) * 5, "plumb_bob"))
    assert cam.model == "pinhole" and not cam.distorted
    half = scaled(cam, 320, 240)
    np.testing.assert_allclose(half.undistort([[159.5, 119.5]]), cam.undistort([[319.5, 239.5]]), atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_pnp_recovers_known_pose(backend: str) -> None:
    rng = np.random.default_rng(3)
    cam = camera_model(CameraInfo(640, 480, K, (-0.2, 0.05, 0.0, 0.0, 0.0), "plumb_bob"))
    camera_from_world = Pose.from_rt(_yaw(25.0), [1.0, -0.3, 2.0])
    pc = rng.uniform([-8, -4, 4], [8, 4, 40], (300, 3))
    xyz = camera_from_world.inverse().transform_points(pc)
    px, _ = cam.project(pc)
    px += rng.normal(0, 0.5, px.shape)
    outliers = rng.random(300) < 0.5
    px[outliers] = rng.uniform([0, 0], [640, 480], (int(outliers.sum()), 2))
    est = estimate_absolute_pose(cam.undistort(px), xyz, cam.focal, backend=backend)
    assert est is not None
    assert np.linalg.norm(est.camera_from_world.t_xyz - camera_from_world.t_xyz) < 0.05
    dr = est.camera_from_world.rotation @ camera_from_world.rotation.T
    assert np.degrees(np.arccos(np.clip((np.trace(dr) - 1) / 2, -1, 1))) < 0.2
    assert est.inliers[~outliers].mean() > 0.95 and est.inliers[outliers].mean() < 0.1
    assert est.reprojection_error_px < 1.5
    assert estimate_absolute_pose(cam.undistort(px[:4]), xyz[:4], cam.focal, backend=backend) is None


def test_dlt_recovers_known_points() -> None:
    rng = np.random.default_rng(4)
    x = rng.uniform([-5, -2, 5], [5, 2, 30], (50, 3))
    poses = [Pose.from_rt(_yaw(a), t).inverse() for a, t in ((0, [0, 0, 0]), (5, [1.5, 0, 0.2]), (-4, [-1, 0.1, 0]))]
    proj = np.stack([p.matrix()[:3] for p in poses])
    xy = np.stack([(p.transform_points(x)[:, :2] / p.transform_points(x)[:, 2:]) for p in poses], axis=1)
    got = triangulate_views(xy, np.broadcast_to(proj, (50, 3, 3, 4)).copy())
    np.testing.assert_allclose(got, x, atol=1e-8)


def _views_of(points: np.ndarray, cam_models: list, world_from_cams: list[Pose], rng: np.random.Generator) -> list[MapImage]:
    """Map images that see ``points`` with random descriptors per point (same in every view)."""
    desc = rng.integers(0, 256, (points.shape[0], 128)).astype(np.uint8)
    out = []
    for cam, wfc in zip(cam_models, world_from_cams, strict=True):
        pc = wfc.inverse().transform_points(points)
        px, front = cam.project(pc)
        vis = front & (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
        idx = np.nonzero(vis)[0]
        perm = rng.permutation(idx)
        out.append(MapImage(cam, wfc, LocalFeatures(px[perm].astype(np.float32), desc[perm],
                                                   np.ones(perm.size, np.float32))))
    return out


def test_reconstruct_triangulates_known_points_from_posed_cameras() -> None:
    rng = np.random.default_rng(5)
    cam = camera_model(CameraInfo(640, 480, K, (-0.1, 0.01, 0.0, 0.0, 0.0), "plumb_bob"))
    pts = rng.uniform([-10, -3, 8], [10, 3, 40], (400, 3))
    wfc = [Pose.from_rt(_yaw(a), [x, 0.0, 0.0]) for a, x in ((0, 0.0), (2, 1.5), (-3, 3.0))]
    images = _views_of(pts, [cam] * 3, wfc, rng)
    rec = reconstruct(images, TriangulationConfig(pairs_per_image=2))
    assert rec.stats["triangulated"] > 250
    for im, ids in zip(images, rec.point_ids, strict=True):
        has = ids >= 0
        # each keypoint's point is the true point it was projected from
        pc = im.world_from_camera.inverse().transform_points(rec.points[ids[has]])
        px, _ = im.camera.project(pc)
        np.testing.assert_allclose(px, im.features.keypoints[has], atol=0.05)
    # recovered points sit at the known positions
    d = np.min(np.linalg.norm(rec.points[:, None] - pts[None], axis=2), axis=1)
    assert np.percentile(d, 99) < 0.02


def test_reconstruct_drops_points_without_parallax() -> None:
    rng = np.random.default_rng(6)
    cam = camera_model(CameraInfo(640, 480, K))
    pts = rng.uniform([-10, -3, 8], [10, 3, 40], (200, 3))
    wfc = [Pose.from_rt(np.eye(3), [0.0, 0.0, z]) for z in (0.0, 0.001)]  # 1 mm baseline
    rec = reconstruct(_views_of(pts, [cam] * 2, wfc, rng))
    assert rec.stats["triangulated"] == 0 and rec.points.shape == (0, 3)


def test_lift_depth_gives_world_points() -> None:
    cam = camera_model(CameraInfo(64, 48, (50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1)))
    wfc = Pose.from_rt(_yaw(30.0), [1.0, 2.0, 3.0])
    depth = np.full((48, 64), 10.0, np.float32)
    depth[:, 40:] = np.nan
    kps = np.array([[31.5, 23.5], [10.0, 5.0], [50.0, 20.0], [39.0, 10.0]], np.float32)
    pw = lift_depth(cam, wfc, kps, depth)
    np.testing.assert_allclose(pw[0], wfc.transform_points([[0, 0, 10.0]])[0], atol=1e-5)
    pc = wfc.inverse().transform_points(pw[1:2].astype(np.float64))
    np.testing.assert_allclose(cam.project(pc)[0], kps[1:2], atol=1e-3)
    assert np.isnan(pw[2]).all() and np.isnan(pw[3]).all()  # no depth; at a depth edge


def _depth_of(images: list[MapImage], points: np.ndarray, rng: np.random.Generator, noise: float = 0.0) -> None:
    """Give each image the lifted point of each of its keypoints (the true point, its depth
    off by a relative ``noise``), as lift_depth would from a registered depth image."""
    for im in images:
        pc_all = im.world_from_camera.inverse().transform_points(points)
        px, _ = im.camera.project(pc_all)
        # which true point each keypoint came from: the one projecting onto it
        d = np.linalg.norm(im.features.keypoints[:, None].astype(np.float64) - px[None], axis=2)
        src = np.argmin(d, axis=1)
        pc = pc_all[src] * (1.0 + noise * rng.standard_normal(src.size))[:, None]
        im.xyz_depth = im.world_from_camera.transform_points(pc).astype(np.float32)


def test_depth_tracks_merge_views_and_need_no_parallax() -> None:
    """Depth images are matched like mono ones: a point seen by several depth images is one
    point (so covisibility works), and depth needs no triangulation angle."""
    rng = np.random.default_rng(8)
    cam = camera_model(CameraInfo(640, 480, K))
    pts = rng.uniform([-10, -3, 8], [10, 3, 40], (300, 3))
    wfc = [Pose.from_rt(np.eye(3), [0.0, 0.0, z]) for z in (0.0, 0.001, 0.002)]  # no parallax
    images = _views_of(pts, [cam] * 3, wfc, rng)
    _depth_of(images, pts, rng)
    rec = reconstruct(images, TriangulationConfig(single_view_depth=False))
    assert rec.stats["depth_tracks"] > 250 and rec.points.shape[0] == rec.stats["depth_tracks"]
    assert (rec.observations() == 3).mean() > 0.9  # one point per scene point, seen by all three
    d = np.min(np.linalg.norm(rec.points[:, None] - pts[None], axis=2), axis=1)
    assert np.percentile(d, 99) < 1e-3


def test_depth_consensus_rejects_wrong_depth() -> None:
    """One view's depth far off (a foreground edge, an unregistered pixel) loses to the views
    that agree; that observation is dropped from the track, and single-view points remain
    for keypoints no other image matched."""
    rng = np.random.default_rng(9)
    cam = camera_model(CameraInfo(640, 480, K))
    pts = rng.uniform([-10, -3, 8], [10, 3, 40], (200, 3))
    wfc = [Pose.from_rt(_yaw(a), [x, 0.0, 0.0]) for a, x in ((0, 0.0), (2, 1.5), (-3, 3.0))]
    images = _views_of(pts, [cam] * 3, wfc, rng)
    _depth_of(images, pts, rng, noise=0.002)
    wrong = images[1].xyz_depth.copy()
    pc = images[1].world_from_camera.inverse().transform_points(wrong.astype(np.float64))
    images[1].xyz_depth = images[1].world_from_camera.transform_points(pc * 0.6).astype(np.float32)  # 40% short
    rec = reconstruct(images, TriangulationConfig(single_view_depth=True))
    seen = rec.point_ids[1] >= 0
    # image 1's keypoints still see the right points, through the other views' depth
    got = rec.points[rec.point_ids[0][rec.point_ids[0] >= 0]]
    d = np.min(np.linalg.norm(got[:, None] - pts[None], axis=2), axis=1)
    assert np.percentile(d, 95) < 0.05 * 40
    assert np.median(d) < 0.1
    # and its wrong lifted points were not averaged into the tracks
    obs = rec.observations()
    assert (obs[rec.point_ids[1][seen]] <= 2).mean() > 0.8


def test_lift_depth_samples_between_pixels() -> None:
    """On a slanted plane, depth at a subpixel keypoint is interpolated, not the nearest pixel's."""
    cam = camera_model(CameraInfo(64, 48, (50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1)))
    u = np.arange(64, dtype=np.float32)
    depth = np.broadcast_to(10.0 + 0.01 * u, (48, 64)).astype(np.float32).copy()
    pw = lift_depth(cam, Pose.identity(), np.array([[20.4, 10.0]], np.float32), depth)
    assert pw[0, 2] == pytest.approx(10.204, abs=1e-4)
