"""Tests for DenseVLAD: RootSIFT, k-means, VLAD normalisation, fit and state round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from logloc.descriptors import (
    METRIC_L2,
    DenseVLAD,
    create_method,
    load_method,
    method_from_state,
    pairwise_distances,
    save_state,
)
from logloc.descriptors.dense_sift import SIFT_DIM
from logloc.descriptors.vlad import fit_pca_whitening, kmeans, root_sift, vlad
from logloc.errors import DescriptorError

SMALL = {"long_side": 64, "sizes": [4, 8], "step": 4, "k": 8, "max_fit_descriptors": 4000}


def _scene(seed: int, height: int = 48, width: int = 64) -> np.ndarray:
    """A textured RGB image: smoothed noise with a few hard-edged rectangles."""
    rng = np.random.default_rng(seed)
    noise = rng.random((height // 4, width // 4, 3)).astype(np.float32)
    image = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC) * 160
    for _ in range(4):
        x, y = rng.integers(0, width - 8), rng.integers(0, height - 8)
        image[y : y + rng.integers(4, 16), x : x + rng.integers(4, 16)] = rng.integers(0, 255)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scenes() -> list[np.ndarray]:
    return [_scene(seed) for seed in range(6)]


@pytest.fixture(scope="module")
def fitted(scenes: list[np.ndarray]) -> DenseVLAD:
    method = create_method("densevlad", **SMALL)
    assert isinstance(method, DenseVLAD)
    method.fit(scenes)
    return method


def test_root_sift_rows_have_unit_l2_and_drop_empty_rows() -> None:
    raw = np.array([[4.0, 0.0, 12.0], [0.0, 0.0, 0.0], [1.0, 1.0, 2.0]], np.float32)
    out = root_sift(raw)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[0], [0.5, 0.0, np.sqrt(0.75)], rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, rtol=1e-6)


def test_vlad_known_answer_and_normalisation() -> None:
    centroids = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], np.float32)
    x = np.array([[1.0, 0.0], [0.0, 3.0], [10.0, 2.0]], np.float32)
    out = vlad(x, centroids).reshape(3, 2)
    # Residual sums: word 0 gets (1, 3), word 1 gets (0, 2), word 2 is empty.
    expected = np.array([[1.0, 3.0] / np.sqrt(10.0), [0.0, 1.0], [0.0, 0.0]]) / np.sqrt(2.0)
    np.testing.assert_allclose(out, expected, rtol=1e-6)


def test_vlad_blocks_are_unit_or_zero_and_vector_is_unit(fitted: DenseVLAD) -> None:
    out = fitted.describe([_scene(100), _scene(101)])
    assert out.shape == (2, 8 * SIFT_DIM)
    for vector in out:
        np.testing.assert_allclose(np.linalg.norm(vector), 1.0, rtol=1e-5)
        block_norms = np.linalg.norm(vector.reshape(8, SIFT_DIM), axis=1)
        nonzero = block_norms[block_norms > 1e-6]
        assert nonzero.size >= 2
        # Intra-normalised blocks all had norm 1 before the global L2 step.
        np.testing.assert_allclose(nonzero, 1.0 / np.sqrt(nonzero.size), rtol=1e-5)


def test_vlad_of_no_descriptors_is_zero() -> None:
    out = vlad(np.zeros((0, 4), np.float32), np.ones((3, 4), np.float32))
    assert out.shape == (12,) and not out.any()


def test_kmeans_recovers_separated_clusters_and_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [20, 0], [0, 20], [20, 20]], np.float32)
    x = (centres[rng.integers(0, 4, 400)] + rng.normal(0, 0.5, (400, 2))).astype(np.float32)
    found = kmeans(x, 4, 50, np.random.default_rng(3))
    again = kmeans(x, 4, 50, np.random.default_rng(3))
    np.testing.assert_array_equal(found, again)
    distances = np.linalg.norm(found[:, None, :] - centres[None, :, :], axis=2)
    assert sorted(distances.argmin(axis=1).tolist()) == [0, 1, 2, 3]
    assert distances.min(axis=1).max() < 0.3


def test_describe_before_fit_is_an_error() -> None:
    method = create_method("densevlad", **SMALL)
    assert method.needs_fit and not method.fitted
    with pytest.raises(DescriptorError, match="fit"):
        method.describe([_scene(0)])


def test_fit_then_describe_shapes_and_types(fitted: DenseVLAD) -> None:
    assert fitted.fitted and fitted.metric == METRIC_L2
    assert fitted.dim == 8 * SIFT_DIM
    out = fitted.describe([_scene(7), _scene(8, 120, 160), _scene(9, 30, 20)])
    assert out.shape == (3, fitted.dim) and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    assert fitted.describe([]).shape == (0, fitted.dim)


def test_constant_image_gives_finite_output(fitted: DenseVLAD) -> None:
    out = fitted.describe([np.full((48, 64, 3), 90, np.uint8)])
    assert np.all(np.isfinite(out))


def test_shifted_view_retrieves_its_own_scene(fitted: DenseVLAD) -> None:
    big = [_scene(seed, 96, 128) for seed in range(20, 26)]
    references = [image[8:88, 8:120] for image in big]
    queries = [image[12:92, 4:116] for image in big]
    distances = pairwise_distances(fitted.describe(queries), fitted.describe(references), "l2")
    assert distances.argmin(axis=1).tolist() == list(range(len(big)))


def test_bad_images_are_rejected(fitted: DenseVLAD) -> None:
    with pytest.raises(DescriptorError, match=r"\(48, 64\)"):
        fitted.describe([np.zeros((48, 64), np.uint8)])
    with pytest.raises(DescriptorError, match=r"image 0 has shape \(4, 4, 1\)"):
        fitted.fit([np.zeros((4, 4, 1), np.uint8)])


def test_state_round_trip_gives_identical_descriptors(fitted: DenseVLAD) -> None:
    images = [_scene(50), _scene(51)]
    restored = load_method(save_state(fitted))
    assert restored.method_id == fitted.method_id
    np.testing.assert_array_equal(restored.describe(images), fitted.describe(images))
    rebuilt = method_from_state(fitted.name, fitted.options(), fitted.get_state())
    np.testing.assert_array_equal(rebuilt.describe(images), fitted.describe(images))


def test_fit_is_deterministic_and_vocabulary_changes_the_id(scenes: list[np.ndarray]) -> None:
    a = create_method("densevlad", **SMALL)
    b = create_method("densevlad", **SMALL)
    c = create_method("densevlad", **SMALL)
    a.fit(scenes)
    b.fit(scenes)
    c.fit(scenes[:4])
    assert a.method_id == b.method_id
    assert a.method_id != c.method_id
    assert a.method_id.startswith("densevlad@")


def test_pca_whitening_caps_dim_and_round_trips(scenes: list[np.ndarray]) -> None:
    method = create_method("densevlad", pca_dim=64, **SMALL)
    assert method.dim == 64  # nominal until fitted
    method.fit(scenes)
    assert method.dim == len(scenes) - 1
    out = method.describe([_scene(60), _scene(61)])
    assert out.shape == (2, len(scenes) - 1)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, rtol=1e-5)
    restored = load_method(save_state(method))
    assert restored.method_id == method.method_id
    np.testing.assert_array_equal(restored.describe([_scene(60)]), out[:1])


def test_pca_whitening_gives_unit_variance_components() -> None:
    rng = np.random.default_rng(0)
    vectors = (rng.normal(size=(50, 200)) * np.linspace(0.1, 5, 200)).astype(np.float32)
    mean, projection = fit_pca_whitening(vectors, 10)
    assert projection.shape == (200, 10)
    projected = (vectors - mean) @ projection
    np.testing.assert_allclose(projected.var(axis=0, ddof=1), 1.0, rtol=1e-3)
    np.testing.assert_allclose(np.corrcoef(projected.T), np.eye(10), atol=1e-3)


def test_fit_with_too_few_descriptors_is_an_error() -> None:
    method = create_method("densevlad", **{**SMALL, "k": 64})
    with pytest.raises(DescriptorError, match="fewer than k=64"):
        method.fit([np.full((48, 64, 3), 10, np.uint8)])
    assert not method.fitted


def test_set_state_rejects_mismatched_state(fitted: DenseVLAD) -> None:
    state = fitted.get_state()
    with pytest.raises(DescriptorError, match="centroids have shape"):
        method_from_state("densevlad", {**SMALL, "k": 4}, state)
    with pytest.raises(DescriptorError, match="no PCA"):
        method_from_state("densevlad", {**SMALL, "pca_dim": 8}, state)
    with pytest.raises(DescriptorError, match="unknown keys"):
        method_from_state("densevlad", SMALL, {**state, "extra": np.zeros(1)})


@pytest.mark.parametrize(
    "options", [{"k": 0}, {"sizes": []}, {"sizes": "48"}, {"power": 0.0}, {"step": 1.5}]
)
def test_bad_options_are_rejected(options: dict[str, object]) -> None:
    with pytest.raises(DescriptorError, match="densevlad option"):
        create_method("densevlad", **options)


def test_method_id_follows_refits_of_the_same_object(scenes: list[np.ndarray]) -> None:
    method = create_method("densevlad", **SMALL)
    method.fit(scenes)
    first = method.method_id
    assert method.method_id == first
    method.fit(scenes[:3])
    assert method.method_id != first


def test_failed_fit_keeps_the_previous_state(scenes: list[np.ndarray]) -> None:
    method = create_method("densevlad", **SMALL)
    method.fit(scenes)
    before = method.method_id
    with pytest.raises(DescriptorError):
        method.fit([np.full((48, 64, 3), 10, np.uint8)])
    assert method.fitted and method.method_id == before


def test_set_state_rejects_non_finite_centroids(fitted: DenseVLAD) -> None:
    centroids = np.array(fitted.get_state()["centroids"])
    centroids[0, 0] = np.nan
    with pytest.raises(DescriptorError, match="finite"):
        method_from_state("densevlad", SMALL, {"centroids": centroids})
