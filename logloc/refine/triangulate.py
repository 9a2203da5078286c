"""3-D structure of a map from its images' known poses, as hloc's ``triangulation.py``: pairs
by pose proximity, mutual-NN + ratio matches kept by the epipolar geometry the known poses
give, tracks across pairs; a track's point is lifted from the map log's depth where its
views have depth (the lifted point most views agree with), else triangulated by multi-view
DLT; reprojection, depth-agreement and triangulation-angle checks."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from logloc.geometry import FAR_M
from logloc.refine.camera import CameraModel
from logloc.refine.features import LocalFeatures, match_mutual_ratio, root_sift
from logloc.types import Pose

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TriangulationConfig:
    """How pairs are chosen and which triangulated points are kept.

    ``pairs_per_image``: nearest map images by camera centre, among those within
    ``max_pair_distance_m`` whose optical axes differ by at most ``max_pair_angle_deg``.
    ``epipolar_px``: Sampson distance to the known-pose epipolar line a match may have.
    ``reprojection_px``: largest reprojection error of a kept observation.
    ``min_angle_deg``: smallest largest-angle between the viewing rays of a kept point
    (below it depth is ill-conditioned; a depth-lifted point needs none). ``max_depth_m``:
    farthest point kept. ``depth_agreement``: largest relative difference between a view's
    measured depth and its track's point for that view to count as the same point.
    ``single_view_depth``: keep the lifted point of a keypoint that no other image matched.
    """

    pairs_per_image: int = 6
    max_pair_distance_m: float = 30.0
    max_pair_angle_deg: float = 60.0
    ratio: float = 0.85
    epipolar_px: float = 3.0
    reprojection_px: float = 4.0
    min_angle_deg: float = 1.5
    max_depth_m: float = 150.0
    depth_agreement: float = 0.03
    single_view_depth: bool = True


@dataclass
class MapImage:
    """One map image going into the reconstruction."""

    camera: CameraModel
    world_from_camera: Pose
    features: LocalFeatures
    xyz_depth: NDArray[np.floating] | None = None  # (N, 3) world points from depth, NaN where none


@dataclass
class Reconstruction:
    """The map's 3-D points (P, 3) and, per image, the point id of each keypoint (-1: none)."""

    points: NDArray[np.floating]  # float32; float64 for a map far from zero
    point_ids: list[NDArray[np.int32]]
    stats: dict[str, int] = field(default_factory=dict)

    def observations(self) -> NDArray[np.int64]:
        """Images observing each point, (P,)."""
        counts = np.zeros(self.points.shape[0], np.int64)
        for ids in self.point_ids:
            np.add.at(counts, ids[ids >= 0], 1)
        return counts


def lift_depth(camera: CameraModel, world_from_camera: Pose, keypoints: NDArray[np.float32],
               depth_m: NDArray[np.float32], max_depth_m: float = 150.0, edge_rel: float = 0.05) -> NDArray[np.float32]:
    """World points (N, 3) of keypoints from a z-depth image registered to the colour image
    (metres, NaN/0 = none), sampled bilinearly at the keypoints' subpixel positions. NaN rows
    where the depth is missing or out of range, or at a depth edge: the 2x2 pixels around the
    keypoint or the 4-neighbours of its nearest pixel differ by more than ``edge_rel`` of it."""
    h, w = depth_m.shape
    n = keypoints.shape[0]
    if n == 0:
        return np.zeros((0, 3), np.float32)
    sx, sy = w / camera.width, h / camera.height  # a depth image of another size, same field of view
    fu = np.clip((keypoints[:, 0].astype(np.float64) + 0.5) * sx - 0.5, 0.0, w - 1.0)
    fv = np.clip((keypoints[:, 1].astype(np.float64) + 0.5) * sy - 0.5, 0.0, h - 1.0)
    u0 = np.minimum(np.floor(fu).astype(np.int64), max(w - 2, 0))
    v0 = np.minimum(np.floor(fv).astype(np.int64), max(h - 2, 0))
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    au, av = fu - u0, fv - v0
    d = np.asarray(depth_m, np.float64)
    cell = np.stack([d[v0, u0], d[v0, u1], d[v1, u0], d[v1, u1]])
    z = ((1 - av) * ((1 - au) * cell[0] + au * cell[1]) + av * ((1 - au) * cell[2] + au * cell[3]))
    # A keypoint on an object's outline may take the depth of the background behind it.
    un, vn = np.rint(fu).astype(np.int64), np.rint(fv).astype(np.int64)
    cross = np.stack([d[np.clip(vn + dv, 0, h - 1), np.clip(un + du, 0, w - 1)]
                      for dv, du in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))])
    near = np.concatenate([cell, cross])
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(near).all(axis=0) & (near > 0).all(axis=0)
        spread = np.where(valid, near.max(axis=0) - near.min(axis=0), np.inf)
    ok = valid & np.isfinite(z) & (z > 0) & (z <= max_depth_m) & (spread <= edge_rel * z)
    xy = camera.undistort(keypoints)
    pc = np.concatenate([xy * z[:, None], z[:, None]], axis=1)
    pw = world_from_camera.transform_points(np.nan_to_num(pc)).astype(np.float32)
    pw[~ok] = np.nan
    return pw


def pairs_by_pose(poses: Sequence[Pose], config: TriangulationConfig) -> list[tuple[int, int]]:
    """Image pairs (i < j) for matching: each image with its nearest images by camera centre."""
    n = len(poses)
    if n < 2:
        return []
    centres = np.stack([p.t_xyz for p in poses])
    axes = np.stack([p.rotation[:, 2] for p in poses])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    cos = np.clip(axes @ axes.T, -1.0, 1.0)
    ok = (d <= config.max_pair_distance_m) & (cos >= np.cos(np.radians(config.max_pair_angle_deg)))
    np.fill_diagonal(ok, False)
    d = np.where(ok, d, np.inf)
    out: set[tuple[int, int]] = set()
    k = min(config.pairs_per_image, n - 1)
    for i in range(n):
        for j in np.argsort(d[i], kind="stable")[:k]:
            if np.isfinite(d[i, j]):
                out.add((min(i, int(j)), max(i, int(j))))
    return sorted(out)


def _skew(t: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def sampson_px(xy_a: NDArray[np.float64], xy_b: NDArray[np.float64], b_from_a: Pose, focal_px: float) -> NDArray[np.float64]:
    """Sampson distance (pixels of ``focal_px``) of normalised matches to the epipolar geometry
    of a known relative pose."""
    e = _skew(b_from_a.t_xyz) @ b_from_a.rotation
    a = np.concatenate([xy_a, np.ones((len(xy_a), 1))], axis=1)
    b = np.concatenate([xy_b, np.ones((len(xy_b), 1))], axis=1)
    ea = a @ e.T
    etb = b @ e
    num = np.sum(b * ea, axis=1) ** 2
    den = ea[:, 0] ** 2 + ea[:, 1] ** 2 + etb[:, 0] ** 2 + etb[:, 1] ** 2
    return np.asarray(np.sqrt(num / np.maximum(den, 1e-18)) * focal_px)


def _components(n: int, edges: NDArray[np.int64]) -> NDArray[np.int64]:
    """Connected-component label (smallest member) of each of n nodes."""
    labels = np.arange(n, dtype=np.int64)
    if edges.size == 0:
        return labels
    a, b = edges[:, 0], edges[:, 1]
    while True:
        m = np.minimum(labels[a], labels[b])
        before = labels.copy()
        np.minimum.at(labels, a, m)
        np.minimum.at(labels, b, m)
        labels = labels[labels]
        while not np.array_equal(labels, labels[labels]):
            labels = labels[labels]
        if np.array_equal(labels, before):
            return labels


def triangulate_views(xy_norm: NDArray[np.float64], camera_from_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Multi-view DLT: T tracks of n views each. ``xy_norm`` (T, n, 2), ``camera_from_world``
    (T, n, 3, 4) projection matrices in normalised coordinates. Returns (T, 3) points."""
    x = xy_norm[..., 0:1]
    y = xy_norm[..., 1:2]
    p0, p1, p2 = camera_from_world[..., 0, :], camera_from_world[..., 1, :], camera_from_world[..., 2, :]
    a = np.concatenate([x * p2 - p0, y * p2 - p1], axis=1)  # (T, 2n, 4)
    _, _, vt = np.linalg.svd(a)
    h = vt[:, -1, :]
    w = h[:, 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        pts = h[:, :3] / w
    pts[~np.isfinite(pts).all(axis=1)] = np.nan
    return np.asarray(pts)


def reconstruct(images: Sequence[MapImage], config: TriangulationConfig = TriangulationConfig()) -> Reconstruction:
    """Points for the map's keypoints. Matches between images near each other by pose make
    tracks, whether the images have depth or not: a track with depth-lifted observations
    takes the lifted point that most of its views agree with, the others are triangulated.
    Keypoints of depth images left outside every track keep their lifted point alone when
    ``config.single_view_depth``. Deterministic for the same input.

    A map far from zero (more than FAR_M m) is reconstructed about its images' median centre
    (DLT at 1e9 m is ill-conditioned) and its points are float64 world coordinates."""
    centres = np.array([im.world_from_camera.t_xyz for im in images]) if images else np.zeros((0, 3))
    if not (centres.size and np.abs(centres).max() > FAR_M):
        return _reconstruct(images, config)
    origin = np.median(centres, axis=0)
    local = [MapImage(im.camera, Pose(im.world_from_camera.q_wxyz, im.world_from_camera.t_xyz - origin), im.features,
                      None if im.xyz_depth is None else np.asarray(im.xyz_depth, np.float64) - origin) for im in images]
    rec = _reconstruct(local, config)
    return Reconstruction(rec.points.astype(np.float64) + origin, rec.point_ids, rec.stats)


def _reconstruct(images: Sequence[MapImage], config: TriangulationConfig) -> Reconstruction:
    n_img = len(images)
    counts = np.array([len(im.features) for im in images], np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    point_ids = [np.full(int(c), -1, np.int32) for c in counts]
    stats = {"pairs": 0, "matches": 0, "tracks": 0, "triangulated": 0, "depth_tracks": 0, "depth_points": 0}
    depth_xyz = np.full((int(offsets[-1]), 3), np.nan)
    for i, im in enumerate(images):
        if im.xyz_depth is not None and len(im.features):
            depth_xyz[offsets[i]:offsets[i + 1]] = im.xyz_depth
    usable = [i for i in range(n_img) if len(images[i].features)]
    pts: list[NDArray[np.float64]] = []
    n_pts = 0
    if len(usable) >= 2:
        cfw = [im.world_from_camera.inverse() for im in images]
        xy = {i: images[i].camera.undistort(images[i].features.keypoints) for i in usable}
        rs = {i: root_sift(images[i].features.descriptors) for i in usable}
        pairs = [(usable[a], usable[b]) for a, b in pairs_by_pose([images[i].world_from_camera for i in usable], config)]
        edges: list[NDArray[np.int64]] = []
        for i, j in pairs:
            m = match_mutual_ratio(rs[i], rs[j], config.ratio)
            if m.shape[0] == 0:
                continue
            j_from_i = cfw[j] @ images[i].world_from_camera
            f = min(images[i].camera.focal, images[j].camera.focal)
            keep = sampson_px(xy[i][m[:, 0]], xy[j][m[:, 1]], j_from_i, f) <= config.epipolar_px
            m = m[keep]
            stats["matches"] += int(m.shape[0])
            edges.append(np.stack([m[:, 0] + offsets[i], m[:, 1] + offsets[j]], axis=1))
        stats["pairs"] = len(pairs)
        all_edges = np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)
        new_pts, assigned = _points_of_tracks(images, cfw, xy, offsets, all_edges, depth_xyz, config, stats)
        for node, pid in assigned:
            img = int(np.searchsorted(offsets, node, side="right") - 1)
            point_ids[img][node - offsets[img]] = pid
        if new_pts.shape[0]:
            pts.append(new_pts)
            n_pts += new_pts.shape[0]
    if config.single_view_depth:
        for i, ids in enumerate(point_ids):
            lone = np.nonzero((ids < 0) & np.isfinite(depth_xyz[offsets[i]:offsets[i + 1]]).all(axis=1))[0]
            ids[lone] = np.arange(n_pts, n_pts + lone.size, dtype=np.int32)
            pts.append(depth_xyz[offsets[i] + lone])
            n_pts += lone.size
            stats["depth_points"] += int(lone.size)
    points = np.concatenate(pts).astype(np.float32) if pts else np.zeros((0, 3), np.float32)
    return Reconstruction(points, point_ids, stats)


def _project_tracks(proj: NDArray[np.float64], x: NDArray[np.float64], t_xy: NDArray[np.float64],
                    focal: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Depth (T, n) and reprojection error in pixels (T, n) of points x (T, 3) in the views
    ``proj`` (T, n, 3, 4) observing them at ``t_xy`` (T, n, 2); ``focal`` (T, n)."""
    pc = np.einsum("tnij,tj->tni", proj[..., :3], np.nan_to_num(x)) + proj[..., 3]
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(pc[..., :2] / z[..., None] - t_xy, axis=2) * focal
    finite = np.asarray(np.isfinite(x).all(axis=1), dtype=bool)
    err = np.where(np.isfinite(err) & finite[:, None], err, np.inf)
    return z, err


def _depth_consensus(cand: NDArray[np.float64], proj: NDArray[np.float64], t_xy: NDArray[np.float64],
                     focal: NDArray[np.float64], config: TriangulationConfig) -> NDArray[np.float64]:
    """Per track (T), the point its depth-lifted observations agree on: the lifted candidate
    (T, n, 3; NaN where an observation has no depth) that reprojects into the most views,
    averaged with the other candidates whose measured depth agrees with it. NaN rows where a
    track has no candidate."""
    t = cand.shape[0]
    has = np.asarray(np.isfinite(cand).all(axis=2), dtype=bool)
    c0 = np.nan_to_num(cand)
    # candidate a seen from view b: (T, a, b)
    pc = np.einsum("tbij,taj->tabi", proj[..., :3], c0) + proj[:, None, :, :, 3]
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(pc[..., :2] / z[..., None] - t_xy[:, None], axis=3) * focal[:, None]
    ok = np.isfinite(err) & (err <= config.reprojection_px) & (z > 0.05)
    support = np.where(has, ok.sum(axis=2) * (1 << 20) - np.minimum(np.where(ok, err, 0).sum(axis=2), 1e5), -np.inf)
    best = np.argmax(support, axis=1)
    rows = np.arange(t)
    z_best = z[rows, best]  # (T, b): the best candidate's depth in each view
    z_own = np.einsum("tbj,tbj->tb", proj[..., 2, :3], c0) + proj[..., 2, 3]  # each candidate's own depth
    agree = has & ok[rows, best] & (np.abs(z_own - z_best) <= config.depth_agreement * np.abs(z_best))
    agree[rows, best] = has[rows, best]
    w = agree[..., None].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (c0 * w).sum(axis=1) / w.sum(axis=1)
    out[~has.any(axis=1)] = np.nan
    return np.asarray(out)


def _points_of_tracks(
    images: Sequence[MapImage], cfw: Sequence[Pose], xy: dict[int, NDArray[np.float64]],
    offsets: NDArray[np.int64], edges: NDArray[np.int64], depth_xyz: NDArray[np.float64],
    config: TriangulationConfig, stats: dict[str, int],
) -> tuple[NDArray[np.float64], list[tuple[int, int]]]:
    if edges.shape[0] == 0:
        return np.zeros((0, 3)), []
    nodes = np.unique(edges)
    local = np.searchsorted(nodes, edges)
    labels = _components(nodes.size, local)
    img_of = np.searchsorted(offsets, nodes, side="right") - 1
    order = np.lexsort((nodes, labels))
    nodes, labels, img_of = nodes[order], labels[order], img_of[order]
    # One observation per image and track: the first (lowest keypoint index) of each image.
    first = np.ones(nodes.size, bool)
    same = (labels[1:] == labels[:-1]) & (img_of[1:] == img_of[:-1])
    first[1:] = ~same
    nodes, labels, img_of = nodes[first], labels[first], img_of[first]
    starts = np.nonzero(np.r_[True, labels[1:] != labels[:-1]])[0]
    sizes = np.diff(np.r_[starts, labels.size])
    stats["tracks"] = int((sizes >= 2).sum())
    all_xy = np.zeros((int(offsets[-1]), 2))
    for i, v in xy.items():
        all_xy[offsets[i]:offsets[i + 1]] = v
    proj = np.stack([p.matrix()[:3] for p in cfw])
    centres = np.stack([im.world_from_camera.t_xyz for im in images])
    focal = np.array([im.camera.focal for im in images])
    out_pts: list[NDArray[np.float64]] = []
    assigned: list[tuple[int, int]] = []
    for n in np.unique(sizes):
        if n < 2:
            continue
        sel = starts[sizes == n]
        idx = sel[:, None] + np.arange(n)[None]  # (T, n) rows into nodes
        t_img = img_of[idx]
        t_node = nodes[idx]
        t_xy = all_xy[t_node]
        t_proj = proj[t_img]
        t_focal = focal[t_img]
        # Tracks with depth take the lifted point their views agree on; the rest are
        # triangulated, with a minimum triangulation angle (depth needs none).
        cand = depth_xyz[t_node]
        x_depth = _depth_consensus(cand, t_proj, t_xy, t_focal, config)
        with_depth = np.isfinite(x_depth).all(axis=1)
        good = np.ones((len(sel), n), bool)
        for _ in range(2):  # triangulate, drop bad observations, triangulate the rest again
            w = np.where(good[..., None, None], t_proj, 0.0)
            x = triangulate_views(t_xy, w)
            x[with_depth] = x_depth[with_depth]
            z, err = _project_tracks(t_proj, x, t_xy, t_focal)
            good = np.asarray(good & (z > 0.05) & (z <= config.max_depth_m) & (err <= config.reprojection_px), dtype=bool)
        # an observation whose own depth disagrees with its track's point is a wrong match
        # (or the point is occluded there)
        z_meas = np.einsum("tnj,tnj->tn", t_proj[..., 2, :3], np.nan_to_num(cand)) + t_proj[..., 2, 3]
        has = np.isfinite(cand).all(axis=2)
        good &= ~has | (np.abs(z_meas - z) <= config.depth_agreement * np.abs(z))
        rays = np.nan_to_num(x)[:, None, :] - centres[t_img]
        rays /= np.maximum(np.linalg.norm(rays, axis=2, keepdims=True), 1e-12)
        cosines = np.einsum("tai,tbi->tab", rays, rays)
        mask = good[:, :, None] & good[:, None, :]
        min_cos = np.where(mask, cosines, 1.0).min(axis=(1, 2))
        wide = min_cos <= np.cos(np.radians(config.min_angle_deg))
        keep = (good.sum(axis=1) >= 2) & (with_depth | wide)
        stats["depth_tracks"] += int((keep & with_depth).sum())
        base = sum(p.shape[0] for p in out_pts)
        kept = np.nonzero(keep)[0]
        out_pts.append(x[kept])
        for r, t in enumerate(kept):
            for c in range(n):
                if good[t, c]:
                    assigned.append((int(t_node[t, c]), base + r))
    pts = np.concatenate(out_pts) if out_pts else np.zeros((0, 3))
    stats["triangulated"] = int(pts.shape[0])
    return pts, assigned
