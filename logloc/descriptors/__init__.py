"""Global image descriptors behind one registry: training-free (thumbnail, DenseVLAD) and trained (hybrid)."""

from __future__ import annotations

from .base import (
    METRIC_L1,
    METRIC_L2,
    METRICS,
    DescriptorMethod,
    MethodOption,
    check_image,
    pairwise_distances,
)
from .densevlad import DenseVLAD
from .registry import (
    available_methods,
    create_method,
    load_method,
    method_class,
    method_from_state,
    register,
    save_state,
)
from .thumbnail import Thumbnail

# The method the pipeline uses when none is named. scripts/method_table.py's rule (best
# validation-mix mean) picks the shipped hybrid, which fails issue 27's floors (corridor
# 0.216 < 0.85, below thumbnails on two real sets): densevlad stays (docs/methods.md).
DEFAULT_METHOD = "densevlad"

__all__ = [
    "DEFAULT_METHOD",
    "METRICS",
    "METRIC_L1",
    "METRIC_L2",
    "DenseVLAD",
    "DescriptorMethod",
    "MethodOption",
    "Thumbnail",
    "available_methods",
    "check_image",
    "create_method",
    "load_method",
    "method_class",
    "method_from_state",
    "pairwise_distances",
    "register",
    "save_state",
]

# The hybrid method registers itself on import (torch is imported only when it runs).
from .hybrid import HybridDescriptor  # noqa: E402

__all__ += ["HybridDescriptor"]
