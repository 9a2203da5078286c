"""The fleet augmentation: output size, reproducibility, geometry that moves content, light."""

from __future__ import annotations

import numpy as np

from logloc.training.augment import FleetAugmentConfig, fleet_geometry, fleet_view


def _image(h: int = 120, w: int = 160) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, ((x // 10 + y // 10) % 2) * 255], axis=2).astype(np.uint8)


def test_views_have_the_asked_size_and_are_reproducible() -> None:
    img = _image()
    before = img.copy()
    a = [fleet_view(img, np.random.default_rng(5), 90, 68) for _ in range(2)]
    assert np.array_equal(a[0], a[1])
    rng = np.random.default_rng(0)
    outs = [fleet_view(img, rng, w, h) for w, h in ((90, 68), (110, 55), (64, 64), (40, 90))]
    assert [o.shape for o in outs] == [(68, 90, 3), (55, 110, 3), (64, 64, 3), (90, 40, 3)]
    assert all(o.dtype == np.uint8 for o in outs)
    assert np.array_equal(img, before)


def test_a_clean_full_crop_keeps_the_content_and_its_aspect() -> None:
    """With every transform off and the whole image as the crop, the view is the image
    resized: a 2:1 frame at 2:1 is not squashed (its left and right halves stay apart)."""
    img = _image(32, 64)
    cfg = FleetAugmentConfig(min_crop=1.0, p_roll=0, p_perspective=0, p_lens=0)
    out = fleet_geometry(img, np.random.default_rng(0), 64, 32, cfg)
    assert np.abs(out.astype(int) - img).mean() < 2.0


def test_roll_and_lens_move_the_content() -> None:
    img = _image()
    plain = FleetAugmentConfig(min_crop=1.0, p_roll=0, p_perspective=0, p_lens=0)
    rolled = FleetAugmentConfig(min_crop=1.0, p_roll=1.0, p_perspective=0, p_lens=0)
    lens = FleetAugmentConfig(min_crop=1.0, p_roll=0, p_perspective=0, p_lens=1.0)
    base = fleet_geometry(img, np.random.default_rng(1), 80, 60, plain).astype(int)
    for cfg in (rolled, lens):
        diffs = [np.abs(fleet_geometry(img, np.random.default_rng(s), 80, 60, cfg).astype(int)
                        - base).mean() for s in range(4)]
        assert max(diffs) > 5.0


def test_night_darkens() -> None:
    img = _image()
    night = FleetAugmentConfig(p_night=1.0, p_jpeg=0.0, p_roll=0.0, p_perspective=0.0, p_lens=0.0,
                               p_glare=0.0, p_fog=0.0, p_motion=0.0, p_temperature=0.0,
                               p_clean=0.0, min_crop=1.0)
    means = [fleet_view(img, np.random.default_rng(s), 80, 60, night).mean() for s in range(6)]
    assert np.mean(means) < 0.8 * img.mean()
