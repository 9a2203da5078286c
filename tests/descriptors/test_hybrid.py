"""The hybrid descriptor method: checkpoints, labels, state round trip, the shipped default."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.descriptors import create_method, load_method, save_state
from logloc.descriptors import hybrid as hybrid_mod
from logloc.descriptors.hybrid import DEFAULT_CHECKPOINT, HybridDescriptor
from logloc.errors import DescriptorError
from logloc.models.backbones import VGG16Trunk
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.training.checkpoint import make_checkpoint, save_checkpoint


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    torch.manual_seed(0)
    ckpt = make_checkpoint(HybridNet(HybridConfig(width=32, height=24, trunk_width=4)))
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    save_checkpoint(path, ckpt)
    return path, ckpt.hash


def _batch(n: int = 3) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]
    labels = [rng.integers(0, 12, (48, 64), dtype=np.uint8) for _ in range(n)]
    return images, labels


def test_describe_with_labels(tiny_weights: tuple[Path, str]) -> None:
    path, digest = tiny_weights
    method = create_method("hybrid", weights=str(path))
    assert method.metric == "l1" and getattr(method, "needs_labels", False)
    assert method.method_id == f"hybrid@{digest}"
    images, labels = _batch()
    out = method.describe(images, labels=labels)  # type: ignore[call-arg]
    assert out.shape == (3, 1024) and out.dtype == np.float32
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    # Labels matter (lambda1 = 0.5), and the same input gives the same output.
    other = method.describe(images, labels=labels[::-1])  # type: ignore[call-arg]
    assert not np.allclose(out[0], other[0])
    assert np.array_equal(method.describe(images, labels=labels), out)  # type: ignore[call-arg]


def test_missing_labels_without_segmenter(tiny_weights: tuple[Path, str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hybrid_mod, "_load_segmenter", lambda: None)
    images, labels = _batch(2)
    method = HybridDescriptor(weights=str(tiny_weights[0]))
    with pytest.raises(DescriptorError, match="no label channel and no segmentation model"):
        method.describe(images, labels=[labels[0], None])
    strict = HybridDescriptor(weights=str(tiny_weights[0]), semantic_source="labels")
    with pytest.raises(DescriptorError, match="no label image"):
        strict.describe(images)
    none = HybridDescriptor(weights=str(tiny_weights[0]), semantic_source="none")
    assert none.describe(images).shape == (2, 1024)
    assert none.method_id.endswith("-none")
    with pytest.raises(DescriptorError, match="class id 40"):
        method.describe(images[:1], labels=[np.full((48, 64), 40, np.uint8)])
    with pytest.raises(DescriptorError, match="semantic_source"):
        HybridDescriptor(semantic_source="magic")


@pytest.mark.parametrize("fusion", ["sum", "energy"])
def test_an_rgb_only_model_never_segments(fusion: str, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse():  # type: ignore[no-untyped-def]
        raise AssertionError("an RGB-only model loaded the segmenter")

    monkeypatch.setattr(hybrid_mod, "_load_segmenter", refuse)
    cfg = HybridConfig(width=32, height=24, trunk_width=4, lambda1=1.0, fusion=fusion)
    assert not cfg.uses_semantic
    assert HybridConfig(width=32, height=24, lambda1=1.0, fusion="concat").uses_semantic
    path = tmp_path / "rgb.pt"
    save_checkpoint(path, make_checkpoint(HybridNet(cfg)))
    images, _ = _batch(2)
    assert HybridDescriptor(weights=str(path)).describe(images).shape == (2, 1024)


def test_segmenter_fills_missing_labels(tiny_weights: tuple[Path, str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    images, labels = _batch(2)
    calls: list[int] = []

    def segmenter(batch):  # type: ignore[no-untyped-def]
        calls.append(len(batch))
        return [labels[1] for _ in batch]

    monkeypatch.setattr(hybrid_mod, "_load_segmenter", lambda: segmenter)
    method = HybridDescriptor(weights=str(tiny_weights[0]))
    predicted = method.describe(images, labels=[labels[0], None])
    given = method.describe(images, labels=[labels[0], labels[1]])
    assert calls == [1]
    assert np.allclose(predicted, given)


def test_state_round_trip_rebuilds_the_same_descriptor(tiny_weights: tuple[Path, str],
                                                       tmp_path: Path) -> None:
    path, digest = tiny_weights
    method = HybridDescriptor(weights=str(path))
    images, labels = _batch(2)
    blob = save_state(method)
    moved = tmp_path / "elsewhere.pt"  # the map must not need the weights file any more
    path.rename(moved)
    try:
        back = load_method(blob)
        assert back.method_id == f"hybrid@{digest}"
        assert np.allclose(back.describe(images, labels=labels),  # type: ignore[call-arg]
                           method.describe(images, labels=labels))  # type: ignore[call-arg]
    finally:
        moved.rename(path)


@pytest.mark.slow
def test_torchvision_weights_fill_the_paper_network(tmp_path: Path) -> None:
    state = VGG16Trunk().state_dict()
    torch.save(dict(state), tmp_path / "vgg16.pth")
    method = HybridDescriptor(weights=str(tmp_path / "vgg16.pth"))
    assert method.dim == 1024
    model = method._model
    assert model.config.backbone == "vgg16" and model.config.width == 640
    assert torch.equal(model.rgb_trunk.features[0].weight, state["features.0.weight"])
    with pytest.raises(DescriptorError, match="not found"):
        HybridDescriptor(weights=str(tmp_path / "missing.pt")).dim  # noqa: B018


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_file(), reason="shipped checkpoint not built yet")
def test_shipped_default() -> None:
    assert DEFAULT_CHECKPOINT.stat().st_size <= 20 * 1024 * 1024
    method = create_method("hybrid")
    assert method.dim == 1024
    # The id the README and users' maps name: a config field added later without its old
    # value in checkpoint._LATER_FIELDS would change it (and refuse every older map).
    assert method.method_id == "hybrid@b9936d237d"
    images, labels = _batch(1)
    assert method.describe(images, labels=labels).shape == (1, 1024)  # type: ignore[call-arg]


@pytest.mark.slow
def test_pipeline_map_and_localize(tiny_weights: tuple[Path, str], tmp_path: Path) -> None:
    from logloc.pipeline import build_map, localize
    from logloc.synth import SynthConfig, generate

    logs = generate(tmp_path / "s", SynthConfig(frames=8, width=64, height=48,
                                                query_conditions=("sunny",)))
    method = HybridDescriptor(weights=str(tiny_weights[0]))
    summary = build_map([logs[0]], tmp_path / "map.mcap", method=method)
    assert summary.method_id == method.method_id
    loc = localize([logs[1]], tmp_path / "map.mcap", tmp_path / "loc.mcap", tmp_path / "poses.txt")
    assert sum(loc.queries.values()) == 8


def test_a_model_with_its_own_segmenter_predicts_its_classes(tmp_path: Path) -> None:
    """A checkpoint naming a (cluster) segmenter feeds the semantic branch that segmenter's
    classes, not a log's label channel (another class set); a missing one is one error."""
    from logloc.models.segmentation import PSPNet, Segmenter, cluster_palette, preset

    torch.manual_seed(0)
    seg = Segmenter(PSPNet(preset("cpu", 12)), [f"c{i}" for i in range(12)], cluster_palette(12),
                    (32, 24))
    seg.save(tmp_path / "clusters.pt")
    cfg = HybridConfig(width=32, height=24, trunk_width=4, backbone="fine", input_norm="image",
                       segmenter=str(tmp_path / "clusters.pt"))
    save_checkpoint(tmp_path / "m.pt", make_checkpoint(HybridNet(cfg)))
    method = HybridDescriptor(weights=str(tmp_path / "m.pt"))
    images, labels = _batch(2)
    predicted = seg(images)
    out = method.describe(images, labels=labels)  # type: ignore[call-arg]
    assert np.allclose(out, method.describe(images), atol=1e-6)
    strict = HybridDescriptor(weights=str(tmp_path / "m.pt"), semantic_source="labels")
    assert np.allclose(strict.describe(images, labels=predicted), out, atol=1e-6)
    assert not np.allclose(strict.describe(images, labels=labels), out, atol=1e-3)
    (tmp_path / "clusters.pt").unlink()
    with pytest.raises(DescriptorError, match="segmenter"):
        HybridDescriptor(weights=str(tmp_path / "m.pt")).describe(images)


def test_a_keep_aspect_model_describes_any_shape_without_squashing(tmp_path: Path) -> None:
    """``resize`` ``keep``: each image goes in at its own aspect ratio (the area of width x
    height), so a batch of mixed shapes gives what each image gives alone, and a 2:1 frame
    is not the same input as that frame squashed to 4:3."""
    from logloc.models.preprocess import input_size, rgb_tensor

    torch.manual_seed(0)
    cfg = HybridConfig(width=32, height=24, trunk_width=4, lambda1=1.0, fusion="sum",
                       head="local", resize="keep")
    save_checkpoint(tmp_path / "k.pt", make_checkpoint(HybridNet(cfg)))
    method = HybridDescriptor(weights=str(tmp_path / "k.pt"))
    rng = np.random.default_rng(0)
    wide = rng.integers(0, 255, (32, 64, 3), dtype=np.uint8)
    square = rng.integers(0, 255, (48, 48, 3), dtype=np.uint8)
    fisheye = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    mixed = method.describe([wide, square, fisheye])
    alone = np.concatenate([method.describe([im]) for im in (wide, square, fisheye)])
    assert np.allclose(mixed, alone, atol=1e-6)
    w, h = input_size(32, 64, 32, 24)
    assert (w, h) == (39, 20)
    model = HybridNet(cfg)
    model.load_state_dict(method._model.state_dict())
    with torch.no_grad():
        direct = model.eval()(rgb_tensor([wide], w, h), None).numpy()
        squashed = model(rgb_tensor([wide], 32, 24), None).numpy()
    assert np.allclose(mixed[0], direct[0], atol=1e-6)
    assert not np.allclose(direct, squashed, atol=1e-3)
