"""Semantic segmentation: PSPNet, the Segmenter wrapper, checkpoints and the shipped default."""

from logloc.models.segmentation.clusters import assign, fit_cluster_labels, kmeans
from logloc.models.segmentation.pspnet import (
    PRESETS,
    PSPNet,
    PSPNetConfig,
    PSPNetOutput,
    PyramidPooling,
    Trunk,
    count_parameters,
    preset,
)
from logloc.models.segmentation.segmenter import (
    DEFAULT_CHECKPOINT,
    Segmenter,
    cluster_palette,
    default_checkpoint_path,
    default_segmenter,
    file_id,
    images_to_tensor,
    load_segmenter,
)

__all__ = [
    "DEFAULT_CHECKPOINT",
    "PRESETS",
    "PSPNet",
    "PSPNetConfig",
    "PSPNetOutput",
    "PyramidPooling",
    "Segmenter",
    "Trunk",
    "assign",
    "cluster_palette",
    "count_parameters",
    "default_checkpoint_path",
    "default_segmenter",
    "file_id",
    "fit_cluster_labels",
    "images_to_tensor",
    "kmeans",
    "load_segmenter",
    "preset",
]
