"""Tests for the descriptor registry, serialisation helpers and shared checks."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.descriptors import (
    METRIC_L1,
    METRIC_L2,
    DescriptorMethod,
    Thumbnail,
    available_methods,
    check_image,
    create_method,
    load_method,
    method_from_state,
    pairwise_distances,
    save_state,
)
from logloc.errors import DescriptorError


def test_available_methods_lists_both_training_free_methods() -> None:
    names = available_methods()
    assert {"densevlad", "thumbnail"} <= set(names)
    assert names == sorted(names)


def test_unknown_method_names_the_choices() -> None:
    with pytest.raises(DescriptorError) as info:
        create_method("x")
    message = str(info.value)
    assert message.startswith("unknown descriptor method 'x'; choose one of: ")
    assert message.endswith(", ".join(available_methods()))
    assert "densevlad, " in message and "thumbnail" in message


def test_unknown_option_is_a_descriptor_error() -> None:
    with pytest.raises(DescriptorError, match="thumbnail"):
        create_method("thumbnail", colour=True)


def test_create_method_builds_the_registered_class() -> None:
    method = create_method("thumbnail", width=16, height=8, patch=4)
    assert isinstance(method, Thumbnail)
    assert isinstance(method, DescriptorMethod)
    assert method.name == "thumbnail"
    assert method.options() == {"width": 16, "height": 8, "patch": 4}


def test_thumbnail_round_trips_through_bytes() -> None:
    method = create_method("thumbnail", width=16, height=8, patch=4)
    restored = load_method(save_state(method))
    assert isinstance(restored, Thumbnail)
    assert restored.options() == method.options()
    assert restored.method_id == method.method_id


def test_method_id_depends_on_options() -> None:
    a = create_method("thumbnail")
    b = create_method("thumbnail")
    c = create_method("thumbnail", patch=4)
    assert a.method_id == b.method_id
    assert a.method_id != c.method_id
    assert a.method_id.startswith("thumbnail@") and len(a.method_id.split("@")[1]) == 10


def test_method_from_state_rejects_state_for_stateless_method() -> None:
    with pytest.raises(DescriptorError, match="no state"):
        method_from_state("thumbnail", {}, {"centroids": np.zeros((2, 2), np.float32)})


@pytest.mark.parametrize("data", [b"", b"not an npz", b"PK\x03\x04garbage"])
def test_load_method_rejects_garbage(data: bytes) -> None:
    with pytest.raises(DescriptorError):
        load_method(data)


def test_load_method_rejects_npz_without_header() -> None:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, centroids=np.zeros((2, 2), np.float32))
    with pytest.raises(DescriptorError, match="header"):
        load_method(buffer.getvalue())


@pytest.mark.parametrize(
    ("image", "fragment"),
    [
        (np.zeros((4, 4), np.uint8), r"\(4, 4\)"),
        (np.zeros((4, 4, 4), np.uint8), r"\(4, 4, 4\)"),
        (np.zeros((0, 4, 3), np.uint8), r"\(0, 4, 3\)"),
        (np.zeros((4, 4, 3), np.float32), r"float32.*\(4, 4, 3\)"),
    ],
)
def test_check_image_names_the_shape(image: np.ndarray, fragment: str) -> None:
    with pytest.raises(DescriptorError, match=fragment):
        check_image(image, 3)


def test_check_image_rejects_non_arrays() -> None:
    with pytest.raises(DescriptorError, match="list"):
        check_image([[1, 2, 3]])


def test_pairwise_distances_known_values() -> None:
    a = np.array([[0.0, 0.0], [1.0, 1.0]], np.float32)
    b = np.array([[3.0, 4.0], [1.0, 0.0], [0.0, 0.0]], np.float32)
    np.testing.assert_allclose(
        pairwise_distances(a, b, METRIC_L2),
        [[5.0, 1.0, 0.0], [np.hypot(2, 3), 1.0, np.sqrt(2)]],
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        pairwise_distances(a, b, METRIC_L1), [[7.0, 1.0, 0.0], [5.0, 1.0, 2.0]]
    )


def test_pairwise_distances_rejects_bad_input() -> None:
    a = np.zeros((2, 3), np.float32)
    with pytest.raises(DescriptorError, match="metric"):
        pairwise_distances(a, a, "cosine")
    with pytest.raises(DescriptorError, match="do not match"):
        pairwise_distances(a, np.zeros((2, 4), np.float32), METRIC_L1)


def test_load_method_rejects_a_single_npy_array() -> None:
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.zeros(3, np.float32))
    with pytest.raises(DescriptorError, match="single array"):
        load_method(buffer.getvalue())
