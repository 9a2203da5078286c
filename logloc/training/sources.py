"""Training sources for the generic descriptor: positive pairs and validation sets per data kind.

A source holds its frames in memory (uint8 RGB, at a modest size) and gives positive
pairs: two images of one place, and a key per image (source-local group and position)
that tells which in-batch images may not serve as negatives of each other. Three kinds:

- ``PosedSource``: traversals of routes with camera poses (synthetic seasons worlds, a
  user's posed logs): positives are frames of *other* traversals within ``pos_radius_m``
  and ``max_heading_deg``; frames closer than ``neg_radius_m`` are never negatives.
- ``AlignedSource``: frame-synchronised traversals (Nordland: the same file name is the
  same place in every season): positives across traversals at the same index, or one
  index away.
- ``ViewSource``: single images without poses, grouped in sequences (CamVid,
  ``SEQUENCE_FRAME``): positives are two augmentations of one frame, or neighbouring
  frames of one sequence.

A ``ValSet`` is a fixed retrieval task (database images, query images, which database
indices are correct for each query), built once with a fixed seed so that every model
is scored on the very same images.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.synth import SynthConfig, generate

from .data import Traversal, read_traversal

logger = logging.getLogger(__name__)

Image = NDArray[np.uint8]
# Frames are kept at most this size (the model's input is ~96x64: crops need some margin).
STORE_WIDTH = 160
STORE_HEIGHT = 120


@dataclass(frozen=True)
class Pair:
    """Two views of one place; ``key`` = (group, position) for the false-negative mask."""

    a: Image
    b: Image
    group: int
    position: float


@dataclass
class ValSet:
    """A retrieval task: ``correct[q]`` are the database indices right for query ``q``."""

    name: str
    database: list[Image]
    queries: list[Image]
    correct: list[NDArray[np.int64]]

    def recall_at_1(self, db_desc: NDArray[np.float32], q_desc: NDArray[np.float32],
                    metric: str = "l1") -> float:
        """Recall@1 under ``metric`` ("l1", how the hybrid descriptor is searched, or "l2")."""
        hits = 0
        for q, ok in zip(q_desc, self.correct, strict=True):
            diff = db_desc.astype(np.float64) - q
            dist = np.abs(diff).sum(axis=1) if metric == "l1" else (diff * diff).sum(axis=1)
            hits += int(int(np.argmin(dist)) in ok)
        return hits / max(1, len(self.queries))


def store_image(image: Image, width: int = STORE_WIDTH, height: int = STORE_HEIGHT) -> Image:
    """``image`` shrunk (area) to fit ``width`` x ``height``, aspect kept; never enlarged."""
    h, w = image.shape[:2]
    s = min(width / w, height / h, 1.0)
    if s >= 1.0:
        return np.ascontiguousarray(image)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)


def read_rgb(path: Path) -> Image:
    """An image file as (H, W, 3) uint8 RGB.

    Raises:
        UsageError: the file cannot be decoded.
    """
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UsageError(f"{path}: cannot read image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


class Source:
    """Base: a name, a sampling weight, and ``pair(rng)``; ``neg_mask`` of keys."""

    name: str = "source"
    neg_span: float = 0.0  # same group and |position difference| <= this: not a negative

    def pair(self, rng: np.random.Generator) -> Pair:
        raise NotImplementedError

    def sample_images(self, n: int, rng: np.random.Generator) -> list[Image]:
        """``n`` random frames (for NetVLAD centroids)."""
        return [self.pair(rng).a for _ in range(n)]


@dataclass
class PosedSource(Source):
    """Posed traversals grouped by route (see the module docstring)."""

    routes: list[list[Traversal]]
    name: str = "posed"
    pos_radius_m: float = 5.0
    max_heading_deg: float = 30.0
    neg_radius_m: float = 25.0

    def __post_init__(self) -> None:
        self.neg_span = self.neg_radius_m
        cos_max = np.cos(np.radians(self.max_heading_deg))
        # Per route: (traversal, frame, positive traversals, positive frames) for each frame
        # that has a positive in another traversal.
        self._anchors: list[tuple[int, int, int, NDArray[np.int64], NDArray[np.int64]]] = []
        for r, route in enumerate(self.routes):
            for t, trav in enumerate(route):
                for i in range(len(trav)):
                    tt: list[NDArray[np.int64]] = []
                    ff: list[NDArray[np.int64]] = []
                    for u, other in enumerate(route):
                        if u == t:
                            continue
                        d = np.linalg.norm(other.centres - trav.centres[i], axis=1)
                        ok = (d <= self.pos_radius_m) & (other.forwards @ trav.forwards[i] >= cos_max)
                        idx = np.flatnonzero(ok)
                        tt.append(np.full(idx.size, u, dtype=np.int64))
                        ff.append(idx.astype(np.int64))
                    if tt and sum(x.size for x in tt):
                        self._anchors.append((r, t, i, np.concatenate(tt), np.concatenate(ff)))
        if not self._anchors:
            raise UsageError(f"{self.name}: no frame has a frame of another traversal within "
                             f"{self.pos_radius_m} m and {self.max_heading_deg} deg")
        logger.info("%s: %d routes, %d anchors", self.name, len(self.routes), len(self._anchors))

    def __len__(self) -> int:
        return len(self._anchors)

    def _along(self, r: int, t: int, i: int) -> float:
        # The key's position: the distance from the route's first frame. Two frames closer
        # than neg_radius_m differ by less than that in it, so they are always masked
        # (frames farther apart at equal distances are masked too: a few negatives lost).
        c = self.routes[r][t].centres[i]
        return float(np.linalg.norm(c - self.routes[r][0].centres[0]))

    def pair(self, rng: np.random.Generator) -> Pair:
        r, t, i, pt, pf = self._anchors[int(rng.integers(len(self._anchors)))]
        j = int(rng.integers(pt.size))
        a = self.routes[r][t].images[i]
        b = self.routes[r][int(pt[j])].images[int(pf[j])]
        return Pair(a, b, r, self._along(r, t, i))


@dataclass
class AlignedSource(Source):
    """Frame-synchronised traversals (``traversals[k][i]`` is place ``i`` in each)."""

    traversals: list[list[Image]]
    name: str = "aligned"
    spacing_m: float = 10.0
    neg_frames: int = 10  # places closer than this many frames are never negatives
    p_neighbour: float = 0.3

    def __post_init__(self) -> None:
        n = {len(t) for t in self.traversals}
        if len(n) != 1 or len(self.traversals) < 2:
            raise UsageError(f"{self.name}: needs two or more traversals of equal length")
        self.neg_span = float(self.neg_frames)

    def pair(self, rng: np.random.Generator) -> Pair:
        n = len(self.traversals[0])
        i = int(rng.integers(n))
        ka, kb = rng.choice(len(self.traversals), 2, replace=False)
        j = i
        if rng.random() < self.p_neighbour:
            j = int(np.clip(i + rng.choice([-1, 1]), 0, n - 1))
        return Pair(self.traversals[int(ka)][i], self.traversals[int(kb)][j], 0, float(i))


@dataclass
class ViewSource(Source):
    """Unposed frames in sequences: ``sequences[s]`` is a list of frames in time order."""

    sequences: list[list[Image]]
    name: str = "views"
    p_neighbour: float = 0.35
    neg_frames: int = 3

    def __post_init__(self) -> None:
        self._index = [(s, i) for s, seq in enumerate(self.sequences) for i in range(len(seq))]
        if not self._index:
            raise UsageError(f"{self.name}: no images")
        self.neg_span = float(self.neg_frames)

    def pair(self, rng: np.random.Generator) -> Pair:
        s, i = self._index[int(rng.integers(len(self._index)))]
        seq = self.sequences[s]
        j = i
        if len(seq) > 1 and rng.random() < self.p_neighbour:
            j = int(np.clip(i + rng.choice([-1, 1]), 0, len(seq) - 1))
        return Pair(seq[i], seq[j], s, float(i))


# -- the data sets at hand -----------------------------------------------------------------

_NORDLAND_NAME = re.compile(r"images-(\d+)\.png$")


def nordland_names(root: Path) -> list[str]:
    """nordland-train file names present in both seasons, in route order."""
    common = {p.name for p in (root / "summer").glob("images-*.png")}
    common &= {p.name for p in (root / "winter").glob("images-*.png")}
    return sorted(common, key=lambda n: int(_NORDLAND_NAME.search(n).group(1)))  # type: ignore[union-attr]


def nordland_number(name: str) -> int:
    m = _NORDLAND_NAME.search(name)
    if m is None:
        raise UsageError(f"{name}: not a nordland-train frame name")
    return int(m.group(1))


def nordland_images(root: Path, names: Sequence[str],
                    seasons: Sequence[str] = ("summer", "winter")) -> list[list[Image]]:
    """[season][frame] images of ``names`` (64x32 RGB)."""
    return [[read_rgb(root / s / n) for n in names] for s in seasons]


def camvid_sequences(folder: Path) -> list[list[Image]]:
    """CamVid ``images/SEQUENCE_FRAME.jpg`` grouped by sequence, frames in order, stored small."""
    groups: dict[str, list[tuple[int, Path]]] = {}
    for p in sorted((folder / "images").glob("*.jpg")):
        seq, _, frame = p.stem.rpartition("_")
        digits = re.sub(r"\D", "", frame)
        groups.setdefault(seq, []).append((int(digits) if digits else 0, p))
    if not groups:
        raise UsageError(f"{folder}: no images/*.jpg")
    return [[store_image(read_rgb(p)) for _, p in sorted(items)] for _, items in sorted(groups.items())]


SYNTH_CONDITIONS = (
    "sunny", "low_sun", "dusk", "night", "rain", "fog", "snow", "mixed_foliage", "no_foliage",
    "winter", "snowy_night", "night+rain", "dusk+fog", "sunny+no_foliage",
    "low_sun+snow+snow_cover", "night+fog", "dusk+rain+mixed_foliage", "overcast+snow_cover",
)


def synth_world(work: Path, seed: int, frames: int, conditions: int = 5) -> list[Path]:
    """The logs of synthetic world ``seed`` (map + ``conditions`` random query conditions)
    under ``work``, generated once (a finished world is reused)."""
    out = work / f"world{seed}_f{frames}"
    done = out / "DONE"
    if done.exists():
        return sorted(out.glob("*.mcap"))
    rng = np.random.default_rng(seed)
    conds = tuple(str(c) for c in rng.choice(SYNTH_CONDITIONS, conditions, replace=False))
    paths = generate(out, SynthConfig(frames=frames, width=STORE_WIDTH, height=STORE_HEIGHT,
                                      seed=seed, query_conditions=conds))
    done.write_text("\n".join(p.name for p in paths) + "\n")
    return sorted(paths)


def read_route(paths: Sequence[Path]) -> list[Traversal]:
    """The posed traversals of one route's logs, shrunk to fit STORE_WIDTH x STORE_HEIGHT
    (aspect kept, never enlarged)."""
    return [read_traversal(p, STORE_WIDTH, STORE_HEIGHT, semantic_source="none", keep_aspect=True)
            for p in paths]


# -- validation sets ------------------------------------------------------------------------

def aligned_valset(name: str, database: list[Image], queries: list[Image],
                   tolerance: int) -> ValSet:
    """Query ``i`` is right on database ``i - tolerance .. i + tolerance``."""
    n = len(database)
    correct = [np.arange(max(0, i - tolerance), min(n, i + tolerance + 1)) for i in range(len(queries))]
    return ValSet(name, database, queries, correct)


def posed_valset(name: str, route: list[Traversal], radius_m: float = 25.0,
                 max_heading_deg: float = 60.0, every: int = 1) -> ValSet:
    """Database: the route's first traversal; queries: every ``every``-th frame of the others."""
    db = route[0]
    cos_max = np.cos(np.radians(max_heading_deg))
    queries: list[Image] = []
    correct: list[NDArray[np.int64]] = []
    for trav in route[1:]:
        for i in range(0, len(trav), every):
            d = np.linalg.norm(db.centres - trav.centres[i], axis=1)
            ok = np.flatnonzero((d <= radius_m) & (db.forwards @ trav.forwards[i] >= cos_max))
            if ok.size:
                queries.append(trav.images[i])
                correct.append(ok.astype(np.int64))
    return ValSet(name, list(db.images), queries, correct)


def view_valset(name: str, sequences: list[list[Image]],
                transform: Callable[[Image, np.random.Generator], Image], seed: int,
                tolerance: int = 1) -> ValSet:
    """Database: every frame as is; queries: ``transform(frame, rng)`` of every frame, right
    on the same frame and ``tolerance`` neighbours of its sequence."""
    rng = np.random.default_rng(seed)
    database: list[Image] = []
    queries: list[Image] = []
    correct: list[NDArray[np.int64]] = []
    for seq in sequences:
        start = len(database)
        database.extend(seq)
        for i, im in enumerate(seq):
            queries.append(transform(im, rng))
            correct.append(np.arange(start + max(0, i - tolerance),
                                     start + min(len(seq), i + tolerance + 1)))
    return ValSet(name, database, queries, correct)
