"""Perspective renderer of the synthetic world: colour, class labels and exact depth.

Projection, shading, weather and the label and depth passes share one rasteriser and its
buffers; the scene they draw (cameras, cars, shadow casters) is ``scene.py``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.synth import classes as C
from logloc.synth._mesh import (
    CANOPY,
    GROUND,
    HEADLIGHT,
    LAMP,
    ROOF,
    SIGN_FACE,
    TAILLIGHT,
    PolySet,
)
from logloc.synth.conditions import Condition, Lighting, parse_condition
from logloc.synth.world import World
from logloc.types import CameraInfo, Pose

from .scene import Scene, _car_template, build_scene

NEAR_M = 0.1
FAR_M = 160.0
_SHIFT = 4  # sub-pixel bits for cv2.fillConvexPoly


# --------------------------------------------------------------------------- scene


def _moving_polys(scene: Scene, time_s: float, t_wc: NDArray[np.float64]) -> PolySet:
    """Oncoming cars at ``time_s`` near the camera, as one PolySet (rnd = -1: lights on)."""
    route = scene.world.route
    tpl, paint = _car_template()
    parts = []
    for car in scene.moving:
        s = car.s0_m + car.speed_mps * time_s
        if not 0.0 <= s <= route.length_m:
            continue
        p, t, _ = route.frame(s, car.lateral_m)
        if float(np.sum((p - t_wc[:2]) ** 2)) > FAR_M**2:
            continue
        yaw = math.atan2(t[1], t[0]) + (np.pi if car.speed_mps < 0 else 0.0)
        c, sn = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        off = np.array([p[0], p[1], 0.0])
        albedo = np.where(paint[:, None], np.asarray(car.color, np.float32), tpl.albedo)
        parts.append(PolySet(
            tpl.verts @ rot.T + off, tpl.normals @ rot.T, tpl.labels, albedo.astype(np.float32),
            tpl.flags, tpl.level, tpl.anchor @ rot.T + off, np.full(len(tpl), -1.0, np.float32),
        ))
    return PolySet.concat(parts)


# --------------------------------------------------------------------------- rasterizer


def _clip_near(poly: NDArray[np.float64], near: float) -> NDArray[np.float64]:
    """Sutherland-Hodgman clip of a camera-frame polygon against z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _project(vc: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.int32]:
    u = k[0, 0] * vc[..., 0] / vc[..., 2] + k[0, 2]
    v = k[1, 1] * vc[..., 1] / vc[..., 2] + k[1, 2]
    uv = np.stack([u, v], axis=-1) * (1 << _SHIFT)
    return np.clip(np.rint(uv), -(2**30), 2**30).astype(np.int32)


def _fill_polygons(
    buf: NDArray[np.int32],
    vc: NDArray[np.float64],
    values: NDArray[np.int64],
    k: NDArray[np.float64],
) -> None:
    """Draw camera-frame polygons (N, V, 3) in order, clipping those that cross the near plane."""
    if len(vc) == 0:
        return
    crossing = vc[..., 2].min(axis=1) < NEAR_M
    safe = np.where(crossing[:, None, None], 1.0, vc)
    pts = _project(safe, k)
    for i in range(len(vc)):
        if crossing[i]:
            clipped = _clip_near(vc[i], NEAR_M)
            if len(clipped) < 3:
                continue
            cv2.fillConvexPoly(buf, _project(clipped, k), int(values[i]), cv2.LINE_8, _SHIFT)
        else:
            cv2.fillConvexPoly(buf, pts[i], int(values[i]), cv2.LINE_8, _SHIFT)


def _cull(polys: PolySet, r_wc: NDArray[np.float64], t_wc: NDArray[np.float64],
          tx: float, ty: float, reach: NDArray[np.float64] | None = None
          ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Indices of polygons that may be seen (in front, in the frustum, front-facing)."""
    if len(polys) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4, 3))
    if reach is not None:
        # Cheap pre-test on anchors: drop what is far away or well behind the camera.
        rel = polys.anchor - t_wc
        ahead = rel @ r_wc[:, 2]
        near = ((rel * rel).sum(1) < (FAR_M + reach) ** 2) & (ahead > -reach)
        pre = np.nonzero(near)[0]
        idx, vc = _cull(polys.select(pre), r_wc, t_wc, tx, ty)
        return pre[idx], vc
    vc = (polys.verts - t_wc) @ r_wc
    z = vc[..., 2]
    x, y = vc[..., 0], vc[..., 1]
    ground = (polys.flags & GROUND) != 0
    keep = (z.max(1) > NEAR_M) & ((z.min(1) < FAR_M) | ground)
    keep &= ~np.all(x + z * tx < 0, axis=1) & ~np.all(z * tx - x < 0, axis=1)
    keep &= ~np.all(y + z * ty < 0, axis=1) & ~np.all(z * ty - y < 0, axis=1)
    n_c = polys.normals @ r_wc
    keep &= (n_c * vc[:, 0, :]).sum(-1) < 0.0  # front-facing only
    idx = np.nonzero(keep)[0]
    return idx, vc[idx]


def _painter_order(sub: PolySet, t_wc: NDArray[np.float64]) -> NDArray[np.int64]:
    """Ground first by priority, then everything else far to near, decals after parents."""
    dist = np.linalg.norm(sub.anchor - t_wc, axis=1)
    g = (sub.flags & GROUND) != 0
    lvl = sub.level.astype(np.float64)
    key_a = np.where(g, lvl, -dist)
    key_b = np.where(g, 0.0, lvl)
    return np.lexsort((key_b, key_a, (~g).astype(np.int8)))


# --------------------------------------------------------------------------- shading


# How strongly each class shows world-anchored grain / patchiness.
_GRAIN = np.zeros(256, np.float32)
_GRAIN[[C.ROAD, C.SIDEWALK, C.BUILDING, C.WALL, C.FENCE, C.VEGETATION, C.TERRAIN, C.CAR]] = (
    0.07, 0.08, 0.05, 0.10, 0.05, 0.25, 0.20, 0.0)
_PATCH = np.zeros(256, np.float32)
_PATCH[[C.ROAD, C.SIDEWALK, C.TERRAIN]] = (0.12, 0.10, 0.35)


def _season_albedo(polys: PolySet, cond: Condition) -> NDArray[np.float32]:
    alb = polys.albedo.copy()
    lab = polys.labels
    if cond.season != "foliage":
        dry = lab == C.TERRAIN
        grass = np.array((0.36, 0.36, 0.20), np.float32)
        w = 0.8 if cond.season == "no_foliage" else 0.45
        alb[dry] = alb[dry] * (1 - w) + grass * w
        hedge = (lab == C.VEGETATION) & ((polys.flags & CANOPY) == 0)
        if cond.season == "no_foliage":
            alb[hedge] = alb[hedge] * 0.5 + np.array((0.25, 0.22, 0.14), np.float32) * 0.5
    if cond.snow_cover:
        snow = np.array((0.93, 0.94, 0.97), np.float32)
        ground_snow = np.isin(lab, (C.TERRAIN, C.SIDEWALK)) & ((polys.flags & GROUND) != 0)
        alb[ground_snow] = snow * (0.96 + 0.04 * polys.rnd[ground_snow, None])
        road = (lab == C.ROAD) & ((polys.flags & GROUND) != 0)
        alb[road] = alb[road] * 0.35 + np.array((0.62, 0.62, 0.64), np.float32) * 0.65
        roof = (polys.flags & ROOF) != 0
        alb[roof] = snow
        bush = (lab == C.VEGETATION) & (polys.normals[:, 2] > 0.3)
        alb[bush] = alb[bush] * 0.3 + snow * 0.7
    return alb


def _shade_polys(polys: PolySet, albedo: NDArray[np.float32], light: Lighting,
                 lit_windows: NDArray[np.bool_], sun_visible: bool
                 ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Per-polygon colour in sun, colour in shadow, and emitted light."""
    n = polys.normals.astype(np.float32)
    amb = np.asarray(light.ambient, np.float32)[None] * (0.78 + 0.22 * n[:, 2:3])
    shadowed = albedo * amb
    lit = shadowed.copy()
    if sun_visible:
        ndl = np.clip(n @ np.asarray(light.sun_dir, np.float32), 0.0, None)[:, None]
        lit = lit + albedo * np.asarray(light.sun, np.float32)[None] * ndl
    emis = np.zeros_like(albedo)
    if light.window_lit_share > 0:
        warm = np.array((1.0, 0.82, 0.5), np.float32) * (0.6 + 0.4 * polys.rnd[lit_windows, None])
        emis[lit_windows] = warm
    if light.lamps_on:
        emis[(polys.flags & LAMP) != 0] = (1.6, 1.4, 1.0)
        moving = polys.rnd < 0
        emis[moving & ((polys.flags & HEADLIGHT) != 0)] = (2.0, 1.9, 1.7)
        emis[moving & ((polys.flags & TAILLIGHT) != 0)] = (1.2, 0.1, 0.05)
    return lit, shadowed, emis


@functools.lru_cache(maxsize=1)
def _textures() -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Tileable grain (white) and patch (smooth) noise textures, fixed for all worlds."""
    rng = np.random.default_rng(20240501)
    grain = rng.random((256, 256), dtype=np.float32)
    patch = rng.random((256, 256), dtype=np.float32)
    patch = np.asarray(cv2.GaussianBlur(np.tile(patch, (3, 3)), (0, 0), 5.0), np.float32)
    patch = patch[256:512, 256:512]
    patch = (patch - patch.mean()) / (patch.std() * 4.0) + 0.5
    return grain, np.clip(patch, 0.0, 1.0).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _rays(k_key: tuple[float, ...], width: int, height: int) -> NDArray[np.float64]:
    k = np.asarray(k_key).reshape(3, 3)
    us = (np.arange(width, dtype=np.float64) - k[0, 2]) / k[0, 0]
    vs = (np.arange(height, dtype=np.float64) - k[1, 2]) / k[1, 1]
    return np.stack(np.broadcast_arrays(us[None, :], vs[:, None], np.ones((1, 1))), -1)


@functools.lru_cache(maxsize=8)
def _ray_norm(k_key: tuple[float, ...], width: int, height: int) -> NDArray[np.float64]:
    return np.linalg.norm(_rays(k_key, width, height), axis=-1)


def _texture(tex: NDArray[np.float32], u: NDArray[np.float32], v: NDArray[np.float32]
             ) -> NDArray[np.float32]:
    out = cv2.remap(tex, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return np.asarray(out, dtype=np.float32)


def render_frame(
    world: World | Scene,
    world_from_camera: Pose,
    camera: CameraInfo | NDArray[np.float64],
    condition: str | Condition | None = None,
    *,
    size: tuple[int, int] | None = None,
    time_s: float = 0.0,
    frame_seed: int = 0,
) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """Render one view: (rgb (H, W, 3) uint8, labels (H, W) uint8, depth (H, W) float32 m).

    ``world_from_camera`` is the ROS optical camera pose (x right, y down, z forward).
    ``camera`` is a CameraInfo or a 3x3 K with ``size=(width, height)``. Depth is the z of
    the visible surface, exact by ray-plane intersection, 0 where the ray hits sky.
    Weather particles and sensor noise are drawn from ``frame_seed``; labels and depth
    never depend on them. A World is dressed with ``build_scene(world, condition,
    dynamic=False)``; pass a Scene to reuse one across frames (and get its traffic).
    """
    if isinstance(camera, CameraInfo):
        k = camera.k_matrix
        width, height = camera.width, camera.height
    else:
        k = np.asarray(camera, dtype=np.float64).reshape(3, 3)
        if size is None:
            raise UsageError("render_frame with a bare K needs size=(width, height)")
        width, height = size
    if isinstance(world, Scene):
        scene = world
        if condition is not None and parse_condition(condition) != scene.condition:
            raise UsageError(
                f"render_frame got a scene built for {scene.condition.name!r} but condition "
                f"{parse_condition(condition).name!r}; build a scene for that condition")
    else:
        scene = build_scene(world, condition or "overcast", dynamic=False)
    cond = scene.condition
    light = cond.lighting
    r_wc = world_from_camera.rotation
    t_wc = world_from_camera.t_xyz

    # Visible polygons of the static scene and of the traffic, in painter's order.
    tx = (max(k[0, 2], width - 1 - k[0, 2]) + 2) / k[0, 0]
    ty = (max(k[1, 2], height - 1 - k[1, 2]) + 2) / k[1, 1]
    idx_s, vc_s = _cull(scene.polys, r_wc, t_wc, tx, ty, scene.reach)
    moving = _moving_polys(scene, time_s, t_wc)
    idx_m, vc_m = _cull(moving, r_wc, t_wc, tx, ty)
    sub = PolySet.concat([scene.polys.select(idx_s), moving.select(idx_m)])
    lit_windows = np.r_[scene.lit_windows[idx_s], np.zeros(len(idx_m), bool)]
    vc = np.concatenate([vc_s, vc_m])
    order = _painter_order(sub, t_wc)
    sub, vc, lit_windows = sub.select(order), vc[order], lit_windows[order]
    n_vis = len(sub)

    idbuf = np.zeros((height, width), np.int32)
    _fill_polygons(idbuf, vc, np.arange(1, n_vis + 1), k)
    pid = idbuf - 1
    sky = pid < 0
    pid_c = np.where(sky, 0, pid)
    ray_c = _rays(tuple(k.reshape(-1)), width, height)
    ray_w = ray_c @ r_wc.T  # world direction of each pixel's ray, z_camera = 1

    if n_vis == 0:
        depth64 = np.zeros((height, width))
        labels = np.full((height, width), C.SKY, np.uint8)
        img = np.zeros((height, width, 3), np.float32)
        emis_px = np.zeros_like(img)
    else:
        # Exact depth: the plane n.X = d of the polygon a pixel shows gives 1/z = (n.r)/d,
        # affine in the normalised pixel coordinates of the ray r = (u, v, 1).
        n_c = sub.normals @ r_wc
        d_c = (n_c * vc[:, 0, :]).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_plane = n_c / d_c[:, None]
        inv_z = (inv_plane[:, 0][pid_c] * ray_c[..., 0] + inv_plane[:, 1][pid_c] * ray_c[..., 1]
                 + inv_plane[:, 2][pid_c])
        with np.errstate(divide="ignore", invalid="ignore"):
            depth64 = 1.0 / inv_z
        depth64 = np.where(np.isfinite(depth64) & (depth64 > NEAR_M), depth64, NEAR_M)
        depth64 = np.minimum(depth64, 2000.0)
        depth64[sky] = 0.0
        labels = np.where(sky, np.uint8(C.SKY), sub.labels[pid_c]).astype(np.uint8)

        albedo = _season_albedo(sub, cond)
        lit_c, shadow_c, emis_c = _shade_polys(sub, albedo, light, lit_windows, light.has_sun)
        img = np.take(lit_c, pid_c, axis=0)
        pw = (depth64[..., None] * ray_w + t_wc).astype(np.float32)
        ground_px = ~sky & ((sub.flags[pid_c] & GROUND) != 0)
        if light.has_sun and len(scene.shadows):
            _apply_shadows(img, scene, shadow_c, pid_c, ground_px, r_wc, t_wc, k)
        # World-anchored texture, so the same surface looks the same from any viewpoint.
        grain_tex, patch_tex = _textures()
        gu = ((pw[..., 0] + 0.5 * pw[..., 2]) / 0.3).astype(np.float32)
        gv = ((pw[..., 1] + 0.8 * pw[..., 2]) / 0.3).astype(np.float32)
        grain = _texture(grain_tex, gu, gv)
        patch = _texture(patch_tex, pw[..., 0] / 0.75, pw[..., 1] / 0.75)
        fade = np.clip(1.0 - depth64.astype(np.float32) / 40.0, 0.0, 1.0)
        tex = 1.0 + _GRAIN[labels] * fade * (2 * grain - 1) + _PATCH[labels] * ground_px * (
            2 * patch - 1)
        img *= tex[..., None]
        if light.lamps_on:
            _apply_lamps(img, scene, light, sub, albedo, pid_c, pw, sky, r_wc, t_wc)
        emis_px = np.take(emis_c, pid_c, axis=0)
        emis_px[sky] = 0.0
        img += emis_px

    depth = depth64.astype(np.float32)
    # Sky: a vertical gradient, with a glow around the sun when it is out.
    sky_dir = ray_w[sky] / _ray_norm(tuple(k.reshape(-1)), width, height)[sky][:, None]
    elev = np.clip(sky_dir[:, 2], 0.0, 1.0)
    tsky = (1.0 - (1.0 - elev) ** 3)[:, None].astype(np.float32)
    sky_px = (np.asarray(light.sky_horizon, np.float32) * (1 - tsky)
              + np.asarray(light.sky_zenith, np.float32) * tsky)
    if light.has_sun:
        cs = np.clip(sky_dir @ np.asarray(light.sun_dir), 0.0, 1.0).astype(np.float32)
        sky_px += (cs**60 * 0.8 + cs**8 * 0.15)[:, None] * np.array((1.0, 0.9, 0.7), np.float32)
    img[sky] = sky_px

    rng = np.random.default_rng(np.random.SeedSequence([frame_seed, 12345]))
    img = _weather(img, depth, sky, cond, light, rng)
    if light.lamps_on:
        # Bloom around lamps, lit windows and headlights; wider in fog.
        bright = np.clip(emis_px - 0.5, 0.0, None)
        sigma = max(1.0, width / 160.0) * (3.0 if cond.weather == "fog" else 1.5)
        img += cv2.GaussianBlur(bright, (0, 0), sigma) * (1.2 if cond.weather == "fog" else 0.8)
    if light.noise_sigma > 0:
        img += rng.normal(0.0, light.noise_sigma, img.shape).astype(np.float32)
    rgb = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return rgb, labels, depth


def _apply_shadows(img: NDArray[np.float32], scene: Scene, shadow_c: NDArray[np.float32],
                   pid_c: NDArray[np.int64], ground_px: NDArray[np.bool_],
                   r_wc: NDArray[np.float64], t_wc: NDArray[np.float64],
                   k: NDArray[np.float64]) -> None:
    # A ground pixel is in shadow exactly when its ground point lies inside a shadow
    # polygon on the ground plane; objects above the ground are never masked.
    smask = np.zeros(pid_c.shape, np.int32)
    sh = scene.shadows
    near = (((sh[:, :, :2] - t_wc[:2]) ** 2).sum(-1).min(axis=1)) < FAR_M**2
    vc = (sh[near] - t_wc) @ r_wc
    z, x, y = vc[..., 2], vc[..., 0], vc[..., 1]
    h, w = pid_c.shape
    tx = (max(k[0, 2], w - 1 - k[0, 2]) + 2) / k[0, 0]
    ty = (max(k[1, 2], h - 1 - k[1, 2]) + 2) / k[1, 1]
    keep = (z.max(1) > NEAR_M) & ~np.all(x + z * tx < 0, axis=1) & ~np.all(z * tx - x < 0, axis=1)
    keep &= ~np.all(y + z * ty < 0, axis=1) & ~np.all(z * ty - y < 0, axis=1)
    vc = vc[keep]
    _fill_polygons(smask, vc, np.ones(len(vc), np.int64), k)
    in_shadow = ground_px & (smask > 0)
    img[in_shadow] = shadow_c[pid_c[in_shadow]]


def _apply_lamps(img: NDArray[np.float32], scene: Scene, light: Lighting, sub: PolySet,
                 albedo: NDArray[np.float32], pid_c: NDArray[np.int64], pw: NDArray[np.float32],
                 sky: NDArray[np.bool_], r_wc: NDArray[np.float64],
                 t_wc: NDArray[np.float64]) -> None:
    normals_px = np.take(sub.normals.astype(np.float32), pid_c, axis=0)
    alb_px = np.take(albedo, pid_c, axis=0)
    nx, ny, nz = (np.ascontiguousarray(normals_px[..., i]) for i in range(3))
    px, py, pz = (np.ascontiguousarray(pw[..., i]) for i in range(3))
    lamps = scene.world.lamps
    acc = np.zeros(pid_c.shape, np.float32)
    if len(lamps):
        d2 = ((lamps - t_wc) ** 2).sum(1)
        near_l = lamps[np.argsort(d2)[:8]]
        near_l = near_l[((near_l - t_wc) ** 2).sum(1) < 60.0**2]
        for lx, ly, lz in near_l.astype(np.float32):
            vx, vy, vz = lx - px, ly - py, lz - pz
            dd = vx * vx + vy * vy + vz * vz + np.float32(1e-3)
            inv = 1.0 / np.sqrt(dd)
            cos_n = np.maximum((nx * vx + ny * vy + nz * vz) * inv, 0.0)
            down = np.maximum(vz * inv, 0.0)  # lamps shine downward
            acc += 40.0 * cos_n * (0.2 + 0.8 * down) / (dd + 4.0)
    acc[sky] = 0.0
    img += alb_px * acc[..., None] * np.array((1.0, 0.78, 0.5), np.float32)
    if light.headlights_on:
        src = t_wc + r_wc @ np.array([0.0, 0.9, 0.3])
        fwd = r_wc @ np.array([0.0, 0.12, 1.0])
        fwd = (fwd / np.linalg.norm(fwd)).astype(np.float32)
        sx, sy, sz = src.astype(np.float32)
        vx, vy, vz = px - sx, py - sy, pz - sz
        dd = vx * vx + vy * vy + vz * vz + np.float32(1e-3)
        inv = 1.0 / np.sqrt(dd)
        cone = np.clip(((vx * fwd[0] + vy * fwd[1] + vz * fwd[2]) * inv - 0.90) / 0.10, 0.0, 1.0)
        cos_n = np.maximum(-(nx * vx + ny * vy + nz * vz) * inv, 0.0)
        boost = np.where((sub.flags[pid_c] & SIGN_FACE) != 0, 5.0, 1.0).astype(np.float32)
        hl = 60.0 * cone * cos_n * boost / (dd + 10.0)
        hl[sky] = 0.0
        img += alb_px * hl[..., None] * np.array((1.0, 0.97, 0.9), np.float32)


def _weather(img: NDArray[np.float32], depth: NDArray[np.float32], sky: NDArray[np.bool_],
             cond: Condition, light: Lighting, rng: np.random.Generator) -> NDArray[np.float32]:
    """Rain, snow and fog: they change the look only, never labels or depth."""
    h, w = depth.shape
    scale = w / 320.0
    dist = np.where(sky, 1e4, depth)
    if cond.weather == "fog":
        fog_col = np.asarray(light.sky_horizon, np.float32) * 0.55 + np.float32(0.2) * (
            np.mean(light.ambient))
        f = (1.0 - np.exp(-dist / 28.0))[..., None].astype(np.float32)
        img = (img * (1 - f) + fog_col * f).astype(np.float32)
    elif cond.weather == "rain":
        f = (1.0 - np.exp(-dist / 140.0))[..., None].astype(np.float32)
        grey = np.asarray(light.sky_horizon, np.float32) * 0.7
        img = img * 0.8
        img = img * (1 - f) + grey * f
        mean = img.mean(axis=(0, 1), keepdims=True)
        img = mean + (img - mean) * 0.75
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.6 * scale), np.float32)
        streaks = np.zeros((h, w), np.float32)
        n = int(220 * scale * scale)
        x0 = rng.uniform(0, w, n)
        y0 = rng.uniform(-10, h, n)
        ln = rng.uniform(6, 16, n) * scale
        ang = np.deg2rad(rng.normal(100.0, 3.0))
        dx, dy = np.cos(ang), np.sin(ang)
        for i in range(n):
            p0 = (int(x0[i]), int(y0[i]))
            p1 = (int(x0[i] + dx * ln[i]), int(y0[i] + dy * ln[i]))
            cv2.line(streaks, p0, p1, float(rng.uniform(0.3, 0.7)), 1, cv2.LINE_AA)
        # Raindrops on the lens: a few blurred bright blobs.
        drops = np.zeros((h, w), np.float32)
        for _ in range(int(8 * scale)):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            cv2.circle(drops, c, int(rng.uniform(2, 6) * scale), 1.0, -1)
        drops = np.asarray(cv2.GaussianBlur(drops, (0, 0), 2.0 * scale), np.float32)
        tone = float(np.mean(light.ambient)) * 0.6 + 0.1
        img = (img + (streaks[..., None] * 0.35 + drops[..., None] * 0.15) * tone).astype(np.float32)
    elif cond.weather == "snow":
        f = (1.0 - np.exp(-dist / 90.0))[..., None].astype(np.float32)
        haze = np.float32(0.55 * np.mean(light.sky_horizon) + 0.35 * np.mean(light.ambient))
        img = img * 0.85 + 0.15 * haze
        img = img * (1 - f) + haze * f
        flakes = np.zeros((h, w), np.float32)
        n = int(450 * scale * scale)
        xs = rng.uniform(0, w, n)
        ys = rng.uniform(0, h, n)
        rs = rng.choice([0, 1, 1, 2, 3], n)
        for i in range(n):
            r = max(0, int(rs[i] * scale))
            cv2.circle(flakes, (int(xs[i]), int(ys[i])), r, float(rng.uniform(0.5, 1.0)), -1,
                       cv2.LINE_AA)
        flakes = np.asarray(cv2.GaussianBlur(flakes, (0, 0), 0.7 * scale), np.float32)
        tone = max(float(np.mean(light.ambient)), 0.25)
        img = img * (1 - flakes[..., None] * 0.8) + flakes[..., None] * 0.95 * tone
    return img
