"""The shipped generic descriptor's training mix and validation mix, from the data at hand.

Training: nordland-train's training part (images-00010 .. images-14300; of it the block
images-12880 .. images-14300 is held apart for validation), synthetic seasons worlds
(``TRAIN_WORLDS``, every condition family) and CamVid's train images (no poses:
augmented views and neighbouring frames). Never read: nordland-train's held-out part
(images-14310 .. images-17880), the corridor set, kitti07, CamVid's val images except as
the validation set below.

Validation (what picks the checkpoint; several sources, none of them a measure reported
as a result): the held-apart Nordland block (summer database, winter queries, right
within 2 frames, ~25 m); synthetic worlds ``VAL_WORLDS`` never trained on (overcast map,
five other conditions as queries, right within 25 m; the second world's queries also
fleet-augmented: roll, lenses, night, blur, JPEG); CamVid val frames against
fleet-augmented copies of themselves (right: the frame or a neighbour).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logloc.errors import UsageError

from .augment import FleetAugmentConfig, fleet_view
from .sources import (
    AlignedSource,
    Image,
    PosedSource,
    Source,
    ValSet,
    ViewSource,
    aligned_valset,
    camvid_sequences,
    nordland_images,
    nordland_names,
    nordland_number,
    posed_valset,
    read_route,
    synth_world,
    view_valset,
)

logger = logging.getLogger(__name__)

NORDLAND_TRAIN_LAST = 14300  # images-14310 .. are held out: never read here
NORDLAND_VAL_FIRST = 12880  # images-12880 .. 14300: validation block of the training part
TRAIN_WORLDS = tuple(range(1001, 1017))
VAL_WORLDS = (2001, 2002)
SYNTH_FRAMES = 80
VAL_SEED = 12345
SOURCE_WEIGHTS = (0.35, 0.35, 0.30)  # nordland, synthetic, camvid


@dataclass
class Mix:
    sources: list[Source]
    valsets: list[ValSet]


def _fleet_query(image: Image, rng: np.random.Generator) -> Image:
    h, w = image.shape[:2]
    cfg = FleetAugmentConfig(p_clean=0.0)
    return fleet_view(image, rng, w, h, cfg)


def nordland_split(root: Path) -> tuple[list[str], list[str]]:
    """(training names, validation names) of nordland-train's training part."""
    names = [n for n in nordland_names(root) if nordland_number(n) <= NORDLAND_TRAIN_LAST]
    if not names:
        raise UsageError(f"{root}: no nordland-train frames (summer/ and winter/images-*.png)")
    train = [n for n in names if nordland_number(n) < NORDLAND_VAL_FIRST]
    val = [n for n in names if nordland_number(n) >= NORDLAND_VAL_FIRST]
    return train, val


def build_mix(data: Path, work: Path, *, train: bool = True) -> Mix:
    """Sources (``train``) and validation sets from ``data`` (the shared data folder);
    synthetic worlds are generated under ``work`` once."""
    nordland = data / "nordland-train"
    camvid = data / "camvid"
    train_names, val_names = nordland_split(nordland)
    sources: list[Source] = []
    if train:
        sources.append(AlignedSource(nordland_images(nordland, train_names), name="nordland"))
        routes = [read_route(synth_world(work, seed, SYNTH_FRAMES)) for seed in TRAIN_WORLDS]
        sources.append(PosedSource(routes, name="synthetic", pos_radius_m=6.0, neg_radius_m=25.0))
        sources.append(ViewSource(camvid_sequences(camvid / "train"), name="camvid"))
    summer, winter = nordland_images(nordland, val_names)
    valsets = [aligned_valset("nordland-val", summer, winter, tolerance=2)]
    for k, seed in enumerate(VAL_WORLDS):
        v = posed_valset(f"synth-val-{seed}", read_route(synth_world(work, seed, SYNTH_FRAMES)),
                         every=2)
        if k == 1:
            rng = np.random.default_rng(VAL_SEED)
            v = ValSet(f"synth-val-{seed}-fleet", v.database,
                       [_fleet_query(q, rng) for q in v.queries], v.correct)
        valsets.append(v)
    valsets.append(view_valset("camvid-val-fleet", camvid_sequences(camvid / "val"), _fleet_query,
                               VAL_SEED))
    logger.info("validation: %s", ", ".join(f"{v.name} ({len(v.database)} db, {len(v.queries)} q)"
                                            for v in valsets))
    return Mix(sources, valsets)
