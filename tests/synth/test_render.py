"""The renderer: projection, exact depth, labels, conditions and determinism."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.synth import World, build_scene, build_world, camera_info, render_frame
from logloc.synth._mesh import GROUND, MeshBuilder, PolySet
from logloc.synth.classes import BUILDING, ROAD, SIDEWALK, SKY, TERRAIN, VEGETATION
from logloc.synth.traversal import BASE_FROM_CAMERA, _rpy, camera_pose_at
from logloc.types import Pose

CAM = camera_info(160, 120, 80.0)


def _box_world(world: World) -> World:
    """A bare plane with one building whose front face is the plane x = 14."""
    mb = MeshBuilder(np.random.default_rng(0))
    mb.poly([[-500, -500, 0], [500, -500, 0], [500, 500, 0], [-500, 500, 0]], TERRAIN,
            (0.3, 0.4, 0.2), normal=(0, 0, 1), flags=GROUND)
    mb.box((15.0, 1.0), 0.0, 2.0, 8.0, 6.0, 0.0, BUILDING, (0.7, 0.6, 0.5))
    return dataclasses.replace(world, static=mb.build(), trees=(), parking=(),
                               lamps=np.zeros((0, 3)), casters=())


def _backproject(depth: NDArray[np.float32], pose: Pose) -> NDArray[np.float64]:
    k = CAM.k_matrix
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width]
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u, float)], -1)
    return pose.transform_points((rays * depth[..., None]).reshape(-1, 3)).reshape(
        CAM.height, CAM.width, 3)


def test_a_point_on_a_box_face_lands_where_k_x_predicts(world: World) -> None:
    box = _box_world(world)
    world_from_base = Pose.from_rt(_rpy(0.0, math.radians(-2.0), math.radians(7.0)),
                                   np.array([0.0, 0.0, 0.0]))
    pose = world_from_base @ BASE_FROM_CAMERA
    rgb, labels, depth = render_frame(box, pose, CAM)
    k = CAM.k_matrix
    for x_w in ([14.0, 1.7, 2.3], [14.0, -1.5, 0.8], [14.0, 3.0, 4.5]):
        x_c = pose.inverse().transform_points(np.array([x_w]))[0]
        uvw = k @ x_c
        u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
        ui, vi = int(round(u)), int(round(v))
        assert labels[vi, ui] == BUILDING
        # The pixel centre is within half a pixel of the point: depth differs by at most
        # the plane's slope over that half pixel.
        assert depth[vi, ui] == pytest.approx(x_c[2], rel=2e-3)
    # Every building pixel back-projects exactly onto the face plane x = 14 (or its sides).
    pts = _backproject(depth, pose)[labels == BUILDING]
    on_front = np.abs(pts[:, 0] - 14.0) < 1e-6
    assert on_front.mean() > 0.9
    assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8


def test_depth_is_exact_on_the_ground_and_zero_in_the_sky(world: World) -> None:
    pose = camera_pose_at(world, 230.0, yaw_deg=4.0)
    _, labels, depth = render_frame(world, pose, CAM)
    sky = labels == SKY
    assert sky.any() and (~sky).any()
    assert np.all(depth[sky] == 0.0)
    assert np.all(depth[~sky] > 0.0)
    ground = np.isin(labels, (ROAD, SIDEWALK, TERRAIN))
    pts = _backproject(depth, pose)[ground]
    assert len(pts) > 1000
    assert np.abs(pts[:, 2]).max() < 1e-4


def test_same_seed_gives_the_same_pixels_and_another_seed_differs(world: World) -> None:
    def frame(w: World, seed: int) -> tuple[NDArray[np.uint8], ...]:
        scene = build_scene(w, "night+rain", traversal_seed=seed)
        return render_frame(scene, camera_pose_at(w, 60.0), CAM, time_s=2.0, frame_seed=5)[:2]

    a, b = frame(world, 1), frame(build_world(0), 1)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    other_world = frame(build_world(1), 1)
    assert not np.array_equal(a[0], other_world[0])
    other_traffic = frame(world, 2)
    assert not np.array_equal(a[0], other_traffic[0])


def _thumb(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    g = np.asarray(cv2.resize(g, (32, 24), interpolation=cv2.INTER_AREA), np.float32)
    return ((g - g.mean()) / (g.std() + 1e-6)).ravel()


@pytest.mark.parametrize("condition", ["sunny", "rain"])
def test_same_place_is_more_alike_across_conditions_than_other_places(
    world: World, condition: str
) -> None:
    places = np.linspace(20.0, 400.0, 10)
    ref_scene = build_scene(world, "overcast", traversal_seed=1)
    q_scene = build_scene(world, condition, traversal_seed=2)
    ref = np.array([_thumb(render_frame(ref_scene, camera_pose_at(world, s), CAM)[0])
                    for s in places])
    # The query drives 1 m further left, 0.8 m ahead, turned 3 degrees, among other cars.
    qry = np.array([_thumb(render_frame(q_scene, camera_pose_at(world, s + 0.8, -0.75, 3.0),
                                        CAM, time_s=3.0)[0]) for s in places])
    mean = ref.mean(axis=0)  # the layout every street view shares (sky up, road down)
    a = (qry - mean) / np.linalg.norm(qry - mean, axis=1, keepdims=True)
    b = (ref - mean) / np.linalg.norm(ref - mean, axis=1, keepdims=True)
    sim = a @ b.T
    same = np.diag(sim)
    other = sim[~np.eye(len(places), dtype=bool)]
    assert same.mean() > other.mean() + 0.2
    assert (sim.argmax(axis=1) == np.arange(len(places))).sum() >= 6


CONDITIONS = ["sunny", "low_sun", "dusk", "night", "rain", "snow", "fog"]


@pytest.mark.parametrize("condition", CONDITIONS)
def test_each_condition_changes_the_look_but_not_the_labels(world: World, condition: str) -> None:
    pose = camera_pose_at(world, 140.0)
    ref_rgb, ref_labels, ref_depth = render_frame(world, pose, CAM, "overcast")
    rgb, labels, depth = render_frame(world, pose, CAM, condition, frame_seed=3)
    grey_ref = cv2.cvtColor(ref_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    assert np.abs(grey - grey_ref).mean() > 8.0
    assert np.array_equal(labels, ref_labels)
    assert np.array_equal(depth, ref_depth)


def test_night_is_dark_and_fog_washes_out_the_distance(world: World) -> None:
    pose = camera_pose_at(world, 140.0)
    ref, _, depth = render_frame(world, pose, CAM, "overcast")
    night, _, _ = render_frame(world, pose, CAM, "night")
    fog, _, _ = render_frame(world, pose, CAM, "fog")
    assert night.mean() < 0.4 * ref.mean()
    far = depth > 40.0
    assert far.sum() > 50
    assert fog[far].std() < 0.5 * ref[far].std()


def test_bare_trees_lose_their_canopy_label(world: World) -> None:
    pose = camera_pose_at(world, 220.0)  # street trees in front of houses
    _, leafy, _ = render_frame(world, pose, CAM, "overcast")
    _, bare, _ = render_frame(world, pose, CAM, "no_foliage")
    _, mixed, _ = render_frame(world, pose, CAM, "mixed_foliage")
    n_leafy, n_bare, n_mixed = ((x == VEGETATION).sum() for x in (leafy, bare, mixed))
    assert n_leafy > 300
    assert n_bare < 0.7 * n_leafy
    assert n_bare <= n_mixed <= n_leafy
    # Where a canopy was, the bare tree shows what lies behind it, mostly sky.
    gone = (leafy == VEGETATION) & (bare != VEGETATION)
    assert (bare[gone] == SKY).mean() > 0.3


def test_snow_cover_whitens_the_ground_but_road_stays_road(world: World) -> None:
    pose = camera_pose_at(world, 300.0)
    rgb, labels, _ = render_frame(world, pose, CAM, "overcast")
    snow_rgb, snow_labels, _ = render_frame(world, pose, CAM, "snow_cover")
    assert np.array_equal(labels, snow_labels)
    terrain = labels == TERRAIN
    assert terrain.sum() > 500
    assert snow_rgb[terrain].mean() > rgb[terrain].mean() + 60


def test_scene_and_condition_must_agree(world: World) -> None:
    scene = build_scene(world, "night", dynamic=False)
    with pytest.raises(UsageError, match="scene built for 'night'"):
        render_frame(scene, camera_pose_at(world, 50.0), CAM, "sunny")


def test_bare_k_needs_a_size(world: World) -> None:
    pose = camera_pose_at(world, 50.0)
    with pytest.raises(UsageError, match="size"):
        render_frame(world, pose, CAM.k_matrix)
    rgb, _, _ = render_frame(world, pose, CAM.k_matrix, size=(160, 120))
    ref, _, _ = render_frame(world, pose, CAM)
    assert np.array_equal(rgb, ref)


def test_empty_world_renders_all_sky(world: World) -> None:
    empty = dataclasses.replace(world, static=PolySet.empty(), trees=(), parking=(),
                                lamps=np.zeros((0, 3)), casters=())
    rgb, labels, depth = render_frame(empty, camera_pose_at(world, 50.0), CAM)
    assert np.all(labels == SKY) and np.all(depth == 0.0) and rgb.mean() > 100
