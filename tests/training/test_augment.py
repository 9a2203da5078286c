"""Training augmentation: shape, dtype, randomness, and the input left untouched."""

from __future__ import annotations

import numpy as np

from logloc.training.augment import AugmentConfig, augment_batch, augment_image


def _image() -> np.ndarray:
    y, x = np.mgrid[0:64, 0:96]
    return np.stack([x * 2, y * 3, (x + y) % 256], axis=2).astype(np.uint8)


def test_augment_changes_the_image_not_its_shape() -> None:
    img = _image()
    before = img.copy()
    rng = np.random.default_rng(0)
    outs = [augment_image(img, rng) for _ in range(8)]
    assert np.array_equal(img, before)
    assert all(o.shape == img.shape and o.dtype == np.uint8 for o in outs)
    # every copy differs from the input and from the others
    assert all(np.abs(o.astype(int) - img).mean() > 1.0 for o in outs)
    assert len({o.tobytes() for o in outs}) == 8


def test_augment_is_reproducible_and_can_be_turned_off() -> None:
    img = _image()
    a = augment_batch(np.stack([img, img]), np.random.default_rng(3))
    b = augment_batch(np.stack([img, img]), np.random.default_rng(3))
    assert np.array_equal(a, b) and not np.array_equal(a[0], a[1])
    off = AugmentConfig(max_scale=0, max_shift=0, gamma=0, contrast=0, brightness=0, cast=0,
                        p_grey=0, p_haze=0, p_snow=0, p_blur=0, noise=0)
    assert np.array_equal(augment_image(img, np.random.default_rng(0), off), img)


def test_augment_keeps_the_scene_recognisable() -> None:
    """A mild transform keeps most of the structure: correlation with the input stays high."""
    img = _image().astype(np.float32)
    out = augment_image(img.astype(np.uint8), np.random.default_rng(1),
                        AugmentConfig(p_haze=0, p_snow=0, noise=0)).astype(np.float32)
    r = np.corrcoef(img[..., 0].ravel(), out[..., 0].ravel())[0, 1]
    assert r > 0.6
