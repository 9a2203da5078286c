"""Pixel correspondences between images of one place under two conditions: exact or matched.

Exact ones come from depth + poses + intrinsics (synthetic logs); for real posed logs
without depth, SIFT matches with Lowe's ratio test and a RANSAC fundamental matrix between
an image and the nearest image (by pose) of another traversal.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import LogReadError, UsageError
from logloc.io import msg as _msg
from logloc.io.images import decode_depth
from logloc.io.log import FrameFilter, open_log
from logloc.types import CameraInfo, Pose

log = logging.getLogger(__name__)

METHODS = ("auto", "depth", "sift")


@dataclass(frozen=True, eq=False)
class Correspondences:
    """Matched pixel positions (x, y), reference image -> target image, (N, 2) float32 each."""

    xy_ref: NDArray[np.float32]
    xy_tgt: NDArray[np.float32]
    source: str  # "depth" or "sift"

    def __len__(self) -> int:
        return int(self.xy_ref.shape[0])

    @classmethod
    def empty(cls, source: str) -> Correspondences:
        z = np.zeros((0, 2), np.float32)
        return cls(z, z.copy(), source)


def _missing(depth: NDArray[np.float32]) -> NDArray[np.bool_]:
    return ~np.isfinite(depth) | (depth <= 0)


def depth_correspondences(
    depth_ref: NDArray[np.float32],
    k_ref: NDArray[np.float64],
    world_from_ref: Pose,
    depth_tgt: NDArray[np.float32],
    k_tgt: NDArray[np.float64],
    world_from_tgt: Pose,
    *,
    stride: int = 2,
    abs_tol_m: float = 0.1,
    rel_tol: float = 0.03,
    far: bool = True,
) -> Correspondences:
    """Exact correspondences on a ``stride`` grid of the reference image.

    A reference pixel with depth is lifted to 3-D, moved into the target camera and
    projected; it is kept when it lands inside the target image on a surface at the same
    depth (within ``abs_tol_m + rel_tol * z``), which drops occluded points and objects
    present in one traversal only. With ``far``, pixels without depth are points at
    infinity (synthetic sky): they move by the rotation only and are kept where the target
    pixel has no depth either. Depths are (H, W) metres, NaN or 0 where missing.
    """
    if stride < 1:
        raise UsageError(f"correspondence stride must be >= 1, got {stride}")
    h_r, w_r = depth_ref.shape
    h_t, w_t = depth_tgt.shape
    ys, xs = np.mgrid[stride // 2 : h_r : stride, stride // 2 : w_r : stride]
    xs = xs.ravel()
    ys = ys.ravel()
    z_ref = depth_ref[ys, xs].astype(np.float64)
    rays = np.linalg.inv(np.asarray(k_ref, np.float64)) @ np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64)
    tgt_from_ref = world_from_tgt.inverse() @ world_from_ref
    rot = tgt_from_ref.rotation
    k_t = np.asarray(k_tgt, np.float64)
    miss_ref = _missing(z_ref.astype(np.float32))
    miss_tgt = _missing(depth_tgt)

    def project(points: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]:
        z = points[2]
        ok = z > 1e-6
        uvw = k_t @ points
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(ok, uvw[0] / np.where(ok, z, 1.0), -1.0)
            v = np.where(ok, uvw[1] / np.where(ok, z, 1.0), -1.0)
        ui = np.rint(u).astype(np.int64)
        vi = np.rint(v).astype(np.int64)
        ok &= (ui >= 0) & (ui < w_t) & (vi >= 0) & (vi < h_t)
        return ui, vi, z, ok

    keep_r: list[NDArray[np.int64]] = []
    keep_t: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []
    near = np.flatnonzero(~miss_ref)
    if near.size:
        pts = rays[:, near] * z_ref[near]
        pts_t = rot @ pts + tgt_from_ref.t_xyz[:, None]
        ui, vi, z, ok = project(pts_t)
        ui_c, vi_c = np.clip(ui, 0, w_t - 1), np.clip(vi, 0, h_t - 1)
        d_t = depth_tgt[vi_c, ui_c].astype(np.float64)
        ok &= ~miss_tgt[vi_c, ui_c]
        with np.errstate(invalid="ignore"):
            ok &= np.abs(d_t - z) <= abs_tol_m + rel_tol * z
        keep_r.append(near[ok])
        keep_t.append((ui[ok], vi[ok]))
    if far:
        inf = np.flatnonzero(miss_ref)
        if inf.size:
            ui, vi, _, ok = project(rot @ rays[:, inf])
            ui_c, vi_c = np.clip(ui, 0, w_t - 1), np.clip(vi, 0, h_t - 1)
            ok &= miss_tgt[vi_c, ui_c]
            keep_r.append(inf[ok])
            keep_t.append((ui[ok], vi[ok]))
    if not keep_r:
        return Correspondences.empty("depth")
    idx = np.concatenate(keep_r)
    xy_ref = np.stack([xs[idx], ys[idx]], 1).astype(np.float32)
    xy_tgt = np.stack([np.concatenate([u for u, _ in keep_t]), np.concatenate([v for _, v in keep_t])], 1)
    return Correspondences(xy_ref, xy_tgt.astype(np.float32), "depth")


def _grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    return arr if arr.ndim == 2 else np.asarray(cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY), np.uint8)


def sift_correspondences(
    image_ref: NDArray[np.uint8],
    image_tgt: NDArray[np.uint8],
    *,
    ratio: float = 0.8,
    ransac_px: float = 2.0,
    confidence: float = 0.999,
    max_features: int = 4000,
    min_inliers: int = 12,
) -> Correspondences:
    """SIFT matches that pass Lowe's ratio test and a RANSAC fundamental-matrix check.

    Returns no correspondences when fewer than ``min_inliers`` survive (two images of
    different places, or of a place changed beyond recognition).
    """
    sift = cv2.SIFT_create(nfeatures=max_features)  # type: ignore[attr-defined]
    kp_r, des_r = sift.detectAndCompute(_grey(image_ref), None)
    kp_t, des_t = sift.detectAndCompute(_grey(image_tgt), None)
    if des_r is None or des_t is None or len(kp_r) < 2 or len(kp_t) < 2:
        return Correspondences.empty("sift")
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des_r, des_t, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < max(8, min_inliers):
        return Correspondences.empty("sift")
    p_r = np.array([kp_r[m.queryIdx].pt for m in good], np.float32)
    p_t = np.array([kp_t[m.trainIdx].pt for m in good], np.float32)
    _, mask = cv2.findFundamentalMat(p_r, p_t, cv2.FM_RANSAC, ransac_px, confidence)
    if mask is None:
        return Correspondences.empty("sift")
    inl = mask.ravel().astype(bool)
    if int(inl.sum()) < min_inliers:
        return Correspondences.empty("sift")
    return Correspondences(p_r[inl], p_t[inl], "sift")


# ------------------------------------------------------------------------ posed images


@dataclass(frozen=True, eq=False)
class PosedImage:
    """One image of a traversal, resized for training, with what correspondences need."""

    image: NDArray[np.uint8]
    labels: NDArray[np.uint8] | None
    depth_m: NDArray[np.float32] | None
    world_from_camera: Pose | None
    k: NDArray[np.float64] | None  # intrinsics at this image's (resized) size
    traversal: str
    stamp_ns: int
    far_is_sky: bool = False  # missing depth means infinitely far (synthetic logs)


def scale_intrinsics(k: NDArray[np.float64], from_size: tuple[int, int], to_size: tuple[int, int]) -> NDArray[np.float64]:
    """K for an image resized from (W, H) to (w, h), pixel centres kept aligned."""
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    out = np.asarray(k, np.float64).copy()
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = (out[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (out[1, 2] + 0.5) * sy - 0.5
    return out


def _resize(arr: NDArray[Any], size: tuple[int, int], nearest: bool) -> NDArray[Any]:
    if arr.shape[1] == size[0] and arr.shape[0] == size[1]:
        return arr
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return np.asarray(cv2.resize(arr, size, interpolation=interp))


def read_posed_images(
    path: str | os.PathLike[str],
    size: tuple[int, int],
    *,
    every_n: int = 1,
    camera: str | None = None,
    with_labels: bool = True,
    with_depth: bool = True,
) -> list[PosedImage]:
    """Frames of one traversal (a log) resized to ``size=(W, H)`` with labels, depth, pose, K.

    Depth is read from the camera's depth topic and paired by header stamp. Frames keep
    ``world_from_camera=None`` when the log has no pose for them.

    Raises:
        LogReadError: if the log cannot be read; UsageError: if it has no camera.
    """
    p = Path(path)
    with open_log([p]) as lg:
        cams = lg.select_cameras([camera] if camera else None)[:1]
        if not cams:
            raise UsageError(f"{p}: no camera to read training images from")
        cam = cams[0]
        meta = lg.metadata()
        synthetic = "logloc.synth" in meta
        depth_by_stamp: dict[int, NDArray[np.float32]] = {}
        if with_depth and cam.depth_topic:
            for raw in lg.messages([cam.depth_topic]):
                stamp = _msg.header_stamp_ns(raw.decoded) or raw.log_time_ns
                try:
                    depth_by_stamp[int(stamp)] = decode_depth(raw.canonical_type, raw.decoded)
                except LogReadError as err:
                    raise type(err)(f"{p}: topic {raw.topic}: {err}") from err
        out: list[PosedImage] = []
        for fr in lg.frames([cam.name], FrameFilter(every_n=every_n), with_labels=with_labels):
            h, w = fr.image.shape[:2]
            depth = depth_by_stamp.get(fr.stamp_ns)
            info: CameraInfo | None = fr.camera_info
            k = scale_intrinsics(info.k_matrix, (w, h), size) if info is not None else None
            out.append(PosedImage(
                image=_resize(fr.image, size, nearest=False),
                labels=_resize(fr.labels, size, nearest=True) if fr.labels is not None else None,
                depth_m=_resize(depth, size, nearest=True) if depth is not None else None,
                world_from_camera=fr.world_from_camera,
                k=k,
                traversal=str(p),
                stamp_ns=fr.stamp_ns,
                far_is_sky=synthetic,
            ))
    log.info("%s: %d training images (%d with depth)", p, len(out),
             sum(1 for x in out if x.depth_m is not None))
    return out


def nearest_reference(
    world_from_tgt: Pose,
    references: Sequence[Pose],
    *,
    max_distance_m: float = 6.0,
    max_angle_deg: float = 35.0,
) -> int | None:
    """Index of the reference camera nearest to the target whose optical axis is within
    ``max_angle_deg`` of the target's, or None when none is within ``max_distance_m``."""
    if not references:
        return None
    centres = np.stack([r.t_xyz for r in references])
    axes = np.stack([r.rotation[:, 2] for r in references])
    dist = np.linalg.norm(centres - world_from_tgt.t_xyz, axis=1)
    cos = axes @ world_from_tgt.rotation[:, 2]
    ok = (dist <= max_distance_m) & (cos >= math.cos(math.radians(max_angle_deg)))
    if not ok.any():
        return None
    return int(np.flatnonzero(ok)[np.argmin(dist[ok])])


@dataclass(frozen=True, eq=False)
class Pair:
    """A reference image, a target image of the same place, and their correspondences."""

    ref: PosedImage
    tgt: PosedImage
    corr: Correspondences


def make_pairs(
    references: Sequence[PosedImage],
    targets: Sequence[PosedImage],
    *,
    method: str = "auto",
    stride: int = 2,
    max_distance_m: float = 6.0,
    max_angle_deg: float = 35.0,
    min_correspondences: int = 12,
) -> list[Pair]:
    """Pair each posed target image with the nearest posed reference of another traversal.

    ``method``: ``depth`` (exact; needs depth and intrinsics on both), ``sift``, or
    ``auto`` (depth where both images have it, SIFT otherwise).
    """
    if method not in METHODS:
        raise UsageError(f"unknown correspondence method {method!r}; choose one of {', '.join(METHODS)}")
    pairs: list[Pair] = []
    for tgt in targets:
        if tgt.world_from_camera is None:
            continue
        cands = [r for r in references if r.world_from_camera is not None and r.traversal != tgt.traversal]
        i = nearest_reference(tgt.world_from_camera, [r.world_from_camera for r in cands],  # type: ignore[misc]
                              max_distance_m=max_distance_m, max_angle_deg=max_angle_deg)
        if i is None:
            continue
        ref = cands[i]
        exact = (ref.depth_m is not None and tgt.depth_m is not None
                 and ref.k is not None and tgt.k is not None)
        if method == "depth" and not exact:
            raise UsageError(f"{tgt.traversal}: depth correspondences need depth and camera info "
                             "in both traversals")
        if exact and method != "sift":
            assert ref.depth_m is not None and tgt.depth_m is not None
            assert ref.k is not None and tgt.k is not None
            assert ref.world_from_camera is not None
            corr = depth_correspondences(ref.depth_m, ref.k, ref.world_from_camera, tgt.depth_m,
                                         tgt.k, tgt.world_from_camera, stride=stride,
                                         far=ref.far_is_sky and tgt.far_is_sky)
        else:
            corr = sift_correspondences(ref.image, tgt.image)
        if len(corr) >= min_correspondences:
            pairs.append(Pair(ref, tgt, corr))
    return pairs


DEFAULT_SCALES = (0.88, 0.94, 1.0, 1.06, 1.12)


def _gradient_magnitude(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    g = _grey(image).astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return np.asarray(cv2.magnitude(gx, gy), dtype=np.float32)


def alignment_correspondences(
    ref: NDArray[np.uint8],
    tgt: NDArray[np.uint8],
    *,
    max_shift: float = 0.15,
    scales: Sequence[float] = DEFAULT_SCALES,
    stride: int = 2,
    min_score: float = 0.25,
) -> tuple[Correspondences, float]:
    """Dense correspondences of two images of one place from the best global shift and scale.

    For images taken from nearly the same pose under different conditions (Nordland's
    same-name frames, from a train on the same rails), a similarity transform without
    rotation explains most of the change in view. The search: for each scale in
    ``scales``, the normalised cross-correlation (cv2.matchTemplate) of the gradient
    magnitude of ``ref``'s centre (cropped by ``max_shift`` of each side) over the scaled
    ``tgt``, at every shift up to ``max_shift`` of the image size; gradients rather than
    intensities, because snow, foliage and light change intensities far more than edges
    (rails, horizon, poles, buildings). The best transform maps every ``stride``-th pixel
    of ``ref`` into ``tgt``; pixels that land outside are dropped. Returns the
    correspondences (``source`` "align") and the best correlation; below ``min_score``
    (e.g. a tunnel, a blank frame) no correspondence is returned.

    Raises:
        UsageError: the images differ in size or are too small to search.
    """
    if ref.shape[:2] != tgt.shape[:2]:
        raise UsageError(f"alignment needs images of one size, got {ref.shape[:2]} and {tgt.shape[:2]}")
    h, w = ref.shape[:2]
    mh, mw = int(round(max_shift * h)), int(round(max_shift * w))
    if h - 2 * mh < 8 or w - 2 * mw < 8:
        raise UsageError(f"image {w}x{h} too small to align with max_shift {max_shift}")
    g_ref = _gradient_magnitude(ref)
    g_tgt = _gradient_magnitude(tgt)
    templ = g_ref[mh:h - mh, mw:w - mw]
    if float(templ.std()) < 1e-3:
        return Correspondences.empty("align"), 0.0
    best = (-2.0, 1.0, 0.0, 0.0)  # score, scale, x offset, y offset of the template
    for s in scales:
        ws, hs = max(1, int(round(w * s))), max(1, int(round(h * s)))
        scaled = cv2.resize(g_tgt, (ws, hs), interpolation=cv2.INTER_LINEAR)
        pad = 2 * max(mh, mw) + abs(ws - w) + abs(hs - h) + 1
        canvas = cv2.copyMakeBorder(scaled, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        res = cv2.matchTemplate(canvas, templ, cv2.TM_CCOEFF_NORMED)
        # the template's top-left when the centres coincide, then shifts around it
        x0 = pad + (ws - w) / 2.0 + mw
        y0 = pad + (hs - h) / 2.0 + mh
        xs = np.arange(int(np.floor(x0 - mw)), int(np.ceil(x0 + mw)) + 1)
        ys = np.arange(int(np.floor(y0 - mh)), int(np.ceil(y0 + mh)) + 1)
        xs = xs[(xs >= 0) & (xs < res.shape[1])]
        ys = ys[(ys >= 0) & (ys < res.shape[0])]
        if not xs.size or not ys.size:
            continue
        window = res[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1]
        iy, ix = np.unravel_index(int(np.nanargmax(window)), window.shape)
        score = float(window[iy, ix])
        if score > best[0]:
            best = (score, s, float(xs[ix] - pad - mw), float(ys[iy] - pad - mh))
    score, s, ox, oy = best
    if score < min_score:
        return Correspondences.empty("align"), score
    # ref pixel (x, y) sits at (x + ox, y + oy) in the scaled target: x_t = (x_s + 0.5) / s - 0.5
    yy, xx = np.mgrid[0:h:stride, 0:w:stride]
    xr = xx.ravel().astype(np.float32)
    yr = yy.ravel().astype(np.float32)
    xt = (xr + ox + 0.5) / s - 0.5
    yt = (yr + oy + 0.5) / s - 0.5
    ok = (xt >= 0) & (xt <= w - 1) & (yt >= 0) & (yt <= h - 1)
    return (Correspondences(np.stack([xr[ok], yr[ok]], 1), np.stack([xt[ok], yt[ok]], 1).astype(np.float32),
                            "align"), score)
