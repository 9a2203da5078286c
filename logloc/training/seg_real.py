"""Training the real-image (CamVid) segmenter: data, augmentation, class balance, a timed loop.

L = L_ce (class-weighted, CamVid train + synthetic seasons mapped onto CamVid's classes)
  + omega * ramp * L_corr (FGSN's correspondence cross-entropy on aligned Nordland
  summer/winter pairs, ``logloc.training.segmentation.correspondence_loss``).

The run is bounded by wall-clock time, not steps: the learning rate follows a poly decay
over ``budget_s`` seconds, and a resume file (model, optimiser, RNG, elapsed time) is
written every ``checkpoint_every_s``; running again with the same resume file continues.
CamVid val chooses the shipped checkpoint (the best val mIoU seen), nothing else.
"""

from __future__ import annotations

import copy
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.io.atomic import atomic_path
from logloc.models.segmentation import PSPNet, Segmenter, images_to_tensor, preset
from logloc.models.segmentation.camvid import CAMVID_CLASSES, CAMVID_IGNORE, CAMVID_PALETTE
from logloc.training.correspondence import Pair, alignment_correspondences
from logloc.training.segmentation import _augment, correspondence_loss

log = logging.getLogger(__name__)

# Synthetic (Cityscapes-like) class name -> CamVid id; absent names (unlabeled, terrain)
# are ignored in the loss: CamVid's 11 classes have no terrain/grass class.
SYNTH_TO_CAMVID: dict[str, int] = {
    "road": 3, "sidewalk": 4, "building": 1, "wall": 1, "fence": 7, "pole": 2,
    "traffic sign": 6, "vegetation": 5, "sky": 0, "car": 8,
}

LabeledImage = tuple[NDArray[np.uint8], NDArray[np.uint8]]


def synth_lut(synth_classes: Sequence[str]) -> NDArray[np.uint8]:
    """256-entry table: synthetic class id -> CamVid id (``CAMVID_IGNORE`` where none)."""
    lut = np.full(256, CAMVID_IGNORE, np.uint8)
    for i, name in enumerate(synth_classes):
        lut[i] = SYNTH_TO_CAMVID.get(name, CAMVID_IGNORE)
    return lut


def read_camvid(root: str | os.PathLike[str], split: str) -> list[LabeledImage]:
    """(RGB image, label ids) of one CamVid split folder (``images/*.jpg``, ``labels/*.png``).

    Raises:
        UsageError: the folder is missing, empty, or an image has no label of its size.
    """
    folder = Path(root) / split
    names = sorted(p.stem for p in (folder / "images").glob("*.jpg"))
    if not names:
        raise UsageError(f"{folder}: no CamVid images (expected images/*.jpg and labels/*.png)")
    out: list[LabeledImage] = []
    for n in names:
        bgr = cv2.imread(str(folder / "images" / f"{n}.jpg"), cv2.IMREAD_COLOR)
        lab = cv2.imread(str(folder / "labels" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        if bgr is None or lab is None or lab.ndim != 2 or lab.shape != bgr.shape[:2]:
            raise UsageError(f"{folder}: {n} has no readable image/label pair of one size")
        out.append((np.ascontiguousarray(bgr[:, :, ::-1]), np.asarray(lab, np.uint8)))
    return out


def class_weights(labels: Sequence[NDArray[np.uint8]], num_classes: int, *, cap: float = 10.0) -> NDArray[np.float32]:
    """Median-frequency balancing (Eigen & Fergus; SegNet on CamVid): w_c = median(f) / f_c,
    f_c = pixels of c / pixels of the images where c is present; capped at ``cap``."""
    count = np.zeros(num_classes, np.float64)
    present_px = np.zeros(num_classes, np.float64)
    for lab in labels:
        c = np.bincount(lab.ravel(), minlength=256)[:num_classes].astype(np.float64)
        count += c
        present_px += (c > 0) * lab.size
    freq = np.where(present_px > 0, count / np.maximum(present_px, 1), 0.0)
    med = float(np.median(freq[freq > 0]))
    w = np.where(freq > 0, med / np.maximum(freq, 1e-12), 1.0)
    return np.minimum(w, cap).astype(np.float32)


# ------------------------------------------------------------------ augmentation


def scale_crop(img: NDArray[np.uint8], lab: NDArray[np.uint8], base: tuple[int, int], crop: tuple[int, int],
               scale: tuple[float, float], rng: np.random.Generator) -> LabeledImage:
    """Resize to ``base`` (W, H) times a random scale, then a random ``crop`` (padded with ignore)."""
    s = rng.uniform(*scale)
    w, h = max(1, int(round(base[0] * s))), max(1, int(round(base[1] * s)))
    interp = cv2.INTER_AREA if w < img.shape[1] else cv2.INTER_LINEAR
    im = cv2.resize(img, (w, h), interpolation=interp)
    lb = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
    cw, ch = crop
    if w < cw or h < ch:
        pw, ph = max(0, cw - w), max(0, ch - h)
        im = cv2.copyMakeBorder(im, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=0)
        lb = cv2.copyMakeBorder(lb, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=CAMVID_IGNORE)
    x0 = int(rng.integers(0, im.shape[1] - cw + 1))
    y0 = int(rng.integers(0, im.shape[0] - ch + 1))
    im, lb = im[y0:y0 + ch, x0:x0 + cw], lb[y0:y0 + ch, x0:x0 + cw]
    if rng.random() < 0.5:
        im, lb = im[:, ::-1], lb[:, ::-1]
    return np.ascontiguousarray(im), np.ascontiguousarray(lb)


def night(img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Dark, blue-shifted, noisy: a crude night."""
    x = img.astype(np.float32) / 255.0
    x = x ** rng.uniform(1.5, 2.5) * rng.uniform(0.2, 0.6)
    x *= np.asarray([rng.uniform(0.7, 1.0), rng.uniform(0.8, 1.0), rng.uniform(1.0, 1.3)], np.float32)
    x += rng.normal(0.0, rng.uniform(0.005, 0.03), x.shape).astype(np.float32)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def fog(img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Koschmieder haze, thicker towards the top of the image (farther away in street views)."""
    x = img.astype(np.float32) / 255.0
    h = x.shape[0]
    far = np.linspace(1.0, 0.2, h, dtype=np.float32)[:, None, None]
    t = np.exp(-rng.uniform(0.4, 2.0) * far)
    air = rng.uniform(0.65, 0.95)
    return np.clip((x * t + air * (1.0 - t)) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def season(img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Autumn (greens turn orange/brown) or winter (greens whiten, colours fade, cool cast)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.float32)
    green = (hsv[..., 0] > 25) & (hsv[..., 0] < 95) & (hsv[..., 1] > 35)
    if rng.random() < 0.5:  # autumn
        hsv[..., 0] = np.where(green, rng.uniform(5, 22), hsv[..., 0])
        out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
        return np.asarray(out, np.uint8)
    snow = rng.uniform(0.4, 0.9)
    hsv[..., 1] *= np.where(green, 1.0 - snow, rng.uniform(0.4, 0.9))
    hsv[..., 2] = np.where(green, hsv[..., 2] * (1 - snow) + 230 * snow, hsv[..., 2])
    rgb = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    rgb *= np.asarray([0.92, 0.97, 1.06], np.float32)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def condition_augment(img: NDArray[np.uint8], rng: np.random.Generator, *, p_night: float = 0.12,
                      p_fog: float = 0.12, p_season: float = 0.2, p_photo: float = 0.8) -> NDArray[np.uint8]:
    """Season, night and fog, then photometric jitter, each with its probability."""
    if rng.random() < p_season:
        img = season(img, rng)
    if rng.random() < p_fog:
        img = fog(img, rng)
    if rng.random() < p_night:
        img = night(img, rng)
    if rng.random() < p_photo:
        img = _augment(img, rng)
    return img


# ------------------------------------------------------------------ evaluation


def confusion11(pred: NDArray[np.uint8], gt: NDArray[np.uint8], n: int = len(CAMVID_CLASSES)) -> NDArray[np.int64]:
    """(n, n) counts, rows ground truth, columns prediction; ignore-id pixels left out."""
    g = np.asarray(gt, np.int64).ravel()
    p = np.asarray(pred, np.int64).ravel()
    keep = g < n
    return np.bincount(g[keep] * n + np.minimum(p[keep], n - 1), minlength=n * n).reshape(n, n)


def iou_per_class(conf: NDArray[np.int64]) -> NDArray[np.float64]:
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - np.diag(conf)
    return np.where(union > 0, tp / np.maximum(union, 1), np.nan)


def evaluate_split(seg: Segmenter, data: Sequence[LabeledImage], batch: int = 8) -> tuple[float, NDArray[np.float64]]:
    """Mean IoU over CamVid's 11 classes (at each image's own size, as ``logloc segment`` labels it)."""
    conf = np.zeros((len(CAMVID_CLASSES),) * 2, np.int64)
    for i in range(0, len(data), batch):
        chunk = data[i:i + batch]
        for (_, gt), pred in zip(chunk, seg([im for im, _ in chunk]), strict=True):
            conf += confusion11(pred, gt)
    iou = iou_per_class(conf)
    return float(np.nanmean(iou)), iou


def nmi(a: NDArray[np.integer[Any]], b: NDArray[np.integer[Any]]) -> float:
    """Normalised mutual information of two labellings (arithmetic mean of the entropies);
    0 when either is constant, so one class everywhere does not score."""
    a = np.asarray(a, np.int64).ravel()
    b = np.asarray(b, np.int64).ravel()
    if a.size == 0:
        return float("nan")
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    joint = np.zeros((int(ai.max()) + 1, int(bi.max()) + 1))
    np.add.at(joint, (ai, bi), 1.0)
    joint /= joint.sum()
    pa, pb = joint.sum(1), joint.sum(0)

    def entropy(p: NDArray[np.float64]) -> float:
        p = p[p > 0]
        return float(-(p * np.log(p)).sum())

    ha, hb = entropy(pa), entropy(pb)
    if ha == 0.0 or hb == 0.0:
        return 0.0
    nz = joint > 0
    mi = float((joint[nz] * np.log(joint[nz] / np.outer(pa, pb)[nz])).sum())
    return mi / (0.5 * (ha + hb))


def season_consistency(seg: Segmenter, pairs: Sequence[tuple[NDArray[np.uint8], NDArray[np.uint8]]]) -> dict[str, float]:
    """Same-pixel-same-class share and NMI over (summer, winter) image pairs of one place,
    aligned by ``alignment_correspondences``; pairs that do not align are left out."""
    first = seg([s for s, _ in pairs])
    second = seg([w for _, w in pairs])
    a_all: list[NDArray[np.uint8]] = []
    b_all: list[NDArray[np.uint8]] = []
    for (s_img, w_img), ls, lw in zip(pairs, first, second, strict=True):
        corr, _ = alignment_correspondences(s_img, w_img)
        if not len(corr):
            continue
        h, w = ls.shape
        xr = np.clip(np.rint(corr.xy_ref[:, 0]).astype(np.int64), 0, w - 1)
        yr = np.clip(np.rint(corr.xy_ref[:, 1]).astype(np.int64), 0, h - 1)
        xt = np.clip(np.rint(corr.xy_tgt[:, 0]).astype(np.int64), 0, w - 1)
        yt = np.clip(np.rint(corr.xy_tgt[:, 1]).astype(np.int64), 0, h - 1)
        a_all.append(ls[yr, xr])
        b_all.append(lw[yt, xt])
    if not a_all:
        raise UsageError("no pair aligned: nothing to score")
    a, b = np.concatenate(a_all), np.concatenate(b_all)
    used = np.unique(np.concatenate([x.ravel() for x in first + second]))
    return {"agreement": float(np.mean(a == b)), "nmi": nmi(a, b), "pairs": float(len(a_all)),
            "pixels": float(a.size), "classes_used": float(used.size)}


# ------------------------------------------------------------------ training


@dataclass(frozen=True)
class RealSegConfig:
    """One timed training run (defaults: the shipped ``seg_camvid.pt``)."""

    preset: str = "street"
    input_size: tuple[int, int] = (240, 180)  # (W, H) the shipped segmenter resizes images to
    crop: tuple[int, int] = (192, 144)
    scale: tuple[float, float] = (0.8, 1.5)  # of input_size, before the crop
    batch: int = 8
    synth_per_batch: int = 1  # of ``batch``, when synthetic images are given
    pairs: int = 2  # Nordland pairs per step for L_corr
    omega: float = 1.0
    corr_warmup: float = 0.3  # share of the budget over which L_corr's weight ramps up
    corr_points: int = 1024
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    budget_s: float = 4200.0
    val_every_s: float = 300.0
    checkpoint_every_s: float = 180.0
    weight_cap: float = 10.0
    seed: int = 0
    threads: int = 1

    def validate(self) -> None:
        if self.budget_s <= 0 or self.batch < 1 or self.pairs < 0 or self.omega < 0:
            raise UsageError(f"bad segmenter training config {self}")
        if not 0 <= self.synth_per_batch < self.batch:
            raise UsageError(f"synth_per_batch must be below the batch size, got {self.synth_per_batch}")


@dataclass
class RealSegData:
    train: list[LabeledImage]
    val: list[LabeledImage]
    synth: list[LabeledImage] = field(default_factory=list)  # labels already CamVid ids
    pairs: list[Pair] = field(default_factory=list)


def _segmenter(model: PSPNet, cfg: RealSegConfig, info: dict[str, Any]) -> Segmenter:
    return Segmenter(model, CAMVID_CLASSES, CAMVID_PALETTE, cfg.input_size, info=info)


def _fixed(config: dict[str, Any], ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """The settings a resumed run must share (the budget may grow, validation be more or less often)."""
    free = ("budget_s", "val_every_s", "checkpoint_every_s", *ignore)
    return {k: v for k, v in config.items() if k not in free}


def _save_resume(path: Path, state: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def train_real_segmenter(data: RealSegData, cfg: RealSegConfig, out: str | os.PathLike[str],
                         resume: str | os.PathLike[str], *,
                         branch_from: str | os.PathLike[str] | None = None,
                         stop_at_s: float | None = None) -> dict[str, Any]:
    """Train (or continue) until ``cfg.budget_s`` of training time; the best-val checkpoint
    goes to ``out``. Returns the run's record (val history, best mIoU, per-class IoU).

    ``branch_from``: when ``resume`` does not exist yet, start from another run's resume
    file (its model, optimiser, RNG and elapsed time) with this config's ``omega``, and
    choose the best checkpoint among this branch's own validations only (the ablation of
    L_corr over the rest of a run). ``stop_at_s``: stop (and write the resume file) once
    this much of the budget is spent, the schedule still that of the whole budget.
    """
    cfg.validate()
    prev = torch.get_num_threads()
    torch.set_num_threads(max(1, cfg.threads))
    try:
        return _train(data, cfg, Path(out), Path(resume), Path(branch_from) if branch_from else None,
                      cfg.budget_s if stop_at_s is None else min(stop_at_s, cfg.budget_s))
    finally:
        torch.set_num_threads(prev)


def _train(data: RealSegData, cfg: RealSegConfig, out: Path, resume: Path, branch: Path | None,
           stop_at: float) -> dict[str, Any]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = PSPNet(preset(cfg.preset, len(CAMVID_CLASSES)))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    weights = torch.from_numpy(class_weights([lab for _, lab in data.train], len(CAMVID_CLASSES),
                                             cap=cfg.weight_cap))
    record: dict[str, Any] = {"config": asdict(cfg), "step": 0, "elapsed": 0.0, "best_miou": -1.0,
                              "best_iou": [], "best_step": -1, "history": [],
                              "class_weights": weights.tolist()}
    source = resume if resume.is_file() else branch
    if source is not None:
        st = torch.load(source, map_location="cpu", weights_only=False)
        branching = source != resume
        ignore = ("omega",) if branching else ()
        if _fixed(st["record"]["config"], ignore) != _fixed(asdict(cfg), ignore):
            raise UsageError(f"{source}: resume file of another configuration; remove it or use another")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        record = {**st["record"], "config": asdict(cfg)}
        if branching:
            record.update(best_miou=-1.0, best_iou=[], best_step=-1,
                          branched_from={"file": str(source), "step": record["step"],
                                         "elapsed": record["elapsed"], "omega": st["record"]["config"]["omega"]})
        log.info("%s at step %d, %.0f s of %.0f", "branched" if branching else "resumed", record["step"],
                 record["elapsed"], cfg.budget_s)
    info = {"trained_by": "scripts/train_default_seg_camvid.py", "train_config": str(asdict(cfg)),
            "data": f"camvid train {len(data.train)}, synthetic {len(data.synth)}, nordland pairs {len(data.pairs)}"}
    use_corr = cfg.omega > 0 and cfg.pairs > 0 and bool(data.pairs)
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    n_synth = cfg.synth_per_batch if data.synth else 0
    last_val = last_ckpt = record["elapsed"]
    ce_avg = corr_avg = float("nan")

    def state() -> dict[str, Any]:
        return {"model": model.state_dict(), "opt": opt.state_dict(), "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "record": record}

    def validate_now() -> None:
        model.eval()
        miou, iou = evaluate_split(_segmenter(model, cfg, info), data.val)
        model.train()
        record["history"].append((record["step"], round(record["elapsed"], 1), miou, ce_avg, corr_avg))
        log.info("step %d  %.0f s  val mIoU %.4f  L_ce %.3f  L_corr %.3f", record["step"],
                 record["elapsed"], miou, ce_avg, corr_avg)
        if miou > record["best_miou"]:
            record.update(best_miou=miou, best_iou=[float(v) for v in iou], best_step=record["step"])
            seg = _segmenter(copy.deepcopy(model).eval(), cfg,
                             {**info, "val_miou": f"{miou:.4f}", "step": str(record["step"])})
            seg.save(out)

    model.train()
    while record["elapsed"] < stop_at:
        t0 = time.perf_counter()
        frac = record["elapsed"] / cfg.budget_s
        lr = cfg.lr * min(1.0, (record["step"] + 1) / cfg.warmup_steps) * (1.0 - frac) ** 0.9
        for g in opt.param_groups:
            g["lr"] = lr
        imgs, labs = [], []
        for k in range(cfg.batch):
            src = data.synth if k < n_synth else data.train
            im, lb = src[int(rng.integers(len(src)))]
            im, lb = scale_crop(im, lb, cfg.input_size, cfg.crop, cfg.scale, rng)
            imgs.append(condition_augment(im, rng))
            labs.append(lb)
        logits = model(images_to_tensor(imgs, cfg.crop))
        target = torch.from_numpy(np.stack(labs).astype(np.int64))
        loss_ce = F.cross_entropy(logits, target, weight=weights, ignore_index=CAMVID_IGNORE)
        loss = loss_ce
        loss_corr = torch.zeros(())
        if use_corr:
            pick = rng.choice(len(data.pairs), size=min(cfg.pairs, len(data.pairs)), replace=False)
            batch_pairs = [data.pairs[int(i)] for i in pick]
            size = batch_pairs[0].ref.image.shape[1::-1]
            both = [p.ref.image for p in batch_pairs] + [_augment(p.tgt.image, rng) for p in batch_pairs]
            # The pairs (Nordland, tiny upsampled frames) are normalised by their own batch
            # statistics but must not move BatchNorm's running statistics, which evaluation
            # uses: momentum 0 leaves them as the labelled batches set them.
            momenta = [m.momentum for m in bns]
            for m in bns:
                m.momentum = 0.0
            pl = model(images_to_tensor(both, size))
            for m, mom in zip(bns, momenta, strict=True):
                m.momentum = mom
            npr = len(batch_pairs)
            loss_corr = correspondence_loss(pl[:npr], pl[npr:], batch_pairs, size, cfg.corr_points, rng)
            ramp = min(1.0, frac / cfg.corr_warmup) if cfg.corr_warmup > 0 else 1.0
            loss = loss + cfg.omega * ramp * loss_corr
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ce, corr = float(loss_ce.detach()), float(loss_corr.detach())
        ce_avg = ce if np.isnan(ce_avg) else 0.98 * ce_avg + 0.02 * ce
        corr_avg = corr if np.isnan(corr_avg) else 0.98 * corr_avg + 0.02 * corr
        record["step"] += 1
        record["elapsed"] += time.perf_counter() - t0
        if record["step"] % 20 == 0:
            log.info("step %d  %.0f s  lr %.2e  L_ce %.3f  L_corr %.3f", record["step"], record["elapsed"],
                     lr, ce_avg, corr_avg)
        if record["elapsed"] - last_val >= cfg.val_every_s:
            t1 = time.perf_counter()
            validate_now()
            record["elapsed"] += time.perf_counter() - t1
            last_val = record["elapsed"]
        if record["elapsed"] - last_ckpt >= cfg.checkpoint_every_s:
            _save_resume(resume, state())
            last_ckpt = record["elapsed"]
    if not record["history"] or record["history"][-1][0] != record["step"]:
        validate_now()
    _save_resume(resume, state())
    return record
