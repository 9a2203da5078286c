"""Dense SIFT as matrix products: OpenCV's descriptor at every grid point, batch-independent
DenseVLAD, and maps of the keypoint-by-keypoint DenseVLAD (version 1) refused."""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from logloc.descriptors import create_method, load_method, save_state
from logloc.descriptors.base import hash_config
from logloc.descriptors.dense_sift import dense_sift, grid_positions, make_grid
from logloc.errors import DescriptorError
from logloc.mapdb import METHOD_ATTACHMENT
from tests.hostile.helpers import assert_bad_input, run_cli
from tests.hostile.test_maps import rewrite_map
from tests.logfactory import simple_spec, write_log

CORRIDOR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "corridor"
SMALL = {"long_side": 64, "sizes": [4, 8], "step": 4, "k": 8, "max_fit_descriptors": 4000}


def _texture(seed: int, height: int, width: int) -> np.ndarray:
    """Grey texture: smoothed noise at two scales plus hard-edged blocks."""
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((max(2, height // 8), max(2, width // 8))), (width, height))
    fine = cv2.resize(rng.random((max(2, height // 2), max(2, width // 2))), (width, height))
    image = 150 * coarse + 60 * fine
    for _ in range(5):
        y, x = rng.integers(0, max(1, height - 6)), rng.integers(0, max(1, width - 6))
        image[y : y + rng.integers(3, 12), x : x + rng.integers(3, 12)] = rng.integers(0, 255)
    return np.clip(image, 0, 255).astype(np.uint8)


def _opencv_sift(grey: np.ndarray, sizes: tuple[int, ...], step: int) -> np.ndarray:
    """What DenseVLAD version 1 computed: cv2.SIFT.compute at upright grid keypoints."""
    margin = max(sizes) / 2.0
    xs = grid_positions(grey.shape[1], margin, step)
    ys = grid_positions(grey.shape[0], margin, step)
    keypoints = [cv2.KeyPoint(float(x), float(y), float(s), 0.0) for s in sizes for y in ys for x in xs]
    _, descriptors = cv2.SIFT.create().compute(grey, keypoints)
    assert descriptors.shape[0] == len(keypoints)  # none dropped: same order as ours
    return np.asarray(descriptors, np.float32)


@pytest.mark.parametrize(
    ("shape", "sizes", "step"),
    [((120, 160), (4, 6, 8, 10), 6), ((32, 64), (4, 6, 8, 10), 6), ((53, 37), (3, 5, 12), 4)],
    ids=["corridor-size", "nordland-size", "odd"],
)
def test_same_bytes_as_opencv_sift(shape: tuple[int, int], sizes: tuple[int, ...], step: int) -> None:
    grey = _texture(1, *shape)
    want = _opencv_sift(grey, sizes, step)
    got = dense_sift([grey], make_grid(*shape, sizes, step))[0]
    assert got.shape == want.shape
    diff = np.abs(got - want)
    # Bytes after OpenCV's rounding: a sum in another order may round one the other way.
    assert diff.max() <= 1.0 and (diff > 0).mean() < 1e-3, (diff.max(), (diff > 0).mean())


@pytest.mark.skipif(not CORRIDOR.is_dir(), reason="needs ../shared/data/corridor")
def test_same_bytes_as_opencv_sift_on_a_real_image() -> None:
    grey = cv2.imread(str(CORRIDOR / "ref" / "0000040.jpg"), cv2.IMREAD_GRAYSCALE)
    want = _opencv_sift(grey, (4, 6, 8, 10), 6)
    got = dense_sift([grey], make_grid(*grey.shape, (4, 6, 8, 10), 6))[0]
    diff = np.abs(got - want)
    assert diff.max() <= 1.0 and (diff > 0).mean() < 1e-4


def test_images_smaller_than_the_grid_give_no_descriptors() -> None:
    grid = make_grid(6, 5, (8,), 4)
    assert grid.points == 0
    assert dense_sift([np.zeros((6, 5), np.uint8)], grid).shape == (1, 0, 128)


def test_descriptors_do_not_depend_on_the_batch() -> None:
    method = create_method("densevlad", **SMALL)
    images = [np.dstack([_texture(seed, 48 + 8 * (seed % 2), 64)] * 3) for seed in range(7)]
    method.fit(images)
    together = method.describe(images)
    for i, image in enumerate(images):
        np.testing.assert_array_equal(method.describe([image])[0], together[i])
    np.testing.assert_array_equal(method.describe(images[3:5]), together[3:5])


def _as_version_1(state: bytes) -> bytes:
    """A saved DenseVLAD state as version 1 wrote it: the header without a version."""
    with np.load(io.BytesIO(state)) as archive:
        arrays = {key: archive[key] for key in archive.files}
    header = json.loads(arrays["__logloc_header__"].tobytes())
    assert header.pop("version") == 2
    arrays["__logloc_header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    out = io.BytesIO()
    np.savez(out, **arrays)
    return out.getvalue()


def test_a_version_1_state_is_refused_and_the_id_names_the_version() -> None:
    method = create_method("densevlad", **SMALL)
    method.fit([np.dstack([_texture(seed, 48, 64)] * 3) for seed in range(4)])
    assert load_method(save_state(method)).method_id == method.method_id
    with pytest.raises(DescriptorError, match="densevlad version 1; this logloc computes densevlad version 2"):
        load_method(_as_version_1(save_state(method)))
    # The id hashes the version: descriptor channels of version 1 never match by id.
    assert method.method_id != f"densevlad@{hash_config(method.options(), method.get_state())}"


def test_localize_refuses_a_version_1_densevlad_map(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "in", "ros2-mcap", simple_spec(8), name="map_log")
    mp = tmp_path / "map.mcap"
    opts = [f"--method-opt={k}={','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in SMALL.items()]
    assert run_cli(capfd, "build-map", log, "-o", mp, "--method", "densevlad", *opts).code == 0
    with mp.open("rb") as f:
        state = next(a.data for a in make_reader(f).iter_attachments() if a.name == METHOD_ATTACHMENT)
    old = rewrite_map(mp, tmp_path / "old.mcap", attachment=_as_version_1(bytes(state)))
    r = run_cli(capfd, "localize", log, "--map", old, "-o", tmp_path / "loc.mcap", "--poses", tmp_path / "p.txt")
    assert_bad_input(r, str(old), "densevlad version 1", "rebuild the map")
    assert not (tmp_path / "loc.mcap").exists()
