"""Micro-benchmark: logloc.io.images decoding against bare OpenCV on the same bytes.

Run: python scripts/bench_decode.py [--seconds 0.5] [--rounds 5]
Prints frames/s for each case and logloc's share of the bare OpenCV rate.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from logloc.io._msg import COMPRESSED_IMAGE, IMAGE
from logloc.io.images import decode_image, encode_jpeg, encode_raw

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def rate(fn: Callable[[], Any], seconds: float) -> float:
    fn()
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        fn()
        n += 1
    return n / elapsed


def colour_scene(h: int, w: int) -> np.ndarray[Any, np.dtype[np.uint8]]:
    """Gradients plus texture, so the JPEG is as costly to decode as a camera frame."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x * 255 // w, y * 255 // h, (x + y) * 255 // (w + h)], axis=-1)
    noise = rng.integers(0, 40, size=(h, w, 3))
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=0.5, help="per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    cases: list[tuple[str, bytes]] = []
    kapture = DATA / "t265" / "ros_kapture" / "sensors" / "records_data" / "cam001"
    if (kapture / "frame_000000001.jpg").exists():
        cases.append(("t265 848x800 mono jpeg", (kapture / "frame_000000001.jpg").read_bytes()))
    for h, w in ((720, 1280), (1080, 1920)):
        cases.append((f"{w}x{h} colour jpeg q90", encode_jpeg(colour_scene(h, w), 90)))

    print(f"opencv {cv2.__version__}, IMREAD_COLOR_RGB: {hasattr(cv2, 'IMREAD_COLOR_RGB')}")
    for name, jpeg in cases:
        msg = {"format": "bgr8; jpeg compressed bgr8", "data": jpeg}
        buf = np.frombuffer(jpeg, dtype=np.uint8)
        # Alternate short rounds and take medians: other load on the machine hits both.
        bares, ourss = [], []
        for _ in range(args.rounds):
            bares.append(rate(lambda buf=buf: cv2.imdecode(buf, cv2.IMREAD_COLOR), args.seconds))
            ourss.append(rate(lambda msg=msg: decode_image(COMPRESSED_IMAGE, msg), args.seconds))
        bare, ours = float(np.median(bares)), float(np.median(ourss))
        print(f"{name:28s} bare {bare:8.1f}/s  logloc {ours:8.1f}/s  ratio {ours / bare:.3f}")

    for encoding in ("mono8", "bgr8", "rgb8", "bayer_rggb8"):
        rgb = colour_scene(800, 848)
        data, step = encode_raw(rgb, encoding, pad_to_step=848 * 3 + 64)
        msg = {"encoding": encoding, "width": 848, "height": 800, "step": step, "data": data}
        ours = rate(lambda msg=msg: decode_image(IMAGE, msg), args.seconds)
        print(f"raw {encoding:24s} logloc {ours:8.1f}/s (848x800, padded rows)")


if __name__ == "__main__":
    main()
