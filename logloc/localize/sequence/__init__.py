"""Sequence matching of query frames along the map's traversals (SeqSLAM-style).

- ``config.py``: the options (``SequenceConfig``), the map route (``MapRoute``), a result.
- ``search.py``: ``RouteSearch``, the streaming search of one camera over one route: the
  distance normalisation and the straight-path ("lines") search.
- ``flex.py``: the variable-speed ("flex", the default) search: a Viterbi over map cells.
- ``camera.py``: ``CameraSequencer``, one query camera as ``localize`` runs it (stops,
  odometry, exact distances); ``logloc.localize.matchers.SequenceMatcher`` runs one per stream.
"""

from logloc.localize.sequence.camera import CameraSequencer, SequencedFrame
from logloc.localize.sequence.config import (
    CLOCK_FRAME,
    CLOCK_TIME,
    CLOCKS,
    DEFAULT_ODOMETRY_SCALES,
    DEFAULT_VELOCITIES,
    SEARCH_FLEX,
    SEARCH_LINES,
    SEARCHES,
    MapRoute,
    SequenceConfig,
    SequenceMatch,
)
from logloc.localize.sequence.search import RouteSearch, local_contrast, match_sequences

__all__ = [
    "CLOCKS",
    "CLOCK_FRAME",
    "CLOCK_TIME",
    "DEFAULT_ODOMETRY_SCALES",
    "DEFAULT_VELOCITIES",
    "SEARCHES",
    "SEARCH_FLEX",
    "SEARCH_LINES",
    "CameraSequencer",
    "MapRoute",
    "RouteSearch",
    "SequenceConfig",
    "SequenceMatch",
    "SequencedFrame",
    "local_contrast",
    "match_sequences",
]
