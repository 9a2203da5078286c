"""segment(): semantic class-id and colourised channels for every camera image of logs
(the stage lives in logloc.stages.segment; this is its public function)."""

from __future__ import annotations

from logloc.pipeline import segment
from logloc.stages.segment import METADATA_NAME, SEMANTIC_COLOUR_LEAF, SegmentSummary

__all__ = ["METADATA_NAME", "SEMANTIC_COLOUR_LEAF", "SegmentSummary", "segment"]
