"""The CamVid segmenter's training pieces: class map, balance, augmentation, timed resumable loop."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.models.segmentation import load_segmenter
from logloc.models.segmentation.camvid import CAMVID_CLASSES, CAMVID_IGNORE, CAMVID_PALETTE
from logloc.synth import CLASSES
from logloc.training.correspondence import Pair, PosedImage, alignment_correspondences
from logloc.training.seg_real import (
    RealSegConfig,
    RealSegData,
    class_weights,
    condition_augment,
    confusion11,
    fog,
    iou_per_class,
    night,
    read_camvid,
    scale_crop,
    synth_lut,
    train_real_segmenter,
)


def _street(seed: int, h: int = 36, w: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A crude street: sky on top, building, road at the bottom, a pole, noise texture."""
    rng = np.random.default_rng(seed)
    lab = np.full((h, w), 1, np.uint8)
    lab[: h // 3] = 0
    lab[2 * h // 3:] = 3
    lab[:, w // 2: w // 2 + 2] = 2
    lab[-2:, :3] = CAMVID_IGNORE
    lut = np.array([[128, 160, 220], [120, 60, 50], [200, 200, 120], [90, 90, 90]] + [[0, 0, 0]] * 8, np.uint8)
    img = np.clip(lut[lab].astype(np.int16) + rng.integers(-20, 20, (h, w, 3)), 0, 255).astype(np.uint8)
    return img, lab


def test_synthetic_classes_map_onto_camvid() -> None:
    lut = synth_lut(CLASSES)
    names = {c: CAMVID_CLASSES[lut[i]] if lut[i] < len(CAMVID_CLASSES) else None for i, c in enumerate(CLASSES)}
    assert names["sky"] == "sky" and names["vegetation"] == "tree" and names["sidewalk"] == "pavement"
    assert names["wall"] == "building" and names["traffic sign"] == "sign/symbol" and names["car"] == "car"
    assert names["unlabeled"] is None and names["terrain"] is None
    assert lut[200] == CAMVID_IGNORE


def test_median_frequency_weights_lift_rare_classes() -> None:
    _, lab = _street(0)
    w = class_weights([lab], len(CAMVID_CLASSES), cap=10.0)
    assert w[2] > w[1] > 0 and w[2] > w[3]  # the pole is rare, the building common
    assert w.max() <= 10.0 and w[5] == 1.0  # absent classes keep weight 1
    assert class_weights([lab], len(CAMVID_CLASSES), cap=1.5)[2] == pytest.approx(1.5)


def test_scale_crop_shapes_and_padding() -> None:
    img, lab = _street(1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        im, lb = scale_crop(img, lab, (40, 30), (32, 24), (0.8, 1.5), rng)
        assert im.shape == (24, 32, 3) and lb.shape == (24, 32) and im.dtype == np.uint8
        assert set(np.unique(lb)) <= {0, 1, 2, 3, CAMVID_IGNORE}
    im, lb = scale_crop(img, lab, (20, 15), (32, 24), (1.0, 1.0), rng)  # smaller than the crop
    assert im.shape == (24, 32, 3) and (lb[15:] == CAMVID_IGNORE).all()


def test_condition_augmentations_keep_shape_and_change_look() -> None:
    img, _ = _street(2)
    rng = np.random.default_rng(0)
    assert night(img, rng).mean() < 0.7 * img.mean()
    foggy = fog(img, rng)
    assert foggy.std() < img.std() and foggy.mean() > img.mean()
    out = condition_augment(img, rng, p_night=1, p_fog=1, p_season=1, p_photo=1)
    assert out.shape == img.shape and out.dtype == np.uint8


def test_confusion_leaves_out_ignored_pixels() -> None:
    _, lab = _street(3)
    conf = confusion11(lab, lab)
    assert conf.sum() == int((lab < len(CAMVID_CLASSES)).sum())
    iou = iou_per_class(conf)
    assert np.allclose(iou[[0, 1, 2, 3]], 1.0) and np.isnan(iou[4])
    wrong = lab.copy()
    wrong[lab == 2] = 1
    assert iou_per_class(confusion11(wrong, lab))[2] == 0.0


def test_read_camvid_pairs_images_with_labels(tmp_path: Path) -> None:
    (tmp_path / "train" / "images").mkdir(parents=True)
    (tmp_path / "train" / "labels").mkdir()
    img, lab = _street(4)
    cv2.imwrite(str(tmp_path / "train" / "images" / "a_01.jpg"), img[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "train" / "labels" / "a_01.png"), lab)
    [(rgb, got)] = read_camvid(tmp_path, "train")
    assert rgb.shape == img.shape and np.array_equal(got, lab)
    cv2.imwrite(str(tmp_path / "train" / "images" / "a_02.jpg"), img[:, :, ::-1])
    with pytest.raises(UsageError, match="a_02"):
        read_camvid(tmp_path, "train")
    with pytest.raises(UsageError, match="no CamVid images"):
        read_camvid(tmp_path, "val")


@pytest.mark.slow
def test_timed_training_writes_camvid_checkpoint_and_resumes(tmp_path: Path) -> None:
    data = RealSegData([_street(i) for i in range(4)], [_street(10 + i) for i in range(2)],
                       synth=[_street(20)])
    a, _ = _street(30, 24, 32)
    b = np.roll(a, 2, axis=1)
    corr, _ = alignment_correspondences(a, b)
    assert len(corr)
    data.pairs = [Pair(PosedImage(a, None, None, None, None, "s", 0), PosedImage(b, None, None, None, None, "w", 0),
                       corr)]
    cfg = RealSegConfig(preset="cpu", input_size=(48, 36), crop=(32, 24), batch=2, pairs=1, budget_s=1.0,
                        val_every_s=0.5, checkpoint_every_s=0.5, corr_points=64)
    out, resume = tmp_path / "seg.pt", tmp_path / "resume.pt"
    rec = train_real_segmenter(data, cfg, out, resume)
    assert rec["step"] >= 1 and rec["elapsed"] >= 1.0 and resume.is_file()
    assert rec["best_miou"] == max(h[2] for h in rec["history"]) and len(rec["best_iou"]) == 11
    seg = load_segmenter(out)
    assert seg.classes == CAMVID_CLASSES and seg.palette == CAMVID_PALETTE and seg.input_size == (48, 36)
    assert seg([_street(40)[0]])[0].shape == (36, 48)
    # the same resume file continues to a larger budget; a finished run does nothing more
    longer = RealSegConfig(**{**cfg.__dict__, "budget_s": rec["elapsed"] + 0.5})
    more = train_real_segmenter(data, longer, out, resume)
    assert more["step"] > rec["step"] and more["elapsed"] >= longer.budget_s
    again = train_real_segmenter(data, longer, out, resume)
    assert again["step"] == more["step"]
    with pytest.raises(UsageError, match="another configuration"):
        train_real_segmenter(data, RealSegConfig(**{**cfg.__dict__, "lr": 1e-2}), out, resume)


def test_nmi_and_season_consistency() -> None:
    from logloc.training.seg_real import nmi, season_consistency

    a = np.array([0, 0, 1, 1, 2, 2])
    assert nmi(a, a) == pytest.approx(1.0) and nmi(a, (a + 1) % 3) == pytest.approx(1.0)
    assert nmi(a, np.zeros_like(a)) == 0.0
    img, _ = _street(5)
    shifted = np.roll(img, 2, axis=1)

    def by_colour(images: list[np.ndarray]) -> list[np.ndarray]:  # a "segmenter" of the red channel
        return [(im[:, :, 0] > 110).astype(np.uint8) for im in images]

    r = season_consistency(by_colour, [(img, shifted)])  # type: ignore[arg-type]
    assert r["pairs"] == 1 and r["agreement"] > 0.9 and r["nmi"] > 0.5
    const = season_consistency(lambda ims: [np.zeros(im.shape[:2], np.uint8) for im in ims],  # type: ignore[arg-type]
                               [(img, shifted)])
    assert const["agreement"] == 1.0 and const["nmi"] == 0.0


@pytest.mark.slow
def test_branch_from_another_run_changes_omega_and_picks_its_own_best(tmp_path: Path) -> None:
    data = RealSegData([_street(i) for i in range(3)], [_street(10)])
    cfg = RealSegConfig(preset="cpu", input_size=(48, 36), crop=(32, 24), batch=2, pairs=0, budget_s=0.5,
                        val_every_s=0.25, checkpoint_every_s=0.25, omega=1.0)
    main_resume = tmp_path / "main.pt"
    first = train_real_segmenter(data, cfg, tmp_path / "a.pt", main_resume)
    ce = RealSegConfig(**{**cfg.__dict__, "omega": 0.0, "budget_s": first["elapsed"] + 0.5})
    rec = train_real_segmenter(data, ce, tmp_path / "b.pt", tmp_path / "b_resume.pt", branch_from=main_resume)
    assert rec["branched_from"]["step"] == first["step"] and rec["branched_from"]["omega"] == 1.0
    assert rec["step"] > first["step"] and rec["best_step"] > first["step"] and (tmp_path / "b.pt").is_file()


def test_correspondence_pairs_do_not_move_batchnorm_running_statistics(tmp_path: Path) -> None:
    import torch

    a, _ = _street(30, 24, 32)
    b = np.roll(a, 2, axis=1)
    corr, _ = alignment_correspondences(a, b)
    pairs = [Pair(PosedImage(a, None, None, None, None, "s", 0), PosedImage(b, None, None, None, None, "w", 0), corr)]
    stats = []
    for with_pairs in (True, False):  # one step each: the same labelled batch, pairs or not
        data = RealSegData([_street(i) for i in range(3)], [_street(10)], pairs=pairs if with_pairs else [])
        cfg = RealSegConfig(preset="cpu", input_size=(48, 36), crop=(32, 24), batch=2, pairs=1, budget_s=1e-3,
                            corr_warmup=0.0, corr_points=64)
        resume = tmp_path / f"r{with_pairs}.pt"
        assert train_real_segmenter(data, cfg, tmp_path / f"s{with_pairs}.pt", resume)["step"] == 1
        state = torch.load(resume, weights_only=False)["model"]
        stats.append({k: v for k, v in state.items() if k.endswith(("running_mean", "running_var"))})
    assert stats[0] and all(torch.equal(stats[0][k], stats[1][k]) for k in stats[0])
