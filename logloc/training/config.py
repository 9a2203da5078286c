"""Training configuration and the named presets ("paper", "cpu")."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from logloc.errors import UsageError
from logloc.models.checkpoint import PAPER_MODEL
from logloc.models.hybrid import HybridConfig
from logloc.models.losses import LOSSES

AMP_MODES = ("auto", "bf16", "off")


@dataclass(frozen=True)
class TrainConfig:
    """How `logloc train` mines tuples and optimises (JSON-serialisable, kept in checkpoints).

    Tuples: an anchor from one traversal, its positive from another traversal of the same
    route within ``pos_radius_m`` and ``max_heading_deg``, and ``num_negatives`` negatives
    farther than ``neg_radius_m`` (or on another route), the hardest under the cached
    embeddings among ``neg_pool`` random candidates. The cache is recomputed every
    ``refresh_every`` optimizer steps and at each epoch start. The last ``val_fraction`` of
    each traversal's frames are held out for the per-epoch validation recall.

    ``augment``: photometric and geometric augmentation of every tuple image (see
    ``augment.py``). ``amp``: ``bf16`` runs forward and backward under bfloat16 autocast
    (fast on CPUs with AMX / AVX512-BF16), ``off`` in float32, ``auto`` bf16 where the CPU
    has those units. ``patience``: stop after this many epochs without a better validation
    recall (0: never stop early); the checkpoint written is always the best epoch's.

    Curriculum: from epoch ``hard_neg_after`` on (counted from 0; 0: never) the negatives
    are the hardest among ``hard_neg_pool`` candidates instead of ``neg_pool``: semi-hard
    while the embedding is still random, harder once it has learned. ``lr_drop_after``:
    every this many epochs in a row without a better validation recall, the learning rate
    is multiplied by ``lr_drop_factor`` (0: constant); the rate lives in the optimizer
    state, so a resumed run continues with it.

    ``branch_loss``: > 0 adds, with this weight, the same triplet loss on each weighted
    branch's own NetVLAD vector (the RGB one and the semantic one) to the loss of the fused
    descriptor. Trained only through the fused descriptor, a two-branch network learns each
    branch less well than it would learn alone (the greedy learning of multi-modal networks
    that gradient blending, Wang et al. CVPR 2020, corrects with per-modality losses); the
    network and the descriptor are unchanged, only the training signal.
    """

    model: HybridConfig = field(default_factory=HybridConfig)
    lr: float = 5e-4
    batch_tuples: int = 4
    num_negatives: int = 5
    epochs: int = 4
    tuples_per_epoch: int = 160  # 0: one tuple per usable anchor
    pos_radius_m: float = 5.0
    max_heading_deg: float = 30.0
    neg_radius_m: float = 25.0
    neg_pool: int = 200
    refresh_every: int = 50
    loss: str = "ratio"
    margin: float = 0.1
    distance: str = "l2"  # of the loss; descriptors are unit L2 vectors either way
    val_fraction: float = 0.1
    every_n: int = 1
    seed: int = 0
    augment: bool = False
    amp: str = "off"
    patience: int = 0
    hard_neg_pool: int = 0
    hard_neg_after: int = 0
    lr_drop_after: int = 0
    lr_drop_factor: float = 0.5
    branch_loss: float = 0.0

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise UsageError(f"unknown loss '{self.loss}'; choose one of: {', '.join(LOSSES)}")
        if self.batch_tuples < 1 or self.num_negatives < 1 or self.epochs < 0:
            raise UsageError("batch_tuples and num_negatives must be >= 1, epochs >= 0")
        if self.distance not in ("l1", "l2"):
            raise UsageError(f"unknown distance '{self.distance}'; choose l1 or l2")
        if not 0.0 <= self.val_fraction < 1.0:
            raise UsageError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.amp not in AMP_MODES:
            raise UsageError(f"unknown amp mode '{self.amp}'; choose one of: {', '.join(AMP_MODES)}")
        if self.patience < 0:
            raise UsageError(f"patience must be >= 0, got {self.patience}")
        if self.hard_neg_pool < 0 or self.hard_neg_after < 0 or self.lr_drop_after < 0:
            raise UsageError("hard_neg_pool, hard_neg_after and lr_drop_after must be >= 0")
        if not 0.0 < self.lr_drop_factor <= 1.0:
            raise UsageError(f"lr_drop_factor must be in (0, 1], got {self.lr_drop_factor}")
        if self.branch_loss < 0:
            raise UsageError(f"branch_loss must be >= 0, got {self.branch_loss}")
        if self.neg_radius_m <= self.pos_radius_m:
            raise UsageError("neg_radius_m must be larger than pos_radius_m")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known and k != "model"}
        return cls(model=HybridConfig.from_dict(data.get("model", {})), **values)


PRESETS: dict[str, TrainConfig] = {
    # The paper's setting: VGG16 trunks, 640x480, Adam 2e-4, 8 tuples of <= 15 negatives.
    "paper": TrainConfig(
        model=PAPER_MODEL,
        lr=2e-4, batch_tuples=8, num_negatives=15, epochs=30, tuples_per_epoch=0,
        neg_pool=1000, refresh_every=250,
    ),
    # Small trunks (64 clusters x 256 channels = the same 16K) at 96x64, between the 2:1 of
    # Nordland's 64x32 frames and the 4:3 of camera logs; the "fine" trunk keeps full
    # resolution in its first layer so a 64x32 frame is not pooled away. Per-image input
    # standardisation, augmentation, many tuples with hard negatives refreshed at every
    # epoch (500 steps; the epoch-end embeddings serve validation and the next epoch's
    # mining: one pass over the frames per epoch), bf16 where the CPU has matrix units,
    # early stopping on validation recall. Negatives at least 100 m away: on a route filmed
    # along its direction of travel (Nordland: a frame per ~10 m) frames 30-50 m apart look
    # alike, and as hard negatives they gave contradictory tuples; with 25 m the first run
    # reached 0.000 / 0.007 validation recall on Nordland after two epochs (0.32 / 0.27 on
    # synthetic logs). Positives within 10 m (the neighbouring Nordland frame counts; the
    # nearest in embedding is taken). Negatives: the 5 hardest of only 10 random candidates
    # (semi-hard): run 2, the hardest of 200, still left Nordland at chance (0.007) after
    # two epochs while synthetic logs learned; from random weights the hardest of many are
    # near-duplicates elsewhere on a uniform route (forest, snow), contradictory tuples.
    # coord_weight: NetVLAD is orderless; on Nordland's 64x32 frames the layout is most of
    # the signal (raw-pixel thumbnails: 0.615 recall@1 on a block of the training part,
    # a random-weight NetVLAD 0.15, 0.18 and 0.28 with coord_weight 0, 0.7 and 1.5; run 3
    # after 3 epochs without coordinates 0.10), so local features carry
    # their position into the assignment and the residuals.
    # Curriculum (the 24-minute run of the second shipped model was still gaining 0.03-0.08
    # validation recall per epoch at its fifth and last epoch, 0.425): after 6 epochs,
    # when the embedding has learned the route, the hardest 5 of 40 candidates; the rate
    # halves after 2 epochs without a better validation recall, the run stops after 6.
    # Semantic trunk: the light one (5x5 stride-2 first layer). Its input is a piecewise
    # constant map of 12 cluster classes, with no fine structure for full resolution to keep;
    # with the fine trunk in both branches a training step cost 1.6x an RGB-only one (and
    # RGB-only won the equal-minutes lambda table on Nordland, 0.458 against 0.346, with
    # 60% more tuples), with the light one 1.3x (scripts/bench_train_step.py). RGB-only
    # still leads that table with it (README), but by less: 0.425 against 0.422 (seed 0).
    # Head: "local" (models/head.py). The first head averaged its convs' output to 4 x 4
    # and kept little of the branches: a 12-minute RGB-only model (with the branch loss)
    # scored 0.81 on Nordland held-out with its 16K NetVLAD vector and 0.51 with the head's
    # 1024-D output (a random projection of the vector to 1024-D: 0.79; without the branch
    # loss, 0.53 and 0.42). Branch loss 1: the triplet loss also on
    # each weighted branch's own vector, as much as on the fused descriptor (the three
    # losses equal; gradient blending). With the first head it raised every entry of the
    # 12-minute lambda table (RGB-only 0.425 -> 0.506, 0.8 0.422 -> 0.425, 0.9 0.408 ->
    # 0.455, 0.5 0.282 -> 0.363; one seed); with both, RGB-only reached 0.768.
    # Fusion "energy" (models/fusion.py): lambda1 and lambda2 are the branches' shares of
    # the fused vector's squared distances (weights sqrt(lambda)); under the plain weighted
    # sum lambda1 = 0.8 gave the semantic branch 6% of them. Semantic class map at half
    # size (sem_scale 0.5): the cluster maps keep 99% of their pixels through a halving and
    # back, and with the whole-size map the 0.8 mix got 25-30% fewer tuples than RGB-only
    # in 12 minutes (7,500 and 8,000 against 10,416 and 12,000, seeds 0 and 1), at half
    # size about as many (10,680 and 10,512), validation recall 0.727 / 0.713 -> 0.769 /
    # 0.748. RGB-only still leads the lambda table, by less (README).
    "cpu": TrainConfig(
        model=HybridConfig(backbone="fine", width=96, height=64, input_norm="image",
                           coord_weight=1.5, sem_backbone="light", head="local",
                           fusion="energy", sem_scale=0.5),
        branch_loss=1.0, epochs=40, tuples_per_epoch=2000, refresh_every=0, augment=True, amp="auto",
        patience=6, pos_radius_m=10.0, neg_radius_m=100.0, neg_pool=10,
        hard_neg_pool=40, hard_neg_after=6, lr_drop_after=2,
    ),
    # The light trunk at 96x72 without augmentation: the recipe of the first shipped model.
    "cpu-legacy": TrainConfig(),
}


def preset(name: str, **overrides: Any) -> TrainConfig:
    """The preset ``name`` with fields replaced; model fields go in ``model=dict(...)``.

    Raises:
        UsageError: unknown preset or field.
    """
    base = PRESETS.get(name)
    if base is None:
        raise UsageError(f"unknown training preset '{name}'; choose one of: {', '.join(PRESETS)}")
    model_over = dict(overrides.pop("model", {}) or {})
    try:
        model = replace(base.model, **model_over) if model_over else base.model
        return replace(base, model=model, **overrides)
    except (TypeError, ValueError) as err:
        raise UsageError(f"bad training option: {err}") from err
