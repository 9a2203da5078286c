#!/usr/bin/env python3
"""Evidence for the real-image segmenter (logloc/data/seg_camvid.pt). Prints markdown tables.

1. CamVid val (101 frames): mean IoU over the 11 classes and per-class IoU, directly and
   through ``logloc segment`` with its defaults (val packed as a ROS 2 MCAP of the very
   JPEG files, the way the held-back test split is packed; the semantic channel read back).
2. Consistency across seasons on Nordland held-out pairs (images-14310 .. 17880, never
   trained on), aligned by ``alignment_correspondences`` at 128x96 as in training: the share
   of aligned pixels given the same class in summer and winter, and the NMI of the two
   class maps there (one class everywhere scores agreement 1 but NMI 0).
3. Speed at 640x480 (images/s, batch 16; torch threads 1 and 2).

    python experiments/eval_seg_camvid.py [--with CKPT --with-label NAME] [--without CKPT --without-label NAME] [--no-mcap]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py

import _nordland
from eval_segmentation import throughput  # experiments/: the segmenter's images/s

from logloc.models.segmentation import load_segmenter, shipped_checkpoint_path
from logloc.models.segmentation.camvid import CAMVID_CLASSES
from logloc.training.seg_real import (
    confusion11,
    evaluate_split,
    iou_per_class,
    read_camvid,
    season_consistency,
)

CAMVID = Path(__file__).resolve().parents[2] / "shared" / "data" / "camvid"


def load_pairs(names: list[str], size: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray]]:
    from logloc.models.preprocess import resize_image

    return [(resize_image(_nordland.read_rgb(_nordland.ROOT / "summer" / n), *size),
             resize_image(_nordland.read_rgb(_nordland.ROOT / "winter" / n), *size)) for n in names]


def pack_mcap(folder: Path, out: Path) -> list[str]:
    """A ROS 2 MCAP of the split's JPEG files (CompressedImage), in name order."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    names = sorted(p.stem for p in (folder / "images").glob("*.jpg"))
    with out.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CompressedImage",
                                   store.generate_msgdef("sensor_msgs/msg/CompressedImage", ros_version=2)[0])
        for i, n in enumerate(names):
            stamp = 1_700_000_000_000_000_000 + i * 100_000_000
            sec, nsec = divmod(stamp, 1_000_000_000)
            w.write_message("/camera/image_raw/compressed", schema,
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                             "format": "jpeg", "data": (folder / "images" / f"{n}.jpg").read_bytes()},
                            log_time=stamp, publish_time=stamp)
        w.finish()
    return names


def via_logloc_segment(folder: Path, checkpoint: str | None = None) -> tuple[float, np.ndarray, list[str]]:
    """mIoU of ``logloc segment`` (with its defaults unless ``checkpoint``) on the split packed as an MCAP."""
    import cv2
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from logloc.segment import segment

    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "camvid.mcap"
        names = pack_mcap(folder, log_path)
        out = Path(tmp) / "sem.mcap"
        segment([log_path], out, threads=1, checkpoint=checkpoint)
        labels = []
        with out.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, ch, _, msg in reader.iter_decoded_messages(log_time_order=True):
                if ch.topic.endswith("/logloc/semantic"):
                    labels.append(np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width))
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    conf = np.zeros((len(CAMVID_CLASSES),) * 2, np.int64)
    for n, pred in zip(names, labels, strict=True):
        gt = cv2.imread(str(folder / "labels" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        conf += confusion11(pred, gt)
    iou = iou_per_class(conf)
    import json

    return float(np.nanmean(iou)), iou, json.loads(meta["logloc.segment"]["classes"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--with", dest="with_corr", default=str(shipped_checkpoint_path("camvid")),
                    help="checkpoint (default: the shipped camvid one)")
    ap.add_argument("--without", default=None, help="a checkpoint trained without L_corr (or without it in part)")
    ap.add_argument("--with-label", default="shipped (camvid)", help="the --with model's name in the tables")
    ap.add_argument("--without-label", default="CE only", help="the --without model's name in the tables")
    ap.add_argument("--camvid", default=str(CAMVID))
    ap.add_argument("--no-mcap", action="store_true", help="skip the logloc segment run on packed val")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    runs = {args.with_label: load_segmenter(args.with_corr)}
    if args.without:
        runs = {args.without_label: load_segmenter(args.without), **runs}
    val = read_camvid(args.camvid, "val")
    _, held = _nordland.split()
    held_pairs = load_pairs(held, (128, 96))

    rows = {}
    for name, seg in runs.items():
        miou, iou = evaluate_split(seg, val)
        rows[name] = (miou, iou, season_consistency(seg, held_pairs))
    print(f"## CamVid val ({len(val)} frames, 480x360), IoU\n")
    print("| model | input | mIoU | " + " | ".join(CAMVID_CLASSES) + " |")
    print("|---|---|---|" + "---|" * len(CAMVID_CLASSES))
    for name, (miou, iou, _) in rows.items():
        w, h = runs[name].input_size
        print(f"| {name} | {w}x{h} | **{miou:.3f}** | " + " | ".join(f"{v:.3f}" for v in iou) + " |")
    if not args.no_mcap:
        miou, iou, classes = via_logloc_segment(Path(args.camvid) / "val")
        print(f"| `logloc segment` defaults on val packed as MCAP (classes {classes[0]}..{classes[-1]}) | | "
              f"**{miou:.3f}** | " + " | ".join(f"{v:.3f}" for v in iou) + " |")

    print(f"\n## Consistency across seasons, Nordland held-out {held[0]} .. {held[-1]} ({len(held)} places)\n")
    print("| model | CamVid val mIoU | same-pixel-same-class | NMI | classes used | pairs aligned |")
    print("|---|---|---|---|---|---|")
    for name, (miou, _, r) in rows.items():
        print(f"| {name} | {miou:.3f} | {r['agreement']:.3f} | {r['nmi']:.3f} | {r['classes_used']:.0f} | "
              f"{r['pairs']:.0f} ({r['pixels']:.0f} px) |")

    seg = runs[args.with_label]
    w, h = seg.input_size
    print(f"\n## Speed: 640x480 RGB in, model input {w}x{h}, batch 16 (busy 2-core AMD EPYC, AVX2)\n")
    print("| torch threads | images/s |")
    print("|---|---|")
    for t in (1, 2):
        print(f"| {t} | {throughput(seg, (640, 480), t, n=32):.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
