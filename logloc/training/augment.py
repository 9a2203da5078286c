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
