"""Torch models (no I/O): trunks, NetVLAD pooling, fusion, the hybrid head and losses."""

from .backbones import BACKBONES, Backbone, FineTrunk, LightTrunk, VGG16Trunk, create_backbone
from .fusion import FUSION_CONCAT, FUSION_ENERGY, FUSION_SUM, FUSIONS, LEGACY_FUSION, fuse
from .head import HybridHead
from .hybrid import RGB_MEAN, RGB_STD, HybridConfig, HybridNet, load_external_weights
from .losses import LOSSES, margin_triplet_loss, ratio_triplet_loss, triplet_loss
from .pooling import NetVLAD

__all__ = [
    "BACKBONES",
    "FUSIONS",
    "FUSION_CONCAT",
    "FUSION_ENERGY",
    "FUSION_SUM",
    "LEGACY_FUSION",
    "LOSSES",
    "RGB_MEAN",
    "RGB_STD",
    "Backbone",
    "FineTrunk",
    "HybridConfig",
    "HybridHead",
    "HybridNet",
    "LightTrunk",
    "NetVLAD",
    "VGG16Trunk",
    "create_backbone",
    "fuse",
    "load_external_weights",
    "margin_triplet_loss",
    "ratio_triplet_loss",
    "triplet_loss",
]
