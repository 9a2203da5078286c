"""Tests for the SeqSLAM-style thumbnail descriptor."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.descriptors import METRIC_L1, create_method
from logloc.descriptors.thumbnail import patch_normalise
from logloc.errors import DescriptorError


def _grey_rgb(grey: np.ndarray) -> np.ndarray:
    return np.repeat(grey.astype(np.uint8)[:, :, None], 3, axis=2)


def test_patch_normalisation_known_answer() -> None:
    # Four 2x2 patches: a ramp, a constant, and two with known mean and std.
    grey = np.array(
        [
            [0, 2, 7, 7],
            [0, 2, 7, 7],
            [10, 10, 0, 4],
            [10, 14, 8, 12],
        ],
        dtype=np.uint8,
    )
    method = create_method("thumbnail", width=4, height=4, patch=2)
    out = method.describe([_grey_rgb(grey)])
    assert out.shape == (1, 16) and out.dtype == np.float32
    s3, s20 = np.sqrt(3.0), np.sqrt(20.0)
    expected = np.array(
        [
            [-1, 1, 0, 0],
            [-1, 1, 0, 0],
            [-1 / s3, -1 / s3, -6 / s20, -2 / s20],
            [-1 / s3, 3 / s3, 2 / s20, 6 / s20],
        ],
        dtype=np.float32,
    )
    np.testing.assert_allclose(out[0].reshape(4, 4), expected, atol=1e-5)


def test_each_patch_has_zero_mean_unit_std() -> None:
    rng = np.random.default_rng(1)
    grey = rng.random((24, 32)).astype(np.float32) * 255
    out = patch_normalise(grey, 8).reshape(3, 8, 4, 8)
    np.testing.assert_allclose(out.mean(axis=(1, 3)), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.std(axis=(1, 3)), 1.0, atol=1e-4)


def test_constant_image_gives_zeros_not_nan() -> None:
    method = create_method("thumbnail")
    out = method.describe([np.full((120, 160, 3), 200, np.uint8)])
    assert np.all(np.isfinite(out))
    assert not out.any()


def test_shapes_dim_metric_and_mixed_sizes() -> None:
    method = create_method("thumbnail", width=16, height=12, patch=4)
    assert method.metric == METRIC_L1
    assert not method.needs_fit and method.fitted
    rng = np.random.default_rng(0)
    images = [
        rng.integers(0, 256, (120, 160, 3), dtype=np.uint8),
        rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
        rng.integers(0, 256, (7, 9, 3), dtype=np.uint8),
    ]
    method.fit(images)  # a no-op, but part of the contract
    out = method.describe(images)
    assert out.shape == (3, method.dim) == (3, 192)
    assert out.dtype == np.float32
    assert method.describe([]).shape == (0, 192)


def test_same_scene_scaled_gives_nearly_the_same_thumbnail() -> None:
    rng = np.random.default_rng(2)
    small = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    big = np.kron(small, np.ones((4, 4, 1), np.uint8))
    method = create_method("thumbnail", width=32, height=24, patch=4)
    a, b = method.describe([small, big])
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_bad_images_are_rejected_with_their_shape() -> None:
    method = create_method("thumbnail")
    with pytest.raises(DescriptorError, match=r"image 1 has shape \(10, 10\)"):
        method.describe([np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10), np.uint8)])
    with pytest.raises(DescriptorError, match="float64"):
        method.describe([np.zeros((10, 10, 3))])


@pytest.mark.parametrize(
    "options", [{"width": 30, "patch": 8}, {"patch": 0}, {"width": -1}, {"height": 2.5}]
)
def test_bad_options_are_rejected(options: dict[str, object]) -> None:
    with pytest.raises(DescriptorError, match="thumbnail"):
        create_method("thumbnail", **options)
