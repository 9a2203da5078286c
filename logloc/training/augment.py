"""Training augmentation that mimics season, weather, light and small viewpoint change.

Each training image (uint8 RGB at the model's input size) gets, independently:

- geometric: a random scale (zoom) and shift, as from a camera a little off the path or
  a frame taken a few metres earlier or later, with reflected borders;
- photometric: gamma, contrast and brightness (day, dusk, overcast), a colour cast
  (low sun, sodium light), partial desaturation, haze blended towards a bright grey (fog,
  snowfall), a bright overlay of the lower image half (snow cover), blur (rain, motion)
  and sensor noise (night).

The same function serves anchors, positives and negatives, so a tuple's images never
share one transform: the model cannot learn the transform, only the place.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class AugmentConfig:
    """Strengths of each transform (0 turns one off); probabilities per image."""

    max_scale: float = 0.06  # zoom in by up to 6 % (and out by half as much)
    max_shift: float = 0.04  # of the image width / height
    gamma: float = 0.5  # log-uniform in [1/(1+g), 1+g]
    contrast: float = 0.4
    brightness: float = 0.25  # of the full range
    cast: float = 0.12  # per-channel gain spread
    p_grey: float = 0.3
    p_haze: float = 0.25
    p_snow: float = 0.2
    p_blur: float = 0.25
    noise: float = 0.04  # std of the Gaussian noise, of the full range, at most


def augment_image(image: NDArray[np.uint8], rng: np.random.Generator,
                  cfg: AugmentConfig | None = None) -> NDArray[np.uint8]:
    """One randomly transformed copy of ``image`` ((H, W, 3) uint8); the input is untouched."""
    cfg = cfg or AugmentConfig()
    h, w = image.shape[:2]
    img: NDArray[np.uint8] = image
    if cfg.max_scale > 0 or cfg.max_shift > 0:
        s = 1.0 + rng.uniform(-0.5 * cfg.max_scale, cfg.max_scale)
        tx = rng.uniform(-cfg.max_shift, cfg.max_shift) * w
        ty = rng.uniform(-cfg.max_shift, cfg.max_shift) * h
        m = np.array([[s, 0.0, (1 - s) * w / 2 + tx], [0.0, s, (1 - s) * h / 2 + ty]])
        img = np.asarray(cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REFLECT_101), dtype=np.uint8)
    x: NDArray[np.float32] = img.astype(np.float32) / 255.0
    if cfg.p_grey and rng.random() < cfg.p_grey:
        grey = x.mean(axis=2, keepdims=True)
        a = rng.uniform(0.5, 1.0)
        x = a * grey + (1 - a) * x
    if cfg.gamma:
        x = np.power(np.clip(x, 0.0, 1.0), np.exp(rng.uniform(-1, 1) * np.log1p(cfg.gamma)))
    if cfg.cast:
        x = x * (1.0 + rng.uniform(-cfg.cast, cfg.cast, size=3)).astype(np.float32)
    if cfg.contrast or cfg.brightness:
        c = 1.0 + rng.uniform(-cfg.contrast, cfg.contrast)
        b = rng.uniform(-cfg.brightness, cfg.brightness)
        x = ((x - 0.5) * c + 0.5 + b).astype(np.float32)
    if cfg.p_haze and rng.random() < cfg.p_haze:
        a = rng.uniform(0.15, 0.55)
        x = (1 - a) * x + a * rng.uniform(0.6, 0.95)
    if cfg.p_snow and rng.random() < cfg.p_snow:
        top = int(h * rng.uniform(0.45, 0.7))
        a = rng.uniform(0.3, 0.7)
        x[top:] = (1 - a) * x[top:] + a * rng.uniform(0.8, 1.0)
    if cfg.p_blur and rng.random() < cfg.p_blur:
        k = int(rng.choice([3, 5]))
        x = np.asarray(cv2.GaussianBlur(x, (k, k), 0), dtype=np.float32)
    if cfg.noise:
        x = x + rng.normal(0.0, rng.uniform(0, cfg.noise), size=x.shape).astype(np.float32)
    return np.asarray(np.clip(x * 255.0 + 0.5, 0, 255), dtype=np.uint8)


def augment_batch(images: NDArray[np.uint8], rng: np.random.Generator,
                  cfg: AugmentConfig | None = None) -> NDArray[np.uint8]:
    """``augment_image`` on each of (B, H, W, 3) images; a new array."""
    return np.stack([augment_image(im, rng, cfg) for im in images])


# -- what fleets see: lenses, roll, night, fog, motion, compression --------------------------

@dataclass(frozen=True)
class FleetAugmentConfig:
    """The generic descriptor's augmentation (``fleet_view``); probabilities per image.

    Geometry (one resampling): a crop of ``min_crop`` .. 1 of the largest box of the
    output's aspect, shifted anywhere inside the image; camera roll up to ``max_roll_deg``;
    a small perspective change (``perspective``, corner shifts as a share of the size: the
    camera a little off the path or turned); radial lens distortion (barrel up to fisheye
    strength, or mild pincushion), optionally with a fisheye's dark rim. Light: the
    season/weather transforms of ``augment_image``, plus night (dark gamma, low gain, warm
    or cold colour temperature, strong sensor noise), glare (a lamp or low sun: a bright
    blob with a halo), fog (contrast to a grey veil, softened), motion blur along a random
    direction and JPEG compression artefacts.
    """

    min_crop: float = 0.6
    p_roll: float = 0.45
    max_roll_deg: float = 30.0
    p_perspective: float = 0.4
    perspective: float = 0.08
    p_lens: float = 0.35
    p_rim: float = 0.3  # of the lens-warped images
    p_night: float = 0.15
    p_glare: float = 0.1
    p_fog: float = 0.12
    p_motion: float = 0.15
    p_jpeg: float = 0.3
    p_temperature: float = 0.35
    p_clean: float = 0.2  # only the crop: the model also sees undisturbed views
    base: AugmentConfig = AugmentConfig(max_scale=0.0, max_shift=0.0, gamma=0.4, p_haze=0.1,
                                        p_snow=0.08, p_blur=0.15, noise=0.03)


def _output_grid(out_w: int, out_h: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Output pixel centres in normalised units: x in [-a, a], y in [-1, 1] (a = aspect)."""
    ys, xs = np.mgrid[0:out_h, 0:out_w].astype(np.float32)
    s = 2.0 / out_h
    return (xs + 0.5 - out_w / 2) * s, (ys + 0.5 - out_h / 2) * s


def fleet_geometry(image: NDArray[np.uint8], rng: np.random.Generator, out_w: int, out_h: int,
                   cfg: FleetAugmentConfig, clean: bool = False) -> NDArray[np.uint8]:
    """``image`` cropped, rolled, tilted and lens-warped into (out_h, out_w, 3), one remap."""
    h, w = image.shape[:2]
    aspect = out_w / out_h
    # The largest box of the output's aspect inside the image, then a random share of it.
    box_h = min(h, w / aspect)
    scale = rng.uniform(cfg.min_crop, 1.0) if not clean else rng.uniform(0.85, 1.0)
    box_h *= scale
    half_h = box_h / 2
    half_w = half_h * aspect
    cx = rng.uniform(half_w, w - half_w) if w > 2 * half_w else w / 2
    cy = rng.uniform(half_h, h - half_h) if h > 2 * half_h else h / 2
    x, y = _output_grid(out_w, out_h)
    if not clean and rng.random() < cfg.p_lens:
        r2 = (x * x + y * y) / (aspect * aspect + 1.0)  # 1 at the corners
        if rng.random() < 0.8:  # barrel (wide angle .. fisheye): edges gather more scene
            k1 = rng.uniform(0.1, 0.6)
            k = 1.0 + k1 * r2 + 0.5 * k1 * r2 * r2
            shrink = 1.0 / (1.0 + 1.5 * k1)  # keep the corners' source inside the box
        else:  # pincushion
            k = 1.0 - rng.uniform(0.03, 0.15) * r2
            shrink = 1.0
        x = np.asarray(x * k * shrink, dtype=np.float32)
        y = np.asarray(y * k * shrink, dtype=np.float32)
    if not clean and rng.random() < cfg.p_perspective:
        # Projective tilt: a homography close to identity in normalised units.
        p = cfg.perspective
        gx, gy = rng.uniform(-p, p, size=2) / 2.0
        denom = 1.0 + gx * x + gy * y
        x, y = x / denom, y / denom
    if not clean and rng.random() < cfg.p_roll:
        t = np.radians(rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg))
        c, s = np.cos(t), np.sin(t)
        x, y = c * x - s * y, s * x + c * y
    # Continuous image coordinates (pixel centres at .5) to remap's pixel indices.
    map_x = (cx + x * half_h - 0.5).astype(np.float32)
    map_y = (cy + y * half_h - 0.5).astype(np.float32)
    src = image
    step = 2.0 * half_h / out_h  # source pixels per output pixel
    if step > 1.5:  # pre-shrink so the remap does not alias
        f = 1.0 / (step / 1.2)
        src = np.asarray(cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))),
                                    interpolation=cv2.INTER_AREA), dtype=np.uint8)
        map_x = (map_x + 0.5) * (src.shape[1] / w) - 0.5
        map_y = (map_y + 0.5) * (src.shape[0] / h) - 0.5
    return np.asarray(cv2.remap(src, map_x, map_y, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT_101), dtype=np.uint8)


def _night(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    x = np.asarray(np.power(np.clip(x, 0.0, 1.0), rng.uniform(1.2, 2.2)) * rng.uniform(0.4, 0.85),
                   dtype=np.float32)
    shot = np.sqrt(np.clip(x, 0.0, 1.0) * rng.uniform(0.002, 0.01))
    noise = rng.normal(0.0, 1.0, size=x.shape).astype(np.float32)
    return (x + noise * (shot + rng.uniform(0.005, 0.03))).astype(np.float32)


def _temperature(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    t = rng.uniform(-1.0, 1.0)  # < 0 cold (blue), > 0 warm (sodium lamps, low sun)
    gains = np.array([1.0 + 0.3 * t, 1.0 + 0.05 * t, 1.0 - 0.35 * t], dtype=np.float32)
    return (x * gains).astype(np.float32)


def _glare(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    h, w = x.shape[:2]
    cy, cx = rng.uniform(0, h), rng.uniform(0, w)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xs - cx) ** 2 + (ys - cy) ** 2) / (max(h, w) ** 2)
    sigma = rng.uniform(0.003, 0.05)
    blob = np.exp(-r2 / sigma) + 0.3 * np.exp(-r2 / (8 * sigma))
    tint = np.array([1.0, rng.uniform(0.8, 1.0), rng.uniform(0.5, 1.0)], dtype=np.float32)
    return (x + rng.uniform(0.4, 1.2) * blob[:, :, None] * tint).astype(np.float32)


def _fog(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    h = x.shape[0]
    a = rng.uniform(0.3, 0.75)
    # Denser towards the horizon row band (distance), lighter at the image bottom (near).
    ramp = np.linspace(1.0, rng.uniform(0.4, 1.0), h, dtype=np.float32)[:, None, None]
    veil = rng.uniform(0.55, 0.9)
    out = (1 - a * ramp) * x + a * ramp * veil
    return np.asarray(cv2.GaussianBlur(out.astype(np.float32), (3, 3), 0), dtype=np.float32)


def _motion_blur(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    n = int(rng.integers(3, 8))
    kernel = np.zeros((n, n), dtype=np.float32)
    kernel[n // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), float(rng.uniform(0, 180)), 1.0)
    kernel = np.asarray(cv2.warpAffine(kernel, rot, (n, n)), dtype=np.float32)
    kernel /= max(float(kernel.sum()), 1e-6)
    return np.asarray(cv2.filter2D(x, -1, kernel, borderType=cv2.BORDER_REFLECT_101),
                      dtype=np.float32)


def _rim(x: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
    """A fisheye's dark image-circle border."""
    h, w = x.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.sqrt(((xs + 0.5 - w / 2) / (w / 2)) ** 2 + ((ys + 0.5 - h / 2) / (h / 2)) ** 2)
    edge = rng.uniform(1.0, 1.35)
    mask = np.clip((edge - r) / 0.08, 0.0, 1.0)
    return (x * mask[:, :, None]).astype(np.float32)


def fleet_view(image: NDArray[np.uint8], rng: np.random.Generator, out_w: int, out_h: int,
               cfg: FleetAugmentConfig | None = None) -> NDArray[np.uint8]:
    """One randomly transformed (out_h, out_w, 3) view of ``image`` (see FleetAugmentConfig)."""
    cfg = cfg or FleetAugmentConfig()
    clean = rng.random() < cfg.p_clean
    geo = fleet_geometry(image, rng, out_w, out_h, cfg, clean)
    if clean:
        return geo
    lens_rim = rng.random() < cfg.p_lens * cfg.p_rim
    x = augment_image(geo, rng, cfg.base).astype(np.float32) / 255.0
    if rng.random() < cfg.p_temperature:
        x = _temperature(x, rng)
    if rng.random() < cfg.p_fog:
        x = _fog(x, rng)
    if rng.random() < cfg.p_night:
        x = _night(x, rng)
    if rng.random() < cfg.p_glare:
        x = _glare(x, rng)
    if rng.random() < cfg.p_motion:
        x = _motion_blur(x, rng)
    if lens_rim:
        x = _rim(x, rng)
    out = np.asarray(np.clip(x * 255.0 + 0.5, 0, 255), dtype=np.uint8)
    if rng.random() < cfg.p_jpeg:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(15, 70))])
        if ok:
            out = np.asarray(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED), dtype=np.uint8).reshape(out.shape)
    return out
