"""Recall@1 of the descriptors on the real corridor set (skipped when the data is absent)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from logloc.descriptors import DEFAULT_METHOD, DescriptorMethod, create_method, pairwise_distances

CORRIDOR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "corridor"
TOLERANCE = 2  # the ground truth: query i matches ref i-2 .. i+2

pytestmark = pytest.mark.skipif(not CORRIDOR.is_dir(), reason=f"{CORRIDOR} is absent")


def _read(folder: Path) -> list[np.ndarray]:
    images = []
    for path in sorted(folder.glob("*.jpg")):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        assert bgr is not None, path
        images.append(np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    return images


@pytest.fixture(scope="module")
def corridor() -> tuple[list[np.ndarray], list[np.ndarray]]:
    refs, queries = _read(CORRIDOR / "ref"), _read(CORRIDOR / "query")
    assert len(refs) == len(queries) == 111
    return refs, queries


def _recall_at_1(
    method: DescriptorMethod, refs: list[np.ndarray], queries: list[np.ndarray]
) -> float:
    method.fit(refs)
    distances = pairwise_distances(method.describe(queries), method.describe(refs), method.metric)
    best = distances.argmin(axis=1)
    return float(np.mean(np.abs(best - np.arange(len(queries))) <= TOLERANCE))


def test_ground_truth_is_plus_minus_two_frames() -> None:
    truth = np.load(CORRIDOR / "ground_truth_new.npy", allow_pickle=True)
    for query, matches in truth:
        assert list(matches) == [
            ref for ref in range(query - TOLERANCE, query + TOLERANCE + 1) if 0 <= ref < 111
        ]


def test_thumbnail_recall(corridor: tuple[list[np.ndarray], list[np.ndarray]]) -> None:
    # Measured 0.315 with the defaults (32x24, 8x8 patches).
    assert _recall_at_1(create_method("thumbnail"), *corridor) >= 0.29


def test_densevlad_fast_settings_recall(
    corridor: tuple[list[np.ndarray], list[np.ndarray]],
) -> None:
    # A cheaper grid and fit than the defaults; measured 0.883. Other vocabularies of the
    # same settings (other seeds or iteration caps) gave 0.81-0.88, hence the margin.
    method = create_method(
        "densevlad", sizes=[4, 8], step=8, max_fit_descriptors=20_000, kmeans_iterations=10
    )
    assert _recall_at_1(method, *corridor) >= 0.78


@pytest.mark.slow
def test_default_method_recall(corridor: tuple[list[np.ndarray], list[np.ndarray]]) -> None:
    # The project asks at least 0.27 of its default; DenseVLAD's defaults measured 0.883
    # (the margin covers vocabulary changes from another BLAS; see the fast test).
    assert DEFAULT_METHOD == "densevlad"
    assert _recall_at_1(create_method(DEFAULT_METHOD), *corridor) >= 0.80
